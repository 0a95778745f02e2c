"""Meshes from gmsh (OCC kernel), written as ASCII MSH 2.2 for FreeFEM.

gmsh runs inside :class:`Gmsh`, a context manager (initialise on enter,
finalise on exit).  Physical groups carry the names and numbers of
:mod:`cupflow.labels`: the only contract with the templates.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gmsh
import meshio
import numpy as np
import shapely

from cupflow import geometry
from cupflow.errors import MeshError
from cupflow.labels import SURFACES, VOLUMES
from cupflow.result import EDGE_MESHES

if TYPE_CHECKING:
    from cupflow.design import Design, Substrate


class Gmsh:
    """``with Gmsh("name") as g:`` a fresh gmsh model, finalised on exit."""

    def __init__(self, name: str = "cupflow", verbosity: int = 0, threads: int = 1) -> None:
        self.name = name
        self.verbosity = verbosity
        self.threads = threads

    def __enter__(self) -> Gmsh:
        if gmsh.isInitialized():
            gmsh.finalize()
        # interruptible=False: gmsh must not install a SIGINT handler in workers
        gmsh.initialize(readConfigFiles=False, interruptible=False)
        gmsh.option.setNumber("General.Terminal", 1 if self.verbosity else 0)
        gmsh.option.setNumber("General.Verbosity", self.verbosity)
        gmsh.option.setNumber("General.NumThreads", self.threads)
        gmsh.model.add(self.name)
        return self

    def __exit__(self, *exc: object) -> None:
        gmsh.finalize()


@dataclass
class MeshInfo:
    """What was meshed: the file and its counts."""

    path: str
    h: float
    nodes: int
    tetrahedra: int
    triangles: int
    seconds: float = 0.0
    group_areas: dict[str, float] = field(default_factory=dict)  # gmsh's areas of the labelled surfaces
    volume: float = 0.0  # gmsh's volume of all labelled volumes
    slab: dict[str, Any] = field(default_factory=dict)  # soft substrate: the modelled block

    def to_dict(self) -> dict[str, Any]:
        return {
            "h": self.h,
            "nodes": self.nodes,
            "tetrahedra": self.tetrahedra,
            "triangles": self.triangles,
            "mesh_s": self.seconds,
            **self.slab,
        }


def add_physical_groups(surfaces: dict[str, list[int]], volumes: dict[str, list[int]]) -> None:
    """Name the groups with the numbers of :mod:`cupflow.labels` (empty groups are skipped)."""
    for name, tags in surfaces.items():
        if name not in SURFACES:
            raise MeshError(f"surface group {name!r} is not one of {', '.join(SURFACES)}")
        if tags:
            gmsh.model.addPhysicalGroup(2, sorted(tags), tag=SURFACES[name], name=name)
    for name, tags in volumes.items():
        if name not in VOLUMES:
            raise MeshError(f"volume group {name!r} is not one of {', '.join(VOLUMES)}")
        if tags:
            gmsh.model.addPhysicalGroup(3, sorted(tags), tag=VOLUMES[name], name=name)


def write_msh22(path: str | os.PathLike[str]) -> None:
    """Write the current mesh as ASCII MSH 2.2: the only format whose labels FreeFEM keeps."""
    gmsh.option.setNumber("Mesh.MshFileVersion", 2.2)
    gmsh.option.setNumber("Mesh.Binary", 0)
    gmsh.option.setNumber("Mesh.SaveAll", 0)  # only elements in physical groups
    gmsh.write(str(path))


def mesh_counts() -> tuple[int, int, int]:
    """Nodes, tetrahedra and triangles of the current (first-order) mesh.

    Nodes are those the labelled elements use (what the written file holds):
    gmsh's node list can keep nodes the optimisers left unused.
    """
    used: set[int] = set()
    tets = 0
    tris = 0
    for dim, tag in gmsh.model.getPhysicalGroups():
        for ent in gmsh.model.getEntitiesForPhysicalGroup(dim, tag):
            _types, elem_tags, elem_nodes = gmsh.model.mesh.getElements(dim, ent)
            n = sum(len(t) for t in elem_tags)
            for nodes in elem_nodes:
                used.update(np.asarray(nodes).tolist())
            if dim == 3:
                tets += n
            elif dim == 2:
                tris += n
    return len(used), tets, tris


def group_areas() -> dict[str, float]:
    """Exact (CAD) area of each named surface group."""
    out: dict[str, float] = {}
    for dim, tag in gmsh.model.getPhysicalGroups(2):
        name = gmsh.model.getPhysicalName(dim, tag)
        out[name] = sum(gmsh.model.occ.getMass(2, e) for e in gmsh.model.getEntitiesForPhysicalGroup(dim, tag))
    return out


def ensure_dir(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


# Builders ---------------------------------------------------------------------------

#: Douglas-Peucker tolerance (mm) used to thin the channel polygon (about 5900
#: points) before it becomes OCC curves: 0.01 mm keeps about 400 points and
#: removes the buffer's sub-0.01 mm notches and needles at the inner fold.
CHANNEL_SIMPLIFY_MM = 0.01


def _check_sizes(h: float, h_channel: float | None) -> float:
    for name, v in (("h", h), ("h_channel", h if h_channel is None else h_channel)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise MeshError(f"mesh size {name} = {v!r} must be a positive number of mm.")
    return float(h if h_channel is None else h_channel)


def _set_mesh_options(h: float, h_min: float, netgen: bool) -> None:
    opt = gmsh.option.setNumber
    opt("Mesh.MeshSizeMax", h)
    opt("Mesh.MeshSizeMin", h_min)
    opt("Mesh.MeshSizeFromCurvature", 0)
    opt("Mesh.MeshSizeExtendFromBoundary", 1)
    opt("Mesh.ElementOrder", 1)
    opt("Mesh.Algorithm", 6)  # Frontal-Delaunay surfaces
    opt("Mesh.Algorithm3D", 1)  # Delaunay volumes
    opt("Mesh.Optimize", 1)
    opt("Mesh.OptimizeNetgen", 1 if netgen else 0)


def _ring_coords(poly: Any) -> np.ndarray:
    """The polygon's exterior as distinct points, no closing repeat, no duplicates."""
    coords = np.asarray(poly.exterior.coords)[:-1, :2]
    keep = np.r_[True, np.linalg.norm(np.diff(coords, axis=0), axis=1) > 1e-9]
    coords = coords[keep]
    if len(coords) > 1 and np.linalg.norm(coords[0] - coords[-1]) <= 1e-9:
        coords = coords[:-1]
    if len(coords) < 3:
        raise MeshError(f"the channel polygon has {len(coords)} distinct points; it needs at least 3.")
    return coords


