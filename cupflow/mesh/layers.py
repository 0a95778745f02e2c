"""The cup on the rigid substrate as layers of its plan: the screening's mesh, without a 3D boolean.

The cup is a stack of four slabs of one plan (docs/model.md section 3): the seal ring over
the chamber (0 <= z <= H4), the bottom wall (H3), the channel's layer (H2) and the top wall
(H1).  So one triangulation of the plan that follows every outline (the body's ellipse, the
chamber's ellipse, the channel's outline) extruded through the four heights, less the prisms
of the chamber and of the channel, is a conforming mesh of the cup.  gmsh meshes only the plan
(a 2D fragment and a 2D mesh, about a tenth of the 3D boolean and mesh of
:func:`cupflow.mesh.cup.build_cup_mesh`); the prisms become tetrahedra here.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

import gmsh
import numpy as np
import shapely

from cupflow.errors import MeshError
from cupflow.mesh.edges import write_msh
from cupflow.mesh.gmsh import Gmsh, MeshInfo, check_sizes
from cupflow.mesh.solids import CHANNEL_SIMPLIFY_MM, channel_loop, ellipse_face
from cupflow.model import geometry
from cupflow.model.labels import SURFACES, VOLUMES

if TYPE_CHECKING:
    from cupflow.model.design import Design

#: The channel's height is cut into layers this many times thinner than the channel's size in
#: the plan: its side walls, loaded by the channel's pressure, bend through that height.
CHANNEL_LAYERS = 2

#: What fills a prism of a layer: the body, or the chamber's or the channel's void.
BODY, CHAMBER_VOID, CHANNEL_VOID = 0, 1, 2


def build_layered_cup_mesh(
    design: Design,
    out_path: str | os.PathLike[str],
    h: float,
    h_channel: float | None = None,
    simplify: float = CHANNEL_SIMPLIFY_MM,
    curves: str = "spline",
    verbosity: int = 0,
) -> MeshInfo:
    """Mesh the rigid-substrate cup of ``design`` as layers of its plan into ``out_path``.

    The plan is meshed at ``h``, its channel outline at ``h_channel`` (default ``h``); the
    chamber's and the walls' heights are cut into layers no thicker than ``h``, the channel's
    into layers no thicker than ``h_channel`` / :data:`CHANNEL_LAYERS`.  Surfaces are labelled as
    :func:`cupflow.mesh.cup.build_cup_mesh` labels them, the volume body; ASCII MSH 2.2.  The
    MeshInfo's areas and volume are the mesh's own (its chords), not a CAD model's.
    """
    hc = min(check_sizes(h, h_channel), h)
    dims = geometry.dimensions(design)
    dense = geometry.channel_polygon(design)
    t0 = time.perf_counter()
    with Gmsh(f"plan_{design.label()}", verbosity=verbosity, what=f"the plan of {design.label()} at h = {h:g} mm"):
        xy, tris, void = _plan(dims, dense, h, hc, simplify, curves)
    heights = [
        (design.H4, CHAMBER_VOID, h),
        (design.H3, BODY, h),
        (design.H2, CHANNEL_VOID, hc / CHANNEL_LAYERS),
        (design.H1, BODY, h),
    ]
    z = [0.0]
    fill: list[int] = []  # per layer: the void its plan's void triangles are, or BODY
    for height, what, size in heights:
        n = max(1, math.ceil(height / size - 1e-9))
        z += list(np.linspace(z[-1], z[-1] + height, n + 1)[1:])
        fill += [what] * n
    tets, kind = _extrude(tris, len(xy), void, fill)
    points = np.column_stack([np.tile(xy, (len(z), 1)), np.repeat(z, len(xy))])
    tets = _positive(points, tets)
    faces, labels = _boundary(points, tets, kind, dims.H)
    body = tets[kind == BODY]
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    nodes = write_msh(out_path, points, body, np.full(len(body), VOLUMES["body"]), faces, labels)
    return MeshInfo(
        path=str(out_path),
        h=h,
        nodes=nodes,
        tetrahedra=len(body),
        triangles=len(faces),
        seconds=time.perf_counter() - t0,
        group_areas=_areas(points, faces, labels),
        volume=float(_signed_volumes(points, body).sum()),
    )


def _plan(
    dims: geometry.Dimensions, dense: shapely.Polygon, h: float, hc: float, simplify: float, curves: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plan's triangles (points, triangles as point indices) and each triangle's void:
    CHAMBER_VOID inside the chamber's ellipse, CHANNEL_VOID inside the channel, BODY elsewhere
    (a triangle under both is CHAMBER_VOID | CHANNEL_VOID)."""
    occ = gmsh.model.occ
    body = ellipse_face(occ, dims.a_body, dims.b_body)
    chamber = ellipse_face(occ, dims.a, dims.b)
    channel = occ.addPlaneSurface([channel_loop(occ, dense, 0.0, curves, simplify)])
    _, parts = occ.fragment([(2, body)], [(2, chamber), (2, channel)])
    occ.synchronize()
    # parts[1] and parts[2]: the faces the chamber and the channel became
    in_chamber = {t for _d, t in parts[1]}
    in_channel = {t for _d, t in parts[2]}
    gmsh.option.setNumber("Mesh.MeshSizeMax", h)
    gmsh.option.setNumber("Mesh.MeshSizeMin", hc / 20)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 1)
    gmsh.option.setNumber("Mesh.Algorithm", 6)
    faces = [t for _d, t in gmsh.model.getEntities(2)]
    gmsh.model.mesh.setSize(gmsh.model.getBoundary([(2, f) for f in faces], combined=False, recursive=True), h)
    if hc < h:
        outline = gmsh.model.getBoundary([(2, f) for f in in_channel], combined=False, recursive=True)
        gmsh.model.mesh.setSize(outline, hc)
    gmsh.model.mesh.generate(2)
    tags, coords, _ = gmsh.model.mesh.getNodes()
    at = np.zeros(int(tags.max()) + 1, dtype=np.int64)
    at[tags.astype(np.int64)] = np.arange(len(tags))
    xy = coords.reshape(-1, 3)[:, :2]
    tris, void = [], []
    for f in faces:
        _types, _elems, nodes = gmsh.model.mesh.getElements(2, f)
        if len(nodes) != 1:
            raise MeshError(f"the plan's face {f} was not meshed in triangles alone.")
        t = at[np.asarray(nodes[0], dtype=np.int64)].reshape(-1, 3)
        tris.append(t)
        under = (CHAMBER_VOID if f in in_chamber else 0) | (CHANNEL_VOID if f in in_channel else 0)
        void.append(np.full(len(t), under))
    used, inverse = np.unique(np.concatenate(tris).ravel(), return_inverse=True)
    return xy[used], inverse.reshape(-1, 3), np.concatenate(void)


