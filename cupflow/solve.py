"""Solve one design: run its fidelity (which meshes it), return the results.

The fidelity's module (:mod:`cupflow.fidelities`) renders its script, runs FreeFEM and
parses the answer; a FreeFEM failure raises :class:`~cupflow.errors.SolveError` naming
the log, and a load that is not reached is a failed
:class:`~cupflow.model.result.LoadResult` with its reason, never a number.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable

from cupflow import fidelities
from cupflow.freefem.runner import Workdir
from cupflow.model.design import Design, Substrate
from cupflow.model.fidelity import Fidelity
from cupflow.model.loads import check_loads
from cupflow.model.result import SolveReport

#: Defaults of the entry point (frozen, so one shared instance is safe).
DEFAULT_FIDELITY = Fidelity()
RIGID = Substrate()


def solve(
    design: Design,
    loads: Iterable[float],
    fidelity: Fidelity = DEFAULT_FIDELITY,
    substrate: Substrate = RIGID,
    workdir: str | os.PathLike[str] | None = None,
    keep: str | os.PathLike[str] | None = None,
    templates: str | os.PathLike[str] | None = None,
    timeout: float | None = None,
) -> SolveReport:
    """Solve ``design`` on ``substrate`` at each load (kPa) at ``fidelity``.

    ``workdir`` keeps the run's folder (default: a temporary one, removed after a
    success); ``keep=DIR`` copies the script, mesh, log, result file and VTU fields
    there; ``templates`` is a folder of .edp templates overriding the packaged ones;
    ``timeout`` bounds each FreeFEM run (s).
    """
    fidelity = fidelity.for_substrate(substrate.kind)
    loads_l = check_loads(loads)
    run = fidelities.runner(fidelity.name).run
    t0 = time.perf_counter()
    with Workdir(workdir) as wd:
        report: SolveReport = run(
            design, substrate, loads_l, fidelity, wd, keep=keep, templates=templates, timeout=timeout, t0=t0
        )
        report.workdir = str(wd) if workdir is not None else ""
    return report