def _corners(coords: np.ndarray, angle_deg: float) -> np.ndarray:
    """Indices of the ring's vertices where the boundary turns by more than angle_deg."""
    out_edge = np.roll(coords, -1, axis=0) - coords
    in_edge = np.roll(out_edge, 1, axis=0)
    cross = in_edge[:, 0] * out_edge[:, 1] - in_edge[:, 1] * out_edge[:, 0]
    turn = np.arctan2(cross, np.einsum("ij,ij->i", in_edge, out_edge))
    return np.nonzero(np.abs(turn) > math.radians(angle_deg))[0]


#: A vertex of the thinned channel outline turning by more than this is a corner
#: where the splines break (the flat caps' corners turn by 90 degrees; breaking a
#: smooth stretch at a sharp bend costs nothing).
CORNER_DEG = 20.0

#: Thinned polygon segments per spline.
SPLINE_SEGMENTS = 16


def _outline_stretches(dense: Any, simplify: float) -> list[np.ndarray]:
    """The outline thinned by Douglas-Peucker, cut into stretches at its corners.

    Thinning the whole ring also removes the notches and needles (0.0003-0.01 mm)
    that the buffer leaves where the inner offset folds (R >= 1.5, MODEL.md
    section 8).
    """
    poly = dense
    if simplify > 0:
        thin = dense.simplify(simplify, preserve_topology=True)
        if not (isinstance(thin, shapely.Polygon) and thin.is_valid and not thin.is_empty):
            raise MeshError(
                f"thinning the channel polygon by {simplify:g} mm made it invalid; use a smaller tolerance."
            )
        poly = thin
    c = _ring_coords(poly)
    n = len(c)
    corners = list(_corners(c, CORNER_DEG)) or [0]
    stretches = []
    for k, i0 in enumerate(corners):
        i1 = corners[(k + 1) % len(corners)]
        idx = [i % n for i in range(i0, i1 + 1 if i1 > i0 else i1 + n + 1)]
        stretches.append(c[idx])
    return stretches


