"""``cupflow pull``'s inputs: each bad one refused with its value and what is allowed, before any solve."""

from __future__ import annotations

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
