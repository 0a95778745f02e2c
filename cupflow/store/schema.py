"""The results file's columns, and the record that turns one case into a row.

The full description with units is in ``docs/results.md``.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import socket
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from cupflow.model.design import DESIGN_COLUMNS, Design, Substrate
from cupflow.model.fidelity import Fidelity
from cupflow.model.ids import PullSettings, case_id
from cupflow.model.result import LoadResult, SolveReport
from cupflow.version import MODEL_VERSION, __version__

SCHEMA_NAME = "cupflow-results"


#: 2: the ``scenario`` column and an envelope's ``p_crit_kPa`` and ``limit_kPa``; a version-1 file
#: reads as attachment cases, and an append to it adds the columns and raises its version.
#: 3: a pull's settings (``mu``, ``max_pull_mm``, ``pull_step_mm``) and answer (``max_force_N``,
#: ``detached_at_mm``, ``pull_end``, ``gap_x_mm``, ``gap_y_mm``, ``pull_curve``); a version-1 or
#: -2 file reads with them missing, and an append adds them and raises its version.
#: 4: a pull's press before the actuation (``press_N``); an older file reads with it missing (its
#: pulls were not pressed), and an append adds it and raises its version.
#: 5: the mesher (``mesher``: gmsh or layers); an older file reads with it missing (its meshes were
#: gmsh's), and an append adds it and raises its version.
SCHEMA_VERSION = 5

#: The status of an envelope's load past its limit point: not a failure, the end of its curve.
BEYOND_LIMIT = "beyond_limit"

#: The status of a pull whose cup is not attached once actuated (its seal open): an answer, not a
#: failure, and no force to pull against.
NOT_ATTACHED = "not_attached"

#: The statuses of a case that has its answer (the others are ``failed``: run again by
#: ``--retry-failed``).
ANSWERED = ("ok", BEYOND_LIMIT, NOT_ATTACHED)


# (name, kind, unit).  kind: "str" (variable-length UTF-8), "f8" (NaN = missing),
# "i8" (-1 = missing).  The order is the column order of read_results().
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("case_id", "str", ""),
    ("design", "str", ""),
    *(
        (name, "f8", "" if name == "R" else ("mm^2" if name == "A" else ("turns" if name == "N" else "mm")))
        for name in DESIGN_COLUMNS
    ),
    ("substrate", "str", ""),
    ("slab_size", "f8", "mm"),
    ("slab_thickness", "f8", "mm"),
    ("stiffness_factor", "f8", ""),
    ("p_in_kPa", "f8", "kPa"),
    ("scenario", "str", ""),
    ("fidelity", "str", ""),
    ("mesh_size", "f8", "mm"),
    ("channel_size", "f8", "mm"),
    ("edge_size", "f8", "mm"),
    ("edge_mesh", "str", ""),
    ("mesher", "str", ""),
    ("rim_size", "f8", "mm"),
    ("rim_fallback", "f8", "mm"),
    ("element", "str", ""),
    ("solver", "str", ""),
    ("status", "str", ""),
    ("reason", "str", ""),
    ("dV_mm3", "f8", "mm^3"),
    ("dP_kPa", "f8", "kPa"),
    ("F_N", "f8", "N"),
    ("V0_mm3", "f8", "mm^3"),
    ("p_crit_kPa", "f8", "kPa"),
    ("limit_kPa", "f8", "kPa"),
    ("mu", "f8", ""),
    ("max_pull_mm", "f8", "mm"),
    ("pull_step_mm", "f8", "mm"),
    ("press_N", "f8", "N"),
    ("max_force_N", "f8", "N"),
    ("detached_at_mm", "f8", "mm"),
    ("pull_end", "str", ""),
    ("gap_x_mm", "f8", "mm"),
    ("gap_y_mm", "f8", "mm"),
    ("pull_curve", "str", ""),
    ("iterations", "i8", ""),
    ("load_steps", "i8", ""),
    ("residual", "f8", ""),
    ("min_detF", "f8", ""),
    ("mesh_h", "f8", "mm"),
    ("mesh_nodes", "i8", ""),
    ("mesh_tetrahedra", "i8", ""),
    ("mesh_triangles", "i8", ""),
    ("mesh_unknowns", "i8", ""),
    ("loads_in_job", "i8", ""),
    ("mesh_s", "f8", "s"),
    ("freefem_s", "f8", "s"),
    ("assembly_s", "f8", "s"),
    ("factor_s", "f8", "s"),
    ("solve_s", "f8", "s"),
    ("total_s", "f8", "s"),
    ("wall_s", "f8", "s"),
    ("peak_memory_MB", "f8", "MB"),
    ("cupflow_version", "str", ""),
    ("model_version", "str", ""),
    ("freefem_version", "str", ""),
    ("host", "str", ""),
    ("timestamp", "str", ""),
    ("extras", "str", ""),
)


#: What each column holds, in a few words (its unit is the third field of COLUMNS); the
#: results file carries them as each dataset's ``description`` attribute (docs/results.md).
COLUMN_DESCRIPTIONS: dict[str, str] = {
    "case_id": "content hash of the case: design, substrate, load, fidelity, model version",
    "design": "design label: the preset name, or R{R}_W{W}_H{H1}-{H2}-{H3}-{H4}",
    "R": "chamber aspect ratio (major / minor diameter of its ellipse)",
    "W": "channel width",
    "N": "spiral channel revolutions",
    "A": "chamber base area",
    "H1": "top wall: from the channel's roof to the top of the body",
    "H2": "channel height",
    "H3": "bottom wall: from the chamber's ceiling to the channel's floor",
    "H4": "chamber height (the seal wall's height)",
    "L": "seal wall (lip) width",
    "rho_in": "the spiral's start radius",
    "margin": "margin between the spiral's outer turn and the chamber's outline",
    "substrate": "substrate: rigid or soft",
    "slab_size": "soft substrate: slab side (NaN for rigid)",
    "slab_thickness": "soft substrate: slab thickness (NaN for rigid)",
    "stiffness_factor": "soft substrate: slab modulus / body modulus (NaN for rigid)",
    "p_in_kPa": "input (channel) gauge pressure: the load",
    "fidelity": "fidelity: linear (small strain, a screening estimate) or hyperelastic (large deformation, Yeoh)",
    "mesh_size": "target element size in the bulk",
    "channel_size": "element size on the channel walls (NaN: mesh_size)",
    "edge_size": "element size at the singular edges (NaN: not refined)",
    "edge_mesh": "edge refinement: iso (gmsh, along and across the edges) or aniso (mmg3d, across only)",
    "mesher": "who meshed the body: gmsh (3D) or layers (the rigid cup as layers of its plan); empty in a "
    "file of schema version 4 or older, whose meshes were gmsh's",
    "rim_size": "aniso: element size across the chamber's rim (NaN: edge_size)",
    "rim_fallback": "aniso, hyperelastic: rim size of the retry for loads the first mesh missed (NaN: none)",
    "element": "finite element: p2p1 (Taylor-Hood) or p2",
    "solver": "sparse direct solver",
    "scenario": "attachment (the suction force at the load), envelope (a point of the design's walk to "
    "ballooning), pull-normal or pull-shear (the design actuated to the load on the rigid plane, then its "
    "mount pulled straight off or sideways along x)",
    "p_crit_kPa": "envelope: the design's p_crit, where dF/dp reaches k times its small-load value (NaN otherwise)",
    "limit_kPa": "envelope: the last converged load before the design's limit point (NaN: none reached)",
    "mu": "pull: Coulomb friction coefficient of the lip on the substrate (NaN otherwise)",
    "max_pull_mm": "pull: the mount's largest displacement asked for (NaN otherwise)",
    "pull_step_mm": "pull: the mount's first displacement step (NaN otherwise)",
    "press_N": "pull: the press onto the substrate before the actuation, 0 for none (NaN otherwise, and in a "
    "file of schema version 3 or older, whose pulls were not pressed)",
    "max_force_N": "pull: the largest force on the mount the cup resisted over its converged, sealed curve; "
    "a lower bound when pull_end is max_displacement or pairing_limit (NaN: not attached, failed, or no pull)",
    "detached_at_mm": "pull: the mount's displacement at detachment, bracketed by halving the last step "
    "(NaN: not detached)",
    "pull_end": "pull: how it ended: seal_open or sliding (detached), max_displacement (still attached at "
    "max_pull_mm), pairing_limit (still attached, the lip slid as far as the soft slab's pairing holds), "
    "not_attached, or the code of its failure (empty for no pull)",
    "gap_x_mm": "pull, seal_open or not_attached: x of the chamber rim's point where the gap opens (NaN otherwise)",
    "gap_y_mm": "pull, seal_open or not_attached: y of the chamber rim's point where the gap opens (NaN otherwise)",
    "pull_curve": "pull: its converged curve, a JSON object of equal-length lists (displacement_mm, force_N, "
    "dP_kPa, dV_mm3, contact_area_mm2, slip_area_mm2, normal_N, open_nodes, touching_nodes, "
    "wet_area_mm2, slide_mm, sealed, opening_mm2 (the rigid plane only), node_depth_mm; "
    "cupflow.scenarios.pull.PullPoint; a failed pull: the states it reached); empty when there is none",
    "status": "ok, failed, beyond_limit (an envelope's load past its limit point) or not_attached (a pull "
    "whose cup is not attached once actuated)",
    "reason": "why the case failed (empty when ok; not_attached: why the cup is not attached)",
    "dV_mm3": "chamber volume change (a pull: once actuated, its base in contact)",
    "dP_kPa": "chamber gauge pressure (negative: suction; a pull: once actuated)",
    "F_N": "attachment force -dP A (positive: suction holds the cup; negative: it pushes itself off; "
    "a pull: once actuated, before the pull)",
    "V0_mm3": "chamber volume before actuation (A H4)",
    "iterations": "Newton iterations (0 for linear)",
    "load_steps": "load steps",
    "residual": "final relative residual",
    "min_detF": "smallest det F seen (hyperelastic; NaN otherwise)",
    "mesh_h": "mesh size the mesher used",
    "mesh_nodes": "mesh nodes",
    "mesh_tetrahedra": "mesh tetrahedra",
    "mesh_triangles": "mesh boundary triangles",
    "mesh_unknowns": "unknowns of the linear system",
    "loads_in_job": "loads solved in the same FreeFEM run as this case",
    "mesh_s": "meshing time of the job (shared by its loads)",
    "freefem_s": "FreeFEM time of the job (shared by its loads)",
    "assembly_s": "assembly time of the job (shared by its loads)",
    "factor_s": "factorisation time of the job (shared by its loads)",
    "solve_s": "solve time of the job (shared by its loads)",
    "total_s": "total solver time of the job (shared by its loads)",
    "wall_s": "the job's wall time measured in the worker",
    "peak_memory_MB": "peak memory of the job's FreeFEM run",
    "cupflow_version": "cupflow version that computed the case",
    "model_version": "model version that computed the case (part of the case id)",
    "freefem_version": "FreeFEM version that computed the case",
    "host": "machine that ran the job",
    "timestamp": "ISO 8601 UTC time the record was made",
    "extras": "JSON object of solver-specific extra values (may be empty)",
}


def column_description(name: str) -> str:
    """The column's description with its unit: ``attachment force ... [N]``."""
    unit = COLUMN_UNITS[name]
    return f"{COLUMN_DESCRIPTIONS[name]} [{unit}]" if unit else COLUMN_DESCRIPTIONS[name]


