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

A two-stage study (:func:`run_two_stage`) is two such sweeps into one file:
every design at the screening fidelity (:data:`SCREENING_FIDELITY_KW`), then
the best of them by that F, plus a rank-stratified sample, at the hyperelastic
fidelity (:func:`refine_plan`).

Testing hook: when the environment variable ``CUPFLOW_FAKE_SOLVER`` is set to
``module:function``, workers call that function instead of
:func:`cupflow.solve.solve` (same signature, returns a SolveReport).  It is
meant for the orchestration tests only.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import importlib
import logging
import math
import multiprocessing
import os
import random
import signal
import socket
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from cupflow.design import Design, Study, Substrate
from cupflow.errors import CupflowError, SpecError
from cupflow.ids import case_id
from cupflow.result import SCREENING, Fidelity, LoadResult, SolveReport
from cupflow.store import ResultsStore, case_record, read_results

#: Testing hook: ``module:function`` replacing :func:`cupflow.solve.solve` in workers.
FAKE_SOLVER_ENV = "CUPFLOW_FAKE_SOLVER"

#: Set in every worker (and so in FreeFEM): one thread per worker, the pool gives the parallelism.
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: Fallback estimate (s per case) when neither earlier results nor a calibration
#: solve are available: benchmarks/solve_one.py at the production meshes
#: (linear: about 105 s a design; hyperelastic: 520-830 s a design, docs/performance.md).
DEFAULT_CASE_SECONDS = {"linear": 35.0, "hyperelastic": 210.0}

#: The parent kills a job that has not answered after ``timeout * GUARD_FACTOR + GUARD_GRACE_S``
#: (twice the timeout with a rim fallback: two FreeFEM runs).
GUARD_FACTOR = 1.2
GUARD_GRACE_S = 30.0

EXECUTORS = ("process", "dask")

#: Stage 1 of a two-stage study (:func:`run_two_stage`, ``cupflow sweep --refine-top``):
#: the screening fidelity (:data:`cupflow.result.SCREENING`, chosen by
#: ``benchmarks/screening.py``), as keyword arguments of :class:`~cupflow.result.Fidelity`.
SCREENING_FIDELITY_KW: dict[str, Any] = {f.name: getattr(SCREENING, f.name) for f in fields(SCREENING)}


# Plans --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    """One design at its pending loads: one solve call in one worker."""

    design: Design
    loads: tuple[float, ...]
    substrate: Substrate
    fidelity: Fidelity
    timeout: float | None = None

    def case_ids(self) -> list[str]:
        return [case_id(self.design, self.substrate, p, self.fidelity) for p in self.loads]


@dataclass
class Plan:
    """What a sweep will do: the selected designs and the jobs still to run."""

    study: Study
    fidelity: Fidelity
    designs: list[Design]
    jobs: list[Job]
    case_ids: list[str]  # every selected case, done or not
    skipped: int  # cases already stored (ok, or failed without retry_failed)
    retried: int  # failed cases being run again

    @property
    def n_cases(self) -> int:
        return len(self.case_ids)

    @property
    def pending_cases(self) -> int:
        return sum(len(j.loads) for j in self.jobs)


def resolve_fidelity(study: Study, fidelity: str | Fidelity | None = None, mesh_size: float | None = None) -> Fidelity:
    """The study's fidelity, overridden by ``fidelity`` (a name or a Fidelity) and ``mesh_size`` (uniform)."""
    if isinstance(fidelity, Fidelity):
        fid = fidelity
    else:
        fid = Fidelity(name=fidelity or study.fidelity)
    if mesh_size is not None:  # a uniform mesh of that size, as ``cupflow solve --mesh-size`` alone
        fid = replace(fid, mesh_size=mesh_size, channel_size=None, edge_size=None)
    return fid


def stratified_sample(
    designs: Sequence[Design],
    n: int,
    seed: int = 0,
    keys: Sequence[str] = ("R", "W"),
    *,
    strata: Sequence[int] | None = None,
) -> list[Design]:
    """``n`` designs drawn without replacement, stratified over ``keys``.

    Each stratum (one combination of the ``keys``' values, or, when ``strata``
    is given, one value of ``strata[i]``, the stratum of ``designs[i]``) gets a
    share of ``n`` proportional to its size (largest remainders, ties broken by
    the seed), and its designs are drawn at random within it.  Deterministic
    for a given seed; returned in the input order.
    """
    if n <= 0:
        raise SpecError(f"--sample {n}: the sample size must be at least 1.")
    if strata is not None and len(strata) != len(designs):
        raise SpecError(f"{len(strata)} strata labels given for {len(designs)} designs.")
    if n >= len(designs):
        return list(designs)
    rng = random.Random(seed)
    cells: dict[Any, list[int]] = {}
    for i, d in enumerate(designs):
        label = (strata[i],) if strata is not None else tuple(getattr(d, k) for k in keys)
        cells.setdefault(label, []).append(i)
    total = len(designs)
    shares = {k: n * len(v) / total for k, v in sorted(cells.items())}
    alloc = {k: math.floor(s) for k, s in shares.items()}
    left = n - sum(alloc.values())
    order = sorted(shares, key=lambda k: (-(shares[k] - alloc[k]), rng.random()))
    for k in order[:left]:
        alloc[k] += 1
    chosen: list[int] = []
    for k in sorted(cells):
        chosen.extend(rng.sample(cells[k], alloc[k]))
    return [designs[i] for i in sorted(chosen)]


