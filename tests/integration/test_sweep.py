"""Sweeps: plans, sampling, two-stage studies, the dispatch loop (crashes, hangs, garbage), resume, Dask, the CLI.

The orchestration tests pass the fake solvers defined below to the sweep
(``solver=``, or ``obj={"solver": ...}`` to the CLI); the workers import them
from this module.  One test runs real FreeFEM solves on a coarse mesh.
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
from dataclasses import replace
from pathlib import Path

import pytest
from click.testing import CliRunner

from cupflow import Fidelity, LoadResult, SolveReport, Substrate, load_study, preset
from cupflow.cli import main
from cupflow.errors import CupflowError, SolveError, SpecError
from cupflow.model.fidelity import SCREENING
from cupflow.model.result import attachment_force, boyle_dP
from cupflow.store.journal import journal_path
from cupflow.store.results import read_results, write_records
from cupflow.study import jobs as jobs_mod
from cupflow.study.dispatch import run_sweep
from cupflow.study.executors import DaskRunner
from cupflow.study.jobs import Job, JobOutcome, job_records
from cupflow.study.plan import make_plan, stratified_sample
from cupflow.study.stages import make_screening_plan, refine_plan, run_stages

HERE = Path(__file__).parent
ROOT = HERE.parents[1]
PAPER = ROOT / "workflows" / "paper.toml"

SPEC = """
[study]
name = "small"
loads_kPa = [2.0, 16.0]
fidelity = "linear"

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
    fidelity = fidelity or Fidelity(name="linear")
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


def slow_refine_solve(design, loads, fidelity=None, **kw):
    """fake_solve, slowed down at the hyperelastic fidelity only (stage 2 of a two-stage sweep)."""
    if fidelity is not None and fidelity.name == "hyperelastic":
        time.sleep(float(os.environ.get("CUPFLOW_FAKE_DELAY", "0.5")))
    return fake_solve(design, loads, fidelity=fidelity, **kw)


def missing_solve(design, loads, **kw):
    raise SolveError("this fake solver solves nothing")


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
    # the hyperelastic production mesh is anisotropic on the rigid substrate, isotropic on the soft one
    rigid_h = make_plan(study, path, fidelity="hyperelastic", limit=1)
    soft_h = make_plan(study, path, fidelity="hyperelastic", substrate="soft", limit=1)
    assert rigid_h.fidelity.edge_mesh == "aniso" and rigid_h.jobs[0].fidelity.edge_mesh == "aniso"
    assert soft_h.fidelity.edge_mesh == "iso" and soft_h.jobs[0].fidelity.edge_mesh == "iso"
    # the parent's guard covers both FreeFEM runs of a rim fallback
    from cupflow.study.jobs import GUARD_FACTOR, GUARD_GRACE_S, guard_seconds

    timed = replace(rigid_h.jobs[0], timeout=100.0)
    assert guard_seconds(timed) == 200.0 * GUARD_FACTOR + GUARD_GRACE_S
    assert guard_seconds(replace(soft_h.jobs[0], timeout=100.0)) == 100.0 * GUARD_FACTOR + GUARD_GRACE_S


def _job(loads=(2.0, 16.0)):
    return Job(preset("design1"), loads, Substrate(), Fidelity(name="linear"), None)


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


# Two-stage plans ---------------------------------------------------------------------------------


def gain_solve(design, loads, fidelity=None, **kwargs):
    """fake_solve, with a large-deformation gain at the hyperelastic fidelity that grows with R
    (dV times 1 + 3 (R - 1)): it reorders the designs the linear fidelity ranks by R - H1, as the
    real gain (growing with W) reorders the reference study's."""
    out = fake_solve(design, loads, fidelity=fidelity)
    if fidelity is None or fidelity.name != "hyperelastic":
        return out
    gain = 1.0 + 3.0 * (design.R - 1.0)

    def scaled(r):
        dP = boyle_dP(r.dV_mm3 * gain, design.V0)
        return replace(r, dV_mm3=r.dV_mm3 * gain, dP_kPa=dP, F_N=attachment_force(dP, design.A))

    return replace(out, results=[scaled(r) for r in out.results])


