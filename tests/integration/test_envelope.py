"""``cupflow envelope`` on a real FreeFEM walk: design1 on a coarse uniform mesh, up to ballooning."""

from __future__ import annotations

import itertools
import json

import pytest
from click.testing import CliRunner

from cupflow.cli import main
from cupflow.model.design import preset
from cupflow.model.result import attachment_force

pytestmark = pytest.mark.freefem


def test_design1_walks_to_its_limit_point_and_p_crit_lies_below_it(tmp_path):
    """Hard case: loads past the limit point.  Each load converges (F = -dP A) or fails with a
    named reason, never a number; the first failure is the limit point; p_crit comes before it,
    where the slopes between the walk's loads cross the factor."""
    args = ["envelope", "--preset", "design1", "--mesh-size", "3", "--step", "2", "--max-load", "30"]
    measured = tmp_path / "bench.csv"
    measured.write_text("load_kPa,force_N\n4,0.06\n8,0.17\n")
    fig = tmp_path / "env.png"
    r = CliRunner().invoke(main, [*args, "--json", "--plot", str(fig), "--measured", str(measured)])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["design"] == "design1" and doc["fidelity"] == "hyperelastic" and doc["mesh"] == "uniform 3 mm"
    curve = doc["curve"]
    ok = [row for row in curve if row["status"] == "ok"]
    failed = [row for row in curve if row["status"] != "ok"]
    area = preset("design1").A
    for row in ok:
        assert row["F_N"] == pytest.approx(attachment_force(row["dP_kPa"], area), rel=1e-12)
    assert failed and all(row["F_N"] is None and row["reason"] for row in failed)
    assert failed[0]["reason_code"] == "limit_point" and doc["stopped_at_limit_point"]
    assert ok[-1]["p_in_kPa"] <= doc["limit_kPa"] < failed[0]["p_in_kPa"]
    forces = [row["F_N"] for row in ok]
    assert all(b > a for a, b in itertools.pairwise(forces))  # F grows with the load
    s0 = doc["small_load_slope_N_per_kPa"]
    assert s0 == pytest.approx(ok[0]["F_N"] / ok[0]["p_in_kPa"])
    # the slope between the walk's loads crosses 2 s0 in the interval p_crit lies in
    pts = [(0.0, 0.0)] + [(row["p_in_kPa"], row["F_N"]) for row in ok]
    mids = [((p0 + p1) / 2, (f1 - f0) / (p1 - p0) / s0) for (p0, f0), (p1, f1) in itertools.pairwise(pts)]
    below = [m for m, ratio in mids if ratio < 2.0]
    above = [m for m, ratio in mids if ratio >= 2.0]
    assert below and above and max(below) <= doc["p_crit_kPa"] <= min(above) < doc["limit_kPa"]
    assert fig.stat().st_size > 10_000
    # the same walk as a table; --measured without --plot is refused
    r = CliRunner().invoke(main, [*args, "--measured", str(measured)])
    assert r.exit_code == 2 and "--measured needs --plot" in r.output


def test_envelope_refuses_the_linear_fidelity_and_bad_walks():
    r = CliRunner().invoke(main, ["envelope", "--preset", "design1", "--fidelity", "linear"])
    assert r.exit_code == 1 and "needs the hyperelastic fidelity" in r.output
    r = CliRunner().invoke(main, ["envelope", "--preset", "design1", "--max-load", "80"])
    assert r.exit_code == 1 and "--max-load 80 kPa is above the largest load cupflow solves, 50 kPa" in r.output
    r = CliRunner().invoke(main, ["envelope", "--preset", "design1", "--slope-factor", "1"])
    assert r.exit_code == 1 and "--slope-factor 1: give a factor above 1" in r.output
