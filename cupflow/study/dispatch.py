"""Sweeps: expand a study into jobs, run them on a pool, store every case.

One *job* is one design at all its pending loads: one :func:`cupflow.solve.solve`
call.  Jobs run on a local process pool (default) or on Dask; both go through
the same dispatch loop (:func:`run_sweep`).  Only this (the parent) process
writes the results file, one job's records at a time, each append durable when
it returns (see :mod:`cupflow.store`).

Failures never stop a sweep.  A job whose solver raises, returns garbage
(non-finite numbers, the wrong number of results), crashes its worker
(segfault, ``os._exit``, out of memory) or hangs past the parent's guard
becomes ``failed`` records with the reason.  Re-running the same command
skips the cases already stored; ``retry_failed`` re-runs the failed ones.

A two-stage study (:func:`run_stages`) is two such sweeps into one file:
every design at the screening fidelity (:data:`cupflow.model.fidelity.SCREENING`), then
the best of them by that F, plus a rank-stratified sample, at the hyperelastic
fidelity (:func:`refine_plan`).
"""

from __future__ import annotations

import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cupflow.errors import CupflowError, SpecError
from cupflow.model.ids import force_column
from cupflow.store.results import ResultsStore, read_results
from cupflow.store.schema import ANSWERED
from cupflow.study.executors import Broken, default_workers, ignore_sigpipe, make_runner
from cupflow.study.jobs import Job, JobOutcome, Solver, guard_seconds, job_records
from cupflow.study.plan import Plan


@dataclass
class SweepSummary:
    """What a sweep did."""

    path: str
    planned: int  # selected cases
    done: int  # cases stored ok in this run
    failed: int  # cases stored failed in this run
    skipped: int  # cases already stored before this run
    wall_s: float
    restarts: int = 0  # pool restarts after crashes/hangs
    best: dict[str, Any] | None = None  # best design by F (a pull: max_force_N) at the largest load
    failures: list[str] = field(default_factory=list)  # distinct reasons

    def to_json(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "planned": self.planned,
            "done": self.done,
            "failed": self.failed,
            "skipped": self.skipped,
            "wall_s": self.wall_s,
            "restarts": self.restarts,
            "best": self.best,
            "failures": self.failures,
        }


def run_sweep(
    plan: Plan,
    path: str | Path,
    *,
    workers: int | None = None,
    executor: str = "process",
    scheduler: str | None = None,
    processes: bool = True,
    progress: bool = True,
    on_records: Callable[[list[dict[str, Any]]], None] | None = None,
    desc: str = "sweep",
    solver: Solver | None = None,
) -> SweepSummary:
    """Run a plan's jobs and store every case in ``path``; return a summary.

    ``workers`` defaults to the number of cores.  ``executor`` is ``"process"``
    (local pool) or ``"dask"`` (a LocalCluster of ``workers`` single-threaded
    workers, in processes unless ``processes=False``); a ``scheduler`` address
    implies Dask.  ``solver`` replaces :func:`cupflow.solve.solve` in the workers (a
    test's fake solver; it must be importable by name).  Jobs that crash, hang past their guard or return garbage
    are stored as failed records; the sweep goes on.
    """
    ignore_sigpipe()
    workers = workers or default_workers()
    if workers < 1:
        raise SpecError(f"-j {workers}: give at least one worker.")
    t0 = time.perf_counter()
    with ResultsStore(path, spec=plan.study.source or None).writer() as store:
        if not plan.jobs:
            return _summary(plan, path, 0, 0, time.perf_counter() - t0, 0, [])
        bar = _progress_bar(plan.pending_cases, progress, desc)
        runner = make_runner(executor, workers, scheduler, processes, solver)
        dispatch = _Dispatch(runner, store, bar, plan.jobs, on_records)
        try:
            dispatch.run()
        except BaseException:
            runner.kill()
            bar.close()
            raise
        runner.close()
        bar.close()
    wall = time.perf_counter() - t0
    return _summary(plan, path, dispatch.done, dispatch.failed, wall, runner.restarts, dispatch.reasons)