def make_plan(
    study: Study,
    path: str | Path,
    *,
    fidelity: str | Fidelity | None = None,
    mesh_size: float | None = None,
    limit: int | None = None,
    sample: int | None = None,
    seed: int = 0,
    retry_failed: bool = False,
    timeout: float | None = None,
    substrate: str | Substrate | None = None,
    best_of: str | Path | None = None,
    best: int = 5,
) -> Plan:
    """Select the designs and list the jobs still to run against the results file at ``path``.

    ``fidelity``, ``mesh_size`` and ``substrate`` (a kind or a Substrate) override the study's.
    ``best_of`` (an earlier results file) keeps only the study's designs among
    the ``best`` ranked by F at that file's largest load (e.g. to solve the
    top designs of a rigid sweep on the soft substrate).
    """
    if limit is not None and sample is not None:
        raise SpecError("give either a limit or a sample size, not both.")
    if limit is not None and limit < 1:
        raise SpecError(f"--limit {limit}: the number of designs must be at least 1.")
    if timeout is not None and not (timeout > 0):
        raise SpecError(f"--timeout {timeout}: give a positive number of seconds.")
    fid = resolve_fidelity(study, fidelity, mesh_size)
    if substrate is not None:
        sub = substrate if isinstance(substrate, Substrate) else Substrate(kind=substrate)
        study = replace(study, substrate=sub)
    fid = fid.for_substrate(study.substrate.kind)
    designs = list(study.designs)
    if best_of is not None:
        designs = best_designs(best_of, designs, best)
    if limit is not None:
        designs = designs[:limit]
    elif sample is not None:
        designs = stratified_sample(designs, sample, seed)
    return _plan_for(study, designs, fid, _stored_status(path), retry_failed, timeout)


def _plan_for(
    study: Study,
    designs: list[Design],
    fid: Fidelity,
    stored: dict[str, str],
    retry_failed: bool,
    timeout: float | None,
) -> Plan:
    """The plan of ``designs`` at the study's loads and ``fid``, against the stored statuses."""
    jobs: list[Job] = []
    ids: list[str] = []
    skipped = retried = 0
    for d in designs:
        pending = []
        for p in study.loads:
            cid = case_id(d, study.substrate, p, fid)
            ids.append(cid)
            status = stored.get(cid)
            if status is None:
                pending.append(p)
            elif status != "ok" and retry_failed:
                pending.append(p)
                retried += 1
            else:
                skipped += 1
        if pending:
            jobs.append(Job(d, tuple(pending), study.substrate, fid, timeout))
    return Plan(study, fid, designs, jobs, ids, skipped, retried)


def best_designs(results: str | Path, designs: list[Design], k: int) -> list[Design]:
    """The designs among ``designs`` that rank in the top ``k`` of an earlier results file."""
    from cupflow.analysis import rank
    from cupflow.design import DESIGN_COLUMNS

    if k < 1:
        raise SpecError(f"--best {k}: give at least 1.")
    df = read_results(results)
    # a file of several substrates or fidelities: rank by the rigid, most faithful results
    if df["substrate"].nunique() > 1 and (df["substrate"] == "rigid").any():
        df = df[df["substrate"] == "rigid"]
    if df["fidelity"].nunique() > 1 and (df["fidelity"] == "hyperelastic").any():
        df = df[df["fidelity"] == "hyperelastic"]
    table = rank(df, top=k)
    wanted = {tuple(round(float(row[c]), 9) for c in DESIGN_COLUMNS) for _, row in table.iterrows()}
    chosen = [d for d in designs if tuple(round(d.params()[c], 9) for c in DESIGN_COLUMNS) in wanted]
    if not chosen:
        raise SpecError(f"none of the top {k} designs of {results} is in this study's design space.")
    return chosen