def _channel_loop(occ: Any, dense: Any, z: float, curves: str, simplify: float) -> int:
    """A closed OCC wire around the channel polygon at height z.

    ``curves="spline"``: interpolating splines through the thinned points, broken
    at the corners and every :data:`SPLINE_SEGMENTS` points (few faces: a fast
    boolean, and element sizes set by h, not by the polygon); a spline that
    strays from the polygon by more than twice ``simplify`` is replaced by its
    lines.  ``"polyline"``: one line per thinned segment.
    """
    if curves not in ("spline", "polyline"):
        raise MeshError(f"channel curves {curves!r} are unknown; pick 'spline' or 'polyline'.")
    stretches = _outline_stretches(dense, simplify)
    dense_ring = shapely.LinearRing(_ring_coords(dense))
    first = occ.addPoint(float(stretches[0][0, 0]), float(stretches[0][0, 1]), z)
    start = first
    loop: list[int] = []
    for k, pts in enumerate(stretches):
        tags = [start] + [occ.addPoint(float(x), float(y), z) for x, y in pts[1:-1]]
        last = len(stretches) - 1
        tags.append(first if k == last else occ.addPoint(float(pts[-1, 0]), float(pts[-1, 1]), z))
        start = tags[-1]
        if curves == "polyline":
            loop += [occ.addLine(p, q) for p, q in itertools.pairwise(tags)]
            continue
        chunks = max(1, math.ceil((len(tags) - 1) / SPLINE_SEGMENTS))
        cuts = np.linspace(0, len(tags) - 1, chunks + 1).round().astype(int)
        for j0, j1 in itertools.pairwise(cuts):
            sub = tags[j0 : j1 + 1]
            if len(sub) == 2:
                loop.append(occ.addLine(*sub))
                continue
            spline = occ.addSpline(sub)
            if _stray(occ, spline, dense_ring) > 2 * simplify + 1e-3:
                occ.remove([(1, spline)])
                loop += [occ.addLine(p, q) for p, q in itertools.pairwise(sub)]
            else:
                loop.append(spline)
    return occ.addCurveLoop(loop)


def _stray(occ: Any, curve: int, ring: Any, samples: int = 64) -> float:
    """Largest distance (mm) from sample points of an OCC curve to a shapely ring."""
    occ.synchronize()
    lo, hi = gmsh.model.getParametrizationBounds(1, curve)
    u = np.linspace(lo[0], hi[0], samples)
    xyz = np.asarray(gmsh.model.getValue(1, curve, u)).reshape(-1, 3)
    return float(shapely.distance(shapely.points(xyz[:, :2]), ring).max())


def _elliptic_cylinder(occ: Any, a: float, b: float, z0: float, height: float) -> int:
    """Volume tag of the elliptic cylinder x^2/a^2 + y^2/b^2 <= 1, z0 <= z <= z0 + height."""
    if a >= b:
        curve = occ.addEllipse(0, 0, z0, a, b)
    else:  # OCC wants the major radius first: build along x, then turn by 90 degrees
        curve = occ.addEllipse(0, 0, z0, b, a)
        occ.rotate([(1, curve)], 0, 0, 0, 0, 0, 1, math.pi / 2)
    face = occ.addPlaneSurface([occ.addCurveLoop([curve])])
    return _extruded_volume(occ, face, height)


def _extruded_volume(occ: Any, face: int, height: float) -> int:
    out = occ.extrude([(2, face)], 0, 0, height)
    vols = [t for d, t in out if d == 3]
    if len(vols) != 1:
        raise MeshError(f"extruding face {face} gave {len(vols)} volumes, expected 1.")
    return vols[0]


def _generate(path: str | os.PathLike[str], h: float, t0: float) -> MeshInfo:
    """Mesh the current model in 3D (first order), write ASCII MSH 2.2, count."""
    gmsh.model.mesh.generate(3)  # optimised as the Mesh.Optimize* options say
    if not gmsh.model.mesh.getElements(3)[0]:
        raise MeshError("gmsh produced no tetrahedra.")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_msh22(path)
    seconds = time.perf_counter() - t0
    nodes, tets, tris = mesh_counts()
    volume = sum(
        gmsh.model.occ.getMass(3, e)
        for _, tag in gmsh.model.getPhysicalGroups(3)
        for e in gmsh.model.getEntitiesForPhysicalGroup(3, tag)
    )
    return MeshInfo(
        path=str(path),
        h=h,
        nodes=nodes,
        tetrahedra=tets,
        triangles=tris,
        seconds=seconds,
        group_areas=group_areas(),
        volume=volume,
    )


def _classify_cup(surfaces: list[int], dims: Any) -> dict[str, list[int]]:
    """Put every boundary surface of the cut body in a group by its bounding box."""
    eps = 1e-6 * max(dims.a_body, dims.H)
    groups: dict[str, list[int]] = {"base": [], "chamber": [], "channel": [], "free": []}
    for s in surfaces:
        _x0, _y0, z0, _x1, _y1, z1 = gmsh.model.getBoundingBox(2, s)
        if z1 < eps:
            groups["base"].append(s)
        elif z0 > dims.z_channel_floor - eps and z1 < dims.z_channel_roof + eps:
            groups["channel"].append(s)
        elif z1 < dims.z_channel_floor - eps:
            groups["chamber"].append(s)  # the ceiling (z = H4) and the seal wall's inside (0 <= z <= H4)
        else:
            groups["free"].append(s)
    # Sanity: the chamber walls lie within the chamber's footprint, the free surfaces reach the top
    for s in groups["chamber"]:
        x0, _y0, z0, x1, _y1, z1 = gmsh.model.getBoundingBox(2, s)
        if max(abs(x0), abs(x1)) > dims.a * (1 + 1e-3) + eps:
            raise MeshError(f"surface {s} (x {x0:.3g}..{x1:.3g}, z {z0:.3g}..{z1:.3g}) is not a chamber wall.")
    for s in groups["free"]:
        _x0, _y0, z0, _x1, _y1, z1 = gmsh.model.getBoundingBox(2, s)
        if z1 < dims.H - eps:
            raise MeshError(f"surface {s} (z {z0:.3g}..{z1:.3g}) is neither the top nor the outer side.")
    for name in groups:
        if not groups[name]:
            raise MeshError(f"no surface of the cut body was classified as {name!r}; the boolean cut went wrong.")
    return groups


