"""The cup on the rigid substrate: gmsh's mesh, optionally remeshed anisotropically along its edges."""

from __future__ import annotations

import os
import time
from dataclasses import replace
from typing import TYPE_CHECKING

import gmsh

from cupflow.errors import MeshError
from cupflow.mesh.edges import adapt_to_edges
from cupflow.mesh.gmsh import Gmsh, MeshInfo, add_physical_groups, check_sizes, generate, set_mesh_options
from cupflow.mesh.solids import CHANNEL_SIMPLIFY_MM, check_edge, classify_cup, cut_cup, edge_curves, edge_size_field
from cupflow.model import geometry
from cupflow.model.fidelity import EDGE_MESHES

if TYPE_CHECKING:
    from cupflow.model.design import Design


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
    """Mesh the rigid-substrate cup of ``design`` (docs/model.md section 3) into ``out_path``.

    Body = elliptic cylinder (a_body, b_body, 0 <= z <= H) minus the chamber
    (a, b, 0 <= z <= H4) minus the channel (the plan of
    :func:`cupflow.model.geometry.channel_polygon`, thinned by ``simplify`` mm, extruded
    from H4 + H3 by H2).  Surfaces are labelled base / chamber / channel / free,
    the volume body.  ``h`` is the global (largest) element size, ``h_channel``
    (default ``h``, at most ``h`` in effect) the size on the channel's walls,
    ``h_edge`` (default None: off) the size along the singular edges (the
    chamber's rim, the base ring's two ellipses and the channel's edges,
    :func:`edge_curves`), growing to ``h`` at :data:`EDGE_DIST_MAX_MM` from
    them (:func:`edge_size_field`).  The channel's outline is made of
    splines between its corners (``curves="spline"``) or of the polygon's
    segments (``"polyline"``: 0.05-1.7 mm long, they bound the element size
    there, the boolean is slower and the tetrahedra poorer).  First-order
    tetrahedra, optimised by gmsh and (``netgen=True``, about twice the time)
    by Netgen's optimiser, ASCII MSH 2.2.  ``seconds`` is the wall time of the
    whole build (CAD, boolean, meshing, writing).

    ``edge_mesh="aniso"`` refines along the edges anisotropically instead
    (:mod:`cupflow.mesh.edges`): gmsh meshes at ``h`` / ``h_channel`` alone, then
    mmg3d remeshes to elements ``h_edge`` across the edges at the edge,
    growing with the distance, and ``h_channel`` along them; ``rim_size``
    (default ``h_edge``) across the chamber's rim.
    """
    hc = check_sizes(h, h_channel)
    he = check_edge(h, h_edge)
    if edge_mesh not in EDGE_MESHES:
        raise MeshError(f"edge_mesh {edge_mesh!r} is unknown; pick one of {', '.join(EDGE_MESHES)}.")
    if edge_mesh == "aniso" and he is not None:
        rim = None
        if rim_size is not None:
            check_edge(h, rim_size)  # a positive number of mm
            rim = min(float(rim_size), h)  # at or above h: the rim at the bulk size
        return _build_aniso(design, out_path, h, hc, he, verbosity, simplify, curves, netgen, threads, rim)
    dims = geometry.dimensions(design)
    dense = geometry.channel_polygon(design)
    t0 = time.perf_counter()
    with Gmsh(f"cup_{design.label()}", verbosity=verbosity, threads=threads, what=f"{design.label()} at h = {h:g} mm"):
        occ = gmsh.model.occ
        gmsh.option.setNumber("Geometry.OCCParallel", 1 if threads > 1 else 0)
        vols = [cut_cup(occ, design, dims, dense, curves, simplify)]
        surfaces = [t for d, t in gmsh.model.getBoundary([(3, vols[0])], oriented=False) if d == 2]
        groups = classify_cup(surfaces, dims)
        add_physical_groups(groups, {"body": vols})
        set_mesh_options(h, min(h, hc, he or h) / 20, netgen)
        pts = gmsh.model.getBoundary([(2, s) for s in surfaces], combined=False, recursive=True)
        gmsh.model.mesh.setSize(list(set(pts)), h)
        if hc != h:
            ch = gmsh.model.getBoundary([(2, s) for s in groups["channel"]], combined=False, recursive=True)
            gmsh.model.mesh.setSize(list(set(ch)), hc)
        if he is not None:
            edge = edge_size_field(edge_curves(dims, design.H4), h, he, (groups["channel"], hc))
            gmsh.model.mesh.field.setAsBackgroundMesh(edge)
        return generate(out_path, h, t0)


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
    """gmsh at h / hc, then :func:`cupflow.mesh.edges.adapt_to_edges` along the singular edges."""

    t0 = time.perf_counter()
    info = build_cup_mesh(design, out_path, h, hc, verbosity, simplify, curves, netgen, threads)
    counts = adapt_to_edges(out_path, h_edge, min(hc, h), rim_size=rim_size)
    return replace(
        info,
        nodes=counts["vertices"],
        tetrahedra=counts["tetrahedra"],
        triangles=counts["triangles"],
        seconds=time.perf_counter() - t0,
    )
