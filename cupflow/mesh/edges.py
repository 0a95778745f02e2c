"""Anisotropic refinement along the singular edges, by mmg3d (through mmgpy).

The isotropic edge refinement of :func:`cupflow.mesh.cup.build_cup_mesh` pays for
its small size along the edges as much as across them: halving ``h_edge``
doubles the unknowns, and the hyperelastic F of a narrow-channel design
(design3) still moved by 5 % per halving at 0.25 mm (docs/performance.md).
The solution near a re-entrant edge is singular across the edge and smooth
along it, so the elements here are small only across: an anisotropic metric

    M(x) = t t^T / h_t^2 + (I - t t^T) / h_n^2
    h_n = min(h_bg, h_edge + grade * d),  h_t = min(h_bg, max(h_along, h_n))

(``d`` the distance to the nearest singular edge, ``t`` its tangent, ``h_bg``
the size of the gmsh mesh it starts from) is handed to mmg3d, which remeshes
surface and volume to it, keeping the boundary labels (triangle references)
and the ridges.  Two passes: the metric is evaluated again on the first
pass's vertices, which resolve its variation near the edges.  The first pass
floors the across size at :data:`EDGE_ANISO_FIRST_FLOOR_MM`: from the coarse
gmsh mesh, mmg3d reaches a mesh already graded towards the edges in a few
seconds, and the second pass refines that one across them (mmg3d 2.7 times
faster than two full passes on design3, the sweep's meshing 2.0 times; fewer
elements for the same F at a finer edge size: docs/performance.md, "The floored first mmg3d pass").
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import meshio
import numpy as np
from scipy.spatial import cKDTree

from cupflow.errors import MeshError
from cupflow.mesh.gmsh import read_meshio
from cupflow.model.labels import BASE, CHAMBER, SURFACES, VOLUMES

#: Growth of the across-edge size with the distance from the edge:
#: h_n = h_edge + grade * d.  1.0 makes an element about as large as its
#: distance from the edge (a geometric grading of ratio about 2 per layer).
EDGE_ANISO_GRADE = 1.0

#: mmg3d passes (the metric evaluated again on each pass's vertices).
EDGE_ANISO_PASSES = 2

#: The across size (mm) is at least this in every pass but the last.  design3 at 0.08 mm:
#: mmg3d 21 s instead of 57 s, 62,709 tetrahedra instead of 74,804 (docs/performance.md).
#: None: every pass to the full metric.
EDGE_ANISO_FIRST_FLOOR_MM: float | None = 0.5

#: mmg3d's Hausdorff distance (mm): how far its surface may leave the input's
#: piecewise-linear surface where it reconstructs the curvature.
EDGE_ANISO_HAUSD_MM = 0.02

#: mmg3d's gradation (ratio of neighbouring sizes): loose, the metric grades itself.
EDGE_ANISO_HGRAD = 2.0

#: mmg3d's ridge angle (degrees): the cup's edges are 90 degrees.
EDGE_ANISO_RIDGE_DEG = 40.0

#: Samples that compete for the size at a point when the edges have different sizes.
EDGE_ANISO_NEIGHBOURS = 8


@dataclass(frozen=True)
class EdgeSamples:
    """Points along the singular edges, a unit tangent and the across size (mm) at each."""

    points: np.ndarray  # (n, 3)
    tangents: np.ndarray  # (n, 3)
    sizes: np.ndarray  # (n,)

    @cached_property
    def tree(self) -> cKDTree:
        return cKDTree(self.points)


def outward_normals(points: np.ndarray, tets: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Unit normals of the boundary triangles pointing out of the tetrahedra they bound."""
    faces = np.sort(np.vstack([tets[:, [1, 2, 3]], tets[:, [0, 2, 3]], tets[:, [0, 1, 3]], tets[:, [0, 1, 2]]]), axis=1)
    apex = np.concatenate([tets[:, 0], tets[:, 1], tets[:, 2], tets[:, 3]])
    key = np.ascontiguousarray(faces).view([("a", faces.dtype), ("b", faces.dtype), ("c", faces.dtype)]).ravel()
    order = np.argsort(key)
    want = np.ascontiguousarray(np.sort(tris, axis=1).astype(faces.dtype)).view(key.dtype).ravel()
    pos = np.searchsorted(key[order], want)
    found = order[np.minimum(pos, len(order) - 1)]
    if not np.all(key[found] == want):
        raise MeshError("a boundary triangle bounds no tetrahedron of the mesh.")
    normal = np.cross(points[tris[:, 1]] - points[tris[:, 0]], points[tris[:, 2]] - points[tris[:, 0]])
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    inward = np.einsum("ij,ij->i", points[apex[found]] - points[tris[:, 0]], normal) > 0
    normal[inward] *= -1
    return normal


