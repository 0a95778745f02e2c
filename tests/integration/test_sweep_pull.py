"""Pull sweeps (``cupflow sweep --scenario pull-normal|pull-shear``): the jobs, the records, resume,
the ranking by the force resisted and its figure.

The sweeps here run tests/conftest.py's ``ranked_spec`` and pass the fake pull defined below
(``obj={"solver": fake_pull}``); the workers import it from this module (the ``fake`` fixture of
tests/conftest.py).  The real pull is tests/integration/test_pull.py's.
"""

from __future__ import annotations

import json
import math

import pytest
from click.testing import CliRunner

from cupflow import LoadResult, Substrate, load_study, preset
from cupflow.cli import main
from cupflow.errors import SolveError
from cupflow.model.fidelity import resolve_fidelity
from cupflow.model.ids import PullSettings, case_id
from cupflow.model.result import attachment_force, boyle_dP
from cupflow.scenarios.pull import DEFAULT_STEP_MM, Pull, PullPoint
from cupflow.store.results import read_results
from cupflow.study.estimate import PULL_FACTOR
from cupflow.study.jobs import Job, JobOutcome, job_records


def resisted(design, load, direction, mu, press_N=0.0):
    """The fake pull's largest force in N: 0.01 (1 + R - H1 / 3) p, times mu sideways (no two designs tie),
    times 1 + the press in N."""
    force = 0.01 * (1 + design.R - design.H1 / 3) * load * (1 + press_N)
    return force * mu if direction == "shear" else force


def fake_pull(
    design,
    substrate,
    load,
    direction="normal",
    mu=0.5,
    fidelity=None,
    max_mm=5.0,
    step_mm=0.1,
    press_N=0.0,
    workdir=None,
    keep=None,
    templates=None,
    timeout=None,
):
    """Instant, deterministic pulls with :func:`resisted` for the largest force, reached at the
    curve's last point 4 steps in, and detachment half a step later.  H1 3 is not attached;
    H1 3.5 is still attached at the end; R 1.25, H1 1 fails to solve; H1 2.5 at 2 kPa runs out
    of pull steps."""
    if design.R == 1.25 and design.H1 == 1.0:
        raise SolveError("FreeFEM said no")
    dV = 0.02 * load * design.R
    dP = boyle_dP(dV, design.V0)
    attached = LoadResult(load, "ok", dV_mm3=dV, dP_kPa=dP, F_N=attachment_force(dP, design.A), V0_mm3=design.V0)
    common = {"direction": direction, "load_kPa": load, "mu": mu, "substrate": substrate.kind, "attached": attached}
    if design.H1 == 3.0:
        return Pull(**common, curve=[], reason="not_attached", detached_at_mm=None, where=(4.0, 0.5))
    top = resisted(design, load, direction, mu, press_N)
    curve = [
        PullPoint(k * step_mm, top * k / 4, dP * (1 - 0.1 * k), dV, 12.0 - k, 0.5 * k, 0.3, k, 40 - k, 0.0)
        for k in range(5)
    ]
    timings = {"mesh_s": 0.01, "freefem_s": 0.02, "total_s": 0.03}
    mesh = {"h": 3.0, "nodes": 10, "tetrahedra": 20, "triangles": 30, "unknowns": 40}
    if design.H1 == 3.5:
        return Pull(**common, curve=curve, reason="max_displacement", detached_at_mm=None, where=None, timings=timings)
    if design.H1 == 2.5 and load == 2.0:
        return Pull(**common, curve=curve[:2], reason="step_budget", detached_at_mm=None, where=None)
    return Pull(
        **common,
        curve=curve,
        reason="seal_open",
        detached_at_mm=4.5 * step_mm,
        where=(3.0, -1.0),
        timings=timings,
        mesh=mesh,
    )