def balloon_solve(design, loads, fidelity=None, **kwargs):
    """A fake walk to ballooning: F = a p / (1 - p / p_lim) with a = 0.01 (1 + R) N/kPa and
    p_lim = 8 + 2 H1 kPa; the first load past p_lim fails at the limit point, the others are not
    reached.  p_crit (k = 2) is p_lim (1 - 1 / sqrt 2) in closed form."""
    a, p_lim = 0.01 * (1.0 + design.R), 8.0 + 2.0 * design.H1
    res, stopped = [], False
    for p in loads:
        if p >= p_lim or stopped:
            code = "not_reached" if stopped else "limit_point"
            extras = {"reason_code": code, **({} if stopped else {"last_converged_p_in_kPa": p_lim - 0.01})}
            res.append(LoadResult(p, "failed", V0_mm3=design.V0, reason=code, extras=extras))
            stopped = True
            continue
        F = a * p / (1.0 - p / p_lim)
        dP = -F / design.A * 1000.0
        res.append(LoadResult(p, "ok", dV_mm3=0.1 * p, dP_kPa=dP, F_N=attachment_force(dP, design.A), V0_mm3=design.V0))
    return SolveReport(res, mesh={"h": 2.0, "unknowns": 40}, timings={"mesh_s": 0.01, "total_s": 0.02})


def _expected_ranking(study):
    """fake_solve's F at any load orders the designs by R - H1 (distinct here), best first."""
    return sorted(study.designs, key=lambda d: d.H1 - d.R)


def _store_in_process(path, plan):
    """Store a plan's jobs solved by fake_solve in this process (no pool)."""
    for job in plan.jobs:
        write_records(path, job_records(job, JobOutcome(fake_solve(job.design, job.loads, fidelity=job.fidelity))))


def test_screening_fidelity_and_its_overrides(tmp_path, ranked_spec):
    study, path = load_study(ranked_spec), tmp_path / "r.h5"
    assert make_screening_plan(study, path, refine_top=3).fidelity == SCREENING
    plan = make_screening_plan(study, path, refine_top=3, mesh_size=1.5)
    assert plan.fidelity == Fidelity(name=SCREENING.name, mesh_size=1.5)
    assert make_screening_plan(study, path, refine_top=3, fidelity="linear").fidelity == Fidelity(name="linear")
    assert make_screening_plan(study, path, refine_top=3, limit=4).n_cases == 8


def test_refine_plan_picks_the_top_k_and_one_design_per_rank_stratum(tmp_path, ranked_spec):
    study, path = load_study(ranked_spec), tmp_path / "r.h5"
    screening = make_screening_plan(study, path, refine_top=3, agreement_sample=3)
    # before stage 1 is stored the choice cannot be made: a provisional plan, for counting
    plan, choice = refine_plan(screening, path, 3, 3)
    assert choice.provisional and len(plan.designs) == 6 and plan.pending_cases == 12
    assert "12 design(s) still to solve at 16 kPa" in choice.notes[0]
    _store_in_process(path, screening)
    ranking = _expected_ranking(study)
    plan, choice = refine_plan(screening, path, 3, 3, seed=0)
    assert not choice.provisional and choice.ranked == ranking and choice.load_kPa == 16.0
    assert choice.top == ranking[:3]
    # the sample: one design from each third of the ranking below the top 3 (ranks 4-6, 7-9, 10-12)
    assert len(choice.sample) == 3
    for stratum, d in zip((ranking[3:6], ranking[6:9], ranking[9:12]), choice.sample, strict=True):
        assert d in stratum
    assert [choice.rank_of(d) for d in choice.sample] == sorted(choice.rank_of(d) for d in choice.sample)
    assert plan.designs == choice.top + choice.sample and plan.fidelity == Fidelity(name="hyperelastic")
    assert plan.pending_cases == 12 and plan.skipped == 0 and choice.notes == []
    # deterministic by the seed, and the seed matters
    assert refine_plan(screening, path, 3, 3, seed=0)[1].sample == choice.sample
    assert len({tuple(refine_plan(screening, path, 3, 3, seed=s)[1].sample) for s in range(8)}) > 1
    # no sample by default; K and N clamped with a note
    plan, choice = refine_plan(screening, path, 5)
    assert plan.designs == ranking[:5] and choice.sample == []
    plan, choice = refine_plan(screening, path, 10, 5)
    assert choice.top == ranking[:10] and choice.sample == ranking[10:]
    assert "--agreement-sample 5 is more than the 2 design(s) ranked below the top 10" in choice.notes[0]
    plan, choice = refine_plan(screening, path, 20, 2)
    assert plan.designs == ranking
    assert choice.notes == [
        "--refine-top 20 is more than the 12 ranked design(s): taking all 12",
        "--agreement-sample 2 is more than the 0 design(s) ranked below the top 12: no sample",
    ]


def test_refine_plan_leaves_failed_screening_cases_unranked(tmp_path, ranked_spec):
    study, path = load_study(ranked_spec), tmp_path / "r.h5"
    screening = make_screening_plan(study, path, refine_top=2)
    ranking = _expected_ranking(study)
    best = next(j for j in screening.jobs if j.design == ranking[0])
    recs = job_records(best, JobOutcome(None, "SolveError: boom"))
    write_records(path, recs)
    _store_in_process(path, make_screening_plan(study, path, refine_top=2))  # the other 11
    plan, choice = refine_plan(screening, path, 2)
    assert choice.ranked == ranking[1:] and choice.unranked == 1 and plan.designs == ranking[1:3]
    assert "1 design(s) have no ok result at 16 kPa in the stage before (failed)" in choice.notes[0]


