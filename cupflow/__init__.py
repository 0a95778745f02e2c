"""cupflow: design soft positive-pressure suction cups with FreeFEM."""

from __future__ import annotations

__version__ = "0.1.0"

#: Bumped whenever a change alters computed numbers: part of every case id, so
#: results of an older model are never reused.
MODEL_VERSION = "2"

from cupflow.design import PRESETS, Design, Substrate, load_study, preset  # noqa: E402
from cupflow.result import Fidelity, LoadResult, SolveReport  # noqa: E402
from cupflow.store import read_results  # noqa: E402

__all__ = [
    "MODEL_VERSION",
    "PRESETS",
    "Design",
    "Fidelity",
    "LoadResult",
    "SolveReport",
    "Substrate",
    "__version__",
    "load_study",
    "preset",
    "read_results",
]