COLUMN_NAMES = tuple(c[0] for c in COLUMNS)


COLUMN_KINDS = {name: kind for name, kind, _ in COLUMNS}


COLUMN_UNITS = {name: unit for name, _, unit in COLUMNS}


if set(COLUMN_DESCRIPTIONS) != set(COLUMN_NAMES):
    raise ImportError(f"column descriptions do not match the columns: {set(COLUMN_DESCRIPTIONS) ^ set(COLUMN_NAMES)}")


def utcnow() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def float_or_none(v: Any) -> float | None:
    if v is None:
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def pull_columns(pull: PullSettings) -> dict[str, float]:
    """A pull's settings as the results file's columns."""
    return {"mu": pull.mu, "max_pull_mm": pull.max_mm, "pull_step_mm": pull.step_mm, "press_N": pull.press_N}


def case_record(
    design: Design,
    substrate: Substrate,
    fidelity: Fidelity,
    load_kPa: float,
    result: LoadResult | None = None,
    report: SolveReport | None = None,
    *,
    status: str | None = None,
    reason: str = "",
    wall_s: float | None = None,
    loads_in_job: int = 1,
    host: str | None = None,
    scenario: str = "attachment",
    pull: PullSettings | None = None,
) -> dict[str, Any]:
    """One row of the results file, as a plain dict (``None`` = missing).

    Without ``result`` the case is recorded as failed with ``reason``.  A pull case
    (``pull``: its settings) gets its settings' columns; its answer's are the caller's.
    """
    rec: dict[str, Any] = {
        "case_id": case_id(design, substrate, load_kPa, fidelity, scenario, pull),
        "design": design.label(),
        **design.params(),
        "substrate": substrate.kind,
        "slab_size": substrate.slab_size if substrate.kind != "rigid" else None,
        "slab_thickness": substrate.slab_thickness if substrate.kind != "rigid" else None,
        "stiffness_factor": substrate.stiffness_factor if substrate.kind != "rigid" else None,
        "p_in_kPa": float(load_kPa),
        "scenario": scenario,
        "fidelity": fidelity.name,
        "mesh_size": fidelity.mesh_size,
        "channel_size": fidelity.channel_size,
        "edge_size": fidelity.edge_size,
        "edge_mesh": fidelity.edge_mesh,
        "mesher": fidelity.mesher,
        "rim_size": fidelity.rim_size,
        "rim_fallback": fidelity.rim_fallback,
        "element": fidelity.element,
        "solver": fidelity.solver,
        "status": "failed",
        "reason": reason,
        "loads_in_job": int(loads_in_job),
        "wall_s": wall_s,
        "cupflow_version": __version__,
        "model_version": MODEL_VERSION,
        "host": host if host is not None else socket.gethostname(),
        "timestamp": utcnow(),
        "extras": "",
    }
    if pull is not None:
        rec.update(pull_columns(pull))
    if result is not None:
        rec.update(
            status=result.status,
            reason=result.reason if result.status != "ok" else "",
            dV_mm3=result.dV_mm3,
            dP_kPa=result.dP_kPa,
            F_N=result.F_N,
            V0_mm3=result.V0_mm3,
            iterations=result.iterations,
            load_steps=result.load_steps,
            residual=result.residual,
            min_detF=result.min_detF,
            extras=json.dumps(result.extras, sort_keys=True, default=str) if result.extras else "",
        )
    if report is not None:
        mesh = report.mesh or {}
        rec.update(
            mesh_h=float_or_none(mesh.get("h")),
            mesh_nodes=mesh.get("nodes"),
            mesh_tetrahedra=mesh.get("tetrahedra"),
            mesh_triangles=mesh.get("triangles"),
            mesh_unknowns=mesh.get("unknowns"),
            peak_memory_MB=report.peak_memory_MB,
            freefem_version=report.freefem_version or "",
        )
        for key in ("mesh_s", "freefem_s", "assembly_s", "factor_s", "solve_s", "total_s"):
            rec[key] = float_or_none((report.timings or {}).get(key))
    if status is not None:
        rec["status"] = status
    if reason:
        rec["reason"] = reason
    return rec


#: What a string column holds where a record has no value (a row written before the column).
COLUMN_DEFAULTS = {"scenario": "attachment"}


def column_values(name: str, records: Sequence[Mapping[str, Any]]) -> np.ndarray:
    kind = COLUMN_KINDS[name]
    raw = [r.get(name) for r in records]
    if kind == "str":
        default = COLUMN_DEFAULTS.get(name, "")
        return np.array([default if v is None else str(v) for v in raw], dtype=object)
    if kind == "i8":
        out = []
        for v in raw:
            try:
                out.append(-1 if v is None else int(v))
            except (TypeError, ValueError):
                out.append(-1)
        return np.array(out, dtype=np.int64)
    vals = []
    for v in raw:
        f = float_or_none(v)
        vals.append(math.nan if f is None else f)
    return np.array(vals, dtype=np.float64)
