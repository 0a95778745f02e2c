"""Content-hash case ids (signac-style state-point hashes).

A case is one design at one input pressure on one substrate at one fidelity.
Its id is the SHA-256 of the sorted, compact JSON of everything that decides
its numbers, plus :data:`cupflow.MODEL_VERSION`, truncated to 16 hex digits.
The design's ``name`` is a label and takes no part.  A re-run therefore knows
which cases are already stored, and a changed model never reuses stale ones.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any

from cupflow.errors import SpecError
from cupflow.model.design import Design, Substrate
from cupflow.model.fidelity import Fidelity
from cupflow.version import MODEL_VERSION

#: The pull scenarios and their directions (``cupflow pull --direction``): the design actuated
#: to the load, then its mount pulled straight off the substrate or sideways.
PULLS = {"pull-normal": "normal", "pull-shear": "shear"}

#: A pull's endings still attached, its walk stopped short of detachment: at the largest
#: displacement asked for, or where the lip has slid as far as the soft slab's pairing holds.
#: The largest force over its curve is a lower bound of what the cup resists.
PULL_HELD = frozenset({"max_displacement", "pairing_limit"})

#: The scenarios a case can belong to: the attachment solve (``cupflow solve``, the sweeps'
#: default), a point of a design's ballooning envelope (``cupflow envelope``, ``sweep
#: --scenario envelope``) and a pull at one load (``cupflow pull``, ``sweep --scenario
#: pull-normal`` or ``pull-shear``).
SCENARIOS = ("attachment", "envelope", *PULLS)


def force_column(scenario: str) -> str:
    """The results column a scenario's designs are ranked by: the largest force a pull resisted,
    ``max_force_N``, else the attachment force ``F_N``."""
    return "max_force_N" if scenario in PULLS else "F_N"


@dataclass(frozen=True)
class PullSettings:
    """What a pull case is pulled with, part of its id: the Coulomb friction coefficient of the
    lip, the mount's largest displacement and its first step in mm, and the press before the
    actuation in N (0: none).  Plain data: the pull's own check
    (:func:`cupflow.scenarios.pull.check_pull`) says which values it takes."""

    mu: float
    max_mm: float
    step_mm: float
    press_N: float = 0.0

    def params(self) -> dict[str, float]:
        out = {"mu": float(self.mu), "max_mm": float(self.max_mm), "step_mm": float(self.step_mm)}
        if self.press_N:  # an unpressed pull keeps the id it had before presses existed
            out["press_N"] = float(self.press_N)
        return out


def pressed_words(press_N: float) -> str:
    """How a pull's description names its press: ", pressed on with N N", or "" for none."""
    return f", pressed on with {press_N:g} N" if press_N else ""


#: Hex digits kept from the SHA-256 digest (64 bits: collisions are negligible
#: for any sweep of fewer than ~10^8 cases).
ID_LENGTH = 16


def state_point(
    design: Design,
    substrate: Substrate,
    load_kPa: float,
    fidelity: Fidelity,
    scenario: str = "attachment",
    pull: PullSettings | None = None,
) -> dict[str, Any]:
    """The dict a case id hashes; an attachment case's has no scenario key, so its id is the
    one it had before scenarios existed.  A pull case's holds its settings (``pull``, given
    exactly for the pull scenarios)."""
    if (scenario in PULLS) != (pull is not None):
        raise SpecError(
            f"scenario {scenario!r} with pull settings {pull!r}: the pull scenarios ({', '.join(PULLS)}) "
            "take settings, the others none."
        )
    point: dict[str, Any] = {
        "design": design.params(),
        "substrate": substrate.params(),
        "load_kPa": float(load_kPa),
        "fidelity": fidelity.params(),
        "model_version": MODEL_VERSION,
    }
    if scenario != "attachment":
        point["scenario"] = scenario
    if pull is not None:
        point["pull"] = pull.params()
    return point


def case_id(
    design: Design,
    substrate: Substrate,
    load_kPa: float,
    fidelity: Fidelity,
    scenario: str = "attachment",
    pull: PullSettings | None = None,
) -> str:
    """The 16-hex-digit id of one case."""
    point = state_point(design, substrate, load_kPa, fidelity, scenario, pull)
    text = json.dumps(point, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:ID_LENGTH]
