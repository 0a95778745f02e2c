"""Pull-off: how hard the tool can pull on an attached cup, straight off the substrate or
sideways, before the cup lets go.

The cup's base rests on the rigid plane in unilateral contact with Coulomb friction (the
hyperelastic fidelity's ``contact.idp``).  The channel is inflated to the load with the top
free, as in the attachment solve; then the top plane (the tool's mount) is held rigid and moved
along the pull's direction in controlled steps.  The chamber stays sealed, its gas following
Boyle's law, while the lip's contact is a closed ring around it; the walk stops at detachment:
when a gap runs from the chamber to the outside (``seal_open``), or when no node of the lip
sticks any more (``sliding``).  The detachment is bracketed by halving the last step, and no
state past it is reported.  docs/model.md, "Contact, seal and pull-off".
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field
from typing import Any

from cupflow.errors import DesignError
from cupflow.fidelities.hyperelastic.options import DEFAULT_MU, PULL_NEWTON, ContactOptions, NewtonOptions, PullPath
from cupflow.fidelities.hyperelastic.solve import run_pull
from cupflow.freefem import render
from cupflow.freefem.runner import Workdir
from cupflow.mesh import build_mesh
from cupflow.model.design import Design, Substrate
from cupflow.model.fidelity import Fidelity
from cupflow.model.ids import PULLS
from cupflow.model.loads import check_loads
from cupflow.model.result import LoadResult

#: The pull's directions: straight off the substrate, or along the chamber's major axis x.
DIRECTIONS: dict[str, tuple[float, float, float]] = {"normal": (0.0, 0.0, 1.0), "shear": (1.0, 0.0, 0.0)}

#: The mount's largest travel (mm) and first step (mm) when none is given.  design1 at 2 mm and
#: 16 kPa, pulled straight off: 0.8364 N at a first step of 0.01 mm and at 0.005 mm, 0.433 N at
#: 0.1 mm (docs/model.md, "Contact, seal and pull-off").
DEFAULT_MAX_MM = 5.0
DEFAULT_STEP_MM = 0.01

#: The largest press (N) before the actuation, a bound on the input only: design1's chamber
#: closes at a tenth of it on the 2 mm mesh (docs/model.md, "The press"), and the press's own
#: check (``chamber_closed``, mount.idp) stops any push that closes the chamber.
MAX_PRESS_N = 5.0

#: How a pull can end, in words (the script's codes; a Newton failure's codes are
#: cupflow.fidelities.hyperelastic.parse.REASONS).
ENDINGS = {
    "seal_open": "the seal opened: a gap runs from the chamber to the outside, the chamber vents",
    "sliding": "the lip slides: no node of it sticks any more (Coulomb's limit everywhere)",
    "max_displacement": "the mount reached the largest displacement asked for, still attached",
    "pairing_limit": "still attached, but the lip has slid along the soft slab as far as the fixed pairing of its "
    "faces with the slab's holds (half the lip's mean element edge): the largest force is a lower bound "
    "(docs/model.md, 'Where this ends')",
    "step_budget": "the budget of pull steps ran out, still attached",
    "not_actuated": "the actuation did not reach the load",
    "not_attached": "the cup is not attached when actuated: its seal is open (the chamber shrinks and lifts the lip, "
    "or the lip slides open as the friction takes hold)",
    "press_failed": "the press onto the substrate before the actuation could not be put on",
    "friction_hold": "the friction could not take hold of the actuated lip: as its coefficient came down to mu, "
    "Newton or the contact states stopped converging (docs/model.md, 'Contact, seal and pull-off')",
}

#: Endings that are a detachment.
DETACHED = frozenset({"seal_open", "sliding"})

if set(PULLS.values()) != set(DIRECTIONS):
    raise ImportError(f"the pull scenarios' directions {PULLS} are not the pull's, {sorted(DIRECTIONS)}")


@dataclass
class PullPoint:
    """One converged, sealed state of the pull.  Forces in N (the mount's force on the cup
    along the direction, the base's normal resultant), areas in mm^2 (undeformed): the lip's
    touching and slipping parts, and the wet part (the chamber's gas under the lifted lip), and
    the chamber's opening projected on the rigid plane;
    ``slide_mm``, the farthest a touching point of the lip has moved along the substrate's
    surface since the start (on the soft slab, relative to the slab's surface under it);
    ``node_depth_mm``, the deepest a base node sits below the substrate's surface: the contact
    holds the base faces' interior points, and the nodes between them can go below."""

    displacement_mm: float
    force_N: float
    dP_kPa: float
    dV_mm3: float
    contact_area_mm2: float
    slip_area_mm2: float
    normal_N: float
    open_nodes: int
    touching_nodes: int
    wet_area_mm2: float
    slide_mm: float = 0.0
    sealed: bool = True
    # the chamber's opening projected on the rigid plane, with the wet gap (mm^2; None on the soft
    # slab): the air pushes the cup onto the plane with -dP times it
    opening_mm2: float | None = None
    node_depth_mm: float = 0.0


@dataclass
class Pull:
    """A pull of one design: the actuated state, the curve, and how it ended."""

    direction: str
    load_kPa: float
    mu: float
    substrate: str
    attached: LoadResult
    curve: list[PullPoint]
    reason: str
    detached_at_mm: float | None
    where: tuple[float, float] | None
    timings: dict[str, float] = field(default_factory=dict)
    mesh: dict[str, Any] = field(default_factory=dict)
    detail: str = ""  # more on the ending: where the friction stopped taking hold
    # As the friction took hold of the actuated lip (its coefficient coming down to mu): the
    # smallest coefficient the lip held sealed at, and the largest it slid open at (None where
    # it held at mu, or did not get that far).  A cup not attached at mu needs between the two.
    mu_held: float | None = None
    mu_slid_open: float | None = None
    # the press before the actuation (N; 0, none) and the state it left, the chamber vented: the
    # top's mean settlement (mm, along z), the base's normal resultant (N), the touching area
    # and the chamber's volume the gas is sealed in
    press_N: float = 0.0
    pressed: dict[str, float] | None = None

    @property
    def detached(self) -> bool:
        return self.reason in DETACHED

    @property
    def max_force_N(self) -> float | None:
        """The largest force the cup resisted over the converged curve; None without one."""
        return max((p.force_N for p in self.curve), default=None) if self.curve else None

    @property
    def max_slide_mm(self) -> float | None:
        """The farthest a touching point of the lip slid along the substrate over the curve; on
        the soft slab the twin faces' pairing holds while this is small against the lip's elements."""
        return max((p.slide_mm for p in self.curve), default=None)

    @property
    def max_node_depth_mm(self) -> float | None:
        """The deepest a base node went below the substrate's surface over the curve (mm)."""
        return max((p.node_depth_mm for p in self.curve), default=None)

    @property
    def reason_text(self) -> str:
        from cupflow.fidelities.hyperelastic.parse import REASONS

        text = ENDINGS.get(self.reason) or REASONS.get(self.reason, self.reason)
        if self.reason not in ENDINGS and self.reason in REASONS:
            text += " even with the smallest pull step"
        return f"{text} ({self.detail})" if self.detail else text

    def to_json(self) -> dict[str, Any]:
        return {
            "fidelity": "hyperelastic",
            "direction": self.direction,
            "load_kPa": self.load_kPa,
            "mu": self.mu,
            "substrate": self.substrate,
            "attached": {
                "status": self.attached.status,
                "F_N": self.attached.F_N,
                "dP_kPa": self.attached.dP_kPa,
                "dV_mm3": self.attached.dV_mm3,
                "reason": self.attached.reason,
            },
            "max_force_N": self.max_force_N,
            "max_slide_mm": self.max_slide_mm,
            "max_node_depth_mm": self.max_node_depth_mm,
            "detached": self.detached,
            "detached_at_mm": self.detached_at_mm,
            "reason": self.reason,
            "reason_text": self.reason_text,
            "where_mm": list(self.where) if self.where else None,
            "mu_held": self.mu_held,
            "mu_slid_open": self.mu_slid_open,
            "press_N": self.press_N,
            "pressed": self.pressed,
            "curve": [asdict(p) for p in self.curve],
            "timings": self.timings,
        }


def check_direction(direction: str) -> tuple[float, float, float]:
    if direction not in DIRECTIONS:
        raise DesignError(f"pull direction {direction!r} is unknown; pick one of {', '.join(DIRECTIONS)}.")
    return DIRECTIONS[direction]


def check_pull(
    substrate: Substrate,
    load: float,
    direction: str = "normal",
    mu: float = DEFAULT_MU,
    fidelity: Fidelity | None = None,
    max_mm: float = DEFAULT_MAX_MM,
    step_mm: float = DEFAULT_STEP_MM,
    press_N: float = 0.0,
) -> tuple[float, Fidelity]:
    """Refuse what :func:`pull` cannot take, before anything is meshed (each message names the
    value and what is allowed); return the load as checked and the fidelity for the substrate."""
    check_direction(direction)
    fidelity = (fidelity or Fidelity()).for_substrate(substrate.kind).for_contact()
    if fidelity.name != "hyperelastic":
        raise DesignError(f"pull needs the hyperelastic fidelity (got {fidelity.name!r}).")
    (p,) = check_loads([load])
    for name, v in (("--max-pull", max_mm), ("--step", step_mm)):
        render.num(v)
        if not v > 0:
            raise DesignError(f"{name} = {v!r} mm must be positive.")
    if isinstance(press_N, bool) or not (
        isinstance(press_N, (int, float)) and math.isfinite(press_N) and 0.0 <= press_N <= MAX_PRESS_N
    ):
        raise DesignError(f"--press {press_N!r} N must be a force from 0 (no press) to {MAX_PRESS_N:g} N.")
    if step_mm > max_mm:
        raise DesignError(f"--step {step_mm!r} mm must not exceed --max-pull {max_mm!r} mm.")
    if not (isinstance(mu, (int, float)) and math.isfinite(mu) and 0.0 <= mu <= 10.0):
        raise DesignError(f"--mu {mu!r} must be a friction coefficient from 0 to 10.")
    if mu == 0.0:
        raise DesignError("--mu 0 leaves the pulled lip no grip at all; give a positive friction coefficient.")
    return p, fidelity


def pull(
    design: Design,
    substrate: Substrate,
    load: float,
    direction: str = "normal",
    mu: float = DEFAULT_MU,
    fidelity: Fidelity | None = None,
    max_mm: float = DEFAULT_MAX_MM,
    step_mm: float = DEFAULT_STEP_MM,
    press_N: float = 0.0,
    workdir: str | os.PathLike[str] | None = None,
    keep: str | os.PathLike[str] | None = None,
    templates: str | os.PathLike[str] | None = None,
    timeout: float | None = None,
    newton: NewtonOptions = PULL_NEWTON,
) -> Pull:
    """Actuate ``design`` to ``load`` (kPa) and pull its mount along ``direction`` until it
    detaches or has moved ``max_mm``, the top pressed onto the substrate by ``press_N``
    newtons from before the actuation (a preload); ``newton``: the Newton options of both (run_pull)."""
    p, fidelity = check_pull(substrate, load, direction, mu, fidelity, max_mm, step_mm, press_N)
    vec = DIRECTIONS[direction]
    contact = ContactOptions(mu=float(mu))
    path = PullPath(
        direction=vec,
        max_mm=float(max_mm),
        step_mm=float(step_mm),
        step_max_mm=max(float(step_mm), 0.5),
        tol_mm=min(0.01, float(step_mm) / 4),
        press_N=float(press_N),
    )
    t0 = time.perf_counter()
    with Workdir(workdir) as wd:
        info = build_mesh(design, substrate, fidelity, wd / render.MESH_FILE, contact=True)
        report = run_pull(
            design,
            substrate,
            p,
            fidelity,
            wd,
            info,
            contact=contact,
            pull=path,
            keep=keep,
            templates=templates,
            timeout=timeout,
            t0=t0,
            options=newton,
        )
    return _from_record(report, direction, p, float(mu), substrate, float(press_N))


def _from_record(
    report: Any, direction: str, load: float, mu: float, substrate: Substrate, press_N: float = 0.0
) -> Pull:
    from cupflow.fidelities.hyperelastic.parse import REASONS

    rec = report.record
    attached = report.results[0]
    curve = []
    for d in rec.pull:
        curve.append(
            PullPoint(
                displacement_mm=float(d["s"]),
                force_N=float(d["force"]) / 1000.0,  # kPa mm^2 = mN
                dP_kPa=float(d["dP"]),
                dV_mm3=float(d["dV"]),
                contact_area_mm2=float(d["area"]),
                slip_area_mm2=float(d["slip_area"]),
                normal_N=float(d["normal"]) / 1000.0,
                open_nodes=int(d["open"]),
                touching_nodes=int(d["touching"]),
                wet_area_mm2=float(d.get("wet_area", 0.0)),
                slide_mm=float(d.get("slide", 0.0)),
                node_depth_mm=float(d.get("node_depth", 0.0)),
                opening_mm2=float(d["opening"]) if "opening" in d else None,
            )
        )
    end = rec.pull_end
    reason = str(end.get("reason", "not_actuated"))
    if not attached.ok and reason != "press_failed":
        reason = "not_actuated"
    detail = ""
    held = _positive(end.get("held_mu"))
    slid_open = _positive(end.get("lost_mu"))
    if reason == "friction_hold" and isinstance(end.get("release_mu"), float):
        code = str(end.get("release_code", ""))
        detail = f"stopped at mu {end['release_mu']:g}: {REASONS.get(code, code)}"
        if held is not None:
            detail += f"; the lip held at mu {held:.3g}"
    if reason == "press_failed":
        code = str(end.get("press_code", ""))
        detail = REASONS.get(code, code)
    if reason == "not_attached" and slid_open is not None:
        detail = f"the lip slid open as the friction took hold, at mu {slid_open:.3g}"
        if held is not None:
            detail += f"; it held at mu {held:.3g}"
    broken = end.get("broken_s")
    detached_at = float(broken) if reason in DETACHED and isinstance(broken, float) and broken > 0 else None
    where = None
    if isinstance(end.get("gap_x"), float) and reason in ("seal_open", "not_attached"):
        where = (float(end["gap_x"]), float(end["gap_y"]))
    return Pull(
        direction=direction,
        load_kPa=load,
        mu=mu,
        substrate=substrate.kind,
        attached=attached,
        curve=curve if attached.ok else [],
        reason=reason,
        detached_at_mm=detached_at,
        where=where,
        timings=dict(report.timings),
        mesh=dict(report.mesh),
        detail=detail,
        # the script writes them only where the friction could not take hold (its not_attached
        # or friction_hold), after an actuation that reached the load
        mu_held=held,
        mu_slid_open=slid_open,
        press_N=press_N,
        pressed=_pressed(rec.pull_pressed),
    )


def _pressed(d: dict[str, Any]) -> dict[str, float] | None:
    """The state the press left before the actuation (the script's ``pull_pressed`` line); None without one."""
    if not d:
        return None
    return {
        "force_N": float(d["force"]) / 1000.0,
        "top_settlement_mm": float(d["top_u3"]),
        "normal_N": float(d["normal"]) / 1000.0,
        "contact_area_mm2": float(d["area"]),
        "chamber_mm3": float(d["chamber"]),
        # the chamber's height left under the press: the ceiling's lowest point above the floor,
        # over the ceiling's height
        "height_left": float(d["height_left"]),
    }


def _positive(v: object) -> float | None:
    """A coefficient from the script's record: the script writes -1 for none."""
    return float(v) if isinstance(v, float) and v > 0 else None


def plot_pull(result: Pull, title: str, path: str, *, dpi: int = 150) -> str:
    """The pull's force against the mount's displacement with the detachment marked; below it,
    the suction -dP and the lip's contact area."""
    from matplotlib.figure import Figure

    from cupflow.analysis.plots import check_format, save

    check_format(path)
    fig = Figure(figsize=(6.4, 6.0), layout="constrained")
    top, low = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    s = [p.displacement_mm for p in result.curve]
    top.plot(s, [p.force_N for p in result.curve], "-o", color="#21468b", ms=3, lw=1.6, label="force on the mount")
    if result.attached.ok and result.attached.F_N is not None:
        top.axhline(
            result.attached.F_N, color="0.45", ls=":", lw=1.2, label=f"attachment F {result.attached.F_N:.3g} N"
        )
    if result.max_force_N is not None:
        k = max(range(len(s)), key=lambda i: result.curve[i].force_N)
        top.plot(
            [s[k]],
            [result.max_force_N],
            "D",
            color="#b3541e",
            ms=6,
            zorder=5,
            label=f"largest {result.max_force_N:.3g} N",
        )
    if result.detached_at_mm is not None:
        top.axvline(
            result.detached_at_mm,
            color="#a50f15",
            ls="--",
            lw=1.2,
            label=f"{result.reason.replace('_', ' ')} at {result.detached_at_mm:.3g} mm",
        )
    elif s:
        top.plot(
            [s[-1]],
            [result.curve[-1].force_N],
            "s",
            color="0.3",
            ms=6,
            label=ENDINGS.get(result.reason, result.reason)[:40],
        )
    top.set_ylabel(f"{result.direction} force (N)")
    top.axhline(0, color="0.6", lw=0.8)
    top.grid(alpha=0.3)
    top.legend(fontsize=8, loc="best")
    top.set_title(title, fontsize=9)
    low.plot(s, [-p.dP_kPa for p in result.curve], "-", color="#21468b", lw=1.4, label="suction -dP (kPa)")
    low.set_ylabel("suction -dP (kPa)")
    low.set_xlabel("mount displacement (mm)")
    low.grid(alpha=0.3)
    area = low.twinx()
    area.plot(s, [p.contact_area_mm2 for p in result.curve], "--", color="#3a7d44", lw=1.4, label="contact area (mm^2)")
    area.set_ylabel("lip contact area (mm^2)", color="#3a7d44")
    if result.detached_at_mm is not None:
        low.axvline(result.detached_at_mm, color="#a50f15", ls="--", lw=1.2)
    low.set_xlim(left=0)
    return str(save(top, path, dpi=dpi))
