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
from typing import Any

from cupflow.model.design import Design, Substrate
from cupflow.model.fidelity import Fidelity
from cupflow.version import MODEL_VERSION

#: The scenarios a case can belong to: the attachment solve (``cupflow solve``, the sweeps'
#: default) and a point of a design's ballooning envelope (``cupflow envelope``, ``sweep
#: --scenario envelope``).
SCENARIOS = ("attachment", "envelope")

#: Hex digits kept from the SHA-256 digest (64 bits: collisions are negligible
#: for any sweep of fewer than ~10^8 cases).
ID_LENGTH = 16


def state_point(
    design: Design, substrate: Substrate, load_kPa: float, fidelity: Fidelity, scenario: str = "attachment"
) -> dict[str, Any]:
    """The dict a case id hashes; an attachment case's has no scenario key, so its id is the
    one it had before scenarios existed."""
    point = {
        "design": design.params(),
        "substrate": substrate.params(),
        "load_kPa": float(load_kPa),
        "fidelity": fidelity.params(),
        "model_version": MODEL_VERSION,
    }
    if scenario != "attachment":
        point["scenario"] = scenario
    return point


def case_id(
    design: Design, substrate: Substrate, load_kPa: float, fidelity: Fidelity, scenario: str = "attachment"
) -> str:
    """The 16-hex-digit id of one case."""
    point = state_point(design, substrate, load_kPa, fidelity, scenario)
    text = json.dumps(point, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:ID_LENGTH]
