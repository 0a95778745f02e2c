"""Ranking and trends, on a small synthetic results file written through the store API."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner
from conftest import HEIGHTS, synthetic_records  # noqa: F401

from cupflow.analysis import match_designs, paired_substrates, rank, trends
from cupflow.cli import main
from cupflow.errors import SpecError
from cupflow.store import read_results, write_records


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    path = tmp_path_factory.mktemp("analysis") / "results.h5"
    write_records(path, synthetic_records())
    return path


@pytest.fixture(scope="module")
def df(results):
    return read_results(results)


def test_rank_is_by_F_at_the_largest_load(df):
    table = rank(df, substrate="rigid", top=5)
    assert list(table["rank"]) == [1, 2, 3, 4, 5]
    assert (table["p_in_kPa"] == 16.0).all()
    assert table["F_N"].is_monotonic_decreasing
    best = table.iloc[0]  # largest R, H2 = 4, H1 = 1, W = 1.3
    assert (best["R"], best["W"], best["H1"], best["H2"]) == (2.5, 1.3, 1.0, 4.0)
    assert best["F_N"] == pytest.approx(16 * (0.025 + 0.08 - 0.01 + 0.0065))


def test_rank_at_another_load_and_errors(df):
    assert (rank(df, 9.0, substrate="rigid")["p_in_kPa"] == 9.0).all()
    with pytest.raises(SpecError, match="stored loads are 2, 9, 16 kPa"):
        rank(df, 5.0, substrate="rigid")
    with pytest.raises(SpecError, match="mix substrates rigid, soft; pick one with --substrate"):
        rank(df)
    with pytest.raises(SpecError, match="no ok results with fidelity 'hyperelastic'"):
        rank(df, substrate="rigid", fidelity="hyperelastic")


def test_failed_cases_do_not_count(df):
    table = rank(df, substrate="rigid", top=None)
    assert len(table) == 24 and 1.5 not in set(table["R"])


def test_trends_main_effects(df):
    t = trends(df, substrate="rigid")
    assert t.load_kPa == 16.0 and t.n_designs == 24
    eff = t.effects.set_index("parameter")
    # a balanced R x W x heights grid and an additive F: main effect = slope x range
    assert eff.loc["R", "effect_N"] == pytest.approx(16 * 0.01 * 1.5)
    assert eff.loc["W", "effect_N"] == pytest.approx(16 * 0.005 * 0.3)
    assert eff.loc["R", "best_level"] == 2.5 and eff.loc["W", "best_level"] == 1.3
    levels = t.levels[t.levels["parameter"] == "R"].set_index("level")
    assert list(levels["n"]) == [8, 8, 8]
    assert levels.loc[2.5, "mean_F_N"] - levels.loc[1.0, "mean_F_N"] == pytest.approx(0.24)
    json.dumps(t.to_json())


def test_paired_substrates_and_design_matching(df):
    pairs, load = paired_substrates(df)
    assert load == 16.0 and len(pairs) == 8
    assert list(pairs["F_soft_N"]) == pytest.approx(list(0.8 * pairs["F_rigid_N"]))
    found = match_designs(df, ["design1", "design3"])  # a preset by its parameters, a label
    assert set(found["design1"]["R"]) == {2.5} and set(found["design3"]["design"]) == {"design3"}
    with pytest.raises(SpecError, match="'design9' is not in the results"):
        match_designs(df, ["design9"])


def test_paired_substrates_needs_both(tmp_path):
    path = tmp_path / "rigid.h5"
    write_records(path, [r for r in synthetic_records() if r["substrate"] == "rigid"])
    with pytest.raises(SpecError, match="both the rigid and the soft substrate"):
        paired_substrates(read_results(path))


# The command line ----------------------------------------------------------------------------


def test_cli_rank_table_and_json(results):
    r = CliRunner().invoke(main, ["rank", str(results), "--load", "16", "--substrate", "rigid", "--top", "3"])
    assert r.exit_code == 0, r.output
    lines = r.output.strip().splitlines()
    assert lines[0].split()[:3] == ["rank", "design", "R"] and len(lines) == 4
    r = CliRunner().invoke(main, ["rank", str(results), "--substrate", "rigid", "--top", "10", "--json"])
    rows = json.loads(r.stdout)
    assert len(rows) == 10 and rows[0]["rank"] == 1 and rows[0]["F_N"] >= rows[1]["F_N"]
    assert {"R", "W", "H1", "H2", "H3", "H4", "F_N", "design", "case_id"} <= set(rows[0])


def test_cli_trends(results):
    r = CliRunner().invoke(main, ["trends", str(results), "--substrate", "rigid"])
    assert r.exit_code == 0, r.output
    assert "main effects" in r.output and "F per level" in r.output
    r = CliRunner().invoke(main, ["trends", str(results), "--substrate", "rigid", "--json"])
    doc = json.loads(r.stdout)
    assert doc["load_kPa"] == 16.0 and doc["effects"][0]["parameter"] in {"R", "H1", "H2", "H3", "H4", "W"}


def test_cli_export(results, tmp_path):
    out = tmp_path / "r.csv"
    r = CliRunner().invoke(main, ["export", str(results), "--csv", "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert len(out.read_text().splitlines()) == 1 + len(read_results(results))
    r = CliRunner().invoke(main, ["export", str(results), "--csv"])
    assert r.stdout.startswith("case_id,design,")
    r = CliRunner().invoke(main, ["export", str(results)])
    assert r.exit_code == 2 and "--csv" in r.output


@pytest.mark.parametrize("command", [["rank"], ["trends"], ["export", "--csv"], ["plot", "parallel", "-o", "f.png"]])
@pytest.mark.parametrize(
    ("make", "words"),
    [
        (None, "does not exist"),
        ("foreign", "not a cupflow results file"),
        ("text", "not an HDF5 file"),
    ],
)
def test_cli_bad_results_file(tmp_path, monkeypatch, command, make, words):
    import h5py

    monkeypatch.chdir(tmp_path)
    if make == "foreign":
        with h5py.File("r.h5", "w") as f:
            f.attrs["schema"] = "something-else"
    elif make == "text":
        with open("r.h5", "w") as fh:
            fh.write("not hdf5")
    args = [*command[:2], "r.h5", *command[2:]] if command[0] == "plot" else [command[0], "r.h5", *command[1:]]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1, r.output
    assert words in r.output and "Traceback" not in r.output


def test_best_of_an_earlier_file_selects_the_top_designs(results):
    from cupflow.design import study_from_dict
    from cupflow.sweep import make_plan

    spec = {
        "study": {"loads_kPa": [16.0]},
        "parameters": {"R": [1.0, 2.0, 2.5], "W": [1.0, 1.3], "H1": 1.0, "H2": 4.0, "H3": 1.0, "H4": 1.0},
    }
    study = study_from_dict(spec)
    plan = make_plan(study, results.parent / "soft.h5", substrate="soft", best_of=results, best=2)
    # by the synthetic law the best two are R = 2.5 with H2 = 4, H1 = 1 and W = 1.3, then W = 1.0
    assert [(d.R, d.W) for d in plan.designs] == [(2.5, 1.0), (2.5, 1.3)]
    with pytest.raises(SpecError, match="none of the top 1"):
        make_plan(
            study_from_dict({**spec, "parameters": {**spec["parameters"], "R": [1.0]}}),
            results.parent / "x.h5",
            best_of=results,
            best=1,
        )
