"""``cupflow pull`` on a real FreeFEM run: design1 on a coarse uniform mesh, pulled off."""

from __future__ import annotations

import itertools
import json

import pytest
from click.testing import CliRunner

from cupflow.cli import main
from cupflow.model.design import PRESETS
from cupflow.model.material import P0_KPA

pytestmark = pytest.mark.freefem


def _walked_from_attachment_to_detachment(doc: dict) -> list[dict]:
    """A pull's JSON: it detached, every point of its curve is sealed, the walk starts from the
    attached state and the detachment comes after its last point; the curve."""
    assert doc["reason"] in {"seal_open", "sliding"} and doc["detached"]
    curve = doc["curve"]
    assert curve and all(row["sealed"] for row in curve)
    first = curve[0]
    # the small-pull limit: the friction taking hold of the actuated lip (mu 10: few points slip)
    # leaves the attached state all but unchanged, with the mount now held
    assert first["displacement_mm"] == 0.0 and abs(first["force_N"]) < 0.01 * doc["max_force_N"]
    assert first["dP_kPa"] == pytest.approx(doc["attached"]["dP_kPa"], rel=0.02)
    assert doc["detached_at_mm"] > curve[-1]["displacement_mm"]
    assert doc["max_force_N"] == max(row["force_N"] for row in curve)
    # pulled straight off the rigid plane: the mount's force is its whole vertical reaction
    for row in curve if (doc["substrate"], doc["direction"]) == ("rigid", "normal") else ():
        _balanced(row)
    return curve


def _balanced(row: dict) -> None:
    """A state of a pull on the rigid plane in vertical balance: the plane pushes up with what
    the mount pushes down plus the air's push on the sealed chamber's opening, -dP times its area
    projected on the plane (kPa mm^2 = mN), to 1e-3."""
    assert 490.87 < row["opening_mm2"] < 1.2 * 490.87  # the base area A of these designs, spread by the lip
    gas = -row["dP_kPa"] * row["opening_mm2"] / 1000.0
    assert row["normal_N"] == pytest.approx(gas - row["force_N"], rel=1e-3)


@pytest.mark.parametrize("substrate", ["rigid", pytest.param("soft", marks=pytest.mark.slow)])
def test_design1_pulled_off_detaches_and_reports_no_state_past_it(tmp_path, substrate):
    """Hard case: a pull to detachment (on the soft slab too, its largest pull).  The walk starts
    from the attached state (almost no force on the mount, the attachment's suction), every point
    of the curve is sealed, the detachment comes after the last of them, and the JSON carries what
    a user needs."""
    fig = tmp_path / "pull.png"
    args = ["pull", "--preset", "design1", "--mesh-size", "3", "--load", "9", "--mu", "10", "--step", "0.01"]
    r = CliRunner().invoke(main, [*args, "--substrate", substrate, "--json", "--plot", str(fig)])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["fidelity"] == "hyperelastic" and doc["direction"] == "normal" and doc["mesh"] == "uniform 3 mm"
    assert doc["substrate"] == substrate and doc["max_slide_mm"] >= 0.0
    _walked_from_attachment_to_detachment(doc)
    assert fig.stat().st_size > 10_000
    # the actuation's cost is told from the walk's: a part of the whole run's, which pulls on
    t = doc["timings"]
    assert 0 < t["actuation_factorisations"] < t["factorisations"] and 0 < t["actuation_tangents"] < t["tangents"]
    assert 0 < t["actuation_s"] < t["freefem_s"]


