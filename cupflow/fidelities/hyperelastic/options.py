"""The hyperelastic fidelity's Newton, Krylov and load-stepping controls."""

from __future__ import annotations

import math
from dataclasses import dataclass

from cupflow.errors import RenderError


@dataclass(frozen=True)
class NewtonOptions:
    """Newton and load-stepping controls (kPa for pressures)."""

    # ||R|| / (||unit load|| * max(|p_in|, |dP|)) at convergence: F has settled to about 1e-8
    # relative here (design1, h = 2; design3 at production, dP within 4e-9 of its value at 1e-7),
    # far inside the mesh's error; a tighter one costs one more Newton iteration at most loads
    rtol: float = 1e-6
    vtol: float = 1e-10  # |Boyle residual| / V0 at convergence
    max_iterations: int = 30  # per load step, Newton and Broyden steps together
    dp_init: float = 4.0  # first load step (kPa)
    dp_min: float = 0.01  # smallest load step before the case fails
    dp_max: float = 16.0
    # the largest step in the load's square (kPa^2), 0 = none: a walk whose rim is forecast to
    # fold (FORECAST_DP2_MAX) takes its steps even in p^2, long where the deformation is still
    # small and shorter as the large-deformation terms, which grow with p^2, take over
    dp2_max: float = 0.0
    grow: float = 1.5  # step growth after an easy step
    easy_iterations: int = 4  # a step converged in this many iterations or fewer is easy
    easy_tangents: int = 2  # with Broyden: a step converged on this many tangents or fewer is easy
    step_budget: int = 60  # load steps (converged or not) per run
    div_factor: float = 1e4  # residual above this times the first one: diverged
    slow_ratio: float = 0.8  # three late iterations with r_k > slow_ratio * r_(k-1): diverged
    limit_ratio: float = 8.0  # channel compliance above this times its initial value: limit point
    predictor: bool = True  # secant predictor from the two last converged states
    p_floor: float = 1e-3  # kPa, floor of the residual's load scale
    tgv: float = 1e30
    # Broyden steps on one factorisation (Kelley's inverse update, H0 = the last tangent's
    # factorisation): at most this many before a new tangent, 0 = full Newton.  A step whose
    # residual is not below broyden_contract times the previous one gets a new tangent.
    broyden: int = 8
    broyden_contract: float = 0.5
    # symmetric storage and factorisation: exact when every loaded surface is closed (or closed by
    # fixed walls and symmetry planes), as in the cup and the sphere; None: yes unless gas == "none"
    symmetric: bool | None = None
    # how the residual and tangent (stress, pressure, wall terms) are assembled: "compiled" by
    # cupflow's plugin cupflow_yeoh, "interpreted" by FreeFEM varfs over quadrature-point fields.
    # The same numbers to rounding (tests/integration/test_yeoh_plugin.py); compiled is faster, less memory.
    assembly: str = "compiled"
    # where the compiled assembly's tangent lives: "plugin" (the default) keeps it in cupflow_yeoh,
    # which factorises it with MUMPS itself when the solver is one of cupflow_mumps's (mumps-keep,
    # mumps-ooc, mumps-single): one copy of the matrix instead of three (FreeFEM's, the solver's
    # and the assembly's); "freefem" hands it to FreeFEM's set(K, solver = ...).  The same
    # factorisation either way (tests/integration/test_yeoh_plugin.py).
    tangent_storage: str = "plugin"
    # Newton-Krylov (the plugin-kept tangent only): > 0 assembles the tangent every iteration
    # and solves each step by GMRES preconditioned by the last factorisation, with at most this
    # many iterations (then the tangent is factorised and GMRES rerun); a step that took more
    # than krylov_refactor iterations factorises at the next one.  GMRES stops when the
    # residual (krylov_side) is krylov_eta times its start.  0: Broyden on each factorisation
    # (the options broyden, broyden_contract, easy_tangents).  None: DEFAULT_KRYLOV where the
    # tangent is kept in the plugin, 0 elsewhere.
    krylov: int | None = None
    # 25: at production a factorisation costs about 57 preconditioner solves (out of core); 12
    # factorised design3 again at 16 kPa, 25 kept one for all loads (150.2 s against 157.2 s);
    # in the 24-design sweep 19 designs factorised once (docs/performance.md, "Newton-Krylov")
    krylov_refactor: int = 25
    krylov_eta: float = 1e-4
    # GMRES's tolerance per Newton iteration: "fixed" is krylov_eta at every iteration; "ew" (the
    # default; docs/performance.md, "Newton-Krylov") is Eisenstat and Walker's choice 2, eta_k =
    # 0.9 (r_k / r_(k-1))^2 with their safeguard, krylov_eta_max at a load step's first
    # iteration, kept within [krylov_eta_min, krylov_eta_max] and never tighter than
    # 0.5 rtol / r_k (what reaching rtol needs).  With "ew" the refactorise rule counts the
    # iterations GMRES would have needed for krylov_eta at the rate it ran.
    krylov_forcing: str = "ew"
    krylov_eta_max: float = 1e-2
    krylov_eta_min: float = 1e-6
    # which residual GMRES's tolerance bounds: "right" (the default), the true one |r|, GMRES on
    # J P^-1 (the residual Eisenstat and Walker's forcing is written for); "left", the
    # preconditioned one |P^-1 r|.  Right took 14-18 % fewer preconditioner solves on the three
    # presets, the same F to 1e-8 (docs/performance.md, "Newton-Krylov")
    krylov_side: str = "right"

    def check(self) -> None:
        for name in (
            "rtol",
            "vtol",
            "dp_init",
            "dp_min",
            "dp_max",
            "grow",
            "div_factor",
            "slow_ratio",
            "limit_ratio",
            "p_floor",
            "tgv",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise RenderError(f"Newton option {name} = {v!r} must be a positive number.")
        _check_int("Newton option broyden", self.broyden, 0, 100)
        c = self.broyden_contract
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not (0.0 < c < 1.0):
            raise RenderError(f"Newton option broyden_contract = {c!r} must lie in (0, 1).")
        for name in ("max_iterations", "easy_iterations", "easy_tangents", "step_budget"):
            _check_int(f"Newton option {name}", getattr(self, name), 1, 10000)
        for name, lo in (("krylov", 0), ("krylov_refactor", 1)):
            v = getattr(self, name)
            if not (v is None and name == "krylov"):
                _check_int(f"Newton option {name}", v, lo, 200)
        for name in ("krylov_eta", "krylov_eta_max", "krylov_eta_min"):
            e = getattr(self, name)
            if isinstance(e, bool) or not isinstance(e, (int, float)) or not (0.0 < e < 1.0):
                raise RenderError(f"Newton option {name} = {e!r} must lie in (0, 1).")
        if self.krylov_eta_min > self.krylov_eta_max:
            raise RenderError(
                f"Newton options need krylov_eta_min <= krylov_eta_max "
                f"(got {self.krylov_eta_min!r} > {self.krylov_eta_max!r})."
            )
        if self.krylov_forcing not in KRYLOV_FORCINGS:
            raise RenderError(
                f"Newton option krylov_forcing = {self.krylov_forcing!r} is unknown; "
                f"pick one of {', '.join(KRYLOV_FORCINGS)}."
            )
        if self.krylov_side not in KRYLOV_SIDES:
            raise RenderError(
                f"Newton option krylov_side = {self.krylov_side!r} is unknown; pick one of {', '.join(KRYLOV_SIDES)}."
            )
        _check_number("Newton option dp2_max (0: no cap)", self.dp2_max, low=0.0, strict=False)
        if self.dp_min > self.dp_init or self.dp_init > self.dp_max:
            raise RenderError("Newton options need dp_min <= dp_init <= dp_max.")
        if not isinstance(self.symmetric, (bool, type(None))) or not isinstance(self.predictor, bool):
            raise RenderError("Newton options symmetric and predictor must be True or False.")
        if self.grow < 1.0:
            raise RenderError("Newton option grow must be >= 1.")
        if self.assembly not in ASSEMBLIES:
            raise RenderError(
                f"Newton option assembly = {self.assembly!r} is unknown; pick one of {', '.join(ASSEMBLIES)}."
            )
        if self.tangent_storage not in TANGENT_STORAGES:
            raise RenderError(
                f"Newton option tangent_storage = {self.tangent_storage!r} is unknown; "
                f"pick one of {', '.join(TANGENT_STORAGES)}."
            )


#: GMRES iterations a Newton step may take on one factorisation (NewtonOptions.krylov = None
#: where the tangent is kept in the plugin): docs/performance.md, "Newton-Krylov"
DEFAULT_KRYLOV = 30


GAS_MODES = ("boyle", "load", "none")


ASSEMBLIES = ("compiled", "interpreted")


#: The solver counts and times of a job (its timings) that each of its results carries in ``extras``
SOLVER_COUNTS = (
    "tangents",
    "factorisations",
    "precon_solves",
    "broyden_steps",
    "solver_fallbacks",
    "factorise_s",
    "precon_s",
)


#: GMRES tolerances per Newton iteration (NewtonOptions.krylov_forcing)
KRYLOV_FORCINGS = ("fixed", "ew")


#: The residual GMRES's tolerance bounds (NewtonOptions.krylov_side)
KRYLOV_SIDES = ("left", "right")


TANGENT_STORAGES = ("plugin", "freefem")


#: The friction coefficient of the cup's lip on the substrate when none is given: a middle value
#: of what silicone elastomers show on wet soft tissue and on smooth rigid surfaces (about 0.25
#: to above 0.75; docs/model.md, "Contact, seal and pull-off").  It is not a measurement of a
#: cup on tissue: a user with one passes it with ``--mu``.
DEFAULT_MU = 0.5


def _check_int(name: str, v: object, low: int, high: int) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
        raise RenderError(f"{name} = {v!r} must be an integer from {low} to {high}.")


def _check_number(name: str, v: object, *, low: float, strict: bool = True) -> None:
    number = isinstance(v, (int, float)) and not isinstance(v, bool)
    if not (number and math.isfinite(v) and (v > low if strict else v >= low)):  # type: ignore[arg-type, operator]
        raise RenderError(f"{name} = {v!r} must be a number {'above' if strict else 'at least'} {low:g}.")


@dataclass(frozen=True)
class ContactOptions:
    """The base on the rigid plane z = 0: penalty contact at the base faces' quadrature points
    (cupflow_yeoh) and Coulomb friction."""

    mu: float = DEFAULT_MU
    # the plane's pressure per mm of penetration and a sticking point's tangential spring, as
    # factors of E / h (E = 6 C1, h the base faces' mean square root of area): 100 makes the
    # penalty a hundred times as stiff as a typical base element; a 1 kPa contact pressure
    # penetrates h/10000 (E is 102 kPa)
    kn: float = 100.0
    kt: float = 100.0
    iterations: int = 30  # Newton solves per step while the gas's wet faces keep changing
    # Newton's tolerances (rtol, vtol) times this on a pass whose contact states may still
    # change: an active set is settled on a rough solve, then one pass at the full tolerances
    # confirms it (1 keeps every pass at the full tolerances).  design1's normal pull at 2 mm and
    # 16 kPa: 407 tangents instead of 750, 132 s instead of 175 s, the force the same to 1e-6
    # (docs/performance.md, "Pull-off")
    pass_loosen: float = 1000.0
    write_nodes: bool = False  # each base node's gap in the result file (verification)
    # Coulomb's slip during the actuation too; False: the lip sticks while the channel is
    # inflated (the attachment model's assumption, A unchanged; with the top free, a lip that
    # slid everywhere would leave the cup free to drift), and friction starts with the pull
    actuation_friction: bool = False

    def check(self) -> None:
        _check_number("friction coefficient mu", self.mu, low=0.0, strict=False)
        _check_number("contact stiffness kn", self.kn, low=0.0)
        _check_number("contact stiffness kt", self.kt, low=0.0)
        _check_int("contact iterations", self.iterations, 1, 200)
        _check_number("contact pass_loosen", self.pass_loosen, low=1.0, strict=False)


#: A pull's Newton options (run_pull's, and so cupflow.scenarios.pull's): a tolerance ten times
#: tighter than the bonded solve's (rtol 1e-7).  Its contact passes set each point's state from
#: the converged gaps and forces, and a walk whose states change at every step carries each
#: state's error into the next (the soft shear moves by several per cent with rounding,
#: docs/model.md); the bonded solve's 1e-6 is not measured on it.
PULL_NEWTON = NewtonOptions(rtol=1e-7)


@dataclass(frozen=True)
class PullPath:
    """How a pull moves the mount (the top plane, held rigid) from the actuated state: along
    ``direction`` (a unit vector) up to ``max_mm``, in steps from ``step_mm`` (halved on a
    failure down to ``step_min_mm``, grown by 1.5 after an easy step up to ``step_max_mm``);
    the detachment is bracketed to ``tol_mm``.  ``held``: which components of the mount's
    motion are prescribed (all three for a tool's rigid mount).  ``press_N``: before the
    actuation the top is pushed onto the substrate by that force (a preload, spread evenly over
    the top plane), the chamber vented and the lip sticking, and the force stays on through the
    actuation, the top otherwise free; the held mount then takes it over (mount.idp; 0, none).
    Before the mount moves, the friction takes hold of the actuated lip: its coefficient comes
    down from ``release_factor`` times mu to mu in ``release_steps`` geometric steps
    (pull.idp).  On the soft slab the walk ends once the lip has slid ``pair_share`` of its
    mean element edge."""

    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    max_mm: float = 5.0
    step_mm: float = 0.1
    step_min_mm: float = 1e-3
    step_max_mm: float = 0.5
    tol_mm: float = 0.01
    budget: int = 200
    held: tuple[bool, bool, bool] = (True, True, True)
    release_factor: float = 64.0
    release_steps: int = 6
    press_N: float = 0.0
    # on a soft slab split from the base, the walk ends (``pairing_limit``) once a touching
    # point of the lip has slid this share of the lip's mean element edge along the slab: the
    # twin faces stay paired as meshed, which describes where the lip touches only while its
    # slide is small against its elements (docs/model.md, "Where this ends")
    pair_share: float = 0.5

    def check(self) -> None:
        d = self.direction
        if len(d) != 3:
            raise RenderError(f"pull direction {d!r} must have three components.")
        for c in d:
            _check_number("pull direction component", c, low=-math.inf)
        if abs(math.hypot(*d) - 1.0) > 1e-9:
            raise RenderError(f"pull direction {d!r} must be a unit vector.")
        for name in ("max_mm", "step_mm", "step_min_mm", "step_max_mm", "tol_mm"):
            _check_number(f"pull {name}", getattr(self, name), low=0.0)
        if not self.step_min_mm <= self.step_mm <= self.step_max_mm:
            raise RenderError(
                f"pull steps need step_min_mm <= step_mm <= step_max_mm (got {self.step_min_mm!r}, "
                f"{self.step_mm!r}, {self.step_max_mm!r})."
            )
        _check_int("pull budget", self.budget, 1, 10000)
        _check_number("pull release_factor", self.release_factor, low=1.0)
        _check_int("pull release_steps", self.release_steps, 1, 100)
        _check_number("pull pair_share", self.pair_share, low=0.0)
        _check_number("pull press_N", self.press_N, low=0.0, strict=False)
        if len(self.held) != 3 or not all(isinstance(h, bool) for h in self.held) or not any(self.held):
            raise RenderError(f"pull held = {self.held!r} must be three booleans, at least one True.")
        if any(c != 0.0 and not h for c, h in zip(d, self.held, strict=True)):
            raise RenderError(f"the pull direction {d!r} moves a component the mount does not hold ({self.held!r}).")
        if self.press_N > 0 and not self.held[2]:
            raise RenderError(f"a press of {self.press_N!r} N needs the mount's z held (held = {self.held!r}).")