def _stored_status(path: str | Path) -> dict[str, str]:
    path = Path(path)
    store = ResultsStore(path)
    if not path.exists() and not store.journal.exists():
        return {}
    try:
        return store.case_status()
    except CupflowError:
        raise
    except Exception:  # damaged file: the journal holds the truth (the sweep rebuilds the file)
        from cupflow.store import _read_journal

        return {r["case_id"]: r.get("status", "") for r in _read_journal(store.journal)}


# Running one job (in a worker) ---------------------------------------------------------


@dataclass
class JobOutcome:
    """What a worker sends back: a report, or the reason it has none."""

    report: SolveReport | None
    error: str = ""
    wall_s: float = 0.0
    host: str = ""


def _solver() -> Callable[..., SolveReport]:
    spec = os.environ.get(FAKE_SOLVER_ENV)
    if spec:
        mod, _, func = spec.partition(":")
        return getattr(importlib.import_module(mod), func or "solve")  # type: ignore[no-any-return]
    from cupflow.solve import solve

    return solve


def run_job(job: Job) -> JobOutcome:
    """Solve one job; never raises for a solver failure (the error goes into the outcome)."""
    os.environ.update(THREAD_ENV)
    t0 = time.perf_counter()
    try:
        solve = _solver()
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
            )
            if res.status != "ok" and not rec["reason"]:
                rec["reason"] = "solver reported failure without a reason"
        out.append(rec)
    return out


# Executors ----------------------------------------------------------------------------