@pytest.mark.parametrize(
    ("kw", "words"),
    [
        ({"refine_top": 0}, "--refine-top 0: give the number of designs to refine, at least 1"),
        ({"refine_top": 2, "agreement_sample": -1}, "--agreement-sample -1: give a number of designs, 0 or more"),
        (
            {"refine_top": 2, "fidelity": "hyperelastic"},
            "--refine-top 2 cannot go with --fidelity hyperelastic",
        ),
    ],
)
def test_two_stage_refuses_bad_values(tmp_path, ranked_spec, kw, words):
    with pytest.raises(SpecError, match=words):
        make_screening_plan(load_study(ranked_spec), tmp_path / "r.h5", **kw)
    if "fidelity" not in kw:
        screening = make_screening_plan(load_study(ranked_spec), tmp_path / "r.h5", refine_top=1)
        with pytest.raises(SpecError, match=words):
            refine_plan(screening, tmp_path / "r.h5", kw["refine_top"], kw.get("agreement_sample", 0))


# The dispatch loop ----------------------------------------------------------------------------


def test_crash_hang_garbage_and_errors_are_recorded_and_the_sweep_goes_on(tmp_path, fake, monkeypatch):
    solver = fake("bad_solve")
    monkeypatch.setattr(jobs_mod, "GUARD_GRACE_S", 1.5)
    spec = tmp_path / "bad.toml"
    spec.write_text(SPEC.replace("W = [1.0, 1.3]", "W = 1.3"))  # 8 designs, the last 4 misbehave
    path = tmp_path / "r.h5"
    study = load_study(spec)
    summary = run_sweep(make_plan(study, path, timeout=0.5), path, workers=2, progress=False, solver=solver)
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
    solver = fake("fake_solve")
    plan = make_plan(study, path, retry_failed=True)
    assert plan.pending_cases == 7
    summary = run_sweep(plan, path, workers=2, progress=False, solver=solver)
    assert (summary.done, summary.failed, summary.skipped) == (7, 0, 9)
    df = read_results(path)
    assert len(df) == 16 and (df["status"] == "ok").all()
    assert len(read_results(path, superseded=True)) == 23


def test_two_stage_stores_both_fidelities_and_resumes_without_solving_again(tmp_path, ranked_spec, fake):
    solver = fake("fake_solve")
    study, path = load_study(ranked_spec), tmp_path / "r.h5"
    ranking = _expected_ranking(study)
    # as if killed after stage 1 and one job of stage 2
    screening = make_screening_plan(study, path, refine_top=3, agreement_sample=2, seed=4)
    assert run_sweep(screening, path, workers=2, progress=False, solver=solver).done == 24
    second, choice = refine_plan(screening, path, 3, 2, seed=4)
    _store_in_process(path, replace(second, jobs=second.jobs[:1]))
    steps = []
    summary = run_stages(
        study,
        path,
        refine_top=3,
        agreement_sample=2,
        seed=4,
        workers=2,
        progress=False,
        on_stage=lambda step, value: steps.append(step),
        solver=solver,
    )
    assert steps == ["screening", "selection", "refinement"]
    assert (summary.screening.done, summary.screening.skipped) == (0, 24)
    assert summary.refinement.designs == choice.designs and summary.refinement.top == ranking[:3]
    assert (summary.refined.done, summary.refined.failed, summary.refined.skipped) == (8, 0, 2)
    assert summary.refined.best["design"] == ranking[0].label()
    # both fidelities side by side in one file, told apart by the fidelity column
    df = read_results(path)
    assert len(df) == 34 and df["case_id"].is_unique and (df["status"] == "ok").all()
    lin, hyp = df[df["fidelity"] == "linear"], df[df["fidelity"] == "hyperelastic"]
    assert len(lin) == 24 and (lin["mesh_size"] == SCREENING.mesh_size).all()
    assert len(hyp) == 10 and (hyp["mesh_size"] == Fidelity(name="hyperelastic").mesh_size).all()
    assert set(hyp["design"]) == {d.label() for d in choice.designs}
    # again: nothing to do
    again = run_stages(study, path, refine_top=3, agreement_sample=2, seed=4, workers=2, progress=False, solver=solver)
    assert (again.screening.done, again.refined.done, again.refined.skipped) == (0, 0, 10)
    assert len(read_results(path, superseded=True)) == 34
    json.dumps(again.to_json())
    # the agreement of the two stages (fake_solve ignores the fidelity: the same order); the 5 pairs
    # are fewer than 10, so K_needed is the worst screening rank among them (the bottom stratum's)
    from cupflow.analysis.agreement import agreement

    a = agreement(df)
    assert a.n_pairs == 5 and a.n_screened == 12 and a.spearman_rho == pytest.approx(1.0)
    assert a.k_needed == max(choice.rank_of(d) for d in choice.designs) >= 9


