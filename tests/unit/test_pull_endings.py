"""How a pull's ending in the script's record becomes the answer: the friction the lip held at
and slid open at where the friction could not take hold, and nothing of the kind elsewhere."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from cupflow.model.design import Substrate
from cupflow.model.result import LoadResult
from cupflow.scenarios.pull import _from_record


def _report(end: dict[str, object], pressed: dict[str, object] | None = None, ok: bool = True) -> SimpleNamespace:
    attached = LoadResult(p_in_kPa=9.0, status="ok", dV_mm3=0.5, dP_kPa=-0.6, F_N=0.3)
    if not ok:
        attached = LoadResult(p_in_kPa=9.0, status="failed", reason="press_failed")
    record = SimpleNamespace(pull=[], pull_end=end, pull_pressed=pressed or {})
    return SimpleNamespace(record=record, results=[attached], timings={}, mesh={})


def _pull(end: dict[str, object], pressed: dict[str, object] | None = None, ok: bool = True):
    return _from_record(_report(end, pressed, ok), "normal", 9.0, 0.5, Substrate(kind="rigid"), 1.0 if pressed else 0.0)


def test_a_lip_that_slid_open_names_the_friction_it_needs():
    end = {"reason": "not_attached", "release_code": "seal_open", "release_mu": 1.834, "held_mu": 2.0,
           "lost_mu": 1.834, "gap_x": 18.6, "gap_y": -2.6}  # fmt: skip
    p = _pull(end)
    assert p.reason == "not_attached" and not p.detached and p.max_force_N is None
    assert (p.mu_held, p.mu_slid_open) == (2.0, 1.834) and p.where == (18.6, -2.6)
    assert "mu 1.83" in p.reason_text and "held at mu 2" in p.reason_text
    doc = p.to_json()
    assert doc["mu_held"] == 2.0 and doc["mu_slid_open"] == 1.834


def test_a_release_that_found_no_state_names_the_friction_it_held_at():
    end = {"reason": "friction_hold", "release_code": "diverged", "release_mu": 2.09, "held_mu": 2.18, "lost_mu": -1.0}
    p = _pull(end)
    assert p.reason == "friction_hold" and p.mu_held == 2.18 and p.mu_slid_open is None
    assert "stopped at mu 2.09" in p.reason_text and "held at mu 2.18" in p.reason_text


@pytest.mark.parametrize(
    "end",
    [
        {"reason": "seal_open", "broken_s": 0.13, "gap_x": 3.0, "gap_y": 7.8},
        {"reason": "not_attached", "gap_x": 3.0, "gap_y": 7.8},  # open before the friction took hold
        {"reason": "max_displacement", "broken_s": -1.0},
        {"reason": "pairing_limit", "broken_s": -1.0, "slide_limit": 0.97},
    ],
)
def test_other_endings_carry_no_friction_bracket(end):
    p = _pull(end)
    assert p.mu_held is None and p.mu_slid_open is None and p.detail == ""


def test_a_press_that_closes_the_chamber_is_named_and_never_actuated():
    """The press before the actuation pushed the chamber's ceiling onto the substrate: the
    answer says so, with the height left, and has no curve."""
    end = {"reason": "press_failed", "press_code": "chamber_closed", "broken_s": -1.0}
    pressed = {"force": 1000.0, "top_u3": -0.6, "normal": 1000.0, "area": 186.0, "chamber": 60.0, "height_left": 0.08}
    p = _pull(end, pressed, ok=False)
    assert p.reason == "press_failed" and not p.detached and p.curve == [] and p.max_force_N is None
    assert "ceiling" in p.reason_text and "press less" in p.reason_text
    assert p.pressed == {"force_N": 1.0, "top_settlement_mm": -0.6, "normal_N": 1.0, "contact_area_mm2": 186.0,
                         "chamber_mm3": 60.0, "height_left": 0.08}  # fmt: skip
    assert p.to_json()["press_N"] == 1.0