def _mp_context() -> Any:
    """Forkserver: workers fork from a clean server with cupflow preloaded (fast restarts, no
    inherited threads or HDF5 state).  The parent's environment and sys.path are handed over
    by the initializer, since the server keeps those of the moment it started."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["cupflow.sweep"])
    return ctx


def _worker_args() -> tuple[dict[str, str], list[str]]:
    return dict(os.environ), list(sys.path)


def _init_worker(environ: dict[str, str] | None = None, path: list[str] | None = None) -> None:
    if environ is not None:
        os.environ.clear()
        os.environ.update(environ)
    if path is not None:
        sys.path[:] = path
    os.environ.update(THREAD_ENV)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    with contextlib.suppress(Exception):  # import the solver now, not inside the first job's time
        _solver()


def _warm(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


class _Broken(Exception):
    """The pool died under a job (a worker crashed)."""

    def __init__(self, why: str) -> None:
        super().__init__(why)
        self.why = why


def _signal_name(code: int) -> str:
    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


def _ignore_sigpipe() -> None:
    """A worker that dies leaves its pipes broken: the parent must get EPIPE, not die of SIGPIPE.

    Python ignores SIGPIPE at start-up, but an extension loaded in the same
    process may have restored the default (seen once in the test suite: the
    parent killed by SIGPIPE while a crashed worker's pool was torn down).
    """
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGPIPE, signal.SIG_IGN)


def _kill_tree(pid: int) -> None:
    """SIGKILL a worker and whatever it started (FreeFEM)."""
    try:
        import psutil

        proc = psutil.Process(pid)
        for child in proc.children(recursive=True):
            with contextlib.suppress(psutil.Error):
                child.kill()
        proc.kill()
    except ImportError:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    except Exception:  # already gone
        pass


class _ProcessRunner:
    """A local ProcessPoolExecutor (forkserver workers), restarted when it breaks."""

    name = "process"

    def __init__(self, workers: int) -> None:
        self.capacity = workers
        self._pool: cf.ProcessPoolExecutor | None = None
        self.restarts = 0

    def _get(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            pool = cf.ProcessPoolExecutor(
                max_workers=self.capacity,
                mp_context=_mp_context(),
                initializer=_init_worker,
                initargs=_worker_args(),
            )
            self._pool = pool
            # Start every worker before the first job, so a job's guard does not count the
            # start-up (spawn + imports).  The short sleep spreads the pings over the workers.
            cf.wait([pool.submit(_warm, 0.2) for _ in range(self.capacity)], timeout=120)
        return self._pool

    def submit(self, job: Job) -> Any:
        try:
            return self._get().submit(run_job, job)
        except BrokenProcessPool as err:
            raise _Broken(self._crash_reason()) from err

    def wait(self, handles: Iterable[Any], timeout: float) -> set[Any]:
        done, _ = cf.wait(list(handles), timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return set(done)

    def outcome(self, handle: Any) -> JobOutcome:
        try:
            return handle.result()  # type: ignore[no-any-return]
        except BrokenProcessPool as err:
            raise _Broken(self._crash_reason()) from err

    def _crash_reason(self) -> str:
        codes = []
        procs = getattr(self._pool, "_processes", None) or {}
        for p in list(procs.values()):
            code = p.exitcode
            if code not in (None, 0):
                codes.append(_signal_name(code) if code < 0 else f"exit code {code}")
        real = sorted(set(codes) - {"SIGTERM"}) or sorted(set(codes))  # SIGTERM: the pool stopping the others
        detail = f" ({', '.join(real)})" if real else ""
        return f"worker process died{detail}: the solver crashed (segfault, out of memory or abrupt exit)"

    def reset(self) -> None:
        """Kill every worker (and its children) and start afresh on the next submit."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        self.restarts += 1
        # ProcessPoolExecutor has no public way to kill its workers (3.14 adds terminate_workers).
        for p in list((getattr(pool, "_processes", None) or {}).values()):
            if p.pid is not None and p.is_alive():
                _kill_tree(p.pid)
        with contextlib.suppress(Exception):
            pool.shutdown(wait=True, cancel_futures=True)

    def abandon(self, handle: Any) -> bool:
        """Stop a hung job.  Returns True when the other in-flight jobs were lost too."""
        self.reset()
        return True

    def close(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    def kill(self) -> None:
        self.reset()


class _DaskRunner:
    """Dask: an existing scheduler (``tcp://host:port``) or a LocalCluster of ``workers`` processes."""

    name = "dask"

    def __init__(self, workers: int, scheduler: str | None = None, processes: bool = True) -> None:
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError as err:
            raise CupflowError(
                "the Dask executor needs dask.distributed, which is not installed; "
                "install it with `pip install 'cupflow[dask]'` or use the default process pool."
            ) from err
        self._cluster = None
        # A worker that dies fails its task at once (KilledWorker) instead of retrying it elsewhere.
        self._config = dask.config.set({"distributed.scheduler.allowed-failures": 0})
        try:
            if scheduler:
                self._client = Client(scheduler, timeout="20s")
            else:
                extra: dict[str, Any] = {"env": dict(THREAD_ENV)} if processes else {}
                self._cluster = LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=processes,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                    **extra,
                )
                self._client = Client(self._cluster)
        except OSError as err:
            self._config.__exit__(None, None, None)
            raise CupflowError(f"cannot reach the Dask scheduler {scheduler or '(local)'}: {err}") from err
        info = self._client.scheduler_info()
        threads = sum(w.get("nthreads", 1) for w in info.get("workers", {}).values())
        self.capacity = max(1, threads or workers)
        self.restarts = 0

    def submit(self, job: Job) -> Any:
        return self._client.submit(run_job, job, pure=False)

    def wait(self, handles: Iterable[Any], timeout: float) -> set[Any]:
        from distributed import wait

        handles = list(handles)
        try:
            done, _ = wait(handles, timeout=timeout, return_when="FIRST_COMPLETED")
        except TimeoutError:
            return set()
        return set(done)

    def outcome(self, handle: Any) -> JobOutcome:
        from distributed.scheduler import KilledWorker

        try:
            return handle.result()  # type: ignore[no-any-return]
        except KilledWorker as err:
            raise _Broken(
                "Dask worker died while solving: the solver crashed (segfault, out of memory or abrupt exit)"
            ) from err

    def abandon(self, handle: Any) -> bool:
        with contextlib.suppress(Exception):
            processing = self._client.processing()
            workers = [w for w, keys in processing.items() if handle.key in keys]
            self._client.cancel([handle], force=True)
            if workers and self._cluster is not None:
                self._client.restart_workers(workers, timeout=30)
        return False

    def reset(self) -> None:
        pass

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._client.close()
        if self._cluster is not None:
            with contextlib.suppress(Exception):
                self._cluster.close()
        self._config.__exit__(None, None, None)

    def kill(self) -> None:
        self.close()


# The dispatch loop --------------------------------------------------------------------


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
    best: dict[str, Any] | None = None  # best design by F at the largest load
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


def _guard(job: Job) -> float | None:
    """Seconds the parent waits for ``job``: its timeout covers each FreeFEM run, and a rim
    fallback (``Fidelity.rim_fallback``) may make two."""
    if job.timeout is None:
        return None
    runs = 2 if job.fidelity.rim_fallback is not None else 1
    return job.timeout * runs * GUARD_FACTOR + GUARD_GRACE_S


def _make_runner(executor: str, workers: int, scheduler: str | None, processes: bool) -> Any:
    if scheduler:
        executor = "dask"
    if executor == "process":
        return _ProcessRunner(workers)
    if executor == "dask":
        return _DaskRunner(workers, scheduler, processes=processes)
    raise SpecError(f"executor {executor!r} is unknown; pick one of {', '.join(EXECUTORS)}.")


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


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
) -> SweepSummary:
    """Run a plan's jobs and store every case in ``path``; return a summary.

    ``workers`` defaults to the number of cores.  ``executor`` is ``"process"``
    (local pool) or ``"dask"`` (a LocalCluster of ``workers`` single-threaded
    workers, in processes unless ``processes=False``); a ``scheduler`` address
    implies Dask.  Jobs that crash, hang past their guard or return garbage
    are stored as failed records; the sweep goes on.
    """
    _ignore_sigpipe()
    workers = workers or default_workers()
    if workers < 1:
        raise SpecError(f"-j {workers}: give at least one worker.")
    t0 = time.perf_counter()
    done = failed = 0
    reasons: list[str] = []
    with ResultsStore(path).writer() as store:
        if not plan.jobs:
            return _summary(plan, path, 0, 0, time.perf_counter() - t0, 0, [])
        bar = _progress_bar(plan.pending_cases, progress, desc)
        runner = _make_runner(executor, workers, scheduler, processes)
        pending: deque[Job] = deque(plan.jobs)
        suspects: deque[Job] = deque()  # in flight when a worker crashed: rerun one at a time
        inflight: dict[Any, tuple[Job, float | None, bool]] = {}

        def store_job(job: Job, outcome: JobOutcome | None, reason: str = "") -> None:
            nonlocal done, failed
            recs = job_records(job, outcome, reason)
            store.append(recs)
            if on_records is not None:
                on_records(recs)
            for r in recs:
                if r["status"] == "ok":
                    done += 1
                else:
                    failed += 1
                    if r["reason"] not in reasons:
                        reasons.append(r["reason"])
            bar.update(len(recs))
            bar.set_postfix(failed=failed, refresh=False)

        try:
            while pending or suspects or inflight:
                # Fill the pool.  Suspects of a crash run alone so the culprit is known.
                try:
                    if suspects:
                        if not inflight:
                            job = suspects[0]
                            fut = runner.submit(job)  # may (re)start the pool: deadline after it
                            inflight[fut] = (job, _deadline(job), True)
                            suspects.popleft()
                    else:
                        while pending and len(inflight) < runner.capacity:
                            job = pending[0]
                            fut = runner.submit(job)
                            inflight[fut] = (job, _deadline(job), False)
                            pending.popleft()
                except _Broken:
                    # The pool broke under a running job that has not reported yet: its
                    # future does so below.  With nothing in flight, just start afresh.
                    if not inflight:
                        runner.reset()
                        continue
                now = time.monotonic()
                deadlines = [d for (_, d, _) in inflight.values() if d is not None]
                wait_s = max(0.05, min([1.0] + [d - now for d in deadlines]))
                finished = runner.wait(inflight, wait_s)
                broken: list[tuple[Job, bool]] = []
                crash_reason = ""
                for fut in finished:
                    job, _, suspect = inflight.pop(fut)
                    try:
                        outcome = runner.outcome(fut)
                    except _Broken as err:
                        broken.append((job, suspect))
                        crash_reason = err.why
                        continue
                    except Exception as err:  # e.g. the job could not be pickled
                        store_job(job, None, f"executor error {type(err).__name__}: {err}")
                        continue
                    store_job(job, outcome)
                if broken:
                    if runner.name == "process":
                        # Every in-flight future of a broken pool fails: collect them all.
                        for fut in list(inflight):
                            job, _, suspect = inflight.pop(fut)
                            try:
                                outcome = fut.result(timeout=5)
                            except Exception:
                                broken.append((job, suspect))
                            else:  # finished just before the pool broke
                                store_job(job, outcome)
                        runner.reset()
                    if len(broken) == 1 or runner.name == "dask":
                        for job, _ in broken:
                            store_job(job, None, crash_reason)
                    else:
                        suspects.extend(job for job, _ in broken)
                    continue
                now = time.monotonic()
                hung = [f for f, (_, d, _) in inflight.items() if d is not None and now > d]
                for fut in hung:
                    if fut not in inflight:
                        continue
                    job, _, _ = inflight.pop(fut)
                    lost_others = runner.abandon(fut)
                    store_job(
                        job,
                        None,
                        f"timed out: no answer {_guard(job):.0f} s after the start "
                        f"(--timeout {job.timeout:g} s per design)",
                    )
                    if lost_others:
                        for other in list(inflight):
                            ojob, _, osuspect = inflight.pop(other)
                            (suspects if osuspect else pending).appendleft(ojob)
        except BaseException:
            runner.kill()
            bar.close()
            raise
        runner.close()
        bar.close()
        restarts = runner.restarts
    return _summary(plan, path, done, failed, time.perf_counter() - t0, restarts, reasons)