def garbage_pull(design, substrate, load, direction="normal", mu=0.5, **kw):
    """fake_pull with a non-finite force on every curve."""
    pulled = fake_pull(design, substrate, load, direction, mu, **kw)
    if pulled.curve:
        pulled.curve[-1].force_N = math.nan
    return pulled


def _sweep(spec, out, *extra):
    return ["sweep", str(spec), "-o", str(out), "-j", "2", "--no-progress", "--mesh-size", "3", *extra]


def test_a_pull_sweep_stores_each_pull_and_ranks_the_designs_by_the_force_resisted(tmp_path, ranked_spec, fake):
    """Each design at each load is one job; the ok pulls hold their largest force and where they
    let go, the cup that is not attached and the failed pulls hold no force; the failures exit
    3, a rerun solves nothing; rank orders the designs by the fake's closed-form force, leaving
    out and counting the others; plot pulls draws them."""
    pull = fake("fake_pull")
    out = tmp_path / "pulls.h5"
    args = _sweep(ranked_spec, out, "--scenario", "pull-normal", "--mu", "0.8", "--step", "0.05")
    r = CliRunner().invoke(main, args, obj={"solver": pull})
    assert r.exit_code == 3, r.output
    assert "20 done, 4 failed, 0 skipped" in r.stdout  # R 1.25 H1 1 raises at 2 loads, H1 2.5 runs out at 2 kPa
    designs = {(d.R, d.H1): d for d in load_study(ranked_spec).designs}
    ranked = [d for d in designs.values() if d.H1 != 3.0 and d != designs[1.25, 1.0]]
    best = max(ranked, key=lambda d: resisted(d, 16.0, "normal", 0.8))
    assert f"best at 16 kPa: {best.label()} resisted {resisted(best, 16.0, 'normal', 0.8):.4g} N" in r.stdout
    df = read_results(out)
    assert len(df) == 24 and (df["scenario"] == "pull-normal").all() and (df["loads_in_job"] == 1).all()
    assert (df["mu"] == 0.8).all() and (df["max_pull_mm"] == 5.0).all() and (df["pull_step_mm"] == 0.05).all()
    settings, fid = PullSettings(0.8, 5.0, 0.05), resolve_fidelity("hyperelastic", mesh_size=3.0)
    for row in df.itertuples():
        d = designs[row.R, row.H1]
        assert row.case_id == case_id(d, Substrate(), row.p_in_kPa, fid, "pull-normal", settings)
        if d.H1 == 3.0:
            assert (row.status, row.pull_end, row.gap_x_mm, row.gap_y_mm) == ("not_attached", "not_attached", 4.0, 0.5)
            assert math.isnan(row.max_force_N) and "not attached" in row.reason and row.pull_curve == ""
        elif d == designs[1.25, 1.0]:
            assert row.status == "failed" and "FreeFEM said no" in row.reason and math.isnan(row.max_force_N)
        elif d.H1 == 2.5 and row.p_in_kPa == 2.0:
            assert (
                row.status == "failed" and row.pull_end == "step_budget" and "stopped before detachment" in row.reason
            )
            assert math.isnan(row.max_force_N) and math.isnan(row.detached_at_mm)
        else:
            assert row.status == "ok" and row.reason == ""
            assert row.max_force_N == pytest.approx(resisted(d, row.p_in_kPa, "normal", 0.8), rel=1e-12)
            curve = json.loads(row.pull_curve)
            assert curve["displacement_mm"] == pytest.approx([0, 0.05, 0.1, 0.15, 0.2])
            assert max(curve["force_N"]) == row.max_force_N and curve["sealed"] == [True] * 5
            if d.H1 == 3.5:
                assert row.pull_end == "max_displacement" and math.isnan(row.detached_at_mm)
            else:
                assert row.pull_end == "seal_open" and row.detached_at_mm == pytest.approx(4.5 * 0.05)
                assert (row.gap_x_mm, row.gap_y_mm) == (3.0, -1.0)
    again = CliRunner().invoke(main, [*args, "--json"], obj={"solver": pull})
    assert again.exit_code == 0 and json.loads(again.stdout)["skipped"] == 24  # the failed ones too
    r = CliRunner().invoke(main, ["rank", str(out), "--scenario", "pull-normal", "--json", "--top", "12"])
    assert r.exit_code == 0, r.output
    rows = json.loads(r.stdout)
    assert [(row["R"], row["H1"]) for row in rows] == [
        (d.R, d.H1) for d in sorted(ranked, key=lambda d: -resisted(d, 16.0, "normal", 0.8))
    ]
    assert all(row["mu"] == 0.8 and row["scenario"] == "pull-normal" for row in rows)
    r = CliRunner().invoke(main, ["rank", str(out), "--scenario", "pull-normal", "--load", "2", "--top", "3"])
    assert r.exit_code == 0, r.output
    assert "normal pull at mu 0.8 (to 5 mm, first step 0.05 mm)" in r.stdout
    assert "(3 failed, 2 not_attached: left out)" in r.stdout and "max_force_N" in r.stdout
    r = CliRunner().invoke(main, ["rank", str(out)])
    assert r.exit_code == 1 and "no attachment cases" in r.output and "--scenario pull-normal" in r.output
    r = CliRunner().invoke(main, ["export", str(out), "--scenario", "pull-normal", "-o", str(tmp_path / "p.csv")])
    assert (
        r.exit_code == 0
        and "24 cases (rigid substrate, hyperelastic fidelity, mesh uniform 3 mm, normal pull" in r.output
    )
    fig = tmp_path / "pulls.png"
    r = CliRunner().invoke(main, ["plot", "pulls", str(out), "-o", str(fig), "--top", "3"])
    assert r.exit_code == 0 and fig.stat().st_size > 10_000, r.output
    r = CliRunner().invoke(main, ["plot", "loads", str(out), "-o", str(fig), "--top", "3"])
    assert r.exit_code == 1 and "no attachment cases" in r.output and "plot pulls" in r.output


