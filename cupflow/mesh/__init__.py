"""Meshing a design: gmsh (and mmg3d along the edges) to the MSH 2.2 file FreeFEM reads.

:func:`build_mesh` is the one entry point a solve needs: it picks the cup on the rigid
substrate (:mod:`cupflow.mesh.cup`) or the cup on its slab (:mod:`cupflow.mesh.slab`) and
meshes it at the fidelity's sizes.  A new substrate is a builder module here and a branch in
:func:`build_mesh`.
"""

from __future__ import annotations

import os

from cupflow.errors import DesignError
from cupflow.mesh.cup import build_cup_mesh
from cupflow.mesh.gmsh import MeshInfo
from cupflow.mesh.layers import build_layered_cup_mesh
from cupflow.mesh.slab import build_soft_mesh
from cupflow.model.design import Design, Substrate
from cupflow.model.fidelity import Fidelity


def build_mesh(
    design: Design, substrate: Substrate, fidelity: Fidelity, path: str | os.PathLike[str], contact: bool = False
) -> MeshInfo:
    """Mesh ``design`` on ``substrate`` at ``fidelity``'s sizes, edge refinement and rim into ``path``;
    with ``contact`` (a pull), a soft slab is split from the base (its own nodes under it)."""
    if substrate.kind == "soft":
        if fidelity.mesher != "gmsh":
            raise DesignError(f"mesher {fidelity.mesher!r} is for the rigid substrate only; use 'gmsh'.")
        if fidelity.edge_mesh != "iso":
            raise DesignError(f"edge_mesh {fidelity.edge_mesh!r} is for the rigid substrate only; use 'iso'.")
        return build_soft_mesh(
            design,
            substrate,
            path,
            h=fidelity.mesh_size,
            h_channel=fidelity.h_channel,
            h_edge=fidelity.h_edge,
            netgen=fidelity.netgen,
            split=contact,
        )
    if fidelity.mesher == "layers":
        return build_layered_cup_mesh(design, path, h=fidelity.mesh_size, h_channel=fidelity.h_channel)
    return build_cup_mesh(
        design,
        path,
        h=fidelity.mesh_size,
        h_channel=fidelity.h_channel,
        h_edge=fidelity.h_edge,
        netgen=fidelity.netgen,
        edge_mesh=fidelity.edge_mesh,
        rim_size=fidelity.rim_size,
    )


__all__ = ["MeshInfo", "build_mesh"]