def _deadline(job: Job) -> float | None:
    g = _guard(job)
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
            if len(at):
                row = at.loc[at["F_N"].idxmax()]
                best = {
                    "design": row["design"],
                    "p_in_kPa": top,
                    "F_N": float(row["F_N"]),
                    **{k: float(row[k]) for k in ("R", "W", "H1", "H2", "H3", "H4")},
                }
    return SweepSummary(str(path), plan.n_cases, done, failed, plan.skipped, wall, restarts, best, reasons)


# Two-stage studies --------------------------------------------------------------------


def screening_fidelity(fidelity: str | Fidelity | None = None, mesh_size: float | None = None) -> Fidelity:
    """Stage 1's fidelity: :data:`SCREENING_FIDELITY_KW`, unless ``fidelity`` (a name or a
    Fidelity) and ``mesh_size`` (a uniform mesh) override it, as they do a plain sweep's."""
    fid = Fidelity(**SCREENING_FIDELITY_KW) if fidelity is None else fidelity
    if not isinstance(fid, Fidelity):
        fid = Fidelity(name=fid)
    if mesh_size is not None:  # a uniform mesh with the fidelity's other defaults, as in a plain sweep
        fid = Fidelity(name=fid.name, element=fid.element, solver=fid.solver, mesh_size=mesh_size)
    return fid


