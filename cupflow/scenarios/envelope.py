"""The ballooning envelope: the attachment force against the actuation load, from 0 to ballooning.

Below some load the force grows about linearly with the load; past it the channel's top wall
balloons, the force grows ever faster, and at the limit point the channel's compliance grows
without bound (the hyperelastic walk stops there, ``NewtonOptions.limit_ratio``).
:func:`p_crit` is where the growth stops being about linear (docs/model.md, "The ballooning
envelope"): the first load where the force's slope dF/dp reaches ``slope_factor`` times its
small-load value.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from cupflow.errors import DesignError
from cupflow.model.design import Design, Substrate
from cupflow.model.fidelity import Fidelity
from cupflow.model.loads import MAX_LOAD_KPA
from cupflow.model.result import LoadResult

#: p_crit's k: the force's slope at p_crit is this many times its small-load value.  2 is
#: where a load step buys twice the force it bought at small loads: still a controllable
#: response, and well before the limit point (design1 on the uniform 2 mm mesh, 1 kPa steps:
#: p_crit 6.0 kPa rigid and 6.8 kPa soft, the limit point above 19 kPa on both).
DEFAULT_SLOPE_FACTOR = 2.0

#: The walk's load step (kPa) and its largest load.
DEFAULT_STEP_KPA = 1.0
DEFAULT_MAX_LOAD_KPA = MAX_LOAD_KPA

#: The reason code of a hyperelastic load that fails at the limit point
#: (cupflow.fidelities.hyperelastic.parse.REASONS).
LIMIT_POINT_CODE = "limit_point"


def is_limit_point(result: LoadResult) -> bool:
    """Did this load fail because the walk reached the limit point (the channel balloons)?"""
    return result.extras.get("reason_code") == LIMIT_POINT_CODE


@dataclass
class Envelope:
    """F against the load, with where it stops being about linear and where the walk ended.

    ``p_crit_kPa``: the load where dF/dp reaches ``slope_factor`` times
    ``small_load_slope_N_per_kPa`` (the secant from rest to the first load), by linear
    interpolation of the slopes between converged loads; None when the walk never got
    there (``note`` says why).  ``limit_kPa``: the walk's last converged load before the
    limit point (a lower bound of it: no load step above it converges), when the walk
    reached one; ``stopped_kPa`` and ``stopped_reason``: the first load not reached, for
    any reason.
    """

    curve: list[LoadResult]
    slope_factor: float
    small_load_slope_N_per_kPa: float | None
    p_crit_kPa: float | None
    limit_kPa: float | None
    stopped_kPa: float | None
    stopped_reason: str
    note: str = ""
    slopes: list[tuple[float, float]] = field(default_factory=list)  # (mid load, dF/dp)

    @property
    def stopped_at_limit_point(self) -> bool:
        return self.limit_kPa is not None

    @property
    def points(self) -> list[tuple[float, float]]:
        """The converged curve from rest: (0, 0), then (load, F) of each ok load."""
        return curve_points(self.curve)

    def force_at(self, p: float) -> float | None:
        """F at load ``p`` (kPa), interpolated linearly between converged loads (from 0 at rest);
        None outside the converged range."""
        pts = self.points
        if p < 0 or p > pts[-1][0]:
            return None
        for (p0, f0), (p1, f1) in itertools.pairwise(pts):
            if p0 <= p <= p1:
                return f0 + (f1 - f0) * (p - p0) / (p1 - p0)
        return None

    def to_json(self) -> dict[str, Any]:
        return {
            "p_crit_kPa": self.p_crit_kPa,
            "slope_factor": self.slope_factor,
            "small_load_slope_N_per_kPa": self.small_load_slope_N_per_kPa,
            "limit_point_reached": self.limit_kPa is not None,
            "stopped_at_limit_point": self.stopped_at_limit_point,
            "limit_kPa": self.limit_kPa,
            "stopped_kPa": self.stopped_kPa,
            "stopped_reason": self.stopped_reason,
            "note": self.note,
            "curve": [r.to_json() for r in self.curve],
        }


def walk_loads(max_load: float = DEFAULT_MAX_LOAD_KPA, step: float = DEFAULT_STEP_KPA) -> list[float]:
    """The walk's loads: step, 2 step, ..., up to max_load (kPa), checked."""
    for name, value in (("--max-load", max_load), ("--step", step)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise DesignError(f"{name} {value}: give a load in kPa above 0.")
    if max_load > MAX_LOAD_KPA:
        raise DesignError(
            f"--max-load {max_load:g} kPa is above the largest load cupflow solves, {MAX_LOAD_KPA:g} kPa."
        )
    if step > max_load:
        raise DesignError(f"--step {step:g} kPa is above --max-load {max_load:g} kPa: give a smaller step.")
    n = math.floor(max_load / step + 1e-9)
    loads = [round(step * i, 9) for i in range(1, n + 1)]
    if max_load - loads[-1] > 1e-9:
        loads.append(float(max_load))
    return loads


def curve_points(curve: Sequence[LoadResult]) -> list[tuple[float, float]]:
    """(0, 0) at rest, then (load, F) of each ok load of ``curve``, ascending."""
    ok = sorted((r for r in curve if r.ok and r.F_N is not None), key=lambda r: r.p_in_kPa)
    return [(0.0, 0.0), *((r.p_in_kPa, float(r.F_N)) for r in ok)]  # type: ignore[arg-type]


def check_slope_factor(slope_factor: float) -> None:
    if not (math.isfinite(slope_factor) and slope_factor > 1):
        raise DesignError(f"--slope-factor {slope_factor:g}: give a factor above 1.")


def p_crit(curve: Sequence[LoadResult], slope_factor: float = DEFAULT_SLOPE_FACTOR) -> Envelope:
    """The envelope of a walked curve (ascending loads): p_crit, the limit point, where it stopped."""
    check_slope_factor(slope_factor)
    rows = sorted(curve, key=lambda r: r.p_in_kPa)
    ok: list[LoadResult] = []
    stopped: LoadResult | None = None
    for r in rows:
        if r.ok and r.F_N is not None and stopped is None:
            ok.append(r)
        elif stopped is None:
            stopped = r
    limit = None
    if stopped is not None and is_limit_point(stopped):
        # the walk's last converged state, between the loads asked for: a lower bound of the limit point
        last = stopped.extras.get("last_converged_p_in_kPa")
        limit = float(last) if isinstance(last, int | float) else (ok[-1].p_in_kPa if ok else None)
    env = Envelope(
        list(rows),
        slope_factor,
        None,
        None,
        limit,
        stopped.p_in_kPa if stopped else None,
        stopped.reason if stopped else "",
    )
    if not ok:
        env.note = "no load converged: no envelope"
        return env
    pts = curve_points(ok)
    s0 = pts[1][1] / pts[1][0]
    env.small_load_slope_N_per_kPa = s0
    if s0 == 0:
        env.note = "the force does not grow at small loads: p_crit is undefined"
        return env
    env.slopes = [((p0 + p1) / 2, (f1 - f0) / (p1 - p0)) for (p0, f0), (p1, f1) in itertools.pairwise(pts)]
    target = slope_factor * s0
    ratio = [(m, s / s0) for m, s in env.slopes]
    for (m0, r0), (m1, r1) in itertools.pairwise(ratio):
        if r0 < slope_factor <= r1:
            env.p_crit_kPa = m0 + (m1 - m0) * (slope_factor - r0) / (r1 - r0)
            return env
    if ratio and ratio[0][1] >= slope_factor:
        env.p_crit_kPa = ratio[0][0]
        env.note = "the slope reached the factor within the first steps: a smaller --step places p_crit better"
        return env
    last = pts[-1][0]
    env.note = f"dF/dp stayed below {slope_factor:g} x its small-load value ({target:.4g} N/kPa) up to {last:g} kPa"
    if stopped is not None:
        env.note += f"; the walk stopped at {stopped.p_in_kPa:g} kPa: {stopped.reason}"
    return env


def envelope(
    design: Design,
    fidelity: Fidelity,
    substrate: Substrate,
    *,
    max_load: float = DEFAULT_MAX_LOAD_KPA,
    step: float = DEFAULT_STEP_KPA,
    slope_factor: float = DEFAULT_SLOPE_FACTOR,
    timeout: float | None = None,
    keep: str | None = None,
) -> Envelope:
    """Walk ``design`` from rest to ``max_load`` in steps of ``step`` kPa (one hyperelastic run,
    which stops at the limit point) and measure its envelope."""
    if fidelity.name != "hyperelastic":
        raise DesignError(
            f"the envelope needs the hyperelastic fidelity (given {fidelity.name}): the linear F grows "
            "linearly with the load by construction, so it has no p_crit."
        )
    loads = walk_loads(max_load, step)
    check_slope_factor(slope_factor)  # before any solve
    from cupflow.solve import solve

    report = solve(design, loads, fidelity=fidelity, substrate=substrate, timeout=timeout, keep=keep)
    return p_crit(report.results, slope_factor)


#: The column names ``--measured`` accepts for a measured point's load and force.
MEASURED_LOAD_COLUMNS = ("load_kPa", "p_in_kPa", "p_kPa", "load")
MEASURED_FORCE_COLUMNS = ("force_N", "F_N", "force")


def read_measured(path: str) -> list[tuple[float, float]]:
    """Measured (load kPa, force N) points from a CSV with a header naming its columns
    (a load column: one of MEASURED_LOAD_COLUMNS; a force column: one of MEASURED_FORCE_COLUMNS)."""
    import csv

    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
            header = [h.strip() for h in (rows[0].keys() if rows else [])]
    except OSError as err:
        raise DesignError(f"--measured {path!r}: cannot read it ({err.strerror or err}).") from err
    except (UnicodeDecodeError, csv.Error) as err:
        raise DesignError(f"--measured {path!r} is not a CSV text file: {err}.") from err
    if not rows:
        raise DesignError(f"--measured {path!r} has no rows: give a header line and one (load, force) row per point.")

    def column(names: tuple[str, ...], what: str) -> str:
        for h in header:
            if h in names:
                return h
        raise DesignError(
            f"--measured {path!r} has no {what} column: its header is {', '.join(header)}; "
            f"name the {what} column one of {', '.join(names)}."
        )

    lc, fc = column(MEASURED_LOAD_COLUMNS, "load"), column(MEASURED_FORCE_COLUMNS, "force")
    points = []
    for i, row in enumerate(rows, start=2):
        row = {k.strip(): v for k, v in row.items() if k is not None}
        try:
            p, f = float(row[lc]), float(row[fc])
        except (TypeError, ValueError):
            raise DesignError(
                f"--measured {path!r} line {i}: {row.get(lc)!r}, {row.get(fc)!r} is not a pair of numbers."
            ) from None
        if not (math.isfinite(p) and math.isfinite(f)) or p < 0:
            raise DesignError(f"--measured {path!r} line {i}: load {p:g} kPa, force {f:g} N; loads are 0 or more.")
        points.append((p, f))
    return points


def plot_envelope(
    env: Envelope, title: str, path: str, *, measured: Sequence[tuple[float, float]] = (), dpi: int = 150
) -> str:
    """F against the load, the small-load line, p_crit and the limit point marked, measured points."""
    from cupflow.analysis.plots import check_format, new_axes, save

    check_format(path)
    ax = new_axes((6.4, 4.4))
    pts = env.points
    ax.plot([p for p, _ in pts], [f for _, f in pts], "-o", color="#21468b", ms=3, lw=1.6, label="cupflow")
    if env.small_load_slope_N_per_kPa is not None and len(pts) > 1:
        top = pts[-1][0]
        s0 = env.small_load_slope_N_per_kPa
        ax.plot([0, top], [0, s0 * top], ":", color="0.45", lw=1.2, label="small-load slope")
    if env.p_crit_kPa is not None:
        f_crit = env.force_at(env.p_crit_kPa) or 0.0
        ax.axvline(env.p_crit_kPa, color="#b3541e", ls="--", lw=1.2)
        ax.plot(
            [env.p_crit_kPa],
            [f_crit],
            "D",
            color="#b3541e",
            ms=6,
            zorder=5,
            label=f"p_crit {env.p_crit_kPa:.3g} kPa (dF/dp = {env.slope_factor:g} x small-load)",
        )
    if env.limit_kPa is not None:
        ax.plot(
            [pts[-1][0]],
            [pts[-1][1]],
            "X",
            color="#a50f15",
            ms=9,
            zorder=6,
            label=f"limit point above {env.limit_kPa:.4g} kPa",
        )
    elif env.stopped_kPa is not None:
        ax.plot(
            [pts[-1][0]],
            [pts[-1][1]],
            "s",
            color="0.3",
            ms=6,
            zorder=6,
            label=f"walk stopped before {env.stopped_kPa:g} kPa",
        )
    if measured:
        ax.plot([p for p, _ in measured], [f for _, f in measured], "o", mfc="none", mec="k", ms=6, label="measured")
    ax.axhline(0, color="0.6", lw=0.8)
    ax.set_xlabel("actuation load p_in (kPa)")
    ax.set_ylabel("attachment force F (N)")
    ax.set_xlim(left=0)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    return str(save(ax, path, dpi=dpi))
