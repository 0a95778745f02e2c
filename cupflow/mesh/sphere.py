"""An octant of a thick sphere: the mesh of the analytic verification cases."""

from __future__ import annotations

import math
import os
import time
from typing import TYPE_CHECKING

import gmsh

from cupflow.errors import MeshError
from cupflow.mesh.gmsh import Gmsh, MeshInfo, add_physical_groups, check_sizes, generate, set_mesh_options

if TYPE_CHECKING:
    pass


def build_sphere_octant_mesh(
    out_path: str | os.PathLike[str],
    r_in: float,
    r_out: float,
    h: float,
    verbosity: int = 0,
    netgen: bool = True,
) -> MeshInfo:
    """One eighth (x, y, z >= 0) of a hollow sphere r_in <= r <= r_out, for the Lamé check.

    Groups: inner surface ``chamber``, outer ``free``, the planes x = 0, y = 0,
    z = 0 ``sym_x``, ``sym_y``, ``sym_z``, the volume ``body``.
    """
    check_sizes(h, None)
    if not (0 < r_in < r_out and math.isfinite(r_out)):
        raise MeshError(f"radii r_in = {r_in!r}, r_out = {r_out!r} must satisfy 0 < r_in < r_out.")
    t0 = time.perf_counter()
    with Gmsh("sphere_octant", verbosity=verbosity, what=f"the sphere octant ({r_in:g}, {r_out:g}) at h = {h:g} mm"):
        occ = gmsh.model.occ
        half = math.pi / 2
        outer = occ.addSphere(0, 0, 0, r_out, angle1=0.0, angle2=half, angle3=half)
        inner = occ.addSphere(0, 0, 0, r_in, angle1=0.0, angle2=half, angle3=half)
        out, _ = occ.cut([(3, outer)], [(3, inner)])
        occ.synchronize()
        vols = [t for d, t in out if d == 3]
        if len(vols) != 1:
            raise MeshError(f"the sphere octant cut gave {len(vols)} volumes, expected 1.")
        surfaces = [t for d, t in gmsh.model.getBoundary([(3, vols[0])], oriented=False) if d == 2]
        eps = 1e-6 * r_out
        groups: dict[str, list[int]] = {k: [] for k in ("chamber", "free", "sym_x", "sym_y", "sym_z")}
        for s in surfaces:
            _x0, _y0, _z0, x1, y1, z1 = gmsh.model.getBoundingBox(2, s)
            if x1 < eps:
                groups["sym_x"].append(s)
            elif y1 < eps:
                groups["sym_y"].append(s)
            elif z1 < eps:
                groups["sym_z"].append(s)
            elif max(x1, y1, z1) < 0.5 * (r_in + r_out):
                groups["chamber"].append(s)
            else:
                groups["free"].append(s)
        for name, tags in groups.items():
            if len(tags) != 1:
                raise MeshError(f"the sphere octant has {len(tags)} surfaces classified {name!r}, expected 1.")
        add_physical_groups(groups, {"body": vols})
        set_mesh_options(h, h / 20, netgen)
        return generate(out_path, h, t0)