def refinement_fidelity(sizes: Sequence[float] | None = None) -> Fidelity:
    """Stage 2's fidelity: the hyperelastic one at its production defaults, or on the mesh
    ``sizes`` = (mesh_size[, channel_size[, edge_size]]) in mm."""
    if not sizes:
        return Fidelity(name="hyperelastic")
    if len(sizes) > 3:
        raise SpecError(f"--refine-sizes {sizes}: give mesh[:channel[:edge]] sizes in mm, at most three.")
    v = [float(x) for x in sizes]
    return Fidelity(
        name="hyperelastic",
        mesh_size=v[0],
        channel_size=v[1] if len(v) > 1 else None,
        edge_size=v[2] if len(v) > 2 else None,
    )


def _check_counts(refine_top: int, agreement_sample: int) -> None:
    if isinstance(refine_top, bool) or not isinstance(refine_top, int) or refine_top < 1:
        raise SpecError(f"--refine-top {refine_top}: give the number of designs to refine, at least 1.")
    if isinstance(agreement_sample, bool) or not isinstance(agreement_sample, int) or agreement_sample < 0:
        raise SpecError(f"--agreement-sample {agreement_sample}: give a number of designs, 0 or more.")


def make_screening_plan(
    study: Study,
    path: str | Path,
    *,
    refine_top: int,
    agreement_sample: int = 0,
    fidelity: str | Fidelity | None = None,
    mesh_size: float | None = None,
    **selection: Any,
) -> Plan:
    """Stage 1 of a two-stage study: every selected design at :func:`screening_fidelity`.

    ``selection`` takes :func:`make_plan`'s other keywords (``limit``, ``sample``,
    ``seed``, ``retry_failed``, ``timeout``, ``substrate``, ``best_of``, ``best``).
    The spec's own fidelity is not used.  Refuses a hyperelastic stage 1: the
    two stages would then be one and the same.
    """
    _check_counts(refine_top, agreement_sample)
    fid = screening_fidelity(fidelity, mesh_size)
    if fid.name == refinement_fidelity().name:
        raise SpecError(
            f"--refine-top {refine_top} cannot go with --fidelity {fid.name}: stage 1 screens every design "
            f"at the linear fidelity and stage 2 solves the top {refine_top} at the {fid.name} one. "
            f"Drop --fidelity (or give --fidelity linear), or run a plain sweep with --fidelity {fid.name}."
        )
    return make_plan(study, path, fidelity=fid, **selection)