@pytest.mark.slow
def test_a_lip_that_slides_open_as_the_friction_takes_hold_is_not_attached(tmp_path):
    """Hard case: at mu 0.5 design1's actuated lip slides open as the friction takes hold (the lip
    sticks while the channel is inflated).  The answer is a named ending with the friction the lip
    held at and slid open at, 5 % apart and both above mu, never a curve."""
    args = ["pull", "--preset", "design1", "--mesh-size", "3", "--load", "9", "--mu", "0.5", "--json"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["reason"] == "not_attached" and not doc["detached"]
    assert doc["curve"] == [] and doc["max_force_N"] is None and doc["where_mm"] is not None
    held, lost = doc["mu_held"], doc["mu_slid_open"]
    assert 0.5 < lost < held <= 1.06 * lost
    assert f"{lost:.3g}" in doc["reason_text"] and f"{held:.3g}" in doc["reason_text"]


@pytest.mark.parametrize(("mesh", "load"), [("3", "9"), pytest.param("2", "16", marks=pytest.mark.slow)])
def test_a_press_before_the_actuation_is_carried_by_the_plane_then_by_the_mount(mesh, load):
    """The surgeon's preload: the study's best design (R2.5_W1.3_H1-3-2-1) pushed onto the rigid
    plane with 0.5 N, the chamber vented, then actuated with the push on and pulled off at mu
    0.5 (on a coarse mesh, and at the pull's production setting behind the slow marker).  In
    the pressed state the plane carries the push (its contact resultant is the load applied: the
    gas is at atmospheric pressure), the top settles and the chamber stays open; the held mount
    then takes the push over, so the walk starts from pushing and climbs through zero to the
    detachment, every state sealed."""
    design = ["--R", "2.5", "--W", "1.3", "--H1", "1", "--H2", "3", "--H3", "2", "--H4", "1"]
    args = ["pull", *design, "--mesh-size", mesh, "--load", load, "--mu", "0.5", "--press", "0.5", "--json"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    pressed = doc["pressed"]
    assert doc["press_N"] == 0.5 and pressed["force_N"] == pytest.approx(0.5, rel=1e-9)
    assert pressed["normal_N"] == pytest.approx(0.5, rel=1e-6)
    assert pressed["top_settlement_mm"] < 0 and 0.1 < pressed["height_left"] < 1 and pressed["contact_area_mm2"] > 0
    assert doc["attached"]["status"] == "ok" and doc["attached"]["dP_kPa"] < 0
    curve = doc["curve"]
    assert doc["reason"] in {"seal_open", "sliding"} and doc["detached"] and all(row["sealed"] for row in curve)
    assert curve[0]["displacement_mm"] == 0.0 and curve[0]["force_N"] < 0
    assert doc["max_force_N"] == max(row["force_N"] for row in curve) > 0
    assert doc["detached_at_mm"] > curve[-1]["displacement_mm"]
    # every state in vertical balance: a press the mount did not take over would be far off
    for row in curve:
        _balanced(row)


# the pull's production setting (uniform 2 mm, docs/performance.md "Pull-off"): design1 at 16 kPa,
# as `make pulls` runs it; the soft shear pull (about 18 minutes) runs with `make pulls` only
@pytest.mark.slow
@pytest.mark.parametrize(("substrate", "direction"), [("rigid", "normal"), ("rigid", "shear"), ("soft", "normal")])
def test_design1_at_the_pull_s_production_setting_holds_more_than_its_suction_force(substrate, direction):
    """Hard case: the production-mesh pulls, each to its detachment.  Every state of the curve
    obeys Boyle's law (closed form) and is sealed; the walk starts from the attached state and
    ends at a detachment past its last state; the cup resists more than its attachment force F;
    pulled straight off, the chamber grows, so the suction rises at every state."""
    args = ["pull", "--preset", "design1", "--mesh-size", "2", "--load", "16", "--mu", "10"]
    r = CliRunner().invoke(main, [*args, "--direction", direction, "--substrate", substrate, "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["mesh"] == "uniform 2 mm"
    curve = _walked_from_attachment_to_detachment(doc)
    assert len(curve) >= 3
    v0 = PRESETS["design1"].V0  # Boyle's reference volume
    for row in curve:
        assert (P0_KPA + row["dP_kPa"]) * (v0 + row["dV_mm3"]) == pytest.approx(P0_KPA * v0, rel=1e-6)
    assert doc["max_force_N"] > doc["attached"]["F_N"] > 0
    if direction == "normal":
        suction = [-row["dP_kPa"] for row in curve]
        assert all(b > a for a, b in itertools.pairwise(suction))
