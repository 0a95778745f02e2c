"""The cup's body as OpenCASCADE solids, and the size field of its singular edges.

Shared by the rigid-substrate cup (:mod:`cupflow.mesh.cup`) and the cup on its
slab (:mod:`cupflow.mesh.slab`).
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING, Any

import gmsh
import numpy as np
import shapely
from scipy.spatial import cKDTree

from cupflow.errors import MeshError

if TYPE_CHECKING:
    from cupflow.model.design import Design


#: Douglas-Peucker tolerance (mm) used to thin the channel polygon (about 5900
#: points) before it becomes OCC curves: 0.01 mm keeps about 400 points and
#: removes the buffer's sub-0.01 mm notches and needles at the inner fold.
CHANNEL_SIMPLIFY_MM = 0.01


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
    that the buffer leaves where the inner offset folds (R >= 1.5, docs/model.md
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


def channel_loop(occ: Any, dense: Any, z: float, curves: str, simplify: float) -> int:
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
    loop, splines, points = _wire(occ, stretches, z, curves, set())
    far = _strays(occ, list(splines.values()), _ring_coords(dense), 2 * simplify + 1e-3)
    if far:
        # built again with lines in the far splines' places: the wire's entities then carry
        # consecutive tags in the outline's order, which gmsh's meshing follows
        occ.remove([(1, c) for c in loop] + [(0, t) for t in points])
        loop, _, _ = _wire(occ, stretches, z, curves, {k for k, c in splines.items() if c in far})
    return occ.addCurveLoop(loop)


def _wire(
    occ: Any, stretches: list[np.ndarray], z: float, curves: str, as_lines: set[int]
) -> tuple[list[int], dict[int, int], list[int]]:
    """The wire's curves in order, its splines by their number among the chunks, and its points;
    the chunks numbered in ``as_lines`` are made of their lines instead of a spline."""
    first = occ.addPoint(float(stretches[0][0, 0]), float(stretches[0][0, 1]), z)
    start = first
    points = [first]
    loop: list[int] = []
    splines: dict[int, int] = {}
    chunk = 0
    for k, pts in enumerate(stretches):
        tags = [start] + [occ.addPoint(float(x), float(y), z) for x, y in pts[1:-1]]
        last = len(stretches) - 1
        tags.append(first if k == last else occ.addPoint(float(pts[-1, 0]), float(pts[-1, 1]), z))
        start = tags[-1]
        points += tags[1:-1] if k == last else tags[1:]
        if curves == "polyline":
            loop += [occ.addLine(p, q) for p, q in itertools.pairwise(tags)]
            continue
        chunks = max(1, math.ceil((len(tags) - 1) / SPLINE_SEGMENTS))
        cuts = np.linspace(0, len(tags) - 1, chunks + 1).round().astype(int)
        for j0, j1 in itertools.pairwise(cuts):
            sub = tags[j0 : j1 + 1]
            if len(sub) == 2:
                loop.append(occ.addLine(*sub))
            elif chunk in as_lines:
                loop += [occ.addLine(p, q) for p, q in itertools.pairwise(sub)]
            else:
                splines[chunk] = occ.addSpline(sub)
                loop.append(splines[chunk])
            chunk += 1
    return loop, splines, points


def _strays(occ: Any, curves: list[int], ring: np.ndarray, limit: float, samples: int = 64) -> set[int]:
    """The OCC curves with a sample point farther than ``limit`` mm from the closed ring ``ring``.

    One synchronisation for all the curves.  A point's distance to the two segments at the
    ring's vertex nearest to it bounds its distance to the ring from above, so only a curve
    with a sample past ``limit`` by that bound has its distances measured exactly (shapely).
    """
    if not curves:
        return set()
    occ.synchronize()
    tree = cKDTree(ring)
    exact = shapely.LinearRing(ring)
    far = set()
    for c in curves:
        lo, hi = gmsh.model.getParametrizationBounds(1, c)
        xy = np.asarray(gmsh.model.getValue(1, c, np.linspace(lo[0], hi[0], samples))).reshape(-1, 3)[:, :2]
        _, i = tree.query(xy)
        bound = np.minimum(_to_segment(xy, ring[i - 1], ring[i]), _to_segment(xy, ring[i], ring[(i + 1) % len(ring)]))
        if bound.max() > limit and shapely.distance(shapely.points(xy), exact).max() > limit:
            far.add(c)
    return far


def _to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Each point's distance to its segment a-b (rows of points and ends)."""
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - a - t[:, None] * ab, axis=1)


def ellipse_face(occ: Any, a: float, b: float, z0: float = 0.0) -> int:
    """Face tag of the ellipse x^2/a^2 + y^2/b^2 <= 1 at z = z0."""
    if a >= b:
        curve = occ.addEllipse(0, 0, z0, a, b)
    else:  # OCC wants the major radius first: build along x, then turn by 90 degrees
        curve = occ.addEllipse(0, 0, z0, b, a)
        occ.rotate([(1, curve)], 0, 0, 0, 0, 0, 1, math.pi / 2)
    return int(occ.addPlaneSurface([occ.addCurveLoop([curve])]))


def _elliptic_cylinder(occ: Any, a: float, b: float, z0: float, height: float) -> int:
    """Volume tag of the elliptic cylinder x^2/a^2 + y^2/b^2 <= 1, z0 <= z <= z0 + height."""
    return _extruded_volume(occ, ellipse_face(occ, a, b, z0), height)


def _extruded_volume(occ: Any, face: int, height: float) -> int:
    out = occ.extrude([(2, face)], 0, 0, height)
    vols = [t for d, t in out if d == 3]
    if len(vols) != 1:
        raise MeshError(f"extruding face {face} gave {len(vols)} volumes, expected 1.")
    return vols[0]


def classify_cup(surfaces: list[int], dims: Any) -> dict[str, list[int]]:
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


def cut_cup(occ: Any, design: Design, dims: Any, dense: Any, curves: str, simplify: float) -> int:
    """The cup's body as one OCC volume: the outline's cylinder minus the chamber and the channel."""
    body = _elliptic_cylinder(occ, dims.a_body, dims.b_body, 0.0, dims.H)
    chamber = _elliptic_cylinder(occ, dims.a, dims.b, 0.0, design.H4)
    channel_face = occ.addPlaneSurface([channel_loop(occ, dense, dims.z_channel_floor, curves, simplify)])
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


def check_edge(h: float, h_edge: float | None) -> float | None:
    if h_edge is None:
        return None
    if isinstance(h_edge, bool) or not (isinstance(h_edge, (int, float)) and math.isfinite(h_edge) and h_edge > 0):
        raise MeshError(f"mesh size h_edge = {h_edge!r} must be a positive number of mm.")
    return float(h_edge) if h_edge < h else None  # at or above h it changes nothing


#: Refine along the channel's edges too (the outline of its floor and roof,
#: re-entrant edges loaded by the channel's pressure): they limit the
#: convergence of ``a`` as the chamber's edges limit ``b``.
EDGE_INCLUDE_CHANNEL = True


def edge_curves(dims: Any, h4: float) -> list[int]:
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


def edge_size_field(curves: list[int], h: float, h_edge: float, fine: tuple[list[int], float] | None = None) -> int:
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
