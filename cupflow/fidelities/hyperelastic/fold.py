"""Forecast a folding rim before the production mesh is built.

A design whose chamber's rim folds at the production setting (docs/hyperelastic.md, "The fold
of design1's rim") walks its first, fine-rimmed mesh up to the fold, gives up and solves the
loads left again on the coarser rim of ``Fidelity.rim_fallback``: two meshes and two walks.
When the fold is forecast, the design goes to the coarser rim at once: one mesh, one walk.

The forecast is a coarse linear field (:data:`FORECAST`, about 2 s a design) at the largest load:
the mean, over the tetrahedra that touch the chamber's rim, of the smallest principal strain.
A rim crushed beyond :data:`FOLD_RIM_STRAIN` is taken to fold.  The threshold and how it was
chosen: docs/performance.md, "The fold forecast".
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cupflow.errors import SolveError
from cupflow.fidelities import linear
from cupflow.model import geometry
from cupflow.model.design import Design, Substrate
from cupflow.model.fidelity import Fidelity

#: The forecast's fidelity: linear on gmsh's 4 mm mesh with 1.5 mm on the channel walls (no
#: Netgen pass, the exact quadrature).  Its tetrahedra touch the rim with gmsh's own grading,
#: which :data:`FOLD_RIM_STRAIN` was measured on; the screening's layered mesh grades the rim
#: otherwise, so the forecast keeps this one.
FORECAST = Fidelity(
    name="linear", mesh_size=4.0, channel_size=1.5, netgen=False, quadrature="exact", solver="mumps-single"
)

#: The rim's mean smallest principal strain (the forecast's linear estimate, at the largest load) at or
#: below which the rim is taken to fold.  At 16 kPa it separates the twelve designs of the
#: H1-4-1-1 family in workflows/paper.toml (-0.094 to -0.088) from the other 996 (-0.084 and
#: above); the folds seen at production are all of that family (docs/performance.md, "The fold
#: forecast").  The value belongs to FORECAST's mesh: a change to FORECAST needs it measured
#: again (benchmarks/fold_forecast.py).
FOLD_RIM_STRAIN = -0.086

#: The forecast's folder inside the design's work folder.
FORECAST_DIR = "fold_forecast"

#: A vertex is on the rim when it is this close (mm) to the rim's ellipse at z = H4: the mesh puts
#: vertices on the geometry's curves, so only rounding separates them from it.
_ON_RIM_MM = 1e-3


@dataclass(frozen=True)
class Forecast:
    """What the forecast's linear field says of the rim at ``load_kPa``."""

    rim_strain: float
    load_kPa: float
    tetrahedra: int
    seconds: float

    @property
    def folds(self) -> bool:
        return self.rim_strain <= FOLD_RIM_STRAIN

    def reason(self) -> str:
        return (
            f"fold forecast: the rim's mean smallest principal strain at {self.load_kPa:g} kPa, "
            f"by the forecast's linear field, is {self.rim_strain:.4f}, at or below {FOLD_RIM_STRAIN:g}"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "rim_strain": self.rim_strain,
            "threshold": FOLD_RIM_STRAIN,
            "load_kPa": self.load_kPa,
            "tetrahedra": self.tetrahedra,
            "seconds": self.seconds,
        }


def smallest_principal_strain(points: np.ndarray, tets: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The smallest eigenvalue of the small strain of the piecewise-linear ``u`` on each tetrahedron."""
    x = points[tets]
    edges = x[:, 1:] - x[:, :1]  # (n, 3, 3): the three edges from the first vertex, as rows
    du = u[tets][:, 1:] - u[tets][:, :1]
    grad = np.linalg.solve(edges, du).transpose(0, 2, 1)  # grad[n, i, j] = d u_i / d x_j
    eps = 0.5 * (grad + grad.transpose(0, 2, 1))
    return np.linalg.eigvalsh(eps)[:, 0]


def rim_tetrahedra(design: Design, points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Which tetrahedra have a vertex on the chamber's rim, the ellipse of the chamber at z = H4."""
    dims = geometry.dimensions(design)
    x = points[tets]
    radius = np.sqrt((x[..., 0] / dims.a) ** 2 + (x[..., 1] / dims.b) ** 2)
    on = (np.abs(radius - 1.0) * min(dims.a, dims.b) < _ON_RIM_MM) & (np.abs(x[..., 2] - design.H4) < _ON_RIM_MM)
    return on.any(axis=1)


def rim_strain(design: Design, points: np.ndarray, tets: np.ndarray, u: np.ndarray) -> tuple[float, int]:
    """The mean smallest principal strain over the tetrahedra at the rim, and their number."""
    at_rim = rim_tetrahedra(design, points, tets)
    if not at_rim.any():
        raise SolveError("the forecast's mesh has no tetrahedron at the chamber's rim")
    strains = smallest_principal_strain(points, tets[at_rim], u)
    return float(np.mean(strains)), int(at_rim.sum())


def forecast(
    design: Design,
    substrate: Substrate,
    load: float,
    wd: Path,
    *,
    templates: str | os.PathLike[str] | None,
    timeout: float | None,
) -> Forecast:
    """Solve the forecast's linear field in ``wd / FORECAST_DIR`` and read the rim's strain at ``load`` kPa.

    Raises MeshError or SolveError when that solve fails; the caller then goes without one.
    """
    import meshio

    t0 = time.perf_counter()
    sub = wd / FORECAST_DIR
    sub.mkdir(exist_ok=True)
    report = linear.run(design, substrate, [load], FORECAST, sub, keep=sub, templates=templates, timeout=timeout, t0=t0)
    r = report.results[0]
    if not r.ok:
        raise SolveError(f"the forecast's solve did not reach {load:g} kPa: {r.reason}")
    try:
        field = meshio.read(sub / linear.vtu_name(load))
    except Exception as err:  # meshio raises many kinds on a damaged file
        raise SolveError(f"could not read the forecast's field: {err}") from err
    tets = field.cells_dict["tetra"]
    value, count = rim_strain(design, field.points, tets, field.point_data["displacement"])
    if not math.isfinite(value):
        raise SolveError(f"the rim's strain is {value}")
    return Forecast(rim_strain=value, load_kPa=load, tetrahedra=count, seconds=time.perf_counter() - t0)