def _cut_cup(occ: Any, design: Design, dims: Any, dense: Any, curves: str, simplify: float) -> int:
    """The cup's body as one OCC volume: the outline's cylinder minus the chamber and the channel."""
    body = _elliptic_cylinder(occ, dims.a_body, dims.b_body, 0.0, dims.H)
    chamber = _elliptic_cylinder(occ, dims.a, dims.b, 0.0, design.H4)
    channel_face = occ.addPlaneSurface([_channel_loop(occ, dense, dims.z_channel_floor, curves, simplify)])
    occ.synchronize()
    plan = occ.getMass(2, channel_face)
    if abs(plan - dense.area) > 2e-3 * dense.area:
        raise MeshError(
            f"the channel's OCC face has area {plan:.4f} mm^2 but its polygon {dense.area:.4f} mm^2: "
            f"the {curves} outline is wrong; try curves='polyline'."
        )
    channel = _extruded_volume(occ, channel_face, design.H2)
    out, _ = occ.cut([(3, body)], [(3, chamber), (3, channel)])
    occ.synchronize()
    vols = [t for d, t in out if d == 3]
    if len(vols) != 1:
        raise MeshError(f"the boolean cut gave {len(vols)} volumes, expected one body.")
    return vols[0]


#: Edge refinement (``h_edge``): the element size is ``h_edge`` within
#: :data:`EDGE_DIST_MIN_MM` of the singular edges and grows linearly to the
#: global size ``h`` at :data:`EDGE_DIST_MAX_MM`.  Both distances are fixed
#: in mm, so scaling ``h``, ``h_channel`` and ``h_edge`` by one ratio scales
#: the whole size field by it (a ladder that refines everything alike).
EDGE_DIST_MIN_MM = 0.2
EDGE_DIST_MAX_MM = 2.0


def _check_edge(h: float, h_edge: float | None) -> float | None:
    if h_edge is None:
        return None
    if isinstance(h_edge, bool) or not (isinstance(h_edge, (int, float)) and math.isfinite(h_edge) and h_edge > 0):
        raise MeshError(f"mesh size h_edge = {h_edge!r} must be a positive number of mm.")
    return float(h_edge) if h_edge < h else None  # at or above h it changes nothing


#: Refine along the channel's edges too (the outline of its floor and roof,
#: re-entrant edges loaded by the channel's pressure): they limit the
#: convergence of ``a`` as the chamber's edges limit ``b``.
EDGE_INCLUDE_CHANNEL = True


def _edge_curves(dims: Any, h4: float) -> list[int]:
    """The body's singular edges: the chamber's rim (z = H4), the seal base's two ellipses (z = 0)
    and (:data:`EDGE_INCLUDE_CHANNEL`) the channel's floor and roof outlines.

    Curves of the model lying in one of those planes within the body's
    outline: the rim where the chamber's ceiling meets the seal wall's inside,
    the base ring's inner (a, b) and outer (a_body, b_body) ellipses, the
    channel's edges.  The soft slab's own edges at z = 0 reach beyond the
    outline and are left out.
    """
    eps = 1e-6 * max(dims.a_body, dims.H)
    out = []
    for _d, c in gmsh.model.getEntities(1):
        x0, y0, z0, x1, y1, z1 = gmsh.model.getBoundingBox(1, c)
        levels = [0.0, h4] + ([dims.z_channel_floor, dims.z_channel_roof] if EDGE_INCLUDE_CHANNEL else [])
        flat = z1 - z0 < eps and any(abs(z0 - z) < eps for z in levels)
        inside = max(abs(x0), abs(x1)) < dims.a_body * (1 + 1e-3) + eps and max(abs(y0), abs(y1)) < (
            dims.b_body * (1 + 1e-3) + eps
        )
        if flat and inside:
            out.append(c)
    if not out:
        raise MeshError("no singular edge (chamber rim, base ellipses) was found for the edge refinement.")
    return out


