"""Inputs the command line checks: a spec is refused alike by `designs` and `sweep`, a design beyond
a fabrication limit never reaches the solver, every design option says what it is and its unit,
and `designs` lists a table by default and CSV with --csv."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest
from click.testing import CliRunner

from cupflow.cli import main
from cupflow.cli.common import PARAM_HELP
from cupflow.model.design import DESIGN_COLUMNS

PAPER = Path(__file__).parents[2] / "workflows" / "paper.toml"

GOOD = """
[study]
name = "tiny"
loads_kPa = [2.0, 16.0]
fidelity = "linear"

[parameters]
R = [1.0, 2.0]
W = 1.0
H1 = [1.0, 2.0]
H2 = 2.0
H3 = 1.0
H4 = 1.0
"""


def _flat(text: str) -> str:
    """Help text with its line wrapping undone."""
    return " ".join(text.split())


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (("[parameters]", "[constrains]\nheight_sum = 5.0\n\n[parameters]"), "unknown table(s) [constrains] (did you"),
        (('name = "tiny"', 'nmae = "tiny"'), "[study] has unknown key(s) nmae (did you mean name?)"),
        (("loads_kPa = [2.0, 16.0]", "loads_kPa = [16.0, 1e6]"), "load 1e+06 kPa is above the model's maximum"),
        (('fidelity = "linear"', 'fidelity = "linaer"'), "fidelity = 'linaer' is unknown (did you mean 'linear'?)"),
        (("H1 = [1.0, 2.0]", "H1 = [0.5, 2.0]"), "H1 = 0.5 mm is below the 0.8 mm fabrication limit"),
        (('fidelity = "linear"', 'substrate = { kind = "soft", thicknes = 3 }'), "did you mean slab_thickness?"),
    ],
)
def test_designs_and_sweep_refuse_a_bad_spec_alike(tmp_path, change, words):
    spec = tmp_path / "bad.toml"
    spec.write_text(GOOD.replace(*change))
    assert spec.read_text() != GOOD
    shown = CliRunner().invoke(main, ["designs", str(spec)])
    swept = CliRunner().invoke(main, ["sweep", str(spec), "-o", str(tmp_path / "r.h5"), "--dry-run"])
    for r in (shown, swept):
        assert r.exit_code == 1, r.output
        assert f"{spec}: " in r.output and words in r.output
        assert "Traceback" not in r.output
    assert shown.output == swept.output
    assert not (tmp_path / "r.h5").exists()


def test_the_good_spec_passes(tmp_path):
    spec = tmp_path / "good.toml"
    spec.write_text(GOOD)
    r = CliRunner().invoke(main, ["designs", str(spec)])
    assert r.exit_code == 0, r.output
    assert r.output.splitlines()[0] == (
        f"{spec}: study tiny, 4 designs at 2, 16 kPa, rigid substrate, linear fidelity."
    )


def test_solve_refuses_a_design_beyond_a_fabrication_limit_before_solving(monkeypatch):
    monkeypatch.setattr("cupflow.solve.solve", lambda *a, **kw: pytest.fail("solved"))
    r = CliRunner().invoke(main, ["solve", "--preset", "design1", "--H1", "0.5"])
    assert r.exit_code == 1
    assert (
        "H1 = 0.5 mm is below the 0.8 mm fabrication limit of the top wall (the channel's roof): "
        "walls thinner than 0.8 mm do not mould in Ecoflex 00-30." in _flat(r.output)
    )
    r = CliRunner().invoke(main, ["solve", "--preset", "design1", "--W", "0.4"])
    assert r.exit_code == 1 and "W = 0.4 mm is below the 0.5 mm fabrication limit of the channel's width" in r.output


def test_every_design_option_says_what_it_is_and_its_unit():
    r = CliRunner().invoke(main, ["solve", "--help"])
    assert r.exit_code == 0
    text = _flat(r.output)
    assert set(PARAM_HELP) == {"R", "W", "N", "A", "H1", "H2", "H3", "H4", "L"}
    for name, help_text in PARAM_HELP.items():
        assert f"--{name} FLOAT {help_text}" in text
    expected = {
        "R": "Aspect ratio of the chamber's ellipse: its major over its minor diameter",
        "W": "Width of the channel in mm, at least 0.5 mm",
        "H1": "Thickness of the top wall, from the channel's roof to the top of the body, in mm, at least 0.8 mm",
        "H2": "Height of the channel in mm, at least 0.5 mm",
        "H3": "from the chamber's ceiling to the channel's floor, in mm, at least 0.8 mm",
        "H4": "Height of the chamber (the seal wall's height) in mm, at least 0.5 mm",
        "N": "Revolutions of the spiral channel",
        "A": "Base area of the chamber in mm^2 [default: 490.87",
        "L": "Width of the seal wall (the lip) around the chamber in mm, at least 0.8 mm [default: 2]",
    }
    for name, words in expected.items():
        assert words in PARAM_HELP[name], name
    assert "Design parameter" not in text


def test_designs_prints_a_summary_and_a_table_by_default():
    r = CliRunner().invoke(main, ["designs", str(PAPER)])
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    assert lines[0] == (
        f"{PAPER}: study paper, 1008 designs at 2, 9, 16 kPa, rigid substrate, "
        "no fidelity named (cupflow sweep runs the designer's study)."
    )
    assert lines[1].split() == ["design", *DESIGN_COLUMNS]
    assert lines[2].split() == ["R1_W1_H1-1-1-4", "1", "1", "2.75", "490.87", "1", "1", "1", "4", "2", "1", "0.5"]
    assert len(lines) == 2 + 20 + 1 and lines[-1] == "... and 988 more: --csv lists them all."
    assert "," not in "".join(lines[1:-1])


def test_designs_csv_differs_from_the_default_and_lists_every_design():
    table = CliRunner().invoke(main, ["designs", str(PAPER)])
    listing = CliRunner().invoke(main, ["designs", str(PAPER), "--csv"])
    assert listing.exit_code == 0 and listing.output != table.output
    rows = list(csv.reader(io.StringIO(listing.output)))
    assert rows[0] == ["design", *DESIGN_COLUMNS] and len(rows) == 1009
    assert rows[1] == ["R1_W1_H1-1-1-4", "1", "1", "2.75", "490.87", "1", "1", "1", "4", "2", "1", "0.5"]


def test_designs_presets_table():
    r = CliRunner().invoke(main, ["designs", "--presets"])
    assert r.exit_code == 0
    lines = r.output.splitlines()
    assert lines[0] == "3 named reference designs (cupflow solve --preset NAME)."
    assert [line.split()[0] for line in lines[2:]] == ["design1", "design2", "design3"]
    assert lines[2].split()[1:3] == ["2.5", "1.3"]


#: A pull sweep's options on the good spec, checked in a dry run (nothing solved, nothing written).
PULL = ["--fidelity", "hyperelastic", "--mesh-size", "3", "--dry-run", "--no-calibrate"]


@pytest.mark.parametrize(
    ("extra", "code", "words"),
    [
        (["--mu", "0.8"], 1, "--mu 0.8 sets a pull: give it with --scenario pull-normal or pull-shear"),
        (["--max-pull", "2"], 1, "--max-pull 2 sets a pull"),
        (["--scenario", "envelope", "--mu", "0.8"], 1, "(the scenario is envelope)"),
        (["--step", "0.1"], 1, "--step 0.1 sets the step of an envelope's walk (kPa) or of a pull (mm)"),
        (["--scenario", "pull-shear", "--max-load", "20"], 1, "--max-load 20 sets an envelope's walk"),
        (["--scenario", "pull-normal", "--fidelity", "linear"], 1, "pull needs the hyperelastic fidelity"),
        (["--scenario", "pull-normal", "--step", "2", "--max-pull", "1"], 1, "--step 2.0 mm must not exceed"),
        (["--scenario", "pull-normal", "--max-pull", "0"], 1, "--max-pull = 0.0 mm must be positive"),
        (["--scenario", "pull-normal", "--mu", "0"], 1, "positive friction coefficient"),
        (["--scenario", "pull-normal", "--mu", "12"], 1, "--mu 12.0 must be a friction coefficient from 0 to 10"),
        (["--press", "0.5"], 1, "--press 0.5 sets a pull"),
        (["--scenario", "pull-normal", "--press", "6"], 1, "--press 6.0 N must be a force from 0 (no press) to 5 N"),
        (["--scenario", "pull-normal", "--refine-top", "2"], 2, "--scenario pull-normal runs one fidelity"),
        (["--scenario", "pull-up"], 2, "'pull-up' is not one of"),
    ],
)
def test_sweep_refuses_a_pull_it_cannot_run_as_cupflow_pull_does(tmp_path, extra, code, words):
    spec = tmp_path / "tiny.toml"
    spec.write_text(GOOD)
    out = tmp_path / "r.h5"
    r = CliRunner().invoke(main, ["sweep", str(spec), "-o", str(out), *PULL, *extra])
    assert r.exit_code == code, r.output
    assert words in _flat(r.output) and "Traceback" not in r.output
    assert not out.exists()


def test_rank_and_export_refuse_a_friction_without_a_pull_and_an_envelope_without_a_margin(tmp_path):
    from conftest import synthetic_records

    from cupflow.store.results import write_records

    path = tmp_path / "r.h5"
    write_records(path, synthetic_records())
    for command in (["rank", str(path)], ["export", str(path)]):
        r = CliRunner().invoke(main, [*command, "--mu", "0.5"])
        assert r.exit_code == 1 and "--mu 0.5 picks the friction of pull cases" in r.output, r.output
    r = CliRunner().invoke(main, ["rank", str(path), "--scenario", "envelope"])
    assert r.exit_code == 2 and "--scenario envelope ranks with --margin" in r.output
    r = CliRunner().invoke(main, ["rank", str(path), "--scenario", "pull-normal", "--margin", "0.8"])
    assert r.exit_code == 2 and "--margin ranks envelopes: drop --scenario pull-normal" in r.output
    r = CliRunner().invoke(main, ["rank", str(path), "--scenario", "pull-normal"])
    assert r.exit_code == 1 and "no pull-normal cases" in r.output
    r = CliRunner().invoke(main, ["plot", "pulls", str(path), "--top", "3", "-o", str(tmp_path / "p.png")])
    assert r.exit_code == 1 and "no pull cases" in r.output and "--scenario pull-normal or pull-shear" in r.output