def _extrude(tris: np.ndarray, n_points: int, void: np.ndarray, fill: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Every layer's prisms as three tetrahedra each, and what each tetrahedron is.

    Each prism is cut along the diagonal of each side from the lower-numbered plan point's
    bottom to the other's top, so two prisms that share a side cut it alike: the tetrahedra
    conform.
    """
    s = np.sort(tris, axis=1)
    out, kind = [], []
    for k, what in enumerate(fill):
        b, t = s + k * n_points, s + (k + 1) * n_points
        layer = np.stack(
            [
                np.column_stack([b[:, 0], b[:, 1], b[:, 2], t[:, 2]]),
                np.column_stack([b[:, 0], b[:, 1], t[:, 1], t[:, 2]]),
                np.column_stack([b[:, 0], t[:, 0], t[:, 1], t[:, 2]]),
            ],
            axis=1,
        ).reshape(-1, 4)
        here = np.where((void & what) != 0, what, BODY) if what != BODY else np.zeros(len(s), dtype=int)
        out.append(layer)
        kind.append(np.repeat(here, 3))
    return np.concatenate(out), np.concatenate(kind)


def _signed_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    p = points[tets]
    return np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6


def _positive(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """The tetrahedra with their points ordered for a positive volume."""
    vol = _signed_volumes(points, tets)
    if np.any(np.abs(vol) < 1e-14):
        raise MeshError("the layered mesh has a flat tetrahedron.")
    out = tets.copy()
    neg = vol < 0
    out[neg, 0], out[neg, 1] = tets[neg, 1], tets[neg, 0]
    return out


#: A tetrahedron's faces, each oriented outward for a positively oriented tetrahedron.
_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])


def _boundary(points: np.ndarray, tets: np.ndarray, kind: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """The body's boundary triangles, oriented outward, and their labels: a face on a void is
    the chamber's or the channel's, a face on nothing the base (z = 0) or free."""
    faces = tets[:, _FACES].reshape(-1, 3)
    owner = np.repeat(np.arange(len(tets)), 4)
    # a face by one integer key (its sorted points), so that the faces seen twice pair up
    s = np.sort(faces, axis=1).astype(np.int64)
    n = int(s.max()) + 1
    key = (s[:, 0] * n + s[:, 1]) * n + s[:, 2]
    order = np.argsort(key, kind="stable")
    same = key[order[1:]] == key[order[:-1]]
    other = np.full(len(faces), -1)
    a, b = order[:-1][same], order[1:][same]
    other[a], other[b] = owner[b], owner[a]
    mine = kind[owner] == BODY
    across = np.where(other >= 0, kind[np.maximum(other, 0)], -1)
    bound = mine & (across != BODY)
    zs = points[faces[bound]][:, :, 2]
    label = np.full(int(bound.sum()), SURFACES["free"])
    a = across[bound]
    label[a == CHAMBER_VOID] = SURFACES["chamber"]
    label[a == CHANNEL_VOID] = SURFACES["channel"]
    label[(a == -1) & np.all(zs < 1e-9 * height, axis=1)] = SURFACES["base"]
    return faces[bound], label


def _areas(points: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    p = points[faces]
    area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1) / 2
    return {name: float(area[labels == tag].sum()) for name, tag in SURFACES.items() if np.any(labels == tag)}