def _edge_size_field(curves: list[int], h: float, h_edge: float, fine: tuple[list[int], float] | None = None) -> int:
    """A Threshold field: ``h_edge`` near ``curves``, growing linearly to ``h`` (see EDGE_DIST_*).

    The faces bounded by those curves stop extending the size from their
    boundary: otherwise the curves' fine 1D mesh would spread over the whole
    face (the base ring, the chamber's ceiling and wall), not only near the
    edge.  ``fine = (surfaces, size)`` keeps those surfaces (the channel's
    walls, whose faces stop extending too) at ``size``: the result is the
    smaller of the two fields.
    """
    field = gmsh.model.mesh.field
    wanted = set(curves)
    for _d, s in gmsh.model.getEntities(2):
        bound = {abs(t) for _dd, t in gmsh.model.getBoundary([(2, s)], oriented=False, combined=False)}
        if bound & wanted:
            gmsh.model.mesh.setSizeFromBoundary(2, s, 0)
    length = sum(gmsh.model.occ.getMass(1, c) for c in curves)
    dist = field.add("Distance")
    field.setNumbers(dist, "CurvesList", curves)
    # samples about h_edge / 2 apart along each curve
    field.setNumber(dist, "Sampling", max(20, math.ceil(2 * length / len(curves) / h_edge)))
    thr = field.add("Threshold")
    for key, val in (
        ("InField", dist),
        ("SizeMin", h_edge),
        ("SizeMax", h),
        ("DistMin", EDGE_DIST_MIN_MM),
        ("DistMax", EDGE_DIST_MAX_MM),
    ):
        field.setNumber(thr, key, val)
    if fine is None or fine[1] >= h:
        return thr
    const = field.add("Constant")
    field.setNumbers(const, "SurfacesList", fine[0])
    field.setNumber(const, "VIn", fine[1])
    field.setNumber(const, "VOut", h)
    both = field.add("Min")
    field.setNumbers(both, "FieldsList", [thr, const])
    return both


def build_cup_mesh(
    design: Design,
    out_path: str | os.PathLike[str],
    h: float = 1.0,
    h_channel: float | None = None,
    verbosity: int = 0,
    simplify: float = CHANNEL_SIMPLIFY_MM,
    curves: str = "spline",
    netgen: bool = True,
    threads: int = 1,
    h_edge: float | None = None,
    edge_mesh: str = "iso",
    rim_size: float | None = None,
) -> MeshInfo:
    """Mesh the rigid-substrate cup of ``design`` (MODEL.md section 3) into ``out_path``.

    Body = elliptic cylinder (a_body, b_body, 0 <= z <= H) minus the chamber
    (a, b, 0 <= z <= H4) minus the channel (the plan of
    :func:`cupflow.geometry.channel_polygon`, thinned by ``simplify`` mm, extruded
    from H4 + H3 by H2).  Surfaces are labelled base / chamber / channel / free,
    the volume body.  ``h`` is the global (largest) element size, ``h_channel``
    (default ``h``, at most ``h`` in effect) the size on the channel's walls,
    ``h_edge`` (default None: off) the size along the singular edges (the
    chamber's rim, the base ring's two ellipses and the channel's edges,
    :func:`_edge_curves`), growing to ``h`` at :data:`EDGE_DIST_MAX_MM` from
    them (:func:`_edge_size_field`).  The channel's outline is made of
    splines between its corners (``curves="spline"``) or of the polygon's
    segments (``"polyline"``: 0.05-1.7 mm long, they bound the element size
    there, the boolean is slower and the tetrahedra poorer).  First-order
    tetrahedra, optimised by gmsh and (``netgen=True``, about twice the time)
    by Netgen's optimiser, ASCII MSH 2.2.  ``seconds`` is the wall time of the
    whole build (CAD, boolean, meshing, writing).

    ``edge_mesh="aniso"`` refines along the edges anisotropically instead
    (:mod:`cupflow.edges`): gmsh meshes at ``h`` / ``h_channel`` alone, then
    mmg3d remeshes to elements ``h_edge`` across the edges at the edge,
    growing with the distance, and ``h_channel`` along them; ``rim_size``
    (default ``h_edge``) across the chamber's rim.
    """
    hc = _check_sizes(h, h_channel)
    he = _check_edge(h, h_edge)
    if edge_mesh not in EDGE_MESHES:
        raise MeshError(f"edge_mesh {edge_mesh!r} is unknown; pick one of {', '.join(EDGE_MESHES)}.")
    if edge_mesh == "aniso" and he is not None:
        rim = None
        if rim_size is not None:
            _check_edge(h, rim_size)  # a positive number of mm
            rim = min(float(rim_size), h)  # at or above h: the rim at the bulk size
        return _build_aniso(design, out_path, h, hc, he, verbosity, simplify, curves, netgen, threads, rim)
    dims = geometry.dimensions(design)
    dense = geometry.channel_polygon(design)
    t0 = time.perf_counter()
    with Gmsh(f"cup_{design.label()}", verbosity=verbosity, threads=threads):
        try:
            occ = gmsh.model.occ
            gmsh.option.setNumber("Geometry.OCCParallel", 1 if threads > 1 else 0)
            vols = [_cut_cup(occ, design, dims, dense, curves, simplify)]
            surfaces = [t for d, t in gmsh.model.getBoundary([(3, vols[0])], oriented=False) if d == 2]
            groups = _classify_cup(surfaces, dims)
            add_physical_groups(groups, {"body": vols})
            _set_mesh_options(h, min(h, hc, he or h) / 20, netgen)
            pts = gmsh.model.getBoundary([(2, s) for s in surfaces], combined=False, recursive=True)
            gmsh.model.mesh.setSize(list(set(pts)), h)
            if hc != h:
                ch = gmsh.model.getBoundary([(2, s) for s in groups["channel"]], combined=False, recursive=True)
                gmsh.model.mesh.setSize(list(set(ch)), hc)
            if he is not None:
                edge = _edge_size_field(_edge_curves(dims, design.H4), h, he, (groups["channel"], hc))
                gmsh.model.mesh.field.setAsBackgroundMesh(edge)
            return _generate(out_path, h, t0)
        except MeshError:
            raise
        except Exception as err:  # gmsh raises a bare Exception carrying its last error
            raise MeshError(f"gmsh failed on {design.label()} at h = {h:g} mm: {err}") from err


