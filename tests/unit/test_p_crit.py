"""The ballooning envelope's p_crit, load walk and measured points (no FreeFEM)."""

from __future__ import annotations

import math

import pytest

from cupflow.errors import DesignError
from cupflow.model.result import LoadResult
from cupflow.scenarios.envelope import p_crit, read_measured, walk_loads


def _curve(force, loads, limit_at=None):
    """LoadResults of F = force(p); from ``limit_at`` on, failed at the limit point."""
    out = []
    for p in loads:
        if limit_at is not None and p >= limit_at:
            code = "limit_point" if not out or out[-1].ok else "not_reached"
            extras = {"reason_code": code}
            if code == "limit_point":
                extras["last_converged_p_in_kPa"] = limit_at - 0.3
            out.append(LoadResult(p, "failed", reason=code, extras=extras))
        else:
            out.append(LoadResult(p, "ok", dV_mm3=1.0, dP_kPa=-1.0, F_N=force(p)))
    return out


@pytest.mark.parametrize("k", [1.5, 2.0, 4.0])
def test_p_crit_of_a_balloon_law_is_its_closed_form(k):
    """F = a p / (1 - p / p_lim) has dF/dp = a / (1 - p / p_lim)^2: its slope reaches k times the
    small-load slope a at p = p_lim (1 - 1 / sqrt(k)).  Fine steps find it within a step."""
    a, p_lim, h = 0.015, 20.0, 0.05
    loads = [h * i for i in range(1, int(19.5 / h))]
    env = p_crit(_curve(lambda p: a * p / (1 - p / p_lim), loads), slope_factor=k)
    exact = p_lim * (1 - 1 / math.sqrt(k))
    assert env.p_crit_kPa == pytest.approx(exact, abs=2 * h)
    assert env.small_load_slope_N_per_kPa == pytest.approx(a, rel=0.01)
    assert env.limit_kPa is None and env.stopped_kPa is None


def test_a_linear_force_has_no_p_crit_and_the_limit_point_is_reported():
    loads = [float(p) for p in range(1, 31)]
    env = p_crit(_curve(lambda p: 0.02 * p, loads, limit_at=25.0), slope_factor=2.0)
    assert env.p_crit_kPa is None and "stayed below 2" in env.note
    assert env.limit_kPa == pytest.approx(24.7) and env.stopped_kPa == 25.0
    assert env.stopped_at_limit_point
    assert env.force_at(12.5) == pytest.approx(0.25) and env.force_at(26.0) is None


def test_a_walk_stopped_by_another_failure_is_not_a_limit_point():
    loads = [1.0, 2.0, 3.0]
    curve = [
        *_curve(lambda p: 0.01 * p, loads[:2]),
        LoadResult(3.0, "failed", reason="an element inverted", extras={"reason_code": "inversion"}),
    ]
    env = p_crit(curve)
    assert env.limit_kPa is None and env.stopped_kPa == 3.0 and not env.stopped_at_limit_point
    assert "element inverted" in env.stopped_reason


def test_no_converged_load_gives_no_envelope():
    env = p_crit([LoadResult(1.0, "failed", reason="x")])
    assert env.p_crit_kPa is None and env.small_load_slope_N_per_kPa is None and "no load converged" in env.note


@pytest.mark.parametrize("k", [1.0, 0.5, float("nan")])
def test_slope_factor_must_exceed_one(k):
    with pytest.raises(DesignError, match="slope-factor"):
        p_crit(_curve(lambda p: p, [1.0, 2.0]), slope_factor=k)


def test_walk_loads():
    assert walk_loads(10, 2.5) == [2.5, 5.0, 7.5, 10.0]
    assert walk_loads(5, 2) == [2.0, 4.0, 5.0]
    with pytest.raises(DesignError, match="--max-load 60 kPa is above"):
        walk_loads(60, 1)
    with pytest.raises(DesignError, match="--step -1"):
        walk_loads(10, -1)
    with pytest.raises(DesignError, match="--step 20 kPa is above --max-load 10"):
        walk_loads(10, 20)


def test_measured_points(tmp_path):
    good = tmp_path / "m.csv"
    good.write_text("load_kPa,force_N,note\n2,0.03,a\n9, 0.2 ,b\n")
    assert read_measured(str(good)) == [(2.0, 0.03), (9.0, 0.2)]
    bad = tmp_path / "bad.csv"
    bad.write_text("pressure,N\n2,0.03\n")
    with pytest.raises(DesignError, match="no load column: its header is pressure, N; name the load column"):
        read_measured(str(bad))
    worse = tmp_path / "worse.csv"
    worse.write_text("load_kPa,force_N\n2,abc\n")
    with pytest.raises(DesignError, match="line 2: '2', 'abc' is not a pair of numbers"):
        read_measured(str(worse))
    empty = tmp_path / "e.csv"
    empty.write_text("load_kPa,force_N\n")
    with pytest.raises(DesignError, match="has no rows"):
        read_measured(str(empty))
