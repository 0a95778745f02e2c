"""Meshes from gmsh (OCC kernel), written as ASCII MSH 2.2 for FreeFEM.

gmsh runs inside :class:`Gmsh`, a context manager (initialise on enter,
finalise on exit).  Physical groups carry the names and numbers of
:mod:`cupflow.labels`: the only contract with the templates.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gmsh

from cupflow.errors import MeshError
from cupflow.labels import SURFACES, VOLUMES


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

    def to_dict(self) -> dict[str, Any]:
        return {
            "h": self.h,
            "nodes": self.nodes,
            "tetrahedra": self.tetrahedra,
            "triangles": self.triangles,
            "mesh_s": self.seconds,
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
    """Nodes, tetrahedra and triangles of the current (first-order) mesh."""
    node_tags, _, _ = gmsh.model.mesh.getNodes()
    tets = 0
    tris = 0
    for dim, tag in gmsh.model.getPhysicalGroups():
        for ent in gmsh.model.getEntitiesForPhysicalGroup(dim, tag):
            types, elem_tags, _ = gmsh.model.mesh.getElements(dim, ent)
            n = sum(len(t) for t in elem_tags)
            if dim == 3:
                tets += n
            elif dim == 2:
                tris += n
    return len(node_tags), tets, tris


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
