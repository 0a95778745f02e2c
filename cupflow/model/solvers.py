"""The sparse solvers a fidelity can name: one table of what each is to FreeFEM.

Which solver a fidelity takes when none is named is a fidelity setting
(:data:`cupflow.model.fidelity.SETTINGS`); what a solver *is* lives here only.
"""

from __future__ import annotations

from dataclasses import dataclass

from cupflow.errors import DesignError


@dataclass(frozen=True)
class Solver:
    """One sparse direct solver as a FreeFEM script uses it."""

    #: The FreeFEM plugin that provides it.
    plugin: str
    #: Symmetric (half) storage.  MUMPS takes it, also for the indefinite P2/P1 system (the
    #: residual is checked anyway); UMFPACK64 given a half matrix returned wrong solutions.
    symmetric: bool
    #: The ``lparams`` (index, value) pairs passed to ``set`` (cupflow_mumps only,
    #: ``plugins/cupflow_mumps.cpp``): -1 SYM = 1 as FreeFEM's MUMPS_seq; 0 keep the
    #: analysis for the next matrix of the same pattern; 22 ICNTL(22) = 1, factors out of
    #: core; -3 single-precision factors with iterative refinement in double; 7 ICNTL(7), the
    #: ordering (4: PORD, whose analysis of the screening's and the 2 mm mesh's matrices takes
    #: 0.15 s against SCOTCH's 0.25 s, with less fill; MUMPS's own choice, SCOTCH, elsewhere);
    #: 35 ICNTL(35) = 2, block low-rank factors, with -5 their dropping tolerance CNTL(7) = 10^-k.
    lparams: tuple[int, ...] = ()
    #: The solver whose answers this one's are, so their cases share its id: the same
    #: factorisation, or single-precision factors refined in double to 1e-12 |b| (F within
    #: 1e-8 of MUMPS_seq's in the tests, 1e-14 on design1 and design3; the Newton tolerance
    #: is 1e-7), or low-rank factors refined alike (as Newton-Krylov's preconditioner: F within
    #: 1e-9 on design1's and design3's production meshes).  None: its own.
    same_numbers_as: str | None = None

    @property
    def single_factors(self) -> bool:
        """Single-precision factors (cupflow_mumps's control -3)."""
        pairs = zip(self.lparams[::2], self.lparams[1::2], strict=True)
        return any(i == -3 and v != 0 for i, v in pairs)


#: Every solver by its cupflow name.  ``mumps-*`` are MUMPS through cupflow's own plugin
#: (:mod:`cupflow.freefem.plugin`), which keeps the analysis for the next matrix of the same
#: pattern.
SOLVER_TABLE: dict[str, Solver] = {
    "mumps": Solver("MUMPS_seq", True),
    "mumps-keep": Solver("cupflow_mumps", True, (-1, 1, 0, 1), "mumps"),
    "mumps-ooc": Solver("cupflow_mumps", True, (-1, 1, 0, 1, 22, 1), "mumps"),
    "mumps-single": Solver("cupflow_mumps", True, (-1, 1, 0, 1, -3, 1, 7, 4), "mumps"),
    "mumps-single-ooc": Solver("cupflow_mumps", True, (-1, 1, 0, 1, 22, 1, -3, 1), "mumps"),
    # the hyperelastic production solver, Newton-Krylov's preconditioner: at 1e-3 the low-rank
    # compression halves the factors, so a solve with them takes half the time, and GMRES makes
    # up the difference in a few more iterations (at 1e-2 its load steps failed on design1)
    "mumps-blr-ooc": Solver("cupflow_mumps", True, (-1, 1, 0, 1, 22, 1, -3, 1, 35, 2, -5, 3), "mumps"),
    "umfpack64": Solver("UMFPACK64", False),
}

SOLVERS = tuple(SOLVER_TABLE)


def solver(name: str) -> Solver:
    """The solver called ``name``; an unknown name is refused with the list of known ones."""
    try:
        return SOLVER_TABLE[name]
    except KeyError:
        raise DesignError(f"solver {name!r} is unknown; pick one of {', '.join(SOLVER_TABLE)}.") from None
