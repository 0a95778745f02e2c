"""Sweeps: plans, sampling, the dispatch loop (crashes, hangs, garbage), resume, Dask, the CLI.

The orchestration tests use fake solvers defined below, selected in the
workers through the CUPFLOW_FAKE_SOLVER testing hook.  One test runs real
FreeFEM solves on a coarse mesh.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

import cupflow.sweep as sweep_mod
from cupflow import Fidelity, LoadResult, SolveReport, Substrate, load_study, preset
from cupflow.cli import main
from cupflow.errors import SolveError, SpecError
from cupflow.result import attachment_force, boyle_dP
from cupflow.store import journal_path, read_results, write_records
from cupflow.sweep import FAKE_SOLVER_ENV, Job, JobOutcome, job_records, make_plan, run_sweep, stratified_sample

HERE = Path(__file__).parent
ROOT = HERE.parent
PAPER = ROOT / "workflows" / "paper.toml"

SPEC = """
[study]
name = "small"
loads_kPa = [2.0, 16.0]

[parameters]
R = [1.0, 2.0]
W = [1.0, 1.3]
H1 = [1.0, 2.0, 3.0, 4.0]
H2 = 2.0
H3 = 1.0
H4 = 1.0
"""  # 16 designs x 2 loads


# Fake solvers (same signature as cupflow.solve.solve) -------------------------------------


def fake_solve(design, loads, fidelity=None, substrate=None, workdir=None, keep=None, templates=None, timeout=None):
    """Instant, deterministic, physically consistent numbers (Boyle and F = -dP A)."""
    fidelity = fidelity or Fidelity()
    res = []
    for p in loads:
        dV = 0.02 * p * (design.H2 + design.R - design.H1)
        dP = boyle_dP(dV, design.V0)
        res.append(
            LoadResult(
                p,
                "ok",
                dV_mm3=dV,
                dP_kPa=dP,
                F_N=attachment_force(dP, design.A),
                V0_mm3=design.V0,
                load_steps=1,
                residual=1e-12,
            )
        )
    return SolveReport(
        res,
        mesh={"h": fidelity.mesh_size, "nodes": 10, "tetrahedra": 20, "triangles": 30, "unknowns": 40},
        timings={"mesh_s": 0.01, "total_s": 0.02},
        peak_memory_MB=1.0,
        freefem_version="fake",
    )


def slow_solve(design, loads, **kw):
    time.sleep(float(os.environ.get("CUPFLOW_FAKE_DELAY", "0.3")))
    return fake_solve(design, loads, **kw)


def bad_solve(design, loads, **kw):
    """Misbehaves for R = 2, W = 1.3: raises (H1 1), garbage (H1 2), segfault (H1 3), hang (H1 4)."""
    if design.R == 2.0 and design.W == 1.3:
        if design.H1 == 1.0:
            raise SolveError("FreeFEM said no")
        if design.H1 == 2.0:
            rep = fake_solve(design, loads, **kw)
            rep.results[0].F_N = float("nan")
            return rep
        if design.H1 == 3.0:
            os.kill(os.getpid(), signal.SIGSEGV)
        if design.H1 == 4.0:
            time.sleep(120)
    time.sleep(0.05)
    return fake_solve(design, loads, **kw)


@pytest.fixture
def spec(tmp_path):
    p = tmp_path / "small spec.toml"
    p.write_text(SPEC)
    return p


@pytest.fixture
def fake(monkeypatch):
    def use(name: str = "fake_solve") -> None:
        monkeypatch.setenv(FAKE_SOLVER_ENV, f"test_sweep:{name}")
        # spawned workers must find this module
        monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(HERE), str(ROOT), os.environ.get("PYTHONPATH", "")]))

    return use


# Plans and samples ----------------------------------------------------------------------------


def test_stratified_sample_covers_every_R_W_cell_and_is_deterministic():
    designs = load_study(PAPER).designs
    s1 = stratified_sample(designs, 24, seed=1)
    assert len(s1) == 24 and len(set(s1)) == 24
    cells = {}
    for d in s1:
        cells[(d.R, d.W)] = cells.get((d.R, d.W), 0) + 1
    assert len(cells) == 12 and set(cells.values()) == {2}
    assert stratified_sample(designs, 24, seed=1) == s1
    assert stratified_sample(designs, 24, seed=2) != s1
    assert len(stratified_sample(designs, 5, seed=0)) == 5
    assert stratified_sample(designs[:3], 10) == list(designs[:3])


def test_plan_limit_sample_and_skips(tmp_path, spec):
    study = load_study(spec)
    path = tmp_path / "r.h5"
    plan = make_plan(study, path, limit=3)
    assert len(plan.jobs) == 3 and plan.n_cases == 6 and plan.pending_cases == 6 and plan.skipped == 0
    with pytest.raises(SpecError, match="not both"):
        make_plan(study, path, limit=3, sample=3)
    plan = make_plan(study, path, sample=4, seed=0)
    assert len({(d.R, d.W) for d in plan.designs}) == 4
    # store one ok and one failed case of the first design
    job = make_plan(study, path, limit=1).jobs[0]
    recs = job_records(job, JobOutcome(fake_solve(job.design, job.loads, fidelity=job.fidelity)))
    recs[1]["status"], recs[1]["reason"] = "failed", "boom"
    write_records(path, recs)
    plan = make_plan(study, path)
    assert plan.skipped == 2 and len(plan.jobs) == 15
    plan = make_plan(study, path, retry_failed=True)
    assert plan.skipped == 1 and plan.retried == 1 and plan.jobs[0].loads == (16.0,)
    # another fidelity, mesh size or substrate is another case
    assert make_plan(study, path, mesh_size=2.0).skipped == 0
    soft = make_plan(study, path, substrate="soft")
    assert soft.skipped == 0 and soft.jobs[0].substrate.kind == "soft"


def _job(loads=(2.0, 16.0)):
    return Job(preset("design1"), loads, Substrate(), Fidelity(), None)


@pytest.mark.parametrize(
    ("spoil", "words"),
    [
        (lambda r: r.results.pop(), "1 results for 2 loads"),
        (lambda r: setattr(r.results[1], "dV_mm3", math.inf), "non-finite dV_mm3=inf"),
        (lambda r: setattr(r.results[0], "F_N", None), "non-finite F_N=None"),
        (lambda r: setattr(r.results[0], "p_in_kPa", 3.0), "p_in = 3.0 kPa where 2 kPa was asked"),
        (lambda r: setattr(r.results[0], "status", "maybe"), "status 'maybe'"),
        (lambda r: setattr(r, "results", "junk"), "not a SolveReport"),
    ],
)
def test_garbage_from_the_solver_becomes_failed_records(spoil, words):
    job = _job()
    rep = fake_solve(job.design, job.loads)
    spoil(rep)
    recs = job_records(job, JobOutcome(rep))
    assert len(recs) == 2
    assert any(r["status"] == "failed" and words in r["reason"] for r in recs), [r["reason"] for r in recs]


def test_a_solver_error_fails_every_load():
    recs = job_records(_job(), JobOutcome(None, "SolveError: FreeFEM exited with code 1"))
    assert [r["status"] for r in recs] == ["failed", "failed"] and "code 1" in recs[0]["reason"]


# The dispatch loop ----------------------------------------------------------------------------


def test_crash_hang_garbage_and_errors_are_recorded_and_the_sweep_goes_on(tmp_path, fake, monkeypatch):
    fake("bad_solve")
    monkeypatch.setattr(sweep_mod, "GUARD_GRACE_S", 1.5)
    spec = tmp_path / "bad.toml"
    spec.write_text(SPEC.replace("W = [1.0, 1.3]", "W = 1.3"))  # 8 designs, the last 4 misbehave
    path = tmp_path / "r.h5"
    study = load_study(spec)
    summary = run_sweep(make_plan(study, path, timeout=0.5), path, workers=2, progress=False)
    assert summary.planned == 16 and summary.done + summary.failed == 16
    df = read_results(path)
    assert len(df) == 16 and df["case_id"].is_unique
    bad = df[(df["R"] == 2.0) & (df["W"] == 1.3)].set_index(["H1", "p_in_kPa"])["reason"]
    assert "FreeFEM said no" in bad[(1.0, 2.0)]
    assert "non-finite F_N=nan" in bad[(2.0, 2.0)] and bad[(2.0, 16.0)] == ""
    assert "worker process died (SIGSEGV)" in bad[(3.0, 2.0)]
    assert "timed out" in bad[(4.0, 16.0)]
    assert summary.failed == 7 and summary.restarts >= 2
    good = df[~((df["R"] == 2.0) & (df["W"] == 1.3))]
    assert (good["status"] == "ok").all()  # innocent bystanders of the crash were re-run
    assert summary.best is not None and summary.best["p_in_kPa"] == 16.0

    # resume: nothing left; --retry-failed re-runs the 7 failed cases (now with a good solver)
    assert make_plan(study, path).jobs == []
    fake("fake_solve")
    plan = make_plan(study, path, retry_failed=True)
    assert plan.pending_cases == 7
    summary = run_sweep(plan, path, workers=2, progress=False)
    assert (summary.done, summary.failed, summary.skipped) == (7, 0, 9)
    df = read_results(path)
    assert len(df) == 16 and (df["status"] == "ok").all()
    assert len(read_results(path, superseded=True)) == 23


def test_dask_local_cluster(tmp_path, spec, fake):
    pytest.importorskip("distributed")
    fake("fake_solve")
    path = tmp_path / "r.h5"
    plan = make_plan(load_study(spec), path, limit=6)
    summary = run_sweep(plan, path, workers=2, executor="dask", processes=False, progress=False)
    assert (summary.done, summary.failed) == (12, 0)
    df = read_results(path)
    assert len(df) == 12 and (df["status"] == "ok").all()
    # same files, same ids as the process pool: resuming with it has nothing to do
    assert make_plan(load_study(spec), path, limit=6).jobs == []


def test_dask_scheduler_address(tmp_path, spec, fake):
    distributed = pytest.importorskip("distributed")
    fake("fake_solve")
    path = tmp_path / "r.h5"
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, protocol="tcp", dashboard_address=None
    ) as cluster:
        plan = make_plan(load_study(spec), path, limit=3)
        summary = run_sweep(plan, path, scheduler=cluster.scheduler_address, progress=False)
    assert (summary.done, summary.failed) == (6, 0)


def test_dask_missing_is_a_clear_error(monkeypatch, tmp_path, spec):
    import builtins

    real_import = builtins.__import__

    def no_dask(name, *args, **kwargs):
        if name == "dask" or name.startswith(("dask.", "distributed")):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    with pytest.raises(sweep_mod.CupflowError, match=r"pip install 'cupflow\[dask\]'"):
        sweep_mod._DaskRunner(1)


# The command line -------------------------------------------------------------------------------


def test_cli_sweep_dry_run_then_sweep_then_resume(tmp_path, spec, fake):
    fake("fake_solve")
    out = tmp_path / "r.h5"
    runner = CliRunner()
    r = runner.invoke(main, ["sweep", str(spec), "-o", str(out), "--dry-run", "-j", "2"])
    assert r.exit_code == 0, r.output
    assert "16 designs x 2 loads" in r.output and "= 32 cases" in r.output and "calibration" in r.output
    assert not out.exists()
    r = runner.invoke(main, ["sweep", str(spec), "-o", str(out), "-j", "2", "--limit", "5"])
    assert r.exit_code == 0, r.output
    assert "10 done, 0 failed, 0 skipped" in r.stdout and "best at 16 kPa" in r.stdout
    assert "10/10" in r.stderr and "case" in r.stderr  # the progress bar
    r = runner.invoke(main, ["sweep", str(spec), "-o", str(out), "--dry-run", "--json"])
    plan = json.loads(r.stdout)
    assert plan["skipped"] == 10 and plan["pending_cases"] == 22 and plan["estimate_source"] == "earlier results"
    r = runner.invoke(main, ["sweep", str(spec), "-o", str(out), "-j", "2", "--json"])
    summary = json.loads(r.stdout)
    assert (summary["done"], summary["skipped"]) == (22, 10)
    assert len(read_results(out)) == 32


def test_cli_sweep_dry_run_without_a_solver_uses_the_constant(tmp_path, spec, fake):
    fake("no_such_function")
    r = CliRunner().invoke(main, ["sweep", str(spec), "-o", str(tmp_path / "r.h5"), "--dry-run"])
    assert r.exit_code == 0, r.output
    assert "default constant" in r.output and "calibration solve failed" in r.output


def test_cli_sweep_with_dask_executor(tmp_path, spec, fake):
    pytest.importorskip("distributed")
    fake("fake_solve")
    out = tmp_path / "r.h5"
    r = CliRunner().invoke(
        main, ["sweep", str(spec), "-o", str(out), "-j", "2", "--executor", "dask", "--limit", "2", "--no-progress"]
    )
    assert r.exit_code == 0, r.output
    assert "4 done, 0 failed" in r.output


@pytest.mark.parametrize(
    ("args", "code", "words"),
    [
        (["nowhere.toml", "-o", "r.h5"], 1, "does not exist"),
        (["bad.toml", "-o", "r.h5"], 1, "not valid TOML"),
        (["SPEC", "-o", "r.h5", "--fidelity", "magic"], 2, "'magic' is not one of"),
        (["SPEC", "-o", "r.h5", "-j", "0"], 2, "0 is not in the range x>=1"),
        (["SPEC", "-o", "r.h5", "--limit", "2", "--sample", "3"], 2, "--limit and --sample exclude each other"),
        (["SPEC", "-o", "foreign.h5"], 1, "not a cupflow results file"),
        (["SPEC", "-o", "text.h5"], 1, "not an HDF5 file"),
        (["SPEC"], 2, "Missing option '-o'"),
    ],
)
def test_cli_sweep_bad_input(tmp_path, spec, fake, monkeypatch, args, code, words):
    import h5py

    fake("fake_solve")
    monkeypatch.chdir(tmp_path)
    Path("bad.toml").write_text("[study\nname = 1")
    with h5py.File("foreign.h5", "w") as f:
        f["x"] = [1, 2]
    Path("text.h5").write_text("hello")
    r = CliRunner().invoke(main, ["sweep", *[str(spec) if a == "SPEC" else a for a in args], "--no-progress"])
    assert r.exit_code == code, r.output
    assert words in r.output
    assert "Traceback" not in r.output


# kill -9 and resume -----------------------------------------------------------------------------


def _journal_lines(path: Path) -> int:
    jp = journal_path(path)
    return jp.read_bytes().count(b"\n") if jp.exists() else 0


def test_kill_dash_9_mid_sweep_leaves_a_readable_file_and_a_rerun_completes(tmp_path, spec):
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "r.h5"
    env = {
        **os.environ,
        FAKE_SOLVER_ENV: "test_sweep:slow_solve",
        "CUPFLOW_FAKE_DELAY": "0.3",
        "PYTHONPATH": os.pathsep.join([str(HERE), str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [sys.executable, "-m", "cupflow", "sweep", str(spec), "-o", str(out), "-j", "2", "--no-progress"]
    proc = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    children = []
    try:
        deadline = time.monotonic() + 60
        while _journal_lines(out) < 8 and time.monotonic() < deadline and proc.poll() is None:
            with_children = psutil.Process(proc.pid).children(recursive=True)
            children = with_children or children
            time.sleep(0.02)
        assert proc.poll() is None, "the sweep ended before it could be killed"
        children = psutil.Process(proc.pid).children(recursive=True) or children
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        for c in children:  # the orphaned workers of the killed sweep
            try:
                c.kill()
            except psutil.Error:
                pass
        if proc.poll() is None:
            proc.kill()
    k = _journal_lines(out)
    assert 8 <= k < 32
    df = read_results(out)  # from the HDF5 file, or its journal if the kill cut an append short
    assert len(df) == k and df["case_id"].is_unique and (df["status"] == "ok").all()

    rerun = subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{32 - k} done, 0 failed, {k} skipped" in rerun.stdout, rerun.stdout
    df = read_results(out, superseded=True)
    assert len(df) == 32 and df["case_id"].is_unique  # complete, and no case stored twice
    assert (df["status"] == "ok").all()


# A real sweep ---------------------------------------------------------------------------------------


@pytest.mark.skipif(shutil.which("FreeFem++") is None, reason="FreeFEM is not installed")
def test_real_sweep_of_two_designs_on_a_coarse_mesh(tmp_path):
    pytest.importorskip("cupflow.solve")
    spec = tmp_path / "two.toml"
    spec.write_text("""