def test_a_shortlist_chooses_the_last_stage_by_its_own_ranking(tmp_path, ranked_spec, fake):
    """Three stages: the screening's best 5, then the best 3 of those by the shortlist's F.  With
    a gain the screening misses, the last stage holds a design of screening rank 5 (R 1.25, H1 2)
    and not the screening's second (R 1, H1 1), which a two-stage study would refine."""
    solver = fake("gain_solve")
    out = tmp_path / "r.h5"
    base = ["sweep", str(ranked_spec), "-o", str(out), "-j", "2", "--no-progress", "--refine-top", "3"]
    r = CliRunner().invoke(main, [*base, "--shortlist", "5", "--dry-run", "--no-calibrate"], obj={"solver": solver})
    assert r.exit_code == 0, r.output
    assert "stage 2 (shortlist, hyperelastic, mesh size 2 mm): 5 designs" in r.output
    assert "stage 3 (refinement, hyperelastic" in r.output and "estimate, every stage:" in r.output
    r = CliRunner().invoke(main, [*base, "--shortlist", "5", "--json"], obj={"solver": solver})
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert [row["screening_rank"] for row in doc["shortlist"]["selection"]["top"]] == [1, 2, 3, 4, 5]
    assert doc["shortlist"]["done"] == 10 and doc["refinement"]["done"] == 6
    df = read_results(out)
    final = df[(df["fidelity"] == "hyperelastic") & (df["edge_mesh"] == "aniso")]
    chosen = {(d.R, d.H1) for d in final[["R", "H1"]].itertuples()}
    assert chosen == {(1.25, 1.0), (1.25, 1.5), (1.25, 2.0)}
    # the shortlist's M must exceed K, and needs --refine-top
    r = CliRunner().invoke(main, [*base, "--shortlist", "3"], obj={"solver": solver})
    assert r.exit_code != 0 and "--shortlist 3 must be more than --refine-top 3" in r.output
    r = CliRunner().invoke(main, ["sweep", str(ranked_spec), "-o", str(out), "--shortlist", "5"])
    assert r.exit_code == 2 and "--shortlist needs --refine-top" in r.output


def test_an_envelope_sweep_stores_each_walk_and_ranks_by_the_force_below_p_crit(tmp_path, ranked_spec, fake):
    """--scenario envelope: each design's walk in one job, its p_crit and limit point on every
    row, the loads past the limit point beyond_limit (not failed: exit 0), resumable; rank
    --margin orders the designs by F at 0.8 p_crit, here a p_lim (0.8 c / (1 - 0.8 c)) with
    c = 1 - 1/sqrt 2 in closed form; a plain rank of that file says where the envelopes are."""
    solver = fake("balloon_solve")
    out = tmp_path / "env.h5"
    args = ["sweep", str(ranked_spec), "-o", str(out), "-j", "2", "--no-progress", "--scenario", "envelope"]
    args += ["--mesh-size", "2", "--max-load", "20", "--step", "0.05"]
    r = CliRunner().invoke(main, args, obj={"solver": solver})
    assert r.exit_code == 0, r.output
    df = read_results(out)
    assert (df["scenario"] == "envelope").all() and len(df) == 12 * 400
    assert set(df["status"]) == {"ok", "beyond_limit"} and (df["fidelity"] == "hyperelastic").all()
    c = 1 - 1 / math.sqrt(2)
    for (_R, H1), walk in df.groupby(["R", "H1"]):
        p_lim = 8 + 2 * H1
        assert walk["p_crit_kPa"].nunique() == 1 and walk["p_crit_kPa"].iloc[0] == pytest.approx(p_lim * c, abs=0.1)
        assert walk["limit_kPa"].iloc[0] == pytest.approx(p_lim - 0.01)
        assert (walk.loc[walk["status"] == "beyond_limit", "p_in_kPa"] >= p_lim).all()
    again = CliRunner().invoke(main, [*args, "--json"], obj={"solver": solver})
    assert again.exit_code == 0 and json.loads(again.stdout)["skipped"] == 12 * 400
    r = CliRunner().invoke(main, ["rank", str(out), "--margin", "0.8", "--json", "--top", "12"])
    assert r.exit_code == 0, r.output
    rows = json.loads(r.stdout)
    score = {(d.R, d.H1): 0.01 * (1 + d.R) * (8 + 2 * d.H1) for d in load_study(ranked_spec).designs}
    assert [(row["R"], row["H1"]) for row in rows] == sorted(score, key=lambda k: -score[k])
    for row in rows:
        p_lim = 8 + 2 * row["H1"]
        assert row["F_N"] == pytest.approx(0.01 * (1 + row["R"]) * p_lim * 0.8 * c / (1 - 0.8 * c), rel=0.02)
    walks = tmp_path / "walks.csv"
    r = CliRunner().invoke(main, ["export", str(out), "--scenario", "envelope", "-o", str(walks)])
    assert r.exit_code == 0 and "4800 cases" in r.output, r.output
    import pandas as pd

    table = pd.read_csv(walks)
    assert (table["scenario"] == "envelope").all() and table["p_crit_kPa"].notna().all()
    fig = tmp_path / "envelopes.png"
    r = CliRunner().invoke(main, ["plot", "envelopes", str(out), "-o", str(fig), "--top", "3"])
    assert r.exit_code == 0 and fig.stat().st_size > 10_000, r.output
    r = CliRunner().invoke(main, ["rank", str(out)])
    assert r.exit_code == 1 and "no attachment cases" in r.output and "--margin" in r.output
    r = CliRunner().invoke(main, ["rank", str(out), "--margin", "1.5"])
    assert r.exit_code == 1 and "--margin 1.5" in r.output
    r = CliRunner().invoke(main, [*args[:6], "--scenario", "envelope", "--fidelity", "linear"], obj={"solver": solver})
    assert r.exit_code == 1 and "needs the hyperelastic fidelity" in r.output
    r = CliRunner().invoke(main, [*args[:9], "--mesh-size", "2", "--step", "0"], obj={"solver": solver})
    assert r.exit_code == 1 and "--step 0" in r.output  # not the default step in its place
    r = CliRunner().invoke(main, [*args[:6], "--max-load", "20"], obj={"solver": solver})
    assert r.exit_code == 1 and "--max-load 20 sets an envelope's walk" in r.output


