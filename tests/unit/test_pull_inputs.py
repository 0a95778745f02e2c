"""``cupflow pull``'s inputs: each bad one refused with its value and what is allowed, before any solve."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from cupflow.cli import main
from cupflow.errors import RenderError
from cupflow.fidelities.hyperelastic.options import ContactOptions, PullPath


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--mu", "-1"], "friction coefficient"),
        (["--mu", "0"], "positive friction"),
        (["--max-pull", "0"], "--max-pull"),
        (["--step", "2", "--max-pull", "1"], "must not exceed"),
        (["--load", "-3"], "kPa"),
        (["--fidelity", "linear"], "hyperelastic"),
        (["--press", "-1"], "--press -1.0 N must be a force from 0 (no press) to 5 N"),
        (["--press", "6"], "--press 6.0 N must be a force from 0"),
        (["--press", "nan"], "--press nan N"),
    ],
)
def test_bad_pull_inputs_are_refused(extra, words):
    r = CliRunner().invoke(main, ["pull", "--preset", "design1", *extra])
    assert r.exit_code != 0
    assert words in r.output


def test_an_unknown_direction_is_refused():
    r = CliRunner().invoke(main, ["pull", "--preset", "design1", "--direction", "up"])
    assert r.exit_code == 2 and "normal" in r.output and "shear" in r.output


@pytest.mark.parametrize(
    "path",
    [
        PullPath(direction=(0.0, 0.0, 2.0)),
        PullPath(step_mm=1.0, step_max_mm=0.5),
        PullPath(held=(False, False, False)),
        PullPath(pair_share=0.0),
        PullPath(direction=(1.0, 0.0, 0.0), held=(False, True, True)),
        PullPath(max_mm=float("nan")),
        PullPath(press_N=-1.0),
        PullPath(press_N=1.0, held=(True, True, False)),
    ],
)
def test_bad_pull_paths_are_refused(path):
    with pytest.raises(RenderError):
        path.check()


@pytest.mark.parametrize(
    "opts",
    [
        ContactOptions(mu=-0.1),
        ContactOptions(kn=0.0),
        ContactOptions(iterations=0),
        ContactOptions(pass_loosen=0.5),
        ContactOptions(pass_loosen=float("nan")),
    ],
)
def test_bad_contact_options_are_refused(opts):
    with pytest.raises(RenderError):
        opts.check()


def test_a_pull_with_its_sizes_left_out_solves_on_its_own_uniform_mesh(tmp_path):
    """At the production sizes (0.065 mm across the base's edges) a pull runs for hours: with the
    sizes left out, the command and the pull sweeps alike take the pull's uniform mesh and the
    sized solver; sizes or a solver given are kept."""
    from cupflow import load_study
    from cupflow.model.design import Substrate
    from cupflow.model.fidelity import SETTINGS, resolve_fidelity
    from cupflow.scenarios.pull import check_pull
    from cupflow.study.plan import make_plan

    size = SETTINGS["hyperelastic"].contact_mesh
    for kind in ("rigid", "soft"):
        _, fid = check_pull(Substrate(kind=kind), 16.0, fidelity=resolve_fidelity(substrate=kind))
        assert (fid.mesh_size, fid.edge_size, fid.edge_mesh) == (size, None, "iso")
        assert fid.solver == SETTINGS["hyperelastic"].sized_solver
    sized = resolve_fidelity(mesh_size=3.0)
    assert check_pull(Substrate(kind="rigid"), 9.0, fidelity=sized)[1] == sized
    _, kept = check_pull(Substrate(kind="rigid"), 9.0, fidelity=resolve_fidelity(solver="mumps-keep"))
    assert kept.mesh_size == size and kept.solver == "mumps-keep"
    study = load_study(Path(__file__).parents[2] / "workflows" / "paper.toml")
    plan = make_plan(study, tmp_path / "r.h5", fidelity="hyperelastic", scenario="pull-normal", limit=1)
    assert plan.fidelity == check_pull(Substrate(kind="rigid"), 16.0)[1]
    attach = make_plan(study, tmp_path / "a.h5", fidelity="hyperelastic", limit=1)
    assert attach.fidelity == resolve_fidelity()