class _Dispatch:
    """The dispatch loop of one sweep: its runner, queues, in-flight jobs and counts.

    Every finished job goes to the store at once (one durable append per job), so an
    interrupted sweep loses only the jobs still in flight.
    """

    def __init__(
        self,
        runner: Any,
        store: ResultsStore,
        bar: Any,
        jobs: list[Job],
        on_records: Callable[[list[dict[str, Any]]], None] | None,
    ) -> None:
        self.runner = runner
        self.store = store
        self.bar = bar
        self.on_records = on_records
        self.pending: deque[Job] = deque(jobs)
        self.suspects: deque[Job] = deque()  # in flight when a worker crashed: rerun one at a time
        self.inflight: dict[Any, tuple[Job, float | None, bool]] = {}  # handle: job, deadline, suspect
        self.done = 0
        self.failed = 0
        self.reasons: list[str] = []

    def run(self) -> None:
        while self.pending or self.suspects or self.inflight:
            try:
                self.fill()
            except Broken:
                # The pool broke under a running job that has not reported yet: its
                # future does so below.  With nothing in flight, just start afresh.
                if not self.inflight:
                    self.runner.reset()
                    continue
            broken, crash_reason = self.collect(self.runner.wait(self.inflight, self._wait_seconds()))
            if broken:
                self.handle_crash(broken, crash_reason)
                continue
            self.reap_hung()

    def fill(self) -> None:
        """Submit jobs up to the runner's capacity.  Suspects of a crash run alone so the culprit is known.

        A job leaves its queue only once submitted: a submit that raises :class:`Broken`
        leaves it at the front for the next round.
        """
        if self.suspects:
            if not self.inflight:
                job = self.suspects[0]
                fut = self.runner.submit(job)  # may (re)start the pool: deadline after it
                self.inflight[fut] = (job, _deadline(job), True)
                self.suspects.popleft()
            return
        while self.pending and len(self.inflight) < self.runner.capacity:
            job = self.pending[0]
            fut = self.runner.submit(job)
            self.inflight[fut] = (job, _deadline(job), False)
            self.pending.popleft()

    def _wait_seconds(self) -> float:
        """Until the nearest deadline, between 0.05 and 1 s."""
        now = time.monotonic()
        deadlines = [d for (_, d, _) in self.inflight.values() if d is not None]
        return max(0.05, min([1.0] + [d - now for d in deadlines]))

    def collect(self, finished: set[Any]) -> tuple[list[Job], str]:
        """Store the finished jobs; return those a crashed worker took down, and why it crashed."""
        broken: list[Job] = []
        crash_reason = ""
        for fut in finished:
            job, _, _ = self.inflight.pop(fut)
            try:
                outcome = self.runner.outcome(fut)
            except Broken as err:
                broken.append(job)
                crash_reason = err.why
                continue
            except Exception as err:  # e.g. the job could not be pickled
                self.record(job, None, f"executor error {type(err).__name__}: {err}")
                continue
            self.record(job, outcome)
        return broken, crash_reason

    def handle_crash(self, broken: list[Job], crash_reason: str) -> None:
        """A lone crashed job is the culprit: store it failed.  Several become suspects, rerun one at a time.

        On Dask a dead worker fails only its own task, so every crashed job there is a culprit.
        """
        if self.runner.name == "process":
            # Every in-flight future of a broken pool fails: collect them all.
            for fut in list(self.inflight):
                job, _, _ = self.inflight.pop(fut)
                try:
                    outcome = fut.result(timeout=5)
                except Exception:
                    broken.append(job)
                else:  # finished just before the pool broke
                    self.record(job, outcome)
            self.runner.reset()
        if len(broken) == 1 or self.runner.name == "dask":
            for job in broken:
                self.record(job, None, crash_reason)
        else:
            self.suspects.extend(broken)

    def reap_hung(self) -> None:
        """Store the jobs past their deadline as failed; requeue the others the runner lost with them."""
        now = time.monotonic()
        hung = [f for f, (_, d, _) in self.inflight.items() if d is not None and now > d]
        for fut in hung:
            if fut not in self.inflight:
                continue
            job, _, _ = self.inflight.pop(fut)
            lost_others = self.runner.abandon(fut)
            self.record(
                job,
                None,
                f"timed out: no answer {guard_seconds(job):.0f} s after the start "
                f"(--timeout {job.timeout:g} s per design)",
            )
            if lost_others:
                for other in list(self.inflight):
                    ojob, _, osuspect = self.inflight.pop(other)
                    (self.suspects if osuspect else self.pending).appendleft(ojob)

    def record(self, job: Job, outcome: JobOutcome | None, reason: str = "") -> None:
        """Append a job's records to the store, count them and advance the progress bar."""
        recs = job_records(job, outcome, reason)
        self.store.append(recs)
        if self.on_records is not None:
            self.on_records(recs)
        for r in recs:
            if r["status"] in ANSWERED:  # beyond an envelope's limit point, a pull not attached: answers
                self.done += 1
            else:
                self.failed += 1
                if r["reason"] not in self.reasons:
                    self.reasons.append(r["reason"])
        self.bar.update(len(recs))
        self.bar.set_postfix(failed=self.failed, refresh=False)


def _deadline(job: Job) -> float | None:
    g = guard_seconds(job)
    return None if g is None else time.monotonic() + g


def _progress_bar(total: int, enabled: bool, desc: str = "sweep") -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total,
        unit="case",
        file=sys.stderr,
        disable=not enabled,
        dynamic_ncols=True,
        desc=desc,
        mininterval=0.5,
    )


def _summary(
    plan: Plan, path: str | Path, done: int, failed: int, wall: float, restarts: int, reasons: list[str]
) -> SweepSummary:
    best = None
    try:
        df = read_results(path)
    except CupflowError:
        df = None
    if df is not None and len(df):
        df = df[df["case_id"].isin(set(plan.case_ids)) & (df["status"] == "ok")]
        if len(df):
            top = float(max(plan.study.loads))
            at = df[(df["p_in_kPa"] - top).abs() <= 1e-9 * max(1.0, top)]
            force = force_column(plan.scenario)
            at = at[at[force].notna()]
            if len(at):
                row = at.loc[at[force].idxmax()]
                best = {
                    "design": row["design"],
                    "p_in_kPa": top,
                    force: float(row[force]),
                    **{k: float(row[k]) for k in ("R", "W", "H1", "H2", "H3", "H4")},
                }
    return SweepSummary(str(path), plan.n_cases, done, failed, plan.skipped, wall, restarts, best, reasons)