def _build_aniso(
    design: Design,
    out_path: str | os.PathLike[str],
    h: float,
    hc: float,
    h_edge: float,
    verbosity: int,
    simplify: float,
    curves: str,
    netgen: bool,
    threads: int,
    rim_size: float | None = None,
) -> MeshInfo:
    """gmsh at h / hc, then :func:`cupflow.edges.adapt_to_edges` along the singular edges."""
    from cupflow import edges

    t0 = time.perf_counter()
    info = build_cup_mesh(design, out_path, h, hc, verbosity, simplify, curves, netgen, threads)
    counts = edges.adapt_to_edges(out_path, h_edge, min(hc, h), rim_size=rim_size)
    return replace(
        info,
        nodes=counts["vertices"],
        tetrahedra=counts["tetrahedra"],
        triangles=counts["triangles"],
        seconds=time.perf_counter() - t0,
    )


#: Margin (mm) around the body's outline inside which the slab has the body's
#: element size h; beyond it the size grows to ``h_far`` over
#: :data:`SLAB_GRADING_MM`.
SLAB_FINE_MARGIN_MM = 2.0

#: Distance (mm) over which the slab's element size grows from h to h_far.
SLAB_GRADING_MM = 5.0


@dataclass(frozen=True)
class SlabBlock:
    """The modelled (truncated) part of the soft slab: a block centred under the cup."""

    half_x: float
    half_y: float
    thickness: float
    truncated: bool  # False when the block is the whole slab


def slab_block(design: Design, substrate: Substrate) -> SlabBlock:
    """Half-widths of the block: body semi-axis + ``substrate.extent``, at most half the slab."""
    dims = geometry.dimensions(design)
    half = substrate.slab_size / 2
    if half <= max(dims.a_body, dims.b_body) + 0.1:
        raise MeshError(
            f"the slab ({substrate.slab_size:g} mm square) must reach beyond the body "
            f"(semi-axes {dims.a_body:.3g} x {dims.b_body:.3g} mm)."
        )
    ext = math.inf if substrate.extent is None else substrate.extent
    hx, hy = min(dims.a_body + ext, half), min(dims.b_body + ext, half)
    return SlabBlock(hx, hy, substrate.slab_thickness, truncated=min(hx, hy) < half)


def _classify_slab(surfaces: list[int], interface: set[int], dims: Any, block: SlabBlock) -> dict[str, list[int]]:
    """The slab's own surfaces: bottom, the floor of the chamber, free (top outside the cup, sides)."""
    eps = 1e-6 * max(block.half_x, block.half_y)
    groups: dict[str, list[int]] = {"slab_bottom": [], "chamber": [], "free": []}
    for s in surfaces:
        if s in interface:
            continue  # the seal's base, shared with the body: inside the mesh, no label
        x0, _y0, z0, x1, _y1, z1 = gmsh.model.getBoundingBox(2, s)
        if z1 < -block.thickness + eps:
            groups["slab_bottom"].append(s)
        elif z0 > -eps and max(abs(x0), abs(x1)) < dims.a * (1 + 1e-3) + eps:
            groups["chamber"].append(s)  # the slab's surface inside the chamber
        else:
            groups["free"].append(s)
    for name, tags in groups.items():
        if not tags:
            raise MeshError(f"no surface of the slab was classified as {name!r}; the fragment went wrong.")
    return groups


#: The slab's element size under the cup grows linearly with depth, from h at
#: its surface to ``(1 + SLAB_DEPTH_GROWTH) h`` on the rigid plate.
SLAB_DEPTH_GROWTH = 1.0


