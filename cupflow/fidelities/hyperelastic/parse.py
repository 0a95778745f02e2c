"""The hyperelastic script's result file, parsed, and its loads turned into LoadResults."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cupflow.errors import SolveError
from cupflow.model.result import LoadResult, attachment_force

RESULT_FILE = "result.txt"


#: Human-readable meaning of the template's reason codes.
REASONS = {
    "ok": "converged",
    "inversion": "an element inverted (det F <= 0 at a quadrature point)",
    "diverged": "Newton diverged",
    "maxit": "Newton did not converge within the iteration limit",
    "solver_error": "the linear solver failed (or gave NaN)",
    "step_budget": "the budget of load steps ran out",
    "jump": "each load step converged only on another branch (a jump in the compliance of more than "
    "limit_ratio times the last step's: snap-through)",
    "limit_point": "a limit point: the channel's compliance grew without bound (it balloons) and no larger load "
    "has a nearby equilibrium",
    "not_reached": "an earlier load was not reached",
    "contact": "the contact's active set did not settle (nodes kept opening and closing)",
    "press_failed": "the press onto the substrate before the actuation found no state",
    "chamber_closed": "the press pushes the chamber's ceiling to within a tenth of its height of the substrate, "
    "where it would touch it (a contact the model does not have): press less",
}


@dataclass
class RunRecord:
    """Everything the script wrote, parsed."""

    header: dict[str, Any] = field(default_factory=dict)
    loads: list[dict[str, Any]] = field(default_factory=list)
    newton: list[tuple[int, float, int, float, float, float, float]] = field(default_factory=list)
    steps: list[tuple[int, float, float, str, int]] = field(default_factory=list)
    probes: dict[int, list[tuple[float, float, float]]] = field(default_factory=dict)
    stress: dict[int, list[float]] = field(default_factory=dict)
    fdcheck: list[tuple[float, float, float, float]] = field(default_factory=list)
    linear: dict[str, float] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)
    # every timing line in order (``timing`` is the last): a pull writes one after its actuation
    # and one at its end
    timing_lines: list[dict[str, float]] = field(default_factory=list)
    # contact and pull (pull.idp): the base's and the mount's counts, each converged pull step,
    # each tried step, each pass of the active set, and how the pull ended
    contact: dict[str, Any] = field(default_factory=dict)
    mount: dict[str, Any] = field(default_factory=dict)
    pull: list[dict[str, Any]] = field(default_factory=list)
    pull_steps: list[tuple[float, float, str, int]] = field(default_factory=list)
    contact_passes: list[tuple[int, float, int, int, int, int, float, float]] = field(default_factory=list)
    pull_end: dict[str, Any] = field(default_factory=dict)
    pull_pressed: dict[str, Any] = field(default_factory=dict)  # the state the press before a pull left
    pull_detach: list[dict[str, Any]] = field(default_factory=list)  # each state found detached while bracketing
    # "contact_load": the plane's resultants per load; "contact_node" rows:
    # (record index, node, x, y, gap (mm; above the plane or the slab's twin node), touching)
    contact_loads: dict[int, dict[str, Any]] = field(default_factory=dict)
    contact_nodes: list[tuple[float, ...]] = field(default_factory=list)
    # per load record: the smallest det F of its state (a failed load's: the last converged
    # state's) and that quadrature point's undeformed position (mm)
    min_detF_at: dict[int, tuple[float, float, float, float]] = field(default_factory=dict)
    done: bool = False

    def residual_history(self, load_index: int | None = None) -> list[list[float]]:
        """Residual sequences, one list per Newton solve (optionally of one load)."""
        out: list[list[float]] = []
        for li, _p, it, r, *_ in self.newton:
            if load_index is not None and li != load_index:
                continue
            if it == 0:
                out.append([])
            if out:
                out[-1].append(r)
        return out


def _pairs(tokens: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in zip(tokens[0::2], tokens[1::2], strict=False):
        try:
            out[k] = float(v)
        except ValueError:
            out[k] = v
    return out


def _float(s: str) -> float:
    try:
        return float(s)
    except ValueError:
        return math.nan


def parse_result(path: str | os.PathLike[str]) -> RunRecord:
    rec = RunRecord()
    try:
        text = Path(path).read_text(errors="replace")
    except OSError as err:
        raise SolveError(f"no result file {path}: {err}") from err
    for line in text.splitlines():
        tok = line.split()
        if not tok:
            continue
        kind = tok[0]
        try:
            if kind == "load":
                d = _pairs(tok[2:])
                d["index"] = int(tok[1])
                rec.loads.append(d)
            elif kind == "newton":
                rec.newton.append(
                    (
                        int(tok[1]),
                        _float(tok[2]),
                        int(tok[3]),
                        _float(tok[4]),
                        _float(tok[5]),
                        _float(tok[6]),
                        _float(tok[7]),
                    )
                )
            elif kind == "step":
                rec.steps.append((int(tok[1]), _float(tok[2]), _float(tok[3]), tok[4], int(tok[5])))
            elif kind == "probe":
                rec.probes.setdefault(int(tok[1]), []).append((_float(tok[3]), _float(tok[4]), _float(tok[5])))
            elif kind == "stressF":
                rec.stress[int(tok[1])] = [_float(t) for t in tok[2:]]
            elif kind == "fdcheck":
                rec.fdcheck.append(tuple(_float(t) for t in tok[1:5]))  # type: ignore[arg-type]
            elif kind == "linear":
                rec.linear = {k: float(v) for k, v in _pairs(tok[1:]).items()}
            elif kind == "timing":
                rec.timing = {k: float(v) for k, v in _pairs(tok[1:]).items()}
                rec.timing_lines.append(rec.timing)
            elif kind == "pull":
                d = _pairs(tok[2:])
                d["index"] = int(tok[1])
                rec.pull.append(d)
            elif kind == "pull_step":
                rec.pull_steps.append((_float(tok[1]), _float(tok[2]), tok[3], int(tok[4])))
            elif kind == "contact_pass":
                a = tok[1:]
                rec.contact_passes.append(
                    (int(a[0]), _float(a[1]), int(a[2]), int(a[3]), int(a[4]), int(a[5]), _float(a[6]), _float(a[7]))
                )
            elif kind == "pull_detach":
                rec.pull_detach.append(_pairs(tok[1:]))
            elif kind == "pull_pressed":
                rec.pull_pressed = _pairs(tok[1:])
            elif kind == "pull_press":
                pass  # each press step: read in the log, not a state of the curve
            elif kind == "pull_end":
                rec.pull_end = _pairs(tok[1:])
            elif kind == "min_detF_at":
                j, x, y, z = (_float(t) for t in tok[2:6])
                rec.min_detF_at[int(tok[1])] = (j, x, y, z)
            elif kind == "contact_load":
                rec.contact_loads[int(tok[1])] = _pairs(tok[2:])
            elif kind == "contact_node":
                rec.contact_nodes.append(tuple(_float(t) for t in tok[1:]))
            elif kind in ("contact", "mount"):
                setattr(rec, kind, _pairs(tok[1:]))
            elif kind == "status":
                rec.done = len(tok) > 1 and tok[1] == "done"
            else:
                key, _, value = line.strip().partition(" ")
                try:
                    rec.header[key] = float(value)
                except ValueError:
                    rec.header[key] = value.strip()
        except (IndexError, ValueError) as err:
            raise SolveError(f"malformed line in {path}: {line!r} ({err})") from err
    return rec


def load_results(rec: RunRecord, loads: Sequence[float], V0: float, area: float, why_missing: str) -> list[LoadResult]:
    by_p: dict[float, dict[str, Any]] = {}
    for d in rec.loads:
        by_p[round(float(d["p_in"]), 9)] = d
    out = []
    for p in loads:
        found = by_p.get(round(float(p), 9))
        if found is None:
            out.append(LoadResult(p_in_kPa=float(p), status="failed", V0_mm3=V0, reason=why_missing))
            continue
        d = found
        its = int(d.get("iterations", 0))
        steps = int(d.get("steps", 0))
        mj = d.get("min_detF")
        mj = float(mj) if isinstance(mj, float) and math.isfinite(mj) else None
        extras: dict[str, Any] = {
            k: d[k] for k in ("Vchamber", "Vchamber_full", "dVchannel", "slope_channel", "residual_V") if k in d
        }
        if isinstance(d.get("lift"), float):
            extras["lift_mm"] = d["lift"]  # soft substrate: u_z of the slab's surface at (0, 0, 0)
        at = rec.min_detF_at.get(int(d["index"]))
        if at is not None and not all(math.isfinite(v) for v in at):
            at = None
        if at is not None:
            extras["min_detF_at_mm"] = [at[1], at[2], at[3]]
        ok = d.get("converged") == 1.0
        dV, dP = d.get("dV"), d.get("dP")
        finite = isinstance(dV, float) and isinstance(dP, float) and math.isfinite(dV) and math.isfinite(dP)
        if ok and finite:
            assert isinstance(dV, float) and isinstance(dP, float)
            out.append(
                LoadResult(
                    p_in_kPa=float(p),
                    status="ok",
                    dV_mm3=float(dV),
                    dP_kPa=float(dP),
                    F_N=attachment_force(float(dP), area),
                    V0_mm3=V0,
                    iterations=its,
                    load_steps=steps,
                    residual=float(d["residual"]) if isinstance(d.get("residual"), float) else None,
                    min_detF=mj,
                    extras=extras,
                )
            )
        else:
            code = str(d.get("reason", "unknown")) if ok is False or not finite else "non-finite result"
            if ok and not finite:
                code = "solver_error"
            text = REASONS.get(code, code)
            last = d.get("last_p")
            if code != "not_reached":
                step = d.get("last_step")
                if isinstance(step, float) and step > 0.0:
                    text += f" on a load step of {step:.4g} kPa"
                if isinstance(last, float):
                    text += f"; last converged load {last:g} kPa"
                    if last != 0.0 and at is not None:
                        # a fold or a crease that stops the walk collapses the elements where it sits
                        text += f", its smallest det F {at[0]:.3g} at ({at[1]:.2f}, {at[2]:.2f}, {at[3]:.2f}) mm"
            if code == "limit_point":
                text += (
                    f" (channel compliance dV_channel/dp_in {d.get('slope_channel', math.nan):.4g} mm^3/kPa, "
                    f"initially {d.get('slope_channel0', math.nan):.4g})"
                )
            extras["reason_code"] = code
            mt = d.get("min_detF_last_trial")
            if isinstance(mt, float):
                extras["min_detF_last_trial"] = mt
            mc = d.get("min_detF_converged")
            mj = float(mc) if isinstance(mc, float) and 0.0 < mc < 1e29 else None
            if isinstance(last, float):
                extras["last_converged_p_in_kPa"] = last
            out.append(
                LoadResult(
                    p_in_kPa=float(p),
                    status="failed",
                    V0_mm3=V0,
                    reason=text,
                    iterations=its,
                    load_steps=steps,
                    min_detF=mj,
                    extras=extras,
                )
            )
    return out