def _two_settings_in_one_file(tmp_path, ranked_spec, fake, scenario, option, values):
    """Two sweeps of ``scenario`` into one file, ``option`` at each of ``values``: 12 cases of
    their own; the file."""
    pull = fake("fake_pull")
    out = tmp_path / "pulls.h5"
    for value in values:
        args = _sweep(ranked_spec, out, "--scenario", scenario, option, value, "--limit", "3")
        assert CliRunner().invoke(main, args, obj={"solver": pull}).exit_code == 0
    df = read_results(out)
    assert len(df) == 12 and df["case_id"].nunique() == 12
    return out, df


def _ranked_by_their_own_forces(out, ranked_spec, scenario, option, values, force, left_out):
    """``rank`` of each setting ranks the three designs by ``force(design, value)``, the other
    setting's cases left out with the note ``left_out``."""
    designs = load_study(ranked_spec).designs[:3]
    for value in values:
        r = CliRunner().invoke(main, ["rank", str(out), "--scenario", scenario, option, str(value), "--json"])
        assert r.exit_code == 0, r.output
        forces = sorted((force(d, value) for d in designs), reverse=True)
        assert [row["max_force_N"] for row in json.loads(r.stdout)] == pytest.approx(forces, rel=1e-12)
        assert left_out in r.stderr


def test_pulls_at_two_frictions_are_never_ranked_together(tmp_path, ranked_spec, fake):
    """A shear pull's force moves with mu: two sweeps at two mu into one file are two settings,
    each a case of its own; rank asks which, and ranks each by its own forces."""
    out, df = _two_settings_in_one_file(tmp_path, ranked_spec, fake, "pull-shear", "--mu", ("0.5", "1"))
    assert sorted(df["mu"].unique()) == [0.5, 1.0]
    r = CliRunner().invoke(main, ["rank", str(out), "--scenario", "pull-shear"])
    assert r.exit_code == 1 and "pulled at mu 0.5, 1; choose one with --mu" in r.output
    _ranked_by_their_own_forces(
        out, ranked_spec, "pull-shear", "--mu", (0.5, 1.0), lambda d, mu: resisted(d, 16.0, "shear", mu),
        "at another mu, left out; choose with --mu",
    )  # fmt: skip
    r = CliRunner().invoke(main, ["rank", str(out), "--scenario", "pull-normal"])
    assert r.exit_code == 1 and "no pull-normal cases" in r.output