def test_two_stage_on_dask(tmp_path, ranked_spec, fake):
    pytest.importorskip("distributed")
    solver = fake("fake_solve")
    path = tmp_path / "r.h5"
    study = load_study(ranked_spec)
    summary = run_stages(
        study, path, refine_top=2, limit=6, workers=2, executor="dask", processes=False, progress=False, solver=solver
    )
    assert (summary.screening.done, summary.refined.done) == (12, 4)
    assert summary.refinement.top == _expected_ranking(replace(study, designs=study.designs[:6]))[:2]


def test_dask_local_cluster(tmp_path, spec, fake):
    pytest.importorskip("distributed")
    solver = fake("fake_solve")
    path = tmp_path / "r.h5"
    plan = make_plan(load_study(spec), path, limit=6)
    summary = run_sweep(plan, path, workers=2, executor="dask", processes=False, progress=False, solver=solver)
    assert (summary.done, summary.failed) == (12, 0)
    df = read_results(path)
    assert len(df) == 12 and (df["status"] == "ok").all()
    # same files, same ids as the process pool: resuming with it has nothing to do
    assert make_plan(load_study(spec), path, limit=6).jobs == []


def test_dask_scheduler_address(tmp_path, spec, fake):
    distributed = pytest.importorskip("distributed")
    solver = fake("fake_solve")
    path = tmp_path / "r.h5"
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, protocol="tcp", dashboard_address=None
    ) as cluster:
        plan = make_plan(load_study(spec), path, limit=3)
        summary = run_sweep(plan, path, scheduler=cluster.scheduler_address, progress=False, solver=solver)
    assert (summary.done, summary.failed) == (6, 0)


def test_dask_missing_is_a_clear_error(monkeypatch, tmp_path, spec):
    import builtins

    real_import = builtins.__import__

    def no_dask(name, *args, **kwargs):
        if name == "dask" or name.startswith(("dask.", "distributed")):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    with pytest.raises(CupflowError, match=r"pip install 'cupflow\[dask\]'"):
        DaskRunner(1)


# The command line -------------------------------------------------------------------------------


def test_cli_sweep_dry_run_then_sweep_then_resume(tmp_path, spec, fake):
    solver = fake("fake_solve")
    out = tmp_path / "r.h5"
    runner = CliRunner()
    r = runner.invoke(main, ["sweep", str(spec), "-o", str(out), "--dry-run", "-j", "2"], obj={"solver": solver})
    assert r.exit_code == 0, r.output
    assert "16 designs x 2 loads" in r.output and "= 32 cases" in r.output and "calibration" in r.output
    assert not out.exists()
    r = runner.invoke(main, ["sweep", str(spec), "-o", str(out), "-j", "2", "--limit", "5"], obj={"solver": solver})
    assert r.exit_code == 0, r.output
    assert "10 done, 0 failed, 0 skipped" in r.stdout and "best at 16 kPa" in r.stdout
    assert "10/10" in r.stderr and "case" in r.stderr  # the progress bar
    r = runner.invoke(main, ["sweep", str(spec), "-o", str(out), "--dry-run", "--json"], obj={"solver": solver})
    plan = json.loads(r.stdout)
    assert plan["skipped"] == 10 and plan["pending_cases"] == 22 and plan["estimate_source"] == "earlier results"
    r = runner.invoke(main, ["sweep", str(spec), "-o", str(out), "-j", "2", "--json"], obj={"solver": solver})
    summary = json.loads(r.stdout)
    assert (summary["done"], summary["skipped"]) == (22, 10)
    assert len(read_results(out)) == 32


