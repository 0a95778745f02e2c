"""One job, one design at its pending loads, and what a worker makes of it.

:func:`run_job` runs in a worker: it calls the solver it is given (``cupflow.solve.solve``
unless a test passes another) and never raises for a solver failure.  :func:`job_records`
checks the worker's answer in the parent (garbage becomes failed records).
"""

from __future__ import annotations

import math
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from cupflow.errors import CupflowError
from cupflow.model.design import Design, Substrate
from cupflow.model.fidelity import Fidelity
from cupflow.model.ids import case_id
from cupflow.model.result import LoadResult, SolveReport
from cupflow.solve import solve as default_solver
from cupflow.store.schema import BEYOND_LIMIT, case_record

#: What a worker calls for a job: :func:`cupflow.solve.solve`'s signature, a SolveReport back.
Solver = Callable[..., SolveReport]

#: Set in every worker (and so in FreeFEM): one thread per worker, the pool gives the parallelism.
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


#: The parent kills a job that has not answered after ``timeout * GUARD_FACTOR + GUARD_GRACE_S``
#: (twice the timeout with a rim fallback: two FreeFEM runs).
GUARD_FACTOR = 1.2


GUARD_GRACE_S = 30.0


@dataclass(frozen=True)
class Job:
    """One design at its pending loads: one solve call in one worker."""

    design: Design
    loads: tuple[float, ...]
    substrate: Substrate
    fidelity: Fidelity
    timeout: float | None = None
    scenario: str = "attachment"  # or "envelope": the loads are the design's whole walk

    def case_ids(self) -> list[str]:
        return [case_id(self.design, self.substrate, p, self.fidelity, self.scenario) for p in self.loads]


@dataclass
class JobOutcome:
    """What a worker sends back: a report, or the reason it has none."""

    report: SolveReport | None
    error: str = ""
    wall_s: float = 0.0
    host: str = ""


def run_job(job: Job, solver: Solver | None = None) -> JobOutcome:
    """Solve one job with ``solver`` (:func:`cupflow.solve.solve` when None); never raises for
    a solver failure (the error goes into the outcome)."""
    os.environ.update(THREAD_ENV)
    t0 = time.perf_counter()
    solve = solver or default_solver
    try:
        report = solve(job.design, job.loads, fidelity=job.fidelity, substrate=job.substrate, timeout=job.timeout)
        error = ""
    except CupflowError as err:
        report, error = None, f"{type(err).__name__}: {err}"
    except Exception as err:  # a bug or a foreign error: recorded, the sweep goes on
        report, error = None, f"unexpected {type(err).__name__}: {err}"
    return JobOutcome(report, error, time.perf_counter() - t0, socket.gethostname())


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def job_records(job: Job, outcome: JobOutcome | None, reason: str = "") -> list[dict[str, Any]]:
    """The records of a finished job, with the worker's answer checked (garbage -> failed)."""
    n = len(job.loads)

    def failed(why: str, report: SolveReport | None = None) -> list[dict[str, Any]]:
        return [
            case_record(
                job.design,
                job.substrate,
                job.fidelity,
                p,
                None,
                report,
                status="failed",
                reason=why,
                wall_s=outcome.wall_s if outcome else None,
                loads_in_job=n,
                host=outcome.host if outcome else "",
                scenario=job.scenario,
            )
            for p in job.loads
        ]

    if outcome is None:
        return failed(reason or "no result")
    if outcome.error:
        return failed(outcome.error)
    rep = outcome.report
    if not isinstance(rep, SolveReport) or not isinstance(rep.results, list):
        return failed(f"solver returned {type(rep).__name__}, not a SolveReport")
    if len(rep.results) != n:
        return failed(f"solver returned {len(rep.results)} results for {n} loads", rep)
    out = []
    for p, res in zip(job.loads, rep.results, strict=True):
        why = ""
        if not isinstance(res, LoadResult):
            why = f"solver returned {type(res).__name__}, not a LoadResult"
        elif not _finite(res.p_in_kPa) or abs(res.p_in_kPa - p) > 1e-9 * max(1.0, abs(p)):
            why = f"solver returned a result for p_in = {res.p_in_kPa!r} kPa where {p:g} kPa was asked"
        elif res.status not in ("ok", "failed"):
            why = f"solver returned status {res.status!r}"
        elif res.status == "ok":
            bad = [
                f"{k}={getattr(res, k)!r}"
                for k in ("dV_mm3", "dP_kPa", "F_N", "V0_mm3")
                if not _finite(getattr(res, k))
            ]
            if bad:
                why = "solver returned non-finite " + ", ".join(bad)
        if why:
            rec = case_record(
                job.design,
                job.substrate,
                job.fidelity,
                p,
                None,
                rep,
                status="failed",
                reason=why,
                wall_s=outcome.wall_s,
                loads_in_job=n,
                host=outcome.host,
                scenario=job.scenario,
            )
        else:
            rec = case_record(
                job.design,
                job.substrate,
                job.fidelity,
                p,
                res,
                rep,
                wall_s=outcome.wall_s,
                loads_in_job=n,
                host=outcome.host,
                scenario=job.scenario,
            )
            if res.status != "ok" and not rec["reason"]:
                rec["reason"] = "solver reported failure without a reason"
        out.append(rec)
    if job.scenario == "envelope" and all(isinstance(r, LoadResult) for r in rep.results):
        _envelope_columns(out, rep.results)
    return out


def _envelope_columns(records: list[dict[str, Any]], results: list[LoadResult]) -> None:
    """An envelope job's records get the design's p_crit and limit point; its loads past the
    limit point are ``beyond_limit`` (the end of the curve, not a failure)."""
    from cupflow.scenarios.envelope import p_crit

    env = p_crit(results)
    stop = env.stopped_kPa if env.stopped_at_limit_point else None
    for rec in records:
        rec["p_crit_kPa"] = env.p_crit_kPa
        rec["limit_kPa"] = env.limit_kPa
        if stop is not None and rec["status"] == "failed" and rec["p_in_kPa"] >= stop:
            rec["status"] = BEYOND_LIMIT


def guard_seconds(job: Job) -> float | None:
    """Seconds the parent waits for ``job``: its timeout covers each FreeFEM run, and a rim
    fallback (``Fidelity.rim_fallback``) may make two."""
    if job.timeout is None:
        return None
    runs = 2 if job.fidelity.rim_fallback is not None else 1
    return job.timeout * runs * GUARD_FACTOR + GUARD_GRACE_S