def test_pulls_with_two_presses_are_never_ranked_together(tmp_path, ranked_spec, fake):
    """A press moves the force resisted: two sweeps into one file, unpressed and pressed on with
    0.5 N, are two settings, each case with an id of its own and its press stored; rank and plot
    ask which, and rank each by its own forces."""
    out, df = _two_settings_in_one_file(tmp_path, ranked_spec, fake, "pull-normal", "--press", ("0", "0.5"))
    assert sorted(df["press_N"].unique()) == [0.0, 0.5]
    r = CliRunner().invoke(main, ["rank", str(out), "--scenario", "pull-normal"])
    assert r.exit_code == 1 and "pressed on with 0 N, 0.5 N; choose one with --press" in r.output
    r = CliRunner().invoke(main, ["plot", "pulls", str(out), "--top", "2", "-o", str(tmp_path / "p.png")])
    assert r.exit_code == 1 and "choose one with --press" in r.output
    _ranked_by_their_own_forces(
        out, ranked_spec, "pull-normal", "--press", (0.0, 0.5), lambda d, p: resisted(d, 16.0, "normal", 0.5, p),
        "with another press, left out; choose with --press",
    )  # fmt: skip


def test_a_pull_sweeps_dry_run_describes_the_pull(tmp_path, ranked_spec, fake):
    pull = fake("fake_pull")
    out = tmp_path / "pulls.h5"
    args = _sweep(ranked_spec, out, "--scenario", "pull-shear", "--max-pull", "2", "--dry-run", "--no-calibrate")
    r = CliRunner().invoke(main, args, obj={"solver": pull})
    assert r.exit_code == 0, r.output
    assert "12 designs x 2 loads (2, 16 kPa) = 24 cases, rigid substrate, hyperelastic fidelity" in r.stdout
    assert "pull-shear scenario: each design actuated to each load, then its mount pulled shear" in r.stdout
    assert f"has moved 2 mm (first step {DEFAULT_STEP_MM:g} mm, mu 0.5), one job per design and load" in r.stdout
    assert "to run: 24 cases in 24 jobs" in r.stdout and f"times {PULL_FACTOR:g} for a pull" in r.stdout
    r = CliRunner().invoke(main, [*args, "--json"], obj={"solver": pull})
    doc = json.loads(r.stdout)
    assert doc["scenario"] == "pull-shear" and doc["jobs"] == 24
    assert doc["pull"] == {"direction": "shear", "mu": 0.5, "max_mm": 2.0, "step_mm": DEFAULT_STEP_MM}
    assert not out.exists()


def test_garbage_from_the_pull_becomes_a_failed_record():
    design, fid = preset("design1"), resolve_fidelity("hyperelastic", mesh_size=3.0)
    job = Job(design, (16.0,), Substrate(), fid, None, "pull-normal", PullSettings(0.5, 5.0, 0.1))
    (rec,) = job_records(job, JobOutcome(garbage_pull(design, Substrate(), 16.0)))
    assert rec["status"] == "failed" and "non-finite force" in rec["reason"]
    (rec,) = job_records(job, JobOutcome(fake_pull(design, Substrate(), 16.0)))
    assert rec["status"] == "ok" and rec["case_id"] == job.case_ids()[0]
    (rec,) = job_records(job, JobOutcome("a pull"))
    assert rec["status"] == "failed" and "not a Pull" in rec["reason"]