def test_cli_sweep_dry_run_without_a_solver_uses_the_measured_figures(tmp_path, spec, fake):
    solver = fake("missing_solve")
    r = CliRunner().invoke(
        main, ["sweep", str(spec), "-o", str(tmp_path / "r.h5"), "--dry-run"], obj={"solver": solver}
    )
    assert r.exit_code == 0, r.output
    assert "measured figures" in r.output and "calibration solve failed" in r.output
    assert "measured at 1.19 / 0.595 / 0.297 mm" in r.output  # the spec's linear production mesh


def test_cli_sweep_with_dask_executor(tmp_path, spec, fake):
    pytest.importorskip("distributed")
    solver = fake("fake_solve")
    out = tmp_path / "r.h5"
    r = CliRunner().invoke(
        main,
        ["sweep", str(spec), "-o", str(out), "-j", "2", "--executor", "dask", "--limit", "2", "--no-progress"],
        obj={"solver": solver},
    )
    assert r.exit_code == 0, r.output
    assert "4 done, 0 failed" in r.output


def test_cli_two_stage_sweep_dry_run_run_and_resume(tmp_path, ranked_spec, fake):
    solver = fake("fake_solve")
    out = tmp_path / "r.h5"
    base = ["sweep", str(ranked_spec), "-o", str(out), "-j", "2", "--no-progress", "--refine-top", "3"]
    runner = CliRunner()
    r = runner.invoke(main, [*base, "--agreement-sample", "3", "--dry-run", "--no-calibrate"], obj={"solver": solver})
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    from cupflow.cli.sweep import _fid_text

    head = f"stage 1 (screening, {_fid_text(SCREENING)}): 12 designs = 24 cases"
    assert lines[1].startswith(head), lines[1]
    assert "chosen once it is stored" in r.output and "stage 2 (refinement, hyperelastic" in r.output
    assert not out.exists()
    r = runner.invoke(main, [*base, "--agreement-sample", "3"], obj={"solver": solver})
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert lines[0].startswith(f"stage 1 (screening, {_fid_text(SCREENING)}): 24 done, 0 failed")
    assert lines[1].startswith("  best at 16 kPa: R1.25_W1_H1-2-1-1")
    assert lines[2].startswith("stage 2 choice: the top 3 of 12 ranked by F at 16 kPa + 3 rank-stratified")
    stage2 = f"stage 2 (refinement, {_fid_text(Fidelity(name='hyperelastic'))})"
    assert lines[3].startswith(f"{stage2}: 12 done, 0 failed, 0 skipped"), lines[3]
    r = runner.invoke(main, [*base, "--agreement-sample", "3", "--json"], obj={"solver": solver})
    doc = json.loads(r.stdout)
    assert (doc["screening"]["skipped"], doc["refinement"]["skipped"], doc["refinement"]["done"]) == (24, 12, 0)
    assert doc["screening"]["fidelity"]["mesh_size"] == SCREENING.mesh_size
    assert [row["screening_rank"] for row in doc["selection"]["top"]] == [1, 2, 3]
    # K beyond the designs: clamped, and said
    r = runner.invoke(main, [*base[:-1], "20"], obj={"solver": solver})
    assert r.exit_code == 0, r.output
    assert "note: --refine-top 20 is more than the 12 ranked design(s): taking all 12" in r.stdout
    assert f"{stage2}: 12 done, 0 failed, 12 skipped" in r.stdout
    df = read_results(out)
    assert (df["fidelity"].value_counts() == 24).all()


