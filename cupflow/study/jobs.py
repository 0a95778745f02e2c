"""One job, one design at its pending loads, and what a worker makes of it.

:func:`run_job` runs in a worker: it calls the solver it is given (``cupflow.solve.solve``, or
for a pull job ``cupflow.scenarios.pull.pull``, unless a test passes another) and never raises
for a solver failure.  :func:`job_records` checks the worker's answer in the parent (garbage
becomes failed records).
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

from cupflow.errors import CupflowError, SpecError
from cupflow.freefem.tools import THREAD_VARS
from cupflow.model.design import Design, Substrate
from cupflow.model.fidelity import Fidelity
from cupflow.model.ids import PULL_HELD, PULLS, PullSettings, case_id
from cupflow.model.result import LoadResult, SolveReport
from cupflow.scenarios.pull import Pull, PullPoint
from cupflow.scenarios.pull import pull as default_pull
from cupflow.solve import solve as default_solver
from cupflow.store.schema import BEYOND_LIMIT, NOT_ATTACHED, case_record

#: What a worker calls for a job: :func:`cupflow.solve.solve`'s signature, a SolveReport back;
#: for a pull job, :func:`cupflow.scenarios.pull.pull`'s, a Pull back.
Solver = Callable[..., SolveReport | Pull]

#: Set in every worker (and so in FreeFEM): one thread per worker, the pool gives the parallelism.
THREAD_ENV = dict.fromkeys(THREAD_VARS, "1")


#: The parent kills a job that has not answered after ``timeout * GUARD_FACTOR + GUARD_GRACE_S``
#: (twice the timeout with a rim fallback: two FreeFEM runs).
GUARD_FACTOR = 1.2


GUARD_GRACE_S = 30.0


@dataclass(frozen=True)
class Job:
    """One design at its pending loads: one solve call in one worker (a pull: one load, one pull)."""

    design: Design
    loads: tuple[float, ...]
    substrate: Substrate
    fidelity: Fidelity
    timeout: float | None = None
    scenario: str = "attachment"  # or "envelope": the loads are the design's whole walk; or a pull
    pull: PullSettings | None = None  # a pull's settings: given exactly for the pull scenarios

    def case_ids(self) -> list[str]:
        return [case_id(self.design, self.substrate, p, self.fidelity, self.scenario, self.pull) for p in self.loads]


@dataclass
class JobOutcome:
    """What a worker sends back: a report (a Pull for a pull job), or the reason it has none."""

    report: SolveReport | Pull | None
    error: str = ""
    wall_s: float = 0.0
    host: str = ""


def run_job(job: Job, solver: Solver | None = None) -> JobOutcome:
    """Solve one job with ``solver`` (:func:`cupflow.solve.solve`, or :func:`cupflow.scenarios.pull.pull`
    for a pull job, when None); never raises for a solver failure (the error goes into the outcome)."""
    os.environ.update(THREAD_ENV)
    t0 = time.perf_counter()
    report: SolveReport | Pull | None
    try:
        if job.pull is not None:
            report = _pull(job, solver or default_pull)
        else:
            solve = solver or default_solver
            report = solve(job.design, job.loads, fidelity=job.fidelity, substrate=job.substrate, timeout=job.timeout)
        error = ""
    except CupflowError as err:
        report, error = None, f"{type(err).__name__}: {err}"
    except Exception as err:  # a bug or a foreign error: recorded, the sweep goes on
        report, error = None, f"unexpected {type(err).__name__}: {err}"
    return JobOutcome(report, error, time.perf_counter() - t0, socket.gethostname())


def _pull(job: Job, puller: Solver) -> SolveReport | Pull:
    """A pull job's one pull, with the job's settings."""
    if len(job.loads) != 1 or job.pull is None:
        raise SpecError(f"a pull job pulls at one load with its settings, not at {len(job.loads)} loads.")
    s = job.pull
    return puller(
        job.design,
        job.substrate,
        job.loads[0],
        PULLS[job.scenario],
        mu=s.mu,
        fidelity=job.fidelity,
        max_mm=s.max_mm,
        step_mm=s.step_mm,
        press_N=s.press_N,
        timeout=job.timeout,
    )


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _record(
    job: Job,
    outcome: JobOutcome | None,
    load: float,
    result: LoadResult | None = None,
    report: SolveReport | None = None,
    *,
    status: str | None = None,
    reason: str = "",
) -> dict[str, Any]:
    """The record of one of the job's loads."""
    return case_record(
        job.design,
        job.substrate,
        job.fidelity,
        load,
        result,
        report,
        status=status,
        reason=reason,
        wall_s=outcome.wall_s if outcome else None,
        loads_in_job=len(job.loads),
        host=outcome.host if outcome else "",
        scenario=job.scenario,
        pull=job.pull,
    )


