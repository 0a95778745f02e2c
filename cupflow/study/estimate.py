"""A dry run's forecast of a plan's wall time."""

from __future__ import annotations

import concurrent.futures as cf
import time
from dataclasses import dataclass, replace
from pathlib import Path

import pandas as pd

from cupflow.errors import CupflowError
from cupflow.model.fidelity import Fidelity, mesh_label
from cupflow.store.results import read_results
from cupflow.study.executors import default_workers, init_worker, mp_context, worker_args
from cupflow.study.jobs import Solver, guard_seconds, job_records, run_job
from cupflow.study.plan import Plan

#: Measured seconds per case (a design's wall time in a 2-worker sweep over its three loads),
#: by fidelity and mesh (docs/performance.md, "Screening and its agreement" and "The full study
#: wall time"): the forecast when neither earlier results nor a calibration solve are at hand.
CASE_SECONDS: dict[tuple[str, str], float] = {
    ("linear", mesh_label(4.0, 3.0, mesher="layers")): 1.19 / 3,  # the screening mesh: 1008 designs in 10 min 01 s
    ("linear", mesh_label(4.0, 1.5)): 1.53 / 3,  # gmsh's 4 / 1.5 mm: 1008 designs in 12 min 53 s
    ("linear", mesh_label(1.0)): 12.0 / 3,  # the make targets' uniform 1 mm screening
    ("linear", mesh_label(1.19, 0.595, 0.297)): 105.0 / 3,  # the linear production mesh
    ("hyperelastic", mesh_label(2.0)): 1943.0 * 2 / 1008 / 3,  # the shortlist's: 1008 designs in 32 min 23 s
    ("hyperelastic", mesh_label(2.0, 1.0, 0.5)): 335.8 * 2 / 24 / 3,  # 24 designs in 335.8 s
    ("hyperelastic", mesh_label(2.0, 1.0, 0.065, "aniso")): 188.0 / 3,  # the production mesh
    ("hyperelastic", mesh_label(1.19, 0.595, 0.297)): 2286.2 * 2 / 24 / 3,  # the isotropic production mesh
}

#: A pull's time over its attachment case's (design1 at a uniform 2 mm, 16 kPa, mu 10, the
#: default first step of 0.01 mm, rigid: 132 s against 3.8 s; docs/performance.md, "Pull-off"):
#: the forecast of a pull case from CASE_SECONDS.
PULL_FACTOR = 35.0


def case_seconds(fidelity: Fidelity) -> tuple[float, str]:
    """Seconds per case at ``fidelity`` from :data:`CASE_SECONDS`: the measured mesh itself, or
    the fidelity's measured mesh of the same kind (uniform or graded) and the nearest bulk size,
    scaled as the bulk size to the power -2 (measured: the linear uniform 1 -> 2 mm mesh cut a
    case from 4 s to 1.2 s, about h^-1.7).  With the reason, for the dry run to print."""
    label = fidelity.mesh_label()
    if (fidelity.name, label) in CASE_SECONDS:
        return CASE_SECONDS[fidelity.name, label], f"measured at {label}"
    uniform = label.startswith("uniform")
    anchors = [(k[1], v) for k, v in CASE_SECONDS.items() if k[0] == fidelity.name]
    same_kind = [a for a in anchors if a[0].startswith("uniform") == uniform] or anchors

    def bulk(lab: str) -> float:
        return float(lab.split()[1] if lab.startswith("uniform") else lab.split()[0])

    near, seconds = min(same_kind, key=lambda a: abs(bulk(a[0]) - fidelity.mesh_size))
    scaled = seconds * (bulk(near) / fidelity.mesh_size) ** 2
    return scaled, f"scaled from {seconds:.3g} s per case measured at {near}"


@dataclass
class Estimate:
    """A dry run's forecast."""

    seconds_per_case: float
    source: str  # "earlier results", "calibration", "measured figures"
    wall_s: float  # projected wall time of the pending jobs
    workers: int
    detail: str = ""


def estimate(
    plan: Plan,
    path: str | Path,
    workers: int | None = None,
    *,
    calibrate: bool = True,
    timeout: float | None = None,
    solver: Solver | None = None,
) -> Estimate:
    """Forecast the wall time of a plan.

    From earlier results in the file (median wall time per case of ``ok``
    records of the same scenario at the same fidelity and mesh size), else from a
    calibration solve of the plan's first pending job in a worker process, else from
    :func:`case_seconds`, measured figures scaled to the plan's fidelity and mesh (a
    pull's: :data:`PULL_FACTOR` times that).
    """
    workers = workers or default_workers()
    per_case: float | None = None
    source = detail = ""
    path = Path(path)
    if path.exists():
        try:
            df = read_results(path)
        except CupflowError:
            df = None
        if df is not None and len(df):
            fid = plan.fidelity
            same_mesh = [
                mesh_label(*row) == fid.mesh_label()
                for row in zip(df["mesh_size"], df["channel_size"], df["edge_size"], df["edge_mesh"], strict=True)
            ]
            mine = (df["status"] == "ok") & (df["fidelity"] == fid.name) & (df["scenario"] == plan.scenario)
            sel = df[mine & pd.Series(same_mesh, index=df.index)]
            sel = sel[sel["wall_s"].notna() & sel["loads_in_job"].notna()]
            if len(sel):
                per_case = float((sel["wall_s"] / sel["loads_in_job"].astype(float)).median())
                source, detail = "earlier results", f"median of {len(sel)} stored cases"
    if per_case is None and calibrate and plan.jobs:
        job = replace(plan.jobs[0], timeout=timeout or plan.jobs[0].timeout)
        t0 = time.perf_counter()
        try:
            with cf.ProcessPoolExecutor(
                1, mp_context=mp_context(), initializer=init_worker, initargs=worker_args()
            ) as pool:
                out = pool.submit(run_job, job, solver).result(timeout=guard_seconds(job))
            recs = job_records(job, out)
            if all(r["status"] == "ok" for r in recs):
                per_case = out.wall_s / len(job.loads)
                source, detail = "calibration", f"one solve of {job.design.label()} took {out.wall_s:.1f} s"
            else:
                detail = f"calibration solve failed: {recs[0]['reason']}"
        except Exception as err:
            detail = f"calibration impossible: {type(err).__name__}: {err}"
        _ = time.perf_counter() - t0
    if per_case is None:
        per_case, how = case_seconds(plan.fidelity)
        if plan.pull is not None:
            per_case *= PULL_FACTOR
            how += f", times {PULL_FACTOR:g} for a pull"
        source = "measured figures"
        detail = (detail + "; " if detail else "") + how
    jobs = plan.jobs
    wall = sum(len(j.loads) for j in jobs) * per_case / max(1, min(workers, len(jobs) or 1))
    return Estimate(per_case, source, wall, workers, detail)


def format_duration(seconds: float) -> str:
    s = round(seconds)
    if s < 60:
        return f"{seconds:.1f} s" if seconds < 10 else f"{s} s"
    m, s = divmod(s, 60)
    if m < 60:
        return f"{m} min {s:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"