@dataclass
class Refinement:
    """Stage 2's choice of designs: the top K of stage 1's ranking plus a rank-stratified sample.

    The ranking is by stage 1's F at the study's largest load, best first (ties
    by case id, as :func:`cupflow.analysis.rank`).  The sample of N is drawn with
    :func:`stratified_sample` from the designs ranked below the top K, split
    into N strata of equal count (contiguous in rank: the best, the next, ...,
    the worst), one design drawn at random (by the seed) in each.
    """

    load_kPa: float
    refine_top: int  # K asked for
    agreement_sample: int  # N asked for
    ranked: list[Design]  # designs with an ok stage-1 F at load_kPa, best first
    top: list[Design]
    sample: list[Design]
    unranked: int = 0  # selected designs without an ok stage-1 F at load_kPa
    provisional: bool = False  # stage 1 not stored yet: ``top`` holds placeholders, for counting only
    notes: list[str] = field(default_factory=list)

    @property
    def designs(self) -> list[Design]:
        return [*self.top, *self.sample]

    def rank_of(self, design: Design) -> int | None:
        """Stage-1 rank (1 = best) of a design, None if unranked."""
        for i, d in enumerate(self.ranked, start=1):
            if d == design:
                return i
        return None

    def to_json(self) -> dict[str, Any]:
        def rows(designs: list[Design]) -> list[dict[str, Any]]:
            return [{"design": d.label(), "screening_rank": self.rank_of(d)} for d in designs]

        return {
            "load_kPa": self.load_kPa,
            "refine_top": self.refine_top,
            "agreement_sample": self.agreement_sample,
            "ranked": len(self.ranked),
            "unranked": self.unranked,
            "provisional": self.provisional,
            "top": rows(self.top),
            "sample": rows(self.sample),
            "notes": self.notes,
        }