def job_records(job: Job, outcome: JobOutcome | None, reason: str = "") -> list[dict[str, Any]]:
    """The records of a finished job, with the worker's answer checked (garbage -> failed)."""
    n = len(job.loads)

    def failed(why: str, report: SolveReport | None = None) -> list[dict[str, Any]]:
        return [_record(job, outcome, p, None, report, status="failed", reason=why) for p in job.loads]

    if outcome is None:
        return failed(reason or "no result")
    if outcome.error:
        return failed(outcome.error)
    if job.pull is not None:
        return [pull_record(job, outcome)]
    rep = outcome.report
    if not isinstance(rep, SolveReport) or not isinstance(rep.results, list):
        return failed(f"solver returned {type(rep).__name__}, not a SolveReport")
    if len(rep.results) != n:
        return failed(f"solver returned {len(rep.results)} results for {n} loads", rep)
    out = []
    for p, res in zip(job.loads, rep.results, strict=True):
        why = _garbage(res, p)
        if why:
            rec = _record(job, outcome, p, None, rep, status="failed", reason=why)
        else:
            rec = _record(job, outcome, p, res, rep)
            if res.status != "ok" and not rec["reason"]:
                rec["reason"] = "solver reported failure without a reason"
        out.append(rec)
    if job.scenario == "envelope" and all(isinstance(r, LoadResult) for r in rep.results):
        _envelope_columns(out, rep.results)
    return out


def _garbage(res: Any, p: float) -> str:
    """What is wrong with the solver's result for the load ``p`` ("" when nothing is)."""
    if not isinstance(res, LoadResult):
        return f"solver returned {type(res).__name__}, not a LoadResult"
    if not _finite(res.p_in_kPa) or abs(res.p_in_kPa - p) > 1e-9 * max(1.0, abs(p)):
        return f"solver returned a result for p_in = {res.p_in_kPa!r} kPa where {p:g} kPa was asked"
    if res.status not in ("ok", "failed"):
        return f"solver returned status {res.status!r}"
    if res.status == "ok":
        bad = [
            f"{k}={getattr(res, k)!r}" for k in ("dV_mm3", "dP_kPa", "F_N", "V0_mm3") if not _finite(getattr(res, k))
        ]
        if bad:
            return "solver returned non-finite " + ", ".join(bad)
    return ""


def pull_record(job: Job, outcome: JobOutcome) -> dict[str, Any]:
    """The record of a pull job: the actuated state in F_N, dP_kPa, dV_mm3; how the pull ended
    (``pull_end``), and, for a pull that detached or reached its largest displacement, the force
    resisted and where it let go.  A cup not attached once actuated is ``not_attached``; a pull
    that stopped before either end is ``failed`` with the reason, no force recorded."""
    (load,) = job.loads
    pulled = outcome.report
    if not isinstance(pulled, Pull):
        return _record(
            job, outcome, load, status="failed", reason=f"solver returned {type(pulled).__name__}, not a Pull"
        )
    why = _garbage(pulled.attached, load) or _pull_garbage(pulled)
    if why:
        return _record(job, outcome, load, status="failed", reason=why)
    report = SolveReport([pulled.attached], mesh=dict(pulled.mesh), timings=dict(pulled.timings))
    rec = _record(job, outcome, load, pulled.attached, report)
    rec["pull_end"] = pulled.reason
    if pulled.where is not None:
        rec["gap_x_mm"], rec["gap_y_mm"] = pulled.where
    if pulled.curve:
        rec["pull_curve"] = json.dumps({f.name: [getattr(q, f.name) for q in pulled.curve] for f in fields(PullPoint)})
    if pulled.reason == "not_attached":
        rec.update(status=NOT_ATTACHED, reason=pulled.reason_text)
    elif pulled.detached or pulled.reason in PULL_HELD:
        rec.update(max_force_N=pulled.max_force_N, detached_at_mm=pulled.detached_at_mm)
    else:
        why = f"the pull stopped before detachment: {pulled.reason_text}"
        if not pulled.attached.ok and pulled.attached.reason:
            why += f" ({pulled.attached.reason})"
        rec.update(status="failed", reason=why)
    return rec


def _pull_garbage(pulled: Pull) -> str:
    """What is wrong with a pull's answer ("" when nothing is)."""
    if not isinstance(pulled.reason, str) or not pulled.reason:
        return f"the pull returned the ending {pulled.reason!r}"
    if any(not isinstance(q, PullPoint) or not _finite(q.force_N) for q in pulled.curve):
        return "the pull returned a curve with a non-finite force"
    if pulled.detached or pulled.reason in PULL_HELD:
        if not pulled.curve:
            return f"the pull ended {pulled.reason} without a converged state"
        if pulled.detached and not _finite(pulled.detached_at_mm):
            return f"the pull detached ({pulled.reason}) at {pulled.detached_at_mm!r} mm"
    return ""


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
