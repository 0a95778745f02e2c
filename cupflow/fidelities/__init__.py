"""The fidelities: how a meshed design becomes results, one module each, found by name.

Each fidelity module has ``run(design, substrate, loads, fidelity, workdir, *, keep, templates,
timeout, t0) -> SolveReport``: it meshes the design in ``workdir``, renders its template, runs
FreeFEM (:mod:`cupflow.freefem.runner`), parses its result file and applies its own fallback.  The
module meshes, not its caller, because which mesh to build can depend on the design: the
hyperelastic fidelity sends a design whose rim is forecast to fold to the coarser rim at once.
:func:`cupflow.solve.solve` hands the design to the module this registry names.
A new fidelity is a module here, a line in :data:`REGISTRY` and a name in
:data:`cupflow.model.fidelity.FIDELITIES` with its settings.
"""

from __future__ import annotations

from types import ModuleType

from cupflow.errors import DesignError
from cupflow.fidelities import linear
from cupflow.fidelities.hyperelastic import solve as hyperelastic
from cupflow.model.fidelity import FIDELITIES

#: Fidelity name -> the module that runs it.
REGISTRY: dict[str, ModuleType] = {"linear": linear, "hyperelastic": hyperelastic}

if set(REGISTRY) != set(FIDELITIES):  # the settings' table and the registry name the same fidelities
    raise ImportError(f"fidelity registry {sorted(REGISTRY)} does not match FIDELITIES {sorted(FIDELITIES)}")


def runner(name: str) -> ModuleType:
    """The module that runs fidelity ``name``."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise DesignError(f"fidelity {name!r} is unknown; pick one of {', '.join(REGISTRY)}.") from None