def refine_plan(
    screening: Plan,
    path: str | Path,
    refine_top: int,
    agreement_sample: int = 0,
    *,
    seed: int = 0,
    retry_failed: bool = False,
    timeout: float | None = None,
    refine_sizes: Sequence[float] | None = None,
) -> tuple[Plan, Refinement]:
    """Stage 2 of a two-stage study, chosen from the stage-1 results stored in ``path``.

    The top ``refine_top`` designs by stage 1's F at the study's largest load,
    plus ``agreement_sample`` more drawn across the rest of the ranking (see
    :class:`Refinement`), at :func:`refinement_fidelity`.  Both counts are
    clamped to the designs there are, with a note.  ``refine_sizes`` sets stage 2's
    mesh (:func:`refinement_fidelity`).  While stage 1 is not
    stored at that load the choice cannot be made: the plan is then
    provisional (its designs stand in for counting and estimates only).
    """
    _check_counts(refine_top, agreement_sample)
    study, fid = screening.study, refinement_fidelity(refine_sizes)
    load = float(max(study.loads))
    stored = _stored_status(path)
    at_load = {case_id(d, study.substrate, load, screening.fidelity): d for d in screening.designs}
    waiting = sum(1 for cid in at_load if cid not in stored)
    if waiting:
        n = min(refine_top + agreement_sample, len(screening.designs))
        ref = Refinement(
            load,
            refine_top,
            agreement_sample,
            [],
            list(screening.designs[:n]),
            [],
            provisional=True,
            notes=[
                f"stage 1 has {waiting} design(s) still to solve at {load:g} kPa: stage 2's {n} designs "
                "are chosen once stage 1 is stored"
            ],
        )
        return _plan_for(study, ref.top, fid, stored, retry_failed, timeout), ref
    df = read_results(path)
    ok = df[df["case_id"].isin(set(at_load)) & (df["status"] == "ok")]
    ok = ok.sort_values(["F_N", "case_id"], ascending=[False, True], kind="mergesort")
    ranked = [at_load[c] for c in ok["case_id"]]
    notes: list[str] = []
    unranked = len(at_load) - len(ranked)
    if unranked:
        notes.append(f"{unranked} design(s) have no ok stage-1 result at {load:g} kPa (failed) and are not ranked")
    k = min(refine_top, len(ranked))
    if k < refine_top:
        notes.append(
            f"--refine-top {refine_top} is more than the {len(ranked)} ranked design(s): refining all {len(ranked)}"
        )
    top, rest = ranked[:k], ranked[k:]
    sample: list[Design] = []
    n = min(agreement_sample, len(rest))
    if n < agreement_sample:
        notes.append(
            f"--agreement-sample {agreement_sample} is more than the {len(rest)} design(s) ranked below the "
            f"top {k}: " + (f"taking all {len(rest)}" if rest else "no sample")
        )
    if n:
        strata = [i * n // len(rest) for i in range(len(rest))]  # n equal-count strata over the ranking
        sample = stratified_sample(rest, n, seed, strata=strata)
    ref = Refinement(load, refine_top, agreement_sample, ranked, top, sample, unranked, False, notes)
    return _plan_for(study, ref.designs, fid, stored, retry_failed, timeout), ref


@dataclass
class TwoStageSummary:
    """What a two-stage study did: stage 1 (screening), the choice, stage 2 (refinement)."""

    screening_fidelity: Fidelity
    screening: SweepSummary
    refinement: Refinement
    refined_fidelity: Fidelity
    refined: SweepSummary

    def to_json(self) -> dict[str, Any]:
        return {
            "screening": {"fidelity": self.screening_fidelity.params(), **self.screening.to_json()},
            "selection": self.refinement.to_json(),
            "refinement": {"fidelity": self.refined_fidelity.params(), **self.refined.to_json()},
        }


def run_two_stage(
    study: Study,
    path: str | Path,
    *,
    refine_top: int,
    agreement_sample: int = 0,
    seed: int = 0,
    fidelity: str | Fidelity | None = None,
    mesh_size: float | None = None,
    retry_failed: bool = False,
    timeout: float | None = None,
    refine_sizes: Sequence[float] | None = None,
    workers: int | None = None,
    executor: str = "process",
    scheduler: str | None = None,
    processes: bool = True,
    progress: bool = True,
    on_stage: Callable[[str, Any], None] | None = None,
    **selection: Any,
) -> TwoStageSummary:
    """Screen every design at the linear fidelity, then solve the best at the hyperelastic one.

    Stage 1 is :func:`make_screening_plan` run by :func:`run_sweep`; stage 2 is
    :func:`refine_plan` (the top ``refine_top`` by stage 1's F at the largest
    load, plus ``agreement_sample`` rank-stratified others) run the same way,
    into the same results file.  Both stages skip what is stored, so running it
    again resumes (a kill in stage 2 keeps every stage-1 case).
    ``on_stage(name, value)`` is called after each step: ``("screening",
    SweepSummary)``, ``("selection", Refinement)``, ``("refinement", SweepSummary)``.
    ``selection`` takes :func:`make_plan`'s ``limit``, ``sample``, ``substrate``,
    ``best_of`` and ``best``.
    """
    run: dict[str, Any] = {"workers": workers, "executor": executor, "scheduler": scheduler, "processes": processes}
    screening = make_screening_plan(
        study,
        path,
        refine_top=refine_top,
        agreement_sample=agreement_sample,
        fidelity=fidelity,
        mesh_size=mesh_size,
        seed=seed,
        retry_failed=retry_failed,
        timeout=timeout,
        **selection,
    )
    first = run_sweep(screening, path, progress=progress, desc="stage 1", **run)
    if on_stage is not None:
        on_stage("screening", first)
    refine, choice = refine_plan(
        screening,
        path,
        refine_top,
        agreement_sample,
        seed=seed,
        retry_failed=retry_failed,
        timeout=timeout,
        refine_sizes=refine_sizes,
    )
    if on_stage is not None:
        on_stage("selection", choice)
    second = run_sweep(refine, path, progress=progress, desc="stage 2", **run)
    if on_stage is not None:
        on_stage("refinement", second)
    return TwoStageSummary(screening.fidelity, first, choice, refine.fidelity, second)


# Estimates ----------------------------------------------------------------------------


@dataclass
class Estimate:
    """A dry run's forecast."""

    seconds_per_case: float
    source: str  # "earlier results", "calibration", "default constant"
    wall_s: float  # projected wall time of the pending jobs
    workers: int
    detail: str = ""


def estimate(
    plan: Plan, path: str | Path, workers: int | None = None, *, calibrate: bool = True, timeout: float | None = None
) -> Estimate:
    """Forecast the wall time of a plan.

    From earlier results in the file (median wall time per case of ``ok``
    records at the same fidelity and mesh size), else from a calibration solve
    of the plan's first pending design in a worker process, else from
    :data:`DEFAULT_CASE_SECONDS`.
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
            sel = df[
                (df["status"] == "ok")
                & (df["fidelity"] == plan.fidelity.name)
                & ((df["mesh_size"] - plan.fidelity.mesh_size).abs() < 1e-12)
            ]
            sel = sel[sel["wall_s"].notna() & sel["loads_in_job"].notna()]
            if len(sel):
                per_case = float((sel["wall_s"] / sel["loads_in_job"].astype(float)).median())
                source, detail = "earlier results", f"median of {len(sel)} stored cases"
    if per_case is None and calibrate and plan.jobs:
        job = replace(plan.jobs[0], timeout=timeout or plan.jobs[0].timeout)
        t0 = time.perf_counter()
        try:
            with cf.ProcessPoolExecutor(
                1, mp_context=_mp_context(), initializer=_init_worker, initargs=_worker_args()
            ) as pool:
                out = pool.submit(run_job, job).result(timeout=_guard(job))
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
        per_case = DEFAULT_CASE_SECONDS.get(plan.fidelity.name, 60.0)
        source = "default constant"
        detail = (detail + "; " if detail else "") + f"{per_case:g} s per case at mesh size 1 mm"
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
