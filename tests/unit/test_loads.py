"""Loads outside the model's range are refused before anything runs: by the library's one check
(`cupflow.model.loads.check_loads`) and by `--loads`, which goes through it."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from cupflow.cli import main
from cupflow.errors import SolveError
from cupflow.model.design import preset
from cupflow.model.loads import MAX_LOAD_KPA, check_loads


def test_the_reference_loads_and_the_maximum_pass():
    assert check_loads([2, 9.0, 16]) == [2.0, 9.0, 16.0]
    assert check_loads([0.005, MAX_LOAD_KPA]) == [0.005, 50.0]


@pytest.mark.parametrize(
    ("loads", "words"),
    [
        ([2.0, float("nan")], "load nan is not a finite number of kPa"),
        ([float("inf")], "load inf is not a finite number of kPa"),
        (["16"], "load '16' is not a finite number of kPa"),
        ([True], "load True is not a finite number"),
        ([0.0], "load 0 kPa is not above 0"),
        ([-3.0], "load -3 kPa is not above 0; give positive pressures"),
        ([16.0, 1e6], "load 1e+06 kPa is above the model's maximum of 50 kPa"),
        ([50.5], "load 50.5 kPa is above the model's maximum of 50 kPa"),
        ([], "give at least one load"),
    ],
)
def test_loads_out_of_range_are_refused(loads, words):
    with pytest.raises(SolveError) as info:
        check_loads(loads)
    assert words in str(info.value)


@pytest.fixture
def no_mesh(monkeypatch):
    """Stand in for the fidelities, which mesh the design: a call is a load that got through."""
    calls = []
    monkeypatch.setattr("cupflow.fidelities.runner", lambda *a, **kw: calls.append(a) or pytest.fail("meshed"))
    return calls


def test_solve_refuses_a_load_above_the_maximum_before_meshing(no_mesh):
    from cupflow.solve import solve

    with pytest.raises(SolveError, match="1e\\+06 kPa is above the model's maximum of 50 kPa"):
        solve(preset("design1"), [16.0, 1e6])
    assert no_mesh == []


@pytest.mark.parametrize(
    ("loads", "words"),
    [
        ("16,1e6", "load 1e+06 kPa is above the model's maximum of 50 kPa"),
        ("60", "load 60 kPa is above the model's maximum of 50 kPa"),
        ("2,0", "load 0 kPa is not above 0"),
        ("nan", "load nan is not a finite number of kPa"),
        ("inf", "load inf is not a finite number of kPa"),
        ("2,x", "'x' is not a number"),
    ],
)
def test_cli_solve_refuses_loads_out_of_range_before_solving(monkeypatch, loads, words):
    calls = []
    monkeypatch.setattr("cupflow.solve.solve", lambda *a, **kw: calls.append(a) or pytest.fail("solved"))
    r = CliRunner().invoke(main, ["solve", "--preset", "design1", "--loads", loads])
    assert r.exit_code == 2, r.output
    assert "Invalid value for '--loads'" in r.output and words in r.output
    assert "Traceback" not in r.output
    assert calls == []


def test_cli_convergence_study_checks_its_loads_the_same_way():
    r = CliRunner().invoke(main, ["study", "convergence", "--preset", "design3", "--loads", "16,1e6"])
    assert r.exit_code == 2
    assert "load 1e+06 kPa is above the model's maximum of 50 kPa" in r.output