def _slab_size_field(
    dims: Any, thickness: float, h: float, h_far: float, depth_growth: float, edge: int | None = None
) -> None:
    """Background size: h in the body and near the slab's surface under it, coarser with depth and distance.

    The size is the larger of a box field (h within :data:`SLAB_FINE_MARGIN_MM`
    of the outline, ``h_far`` beyond, graded over :data:`SLAB_GRADING_MM`) and
    a depth field (h at z = 0, ``(1 + depth_growth) h`` at the slab's bottom;
    below h above the slab, where the box's h wins); with ``edge`` (a field
    tag), the smaller of that and the edge field.
    """
    field = gmsh.model.mesh.field
    m = SLAB_FINE_MARGIN_MM
    box = field.add("Box")
    for key, val in (
        ("VIn", h),
        ("VOut", h_far),
        ("XMin", -dims.a_body - m),
        ("XMax", dims.a_body + m),
        ("YMin", -dims.b_body - m),
        ("YMax", dims.b_body + m),
        ("ZMin", -thickness - 1.0),
        ("ZMax", dims.H + 1.0),
        ("Thickness", SLAB_GRADING_MM),
    ):
        field.setNumber(box, key, val)
    depth = field.add("MathEval")
    field.setString(depth, "F", f"{h!r} * (1 - {depth_growth!r} * z / {thickness!r})")
    both = field.add("Max")
    field.setNumbers(both, "FieldsList", [box, depth])
    if edge is not None:  # the edge refinement (a Threshold field) wins where it is finer
        fine = field.add("Min")
        field.setNumbers(fine, "FieldsList", [both, edge])
        both = fine
    field.setAsBackgroundMesh(both)


def build_soft_mesh(
    design: Design,
    substrate: Substrate,
    out_path: str | os.PathLike[str],
    h: float = 1.0,
    h_channel: float | None = None,
    h_far: float | None = None,
    depth_growth: float = SLAB_DEPTH_GROWTH,
    verbosity: int = 0,
    simplify: float = CHANNEL_SIMPLIFY_MM,
    curves: str = "spline",
    netgen: bool = True,
    threads: int = 1,
    h_edge: float | None = None,
) -> MeshInfo:
    """Mesh the cup on a soft slab (MODEL.md section 6): one conforming mesh of both.

    The body is :func:`build_cup_mesh`'s; the slab is the block of
    :func:`slab_block` (``-thickness <= z <= 0``).  The two are fragmented, so
    the seal's base is one face shared by both volumes: its nodes are common
    and it carries no label (it is inside the mesh).  Surfaces: ``channel``,
    ``chamber`` (the body's chamber walls and the slab's surface inside the
    chamber), ``free`` (the body's top and outer side, the slab's top outside
    the cup, the slab's sides), ``slab_bottom`` (on the rigid plate); volumes
    ``body`` and ``slab``.  The slab's sides are free, as the real slab's edges
    are: the truncated block is then more compliant than the whole slab and
    converges to it from below as ``extent`` grows.  Element size: ``h`` in the
    body and in the slab within :data:`SLAB_FINE_MARGIN_MM` of the outline,
    growing to ``h_far`` (default ``max(h, thickness)``) over
    :data:`SLAB_GRADING_MM`, and with depth by ``depth_growth`` (see
    :func:`_slab_size_field`); ``h_channel`` on the channel's walls;
    ``h_edge`` along the singular edges as in :func:`build_cup_mesh` (the
    chamber's rim, the seal base's inner and outer ellipses, where body, slab
    and free surface meet).
    """
    if getattr(substrate, "kind", None) != "soft":
        raise MeshError(f"build_soft_mesh needs a soft Substrate, got {substrate!r}.")
    hc = _check_sizes(h, h_channel)
    he = _check_edge(h, h_edge)
    block = slab_block(design, substrate)
    hf = max(h, block.thickness) if h_far is None else float(_check_sizes(h_far, None))
    hf = max(hf, h)
    if not (math.isfinite(depth_growth) and depth_growth >= 0):
        raise MeshError(f"depth_growth = {depth_growth!r} must be a number >= 0.")
    dims = geometry.dimensions(design)
    dense = geometry.channel_polygon(design)
    t0 = time.perf_counter()
    with Gmsh(f"soft_{design.label()}", verbosity=verbosity, threads=threads):
        try:
            occ = gmsh.model.occ
            gmsh.option.setNumber("Geometry.OCCParallel", 1 if threads > 1 else 0)
            body = _cut_cup(occ, design, dims, dense, curves, simplify)
            t = block.thickness
            slab = occ.addBox(-block.half_x, -block.half_y, -t, 2 * block.half_x, 2 * block.half_y, t)
            _out, out_map = occ.fragment([(3, body)], [(3, slab)])
            occ.synchronize()
            bodies = [tag for d, tag in out_map[0] if d == 3]
            slabs = [tag for d, tag in out_map[1] if d == 3]
            if len(bodies) != 1 or len(slabs) != 1 or bodies == slabs:
                raise MeshError(f"the fragment gave body volumes {bodies} and slab volumes {slabs}, expected one each.")
            body_s = [tag for d, tag in gmsh.model.getBoundary([(3, bodies[0])], oriented=False) if d == 2]
            slab_s = [tag for d, tag in gmsh.model.getBoundary([(3, slabs[0])], oriented=False) if d == 2]
            interface = set(body_s) & set(slab_s)
            cup = _classify_cup(body_s, dims)
            if set(cup["base"]) != interface:
                raise MeshError(
                    f"the seal's base {sorted(cup['base'])} is not the body-slab interface {sorted(interface)}."
                )
            sg = _classify_slab(slab_s, interface, dims, block)
            groups = {
                "channel": cup["channel"],
                "chamber": cup["chamber"] + sg["chamber"],
                "free": cup["free"] + sg["free"],
                "slab_bottom": sg["slab_bottom"],
            }
            add_physical_groups(groups, {"body": bodies, "slab": slabs})
            _set_mesh_options(max(hf, (1 + depth_growth) * h), min(h, hc, he or h) / 20, netgen)
            slab_pts = gmsh.model.getBoundary([(2, s) for s in slab_s], combined=False, recursive=True)
            gmsh.model.mesh.setSize(list(set(slab_pts)), hf)
            pts = gmsh.model.getBoundary([(2, s) for s in body_s], combined=False, recursive=True)
            gmsh.model.mesh.setSize(list(set(pts)), h)
            if hc != h:
                ch = gmsh.model.getBoundary([(2, s) for s in groups["channel"]], combined=False, recursive=True)
                gmsh.model.mesh.setSize(list(set(ch)), hc)
            edge = None
            if he is not None:
                edge = _edge_size_field(_edge_curves(dims, design.H4), h, he, (groups["channel"], hc))
            _slab_size_field(dims, t, h, hf, depth_growth, edge)
            info = _generate(out_path, h, t0)
            info.slab = {
                "slab_half_x": block.half_x,
                "slab_half_y": block.half_y,
                "slab_truncated": block.truncated,
                "h_far": hf,
            }
            return info
        except MeshError:
            raise
        except Exception as err:  # gmsh raises a bare Exception carrying its last error
            raise MeshError(f"gmsh failed on {design.label()} on the soft slab at h = {h:g} mm: {err}") from err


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
    _check_sizes(h, None)
    if not (0 < r_in < r_out and math.isfinite(r_out)):
        raise MeshError(f"radii r_in = {r_in!r}, r_out = {r_out!r} must satisfy 0 < r_in < r_out.")
    t0 = time.perf_counter()
    with Gmsh("sphere_octant", verbosity=verbosity):
        try:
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
            _set_mesh_options(h, h / 20, netgen)
            return _generate(out_path, h, t0)
        except MeshError:
            raise
        except Exception as err:
            raise MeshError(f"gmsh failed on the sphere octant ({r_in:g}, {r_out:g}) at h = {h:g} mm: {err}") from err