def singular_segments(
    points: np.ndarray, tets: np.ndarray, tris: np.ndarray, labels: np.ndarray, angle_deg: float = 40.0
) -> np.ndarray:
    """The boundary mesh's edges on the singular edges of the body, as vertex pairs.

    A boundary edge whose two faces meet at more than ``angle_deg`` is
    singular when it is re-entrant (the material's angle there is above 180
    degrees: the chamber's rim, the channel's edges) or when one of its faces
    is the bonded base (the base ring's two ellipses).  A convex edge between
    free or loaded faces (the top rim) is not singular.
    """
    normal = outward_normals(points, tets, tris)
    pairs = np.vstack([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    other = np.concatenate([tris[:, 2], tris[:, 0], tris[:, 1]])  # each edge's third vertex
    face = np.tile(np.arange(len(tris)), 3)
    pairs = np.sort(pairs, axis=1)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    pairs, other, face = pairs[order], other[order], face[order]
    i = np.nonzero(np.all(pairs[1:] == pairs[:-1], axis=1))[0]  # i and i + 1 share an edge
    f1, f2 = face[i], face[i + 1]
    sharp = np.einsum("ij,ij->i", normal[f1], normal[f2]) < math.cos(math.radians(angle_deg))
    # re-entrant: the second face bends out of the material past the first face's plane
    reentrant = np.einsum("ij,ij->i", points[other[i + 1]] - points[pairs[i, 0]], normal[f1]) > 0
    base = (labels[f1] == BASE) | (labels[f2] == BASE)
    keep = sharp & (reentrant | base)
    return pairs[i[keep]]


def rim_segments(segments: np.ndarray, tris: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Which of ``segments`` lie on the chamber's rim: every face at them is a chamber wall
    (the ceiling and the seal wall's inside).  A boolean per segment."""
    n = int(max(tris.max(), segments.max())) + 1
    pairs = np.sort(np.vstack([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1).astype(np.int64)
    key = pairs[:, 0] * n + pairs[:, 1]
    not_chamber = np.tile(labels != CHAMBER, 3)
    seg = np.sort(segments, axis=1).astype(np.int64)
    want = seg[:, 0] * n + seg[:, 1]
    return np.isin(want, key[~not_chamber]) & ~np.isin(want, key[not_chamber])


def sample_segments(
    points: np.ndarray, segments: np.ndarray, step: float, sizes: np.ndarray | float = 0.0
) -> EdgeSamples:
    """Points at most ``step`` mm apart along the segments, with their unit tangents and the
    across size ``sizes`` (one per segment, or one for all)."""
    if not len(segments):
        raise MeshError("no singular edge to refine along.")
    sizes = np.broadcast_to(np.asarray(sizes, dtype=float), (len(segments),))
    a, b = points[segments[:, 0]], points[segments[:, 1]]
    length = np.linalg.norm(b - a, axis=1)
    n = np.maximum(2, np.ceil(length / step).astype(int) + 1)
    seg = np.repeat(np.arange(len(segments)), n)
    start = np.repeat(np.cumsum(n) - n, n)
    s = (np.arange(n.sum()) - start) / (n[seg] - 1)
    pts = a[seg] + s[:, None] * (b - a)[seg]
    return EdgeSamples(pts, ((b - a) / length[:, None])[seg], sizes[seg])


def vertex_sizes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Mean length of the edges at each vertex."""
    pairs = np.vstack([tets[:, [i, j]] for i in range(4) for j in range(i + 1, 4)])
    length = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1)
    total = np.bincount(pairs.ravel(), weights=np.repeat(length, 2), minlength=len(points))
    count = np.bincount(pairs.ravel(), minlength=len(points))
    return total / np.maximum(count, 1)


def edge_metric(
    points: np.ndarray,
    edges: EdgeSamples,
    background: tuple[cKDTree, np.ndarray],
    h_edge: float | None,
    h_along: float,
    grade: float = EDGE_ANISO_GRADE,
) -> np.ndarray:
    """The metric of the module's docstring at ``points``: (n, 3, 3) symmetric tensors.

    ``h_edge`` is the across size at the edge, or None for each sample's own
    (``edges.sizes``); then the nearest :data:`EDGE_ANISO_NEIGHBOURS` samples
    compete, and the one giving the smallest size sets it and the tangent.
    """
    h_bg = background[1][background[0].query(points)[1]]
    if h_edge is None:
        k = min(EDGE_ANISO_NEIGHBOURS, len(edges.points))
        dist, jj = edges.tree.query(points, k=k)
        dist, jj = dist.reshape(len(points), k), jj.reshape(len(points), k)
        size = edges.sizes[jj] + grade * dist
        best = np.argmin(size, axis=1)
        rows = np.arange(len(points))
        j, hn = jj[rows, best], size[rows, best]
    else:
        dist, j = edges.tree.query(points)
        hn = h_edge + grade * dist
    t = edges.tangents[j]
    hn = np.minimum(h_bg, hn)
    ht = np.minimum(h_bg, np.maximum(h_along, hn))
    a = 1.0 / ht**2 - 1.0 / hn**2
    m = a[:, None, None] * t[:, :, None] * t[:, None, :]
    m += (1.0 / hn**2)[:, None, None] * np.eye(3)[None]
    return m


def _mmg_tensor(m: np.ndarray) -> np.ndarray:
    """mmg's order of a symmetric tensor's components: m11 m12 m13 m22 m23 m33."""
    return np.ascontiguousarray(np.stack([m[:, 0, 0], m[:, 0, 1], m[:, 0, 2], m[:, 1, 1], m[:, 1, 2], m[:, 2, 2]], 1))


def read_msh(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points, tetrahedra, their region labels, boundary triangles, their labels (gmsh physical tags)."""

    m = read_meshio(path)
    if "gmsh:physical" not in m.cell_data:
        raise MeshError(f"{path} holds no physical groups (gmsh:physical tags).")
    tets, tref, tris, fref = [], [], [], []
    for i, block in enumerate(m.cells):
        tags = m.cell_data["gmsh:physical"][i]
        if block.type == "tetra":
            tets.append(block.data)
            tref.append(tags)
        elif block.type == "triangle":
            tris.append(block.data)
            fref.append(tags)
    if not tets or not tris:
        raise MeshError(f"{path} holds no labelled tetrahedra or triangles.")
    return m.points, np.vstack(tets), np.concatenate(tref), np.vstack(tris), np.concatenate(fref)


def write_msh(
    path: str | os.PathLike[str],
    points: np.ndarray,
    tets: np.ndarray,
    tref: np.ndarray,
    tris: np.ndarray,
    fref: np.ndarray,
) -> int:
    """ASCII MSH 2.2 with the labels as physical and elementary tags (what FreeFEM reads): only the
    points the elements use, renumbered.  Returns how many points it wrote."""
    used = np.unique(np.concatenate([tets.ravel(), tris.ravel()]))
    renum = np.full(len(points), -1, dtype=np.int64)
    renum[used] = np.arange(len(used))
    cells = [("triangle", renum[tris]), ("tetra", renum[tets])]
    tags = [np.asarray(fref, dtype=int), np.asarray(tref, dtype=int)]
    names = {name: [num, 2] for name, num in SURFACES.items() if num in set(tags[0].tolist())}
    names.update({name: [num, 3] for name, num in VOLUMES.items() if num in set(tags[1].tolist())})
    mesh = meshio.Mesh(
        points[used], cells, cell_data={"gmsh:physical": tags, "gmsh:geometrical": tags}, field_data=names
    )
    meshio.write(path, mesh, file_format="gmsh22", binary=False)
    return len(used)


def adapt_to_edges(
    path: str | os.PathLike[str],
    h_edge: float,
    h_along: float,
    grade: float = EDGE_ANISO_GRADE,
    passes: int = EDGE_ANISO_PASSES,
    rim_size: float | None = None,
    first_floor: float | None = EDGE_ANISO_FIRST_FLOOR_MM,
) -> dict[str, Any]:
    """Remesh the MSH 2.2 mesh at ``path`` in place to the anisotropic edge metric.

    The singular edges are those of the mesh read (:func:`singular_segments`),
    sampled ``h_edge / 2`` apart.  ``rim_size`` (default: ``h_edge``) is the
    across size at the chamber's rim (:func:`rim_segments`) instead.  Returns
    the counts (vertices, tetrahedra, triangles) and the seconds taken.
    Every pass but the last floors the across sizes at ``first_floor`` (mm).
    Raises MeshError when mmg3d fails or loses a label.
    """
    try:
        from mmgpy import MmgMesh3D
    except ImportError as err:  # pragma: no cover - a dependency of cupflow
        raise MeshError(f"the anisotropic edge refinement needs mmgpy (pip install mmgpy): {err}") from err
    t0 = time.perf_counter()
    points, tets, tref, tris, fref = read_msh(path)
    segments = singular_segments(points, tets, tris, fref)
    sizes: np.ndarray | float = h_edge
    if rim_size is not None and rim_size != h_edge:
        sizes = np.where(rim_segments(segments, tris, fref), rim_size, h_edge)
    edges = sample_segments(points, segments, h_edge / 2, sizes)
    across = None if isinstance(sizes, np.ndarray) else h_edge
    labels = set(np.unique(fref).tolist())
    background = (cKDTree(points), vertex_sizes(points, tets))
    for k in range(passes):
        pass_edges, pass_across = edges, across
        if first_floor is not None and k < passes - 1:
            pass_edges = EdgeSamples(edges.points, edges.tangents, np.maximum(edges.sizes, first_floor))
            pass_across = None if across is None else max(across, first_floor)
        metric = edge_metric(points, pass_edges, background, pass_across, h_along, grade)
        mesh = MmgMesh3D()
        mesh.set_mesh_size(vertices=len(points), tetrahedra=len(tets), triangles=len(tris))
        mesh.set_vertices(np.ascontiguousarray(points, dtype=np.float64))
        mesh.set_tetrahedra(np.ascontiguousarray(tets, dtype=np.int32), np.asarray(tref, dtype=np.int64))
        mesh.set_triangles(np.ascontiguousarray(tris, dtype=np.int32), np.asarray(fref, dtype=np.int64))
        mesh["tensor"] = _mmg_tensor(metric)
        try:
            mesh.remesh(hausd=EDGE_ANISO_HAUSD_MM, hgrad=EDGE_ANISO_HGRAD, ar=EDGE_ANISO_RIDGE_DEG, verbose=-1)
        except Exception as err:  # mmgpy raises RuntimeError with mmg's status
            raise MeshError(f"mmg3d failed on pass {k + 1} of the anisotropic edge refinement: {err}") from err
        points = np.asarray(mesh.get_vertices(), dtype=np.float64)
        tets, tref = (np.asarray(a) for a in mesh.get_tetrahedra_with_refs())
        tris, fref = (np.asarray(a) for a in mesh.get_triangles_with_refs())
    lost = labels - set(np.unique(fref).tolist())
    if lost:
        raise MeshError(f"mmg3d lost the boundary label(s) {sorted(lost)} in the anisotropic edge refinement.")
    write_msh(path, points, tets, tref, tris, fref)
    return {
        "vertices": len(np.unique(tets)),
        "tetrahedra": len(tets),
        "triangles": len(tris),
        "mmg_s": time.perf_counter() - t0,
    }