[study]
name = "two"
loads_kPa = [2.0, 16.0]
fidelity = "linear"
[parameters]
R = 2.5
W = 1.3
H1 = [1.0, 4.0]
H2 = [1.0, 4.0]
H3 = 1.0
H4 = 1.0
[constraints]
height_sum = 7.0
""")  # design1 (H1 1, H2 4) and design2 (H1 4, H2 1)
    out = tmp_path / "two.h5"
    r = CliRunner().invoke(
        main, ["sweep", str(spec), "-o", str(out), "-j", "2", "--mesh-size", "2.0", "--timeout", "300", "--no-progress"]
    )
    assert r.exit_code == 0, r.output
    df = read_results(out)
    assert len(df) == 4 and (df["status"] == "ok").all(), df[["design", "reason"]]
    # each stored case obeys Boyle's law and F = -dP A (MODEL.md section 1)
    for _, row in df.iterrows():
        assert row["dP_kPa"] == pytest.approx(101.325 * (row["V0_mm3"] / (row["V0_mm3"] + row["dV_mm3"]) - 1), rel=1e-6)
        assert row["F_N"] == pytest.approx(-row["dP_kPa"] * 490.87e-3, rel=1e-6)
        assert row["V0_mm3"] == pytest.approx(490.87 * 1.0)
        assert row["mesh_nodes"] > 100 and row["freefem_version"]
    # linear model: F grows in proportion to p_in, for both designs
    for _, g in df.groupby("H1"):
        g = g.set_index("p_in_kPa")["F_N"]
        assert g[16.0] / g[2.0] == pytest.approx(8.0, rel=0.02)
    # the thin-roofed, tall-channel design1 pulls (F > 0) harder than design2
    f16 = df[df["p_in_kPa"] == 16.0].set_index("H1")["F_N"]
    assert f16[1.0] > 0 and f16[1.0] > f16[4.0]