@pytest.mark.parametrize(
    ("args", "code", "words"),
    [
        (["nowhere.toml", "-o", "r.h5"], 1, "does not exist"),
        (["bad.toml", "-o", "r.h5"], 1, "not valid TOML"),
        (["SPEC", "-o", "r.h5", "--fidelity", "magic"], 2, "'magic' is not one of"),
        (["SPEC", "-o", "r.h5", "-j", "0"], 2, "0 is not in the range x>=1"),
        (["SPEC", "-o", "r.h5", "--limit", "2", "--sample", "3"], 2, "--limit and --sample exclude each other"),
        (["SPEC", "-o", "foreign.h5"], 2, "not a cupflow results file"),
        (["SPEC", "-o", "text.h5"], 2, "not a cupflow results file"),
        (["SPEC"], 2, "Missing option '-o'"),
        (["SPEC", "-o", "r.h5", "--refine-top", "0"], 2, "'--refine-top': 0 is not in the range x>=1"),
        (["SPEC", "-o", "r.h5", "--refine-top", "2", "--agreement-sample", "-1"], 2, "-1 is not in the range x>=0"),
        (["SPEC", "-o", "r.h5", "--agreement-sample", "2"], 2, "--agreement-sample needs --refine-top"),
        (
            ["SPEC", "-o", "r.h5", "--refine-top", "2", "--fidelity", "hyperelastic"],
            1,
            "--refine-top 2 cannot go with --fidelity hyperelastic",
        ),
    ],
)
def test_cli_sweep_bad_input(tmp_path, spec, fake, monkeypatch, args, code, words):
    import h5py

    solver = fake("fake_solve")
    monkeypatch.chdir(tmp_path)
    Path("bad.toml").write_text("[study\nname = 1")
    with h5py.File("foreign.h5", "w") as f:
        f["x"] = [1, 2]
    Path("text.h5").write_text("hello")
    r = CliRunner().invoke(
        main, ["sweep", *[str(spec) if a == "SPEC" else a for a in args], "--no-progress"], obj={"solver": solver}
    )
    assert r.exit_code == code, r.output
    assert words in r.output
    assert "Traceback" not in r.output


# kill -9 and resume -----------------------------------------------------------------------------


#: ``cupflow sweep ...`` in a subprocess, with one of this module's fake solvers passed in.
DRIVER = (
    "import sys; from test_sweep import {} as solver; from cupflow.cli import main; "
    "main(sys.argv[1:], prog_name='cupflow', obj={{'solver': solver}})"
)


def _journal_lines(path: Path) -> int:
    jp = journal_path(path)
    return jp.read_bytes().count(b"\n") if jp.exists() else 0