# Independent checks from the written file -------------------------------------------


def read_meshio(msh_path: str | os.PathLike[str]) -> meshio.Mesh:
    """The mesh file read by meshio, quietly; a file meshio cannot read raises MeshError."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # meshio's gmsh reader prints a blank line
            return meshio.read(str(msh_path))
    except Exception as err:
        raise MeshError(f"meshio could not read {str(msh_path)!r}: {err}") from err


def mesh_volume_and_areas(msh_path: str | os.PathLike[str]) -> tuple[float, dict[str, float]]:
    """Volume of all tetrahedra and area of the triangles of each physical surface group.

    Read back with meshio, independent of gmsh's CAD: the sum of
    ``|det[b - a, c - a, d - a]| / 6`` and of ``|(b - a) x (c - a)| / 2`` per
    ``gmsh:physical`` tag.  Tags without a name are keyed ``"tag<n>"``; unlabelled
    triangles (tag 0) as ``"unlabelled"``.
    """
    m = read_meshio(msh_path)
    names = {int(v[0]): k for k, v in m.field_data.items() if int(v[1]) == 2}
    phys = m.cell_data.get("gmsh:physical")
    volume = 0.0
    areas: dict[str, float] = {}
    for i, block in enumerate(m.cells):
        p = m.points[block.data]
        if block.type == "tetra":
            e1, e2, e3 = (p[:, k] - p[:, 0] for k in (1, 2, 3))
            volume += float(np.abs(np.einsum("ij,ij->i", np.cross(e1, e2), e3)).sum() / 6)
        elif block.type == "triangle":
            a = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1) / 2
            tags = np.zeros(len(a), dtype=int) if phys is None else np.asarray(phys[i], dtype=int)
            for t in np.unique(tags):
                key = "unlabelled" if t == 0 else names.get(int(t), f"tag{int(t)}")
                areas[key] = areas.get(key, 0.0) + float(a[tags == t].sum())
    return volume, areas