def test_kill_dash_9_mid_sweep_leaves_a_readable_file_and_a_rerun_completes(tmp_path, spec):
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "r.h5"
    env = {
        **os.environ,
        "CUPFLOW_FAKE_DELAY": "0.3",
        "PYTHONPATH": os.pathsep.join([str(HERE), str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [sys.executable, "-c", DRIVER.format("slow_solve"), "sweep", str(spec), "-o", str(out), "-j", "2"]
    cmd += ["--no-progress"]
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


def test_kill_dash_9_in_stage_2_keeps_stage_1_and_a_rerun_completes(tmp_path, ranked_spec):
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "r.h5"
    env = {
        **os.environ,
        "CUPFLOW_FAKE_DELAY": "0.5",
        "PYTHONPATH": os.pathsep.join([str(HERE), str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [sys.executable, "-c", DRIVER.format("slow_refine_solve"), "sweep", str(ranked_spec), "-o", str(out)]
    cmd += ["-j", "2", "--no-progress"]
    cmd += ["--refine-top", "4", "--agreement-sample", "4"]
    proc = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    children = []
    try:
        deadline = time.monotonic() + 60
        while _journal_lines(out) < 24 + 2 and time.monotonic() < deadline and proc.poll() is None:
            children = psutil.Process(proc.pid).children(recursive=True) or children
            time.sleep(0.02)
        assert proc.poll() is None, "the sweep ended before it could be killed"
        children = psutil.Process(proc.pid).children(recursive=True) or children
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        for c in children:
            try:
                c.kill()
            except psutil.Error:
                pass
        if proc.poll() is None:
            proc.kill()
    df = read_results(out)
    lin, hyp = df[df["fidelity"] == "linear"], df[df["fidelity"] == "hyperelastic"]
    assert len(lin) == 24 and (lin["status"] == "ok").all()  # stage 1 whole
    k = len(hyp)
    assert 2 <= k < 16
    rerun = subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    from cupflow.cli.sweep import _fid_text

    head = f"stage 1 (screening, {_fid_text(SCREENING)}): 0 done, 0 failed, 24 skipped"
    assert head in rerun.stdout, rerun.stdout
    assert f"): {16 - k} done, 0 failed, {k} skipped" in rerun.stdout, rerun.stdout
    df = read_results(out, superseded=True)
    assert len(df) == 40 and df["case_id"].is_unique and (df["status"] == "ok").all()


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
    # each stored case obeys Boyle's law and F = -dP A (docs/model.md section 1)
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


def test_refinement_fidelity_sizes() -> None:
    from cupflow.study.stages import refinement_fidelity

    assert refinement_fidelity() == Fidelity(name="hyperelastic")
    f = refinement_fidelity((2.0, 1.0, 0.5))
    assert (f.name, f.mesh_size, f.channel_size, f.edge_size) == ("hyperelastic", 2.0, 1.0, 0.5)
    assert refinement_fidelity((1.5,)).channel_size in (None, 1.5)
    with pytest.raises(SpecError):
        refinement_fidelity((2.0, 1.0, 0.5, 0.25))


def test_cli_refine_sizes_refuses_bad_values(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from cupflow.cli import main

    spec = ROOT / "workflows" / "paper.toml"
    r = CliRunner().invoke(main, ["sweep", str(spec), "-o", str(tmp_path / "x.h5"), "--refine-sizes", "2:1"])
    assert r.exit_code != 0 and "--refine-top" in r.output
    r = CliRunner().invoke(
        main, ["sweep", str(spec), "-o", str(tmp_path / "x.h5"), "--refine-top", "3", "--refine-sizes", "2:-1"]
    )
    assert r.exit_code != 0 and "2:-1" in r.output


def test_cli_sweep_of_a_spec_without_a_fidelity_is_the_designers_study(tmp_path, ranked_spec, fake):
    """No --fidelity, no fidelity in the spec: screen every design, shortlist the best M at the
    hyperelastic fidelity on the uniform 2 mm mesh, then the best K of those at the production
    setting (M = DEFAULT_SHORTLIST and K = DEFAULT_REFINE_TOP, clamped to the 12 designs here)."""
    from cupflow.model.fidelity import SHORTLIST
    from cupflow.study.stages import DEFAULT_REFINE_TOP, DEFAULT_SHORTLIST

    solver = fake("fake_solve")
    out = tmp_path / "r.h5"
    r = CliRunner().invoke(main, ["sweep", str(ranked_spec), "-o", str(out), "-j", "2"], obj={"solver": solver})
    assert r.exit_code == 0, r.output
    df = read_results(out)
    lin, hyp = df[df["fidelity"] == "linear"], df[df["fidelity"] == "hyperelastic"]
    assert len(lin) == 24 and (lin["mesh_size"] == SCREENING.mesh_size).all()
    short, final = hyp[hyp["edge_mesh"] != "aniso"], hyp[hyp["edge_mesh"] == "aniso"]
    assert len(short) == 24 and (short["mesh_size"] == SHORTLIST.mesh_size).all()  # every design, as 12 < M
    assert DEFAULT_REFINE_TOP >= 12 and len(final) == 24  # every design, as 12 <= K
    assert f"--shortlist {DEFAULT_SHORTLIST} is more than the 12" in r.output
    assert "stage 2 (shortlist, hyperelastic, mesh size 2 mm)" in r.output and "stage 3 (refinement" in r.output
    # --fidelity solves every design at that one fidelity
    one = tmp_path / "one.h5"
    r = CliRunner().invoke(
        main, ["sweep", str(ranked_spec), "-o", str(one), "--fidelity", "linear"], obj={"solver": solver}
    )
    assert r.exit_code == 0, r.output
    assert set(read_results(one)["fidelity"]) == {"linear"}


def test_cli_sweep_with_failed_cases_exits_3_after_storing_everything(tmp_path, spec, fake):
    solver = fake("missing_solve")
    out = tmp_path / "r.h5"
    r = CliRunner().invoke(main, ["sweep", str(spec), "-o", str(out), "--limit", "2"], obj={"solver": solver})
    assert r.exit_code == 3, r.output
    assert "4 case(s) failed" in r.stderr and "--retry-failed" in r.stderr
    df = read_results(out)
    assert len(df) == 4 and (df["status"] == "failed").all()


def test_cli_sweep_checks_the_output_before_anything_runs(tmp_path, spec):
    r = CliRunner().invoke(main, ["sweep", str(spec), "-o", str(tmp_path / "no" / "such" / "x.h5"), "--dry-run"])
    assert r.exit_code == 2 and "does not exist" in r.output
    other = tmp_path / "notes.txt"
    other.write_text("mine")
    r = CliRunner().invoke(main, ["sweep", str(spec), "-o", str(other), "--dry-run"])
    assert r.exit_code == 2 and "is not a cupflow results file" in r.output and other.read_text() == "mine"


def test_the_dry_run_estimate_scales_with_fidelity_and_mesh():
    from cupflow.model.fidelity import SCREENING, resolve_fidelity
    from cupflow.study.estimate import case_seconds

    screening, uniform, linear, hyper = (
        case_seconds(f)[0]
        for f in (SCREENING, resolve_fidelity("linear", mesh_size=1.0), resolve_fidelity("linear"), resolve_fidelity())
    )
    assert screening < uniform < linear < hyper
    assert (
        case_seconds(resolve_fidelity("linear", mesh_size=0.5))[0]
        > uniform
        > case_seconds(resolve_fidelity("linear", mesh_size=2.0))[0]
    )
