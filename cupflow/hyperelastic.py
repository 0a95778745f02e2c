"""The ``hyperelastic`` fidelity: a total-Lagrangian Newton solve of the Yeoh law.

One FreeFEM run (``templates/hyperelastic.edp``) walks a mesh through its list
of loads in ascending order, with adaptive load steps, and writes one ``load``
record per load (flushed as it goes).  The chamber's gas is one extra scalar
unknown ``dP`` in the same Newton system (a bordered matrix), with Boyle's law
on the exact deformed chamber volume of the discrete mesh.

Formulation (derivation in ``docs/hyperelastic.md``):

* Yeoh: ``W = C1 (I1b-3) + C2 (I1b-3)^2 + C3 (I1b-3)^3 + kappa/2 (J-1)^2``;
* element ``p2p1`` (default): P2 displacement, continuous P1 pressure with
  the perturbed-Lagrangian constraint ``p = kappa (J - 1)``; element ``p2``:
  displacement only;
* stress and tangent at the 4 quadrature points of each tetrahedron
  (``FEQF23d`` fields, ``qfV2``), hand-derived consistent tangent;
* follower pressures ``t dA = -p J F^-T N dA0`` on the channel and chamber
  walls with their tangent;
* ``h(U, dP) = Vc(U) - Vc(0) + V0 - P0 V0 / (P0 + dP) = 0`` with
  ``Vc(U) = -int_chamber (z + u_z) (J F^-T N)_z dA0``;
* soft substrate (a mesh with a ``slab`` region, ``build_soft_mesh``): the
  slab's moduli are the body's times ``slab_factor``, its bottom is fixed, its
  floor under the chamber is a chamber wall (follower ``dP``, counted in
  ``Vc``), and each load reports ``lift_mm``, ``u_z(0, 0, 0)``.

Entry point: :func:`solve_hyperelastic_mesh`.  A load that is not reached is a
``failed`` :class:`~cupflow.result.LoadResult` with its reason: never a number.
"""

from __future__ import annotations

import itertools
import math
import os
import shutil
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from cupflow import plugin, render, tools
from cupflow.errors import RenderError, SolveError
from cupflow.labels import SURFACES
from cupflow.result import P0_KPA, Fidelity, LoadResult, SolveReport, attachment_force

#: Ecoflex 00-30, Yeoh (MODEL.md section 4), kPa.
C1_KPA = 17.0
C2_KPA = 0.2
C3_KPA = 0.023
NU = 0.49

TEMPLATE = "hyperelastic.edp"
SCRIPT_FILE = "hyperelastic.edp"
RESULT_FILE = "result.txt"

#: Human-readable meaning of the template's reason codes.
REASONS = {
    "ok": "converged",
    "inversion": "an element inverted (det F <= 0 at a quadrature point) even with the smallest load step",
    "diverged": "Newton diverged even with the smallest load step",
    "maxit": "Newton did not converge within the iteration limit even with the smallest load step",
    "solver_error": "the linear solver failed (or gave NaN) even with the smallest load step",
    "step_budget": "the budget of load steps ran out",
    "jump": "each load step converged only on another branch (a jump in the compliance of more than "
    "limit_ratio times the last step's: snap-through) even with the smallest load step",
    "limit_point": "a limit point: the channel's compliance grew without bound (it balloons) and no larger load "
    "has a nearby equilibrium",
    "not_reached": "an earlier load was not reached",
}


def kappa_of(mu: float, nu: float) -> float:
    """Bulk modulus from the small-strain shear modulus and Poisson's ratio."""
    return 2.0 * mu * (1.0 + nu) / (3.0 * (1.0 - 2.0 * nu))


@dataclass(frozen=True)
class Material:
    """Yeoh constants (kPa) and Poisson's ratio; mu = 2 C1."""

    C1: float = C1_KPA
    C2: float = C2_KPA
    C3: float = C3_KPA
    nu: float = NU

    @property
    def mu(self) -> float:
        return 2.0 * self.C1

    @property
    def kappa(self) -> float:
        return kappa_of(self.mu, self.nu)


@dataclass(frozen=True)
class NewtonOptions:
    """Newton and load-stepping controls (kPa for pressures)."""

    # ||R|| / (||unit load|| * max(|p_in|, |dP|)) at convergence: F has settled to about 1e-8
    # relative well before (design1, h = 2: 1e-8 at a residual of 1e-6)
    rtol: float = 1e-7
    vtol: float = 1e-10  # |Boyle residual| / V0 at convergence
    max_iterations: int = 30  # per load step, Newton and Broyden steps together
    dp_init: float = 4.0  # first load step (kPa)
    dp_min: float = 0.01  # smallest load step before the case fails
    dp_max: float = 16.0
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
    reuse_ratio: float = 0.0  # > 0: keep the factorisation while each iteration cuts the residual below this ratio
    # Broyden steps on one factorisation (Kelley's inverse update, H0 = the last tangent's
    # factorisation): at most this many before a new tangent, 0 = full Newton.  A step whose
    # residual is not below broyden_contract times the previous one gets a new tangent.
    broyden: int = 8
    broyden_contract: float = 0.5
    # with broyden > 0: a load step starts on the previous step's factorisation (no gain measured
    # on design1: 5 tangents either way, 17 Broyden steps instead of 13)
    broyden_across_loads: bool = False
    # symmetric storage and factorisation: exact when every loaded surface is closed (or closed by
    # fixed walls and symmetry planes), as in the cup and the sphere; None: yes unless gas == "none"
    symmetric: bool | None = None
    # how the residual and tangent (stress, pressure, wall terms) are assembled: "compiled" by
    # cupflow's plugin cupflow_yeoh, "interpreted" by FreeFEM varfs over quadrature-point fields.
    # The same numbers to rounding (tests/test_yeoh_plugin.py); compiled is faster, less memory.
    assembly: str = "compiled"
    # where the compiled assembly's tangent lives: "plugin" (the default) keeps it in cupflow_yeoh,
    # which factorises it with MUMPS itself when the solver is one of cupflow_mumps's (mumps-keep,
    # mumps-ooc, mumps-single): one copy of the matrix instead of three (FreeFEM's, the solver's
    # and the assembly's); "freefem" hands it to FreeFEM's set(K, solver = ...).  The same
    # factorisation either way (tests/test_yeoh_plugin.py).
    tangent_storage: str = "plugin"
    # Newton-Krylov (the plugin-kept tangent only): > 0 assembles the tangent every iteration
    # and solves each step by GMRES preconditioned by the last factorisation, with at most this
    # many iterations (then the tangent is factorised and GMRES rerun); a step that took more
    # than krylov_refactor iterations factorises at the next one.  GMRES stops when the
    # preconditioned residual is krylov_eta times its start.  0: Broyden on each factorisation
    # (the options broyden, broyden_contract, easy_tangents).  None: DEFAULT_KRYLOV where the
    # tangent is kept in the plugin, 0 elsewhere.
    krylov: int | None = None
    # 25: at production a factorisation costs about 57 preconditioner solves (out of core); 12
    # factorised design3 again at 16 kPa, 25 kept one for all loads (150.2 s against 157.2 s);
    # in the 24-design sweep 19 designs factorised once (docs/performance.md, item 10)
    krylov_refactor: int = 25
    krylov_eta: float = 1e-4
    # GMRES's tolerance per Newton iteration: "fixed" is krylov_eta at every iteration; "ew" (the
    # default; docs/performance.md, item 9) is Eisenstat and Walker's choice 2, eta_k =
    # 0.9 (r_k / r_(k-1))^2 with their safeguard, krylov_eta_max at a load step's first
    # iteration, kept within [krylov_eta_min, krylov_eta_max] and never tighter than
    # 0.5 rtol / r_k (what reaching rtol needs).  With "ew" the refactorise rule counts the
    # iterations GMRES would have needed for krylov_eta at the rate it ran.
    krylov_forcing: str = "ew"
    krylov_eta_max: float = 1e-2
    krylov_eta_min: float = 1e-6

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
        b = self.broyden
        if isinstance(b, bool) or not isinstance(b, int) or not 0 <= b <= 100:
            raise RenderError(f"Newton option broyden = {b!r} must be an integer from 0 to 100.")
        c = self.broyden_contract
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not (0.0 < c < 1.0):
            raise RenderError(f"Newton option broyden_contract = {c!r} must lie in (0, 1).")
        for name in ("max_iterations", "easy_iterations", "easy_tangents", "step_budget"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1 or v > 10000:
                raise RenderError(f"Newton option {name} = {v!r} must be an integer from 1 to 10000.")
        for name, lo in (("krylov", 0), ("krylov_refactor", 1)):
            v = getattr(self, name)
            if v is None and name == "krylov":
                continue
            if isinstance(v, bool) or not isinstance(v, int) or v < lo or v > 200:
                raise RenderError(f"Newton option {name} = {v!r} must be an integer from {lo} to 200.")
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
        if self.dp_min > self.dp_init or self.dp_init > self.dp_max:
            raise RenderError("Newton options need dp_min <= dp_init <= dp_max.")
        if (
            isinstance(self.reuse_ratio, bool)
            or not isinstance(self.reuse_ratio, (int, float))
            or not (0.0 <= self.reuse_ratio < 1.0)
        ):
            raise RenderError(f"Newton option reuse_ratio = {self.reuse_ratio!r} must lie in [0, 1).")
        if (
            not isinstance(self.symmetric, (bool, type(None)))
            or not isinstance(self.predictor, bool)
            or not isinstance(self.broyden_across_loads, bool)
        ):
            raise RenderError("Newton options symmetric, predictor and broyden_across_loads must be True or False.")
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
#: where the tangent is kept in the plugin): docs/performance.md, item 8
DEFAULT_KRYLOV = 30

GAS_MODES = ("boyle", "load", "none")
ASSEMBLIES = ("compiled", "interpreted")

#: The solver counts of a job (its timings) that each of its results carries in ``extras``
SOLVER_COUNTS = ("tangents", "factorisations", "precon_solves", "broyden_steps", "solver_fallbacks")

#: GMRES tolerances per Newton iteration (NewtonOptions.krylov_forcing)
KRYLOV_FORCINGS = ("fixed", "ew")
TANGENT_STORAGES = ("plugin", "freefem")


# Index tables the template spells out -----------------------------------------------

_IX = ("1", "2", "3")
_DN = {"1": "dx", "2": "dy", "3": "dz"}
_NC = {"1": "N.x", "2": "N.y", "3": "N.z"}
_IJ = [i + J for i in _IX for J in _IX]


def _eps(i: int, k: int, m: int) -> int:
    return {(1, 2, 3): 1, (2, 3, 1): 1, (3, 1, 2): 1, (1, 3, 2): -1, (3, 2, 1): -1, (2, 1, 3): -1}.get((i, k, m), 0)


def _tables() -> dict[str, Any]:
    apairs = [a + b for n, a in enumerate(_IJ) for b in _IJ[n:]]
    kterms = []
    for a in _IJ:
        for b in _IJ:
            key = a + b if _IJ.index(a) <= _IJ.index(b) else b + a
            kterms.append({"key": key, "i": a[0], "J": a[1], "k": b[0], "L": b[1], "dJ": _DN[a[1]], "dL": _DN[b[1]]})
    # d m_i = sum_(l, n) eps_ikl (N x F_k.)_n d_n(du_l),  (N x f)_n = N_(n+1) f_(n+2) - N_(n+2) f_(n+1)
    mterms: dict[str, list[dict[str, str]]] = {}
    for i in range(1, 4):
        terms = []
        for ll in range(1, 4):
            if ll == i:
                continue
            k = 6 - i - ll
            s = _eps(i, k, ll)
            for n in range(1, 4):
                n1 = n % 3 + 1
                n2 = (n + 1) % 3 + 1
                terms.append(
                    {
                        "sign": "+" if s > 0 else "-",
                        "na": _NC[str(n1)],
                        "ma": str(n2),
                        "nb": _NC[str(n2)],
                        "mb": str(n1),
                        "k": str(k),
                        "l": str(ll),
                        "dop": _DN[str(n)],
                    }
                )
        mterms[str(i)] = terms
    return {"ix": list(_IX), "dn": dict(_DN), "ij": list(_IJ), "apairs": apairs, "kterms": kterms, "mterms": mterms}


# Rendering ------------------------------------------------------------------------


def _positive(name: str, v: Any) -> float:
    render.num(v)
    if not v > 0:
        raise RenderError(f"{name} = {v!r} must be positive.")
    return float(v)


def hyperelastic_context(
    *,
    loads: Sequence[float],
    V0: float,
    material: Material = Material(),
    slab_factor: float = 1.0,
    element: str = "p2p1",
    solver: str = "mumps",
    gas: str = "boyle",
    options: NewtonOptions = NewtonOptions(),
    probes: Sequence[Sequence[float]] = (),
    linear_check: bool = False,
    fd_check: bool = False,
    fd_eps: Sequence[float] = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7),
    fd_scale: float = 0.1,
    write_vtu: bool = False,
    mesh_file: str = render.MESH_FILE,
    result_file: str = RESULT_FILE,
) -> dict[str, Any]:
    """The values of ``hyperelastic.edp``, each checked here and printed through a filter.

    ``slab_factor`` scales every modulus of the mesh's ``slab`` region (soft
    substrate); it has no effect on a mesh without one.
    """
    loads_l = [float(render.num(p)) for p in loads]
    if not loads_l:
        raise RenderError("give at least one load (kPa).")
    sign = 1.0 if loads_l[0] > 0 else -1.0
    mags = [sign * p for p in loads_l]
    if any(m <= 0 for m in mags) or any(b <= a for a, b in itertools.pairwise(mags)):
        raise RenderError(f"loads {loads_l} must be nonzero, of one sign and strictly ascending in magnitude.")
    _positive("V0", V0)
    for name in ("C1", "C2", "C3"):
        v = getattr(material, name)
        render.num(v)
        if v < 0 or (name == "C1" and v == 0):
            raise RenderError(f"Yeoh constant {name} = {v!r} must be {'positive' if name == 'C1' else '>= 0'}.")
    if not 0.0 <= material.nu < 0.5:
        raise RenderError(f"Poisson's ratio nu = {material.nu!r} must lie in [0, 0.5).")
    if element not in ("p2p1", "p2"):
        raise RenderError(f"element {element!r} is unknown; pick p2p1 or p2.")
    if solver not in render.SOLVER_PLUGINS:
        raise RenderError(f"solver {solver!r} is unknown; pick one of {', '.join(render.SOLVER_PLUGINS)}.")
    if gas not in GAS_MODES:
        raise RenderError(f"gas mode {gas!r} is unknown; pick one of {', '.join(GAS_MODES)}.")
    options.check()
    probes_l = []
    for pr in probes:
        if len(pr) != 3:
            raise RenderError(f"probe {pr!r} must be a point (x, y, z).")
        probes_l.append([float(render.num(c)) for c in pr])
    eps_l = [_positive("fd_eps", e) for e in fd_eps]
    plugin, solver_sym = render.SOLVER_PLUGINS[solver]
    owned = options.assembly == "compiled" and options.tangent_storage == "plugin" and plugin == "cupflow_mumps"
    krylov = options.krylov if options.krylov is not None else (DEFAULT_KRYLOV if owned else 0)
    if krylov and not owned:
        raise RenderError(
            f"Newton option krylov = {options.krylov} needs the tangent kept in the plugin: assembly "
            f"'compiled', tangent_storage 'plugin' and one of cupflow_mumps's solvers (got {options.assembly!r}, "
            f"{options.tangent_storage!r}, solver {solver!r})."
        )
    o = asdict(options)
    ctx: dict[str, Any] = {
        "mesh_file": render.fname(mesh_file, quote=False),
        "result_file": render.fname(result_file, quote=False),
        "solver_plugin": plugin,
        "solver_lparams": list(render.SOLVER_LPARAMS.get(solver, ())),
        "all_labels": sorted(SURFACES.values()),
        **{name: SURFACES[name] for name in ("base", "channel", "chamber", "sym_x", "sym_y", "sym_z")},
        "C1": float(material.C1),
        "C2": float(material.C2),
        "C3": float(material.C3),
        "kappa": material.kappa,
        "P0": P0_KPA,
        "V0": float(V0),
        "element": element,
        "mixed": element == "p2p1",
        "gas": gas == "boyle",
        "chamber_is_load": gas == "load",
        "loads": mags,
        "load_sign": sign,
        "probes": probes_l,
        "linear_check": bool(linear_check),
        "fd_check": bool(fd_check),
        "fd_eps": eps_l,
        "fd_scale": _positive("fd_scale", fd_scale),
        "write_vtu": bool(write_vtu),
        **o,
        "compiled": options.assembly == "compiled",
        # the plugin keeps the tangent and drives MUMPS (cupflow_mumps.hpp) itself
        "owned": owned,
        "krylov": krylov,
        # single-precision factors (cupflow_mumps's control [-3, 1]): Newton-Krylov's double fallback
        "single_factors": _single_factors(render.SOLVER_LPARAMS.get(solver, ())),
        # symmetric storage only where the solver takes it: UMFPACK64 given a half matrix
        # returned wrong solutions (every load step inverted an element)
        "sym": solver_sym and ((gas != "none") if options.symmetric is None else options.symmetric),
        **_tables(),
        **render.substrate_context(slab_factor),
    }
    return ctx


def _single_factors(lparams: Sequence[int]) -> bool:
    """True when cupflow_mumps's (index, value) controls ask for single-precision factors."""
    return any(i == -3 and v != 0 for i, v in zip(lparams[::2], lparams[1::2], strict=True))


def render_hyperelastic(templates: str | os.PathLike[str] | None = None, **kwargs: Any) -> str:
    """The hyperelastic script (arguments: :func:`hyperelastic_context`)."""
    return render.render(TEMPLATE, hyperelastic_context(**kwargs), templates)


# Result file ----------------------------------------------------------------------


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


def _load_results(rec: RunRecord, loads: Sequence[float], V0: float, area: float, why_missing: str) -> list[LoadResult]:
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
            if isinstance(last, float) and code != "not_reached":
                text += f"; last converged load {last:g} kPa"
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


# Solve ------------------------------------------------------------------------------


def solve_hyperelastic_mesh(
    msh_path: str | os.PathLike[str],
    loads: Iterable[float],
    V0: float,
    area: float,
    workdir: str | os.PathLike[str] | None = None,
    fidelity: Fidelity | None = None,
    timeout: float | None = None,
    keep_vtu: bool = False,
    *,
    material: Material = Material(),
    options: NewtonOptions = NewtonOptions(),
    gas: str = "boyle",
    probes: Sequence[Sequence[float]] = (),
    linear_check: bool = False,
    fd_check: bool = False,
    templates: str | os.PathLike[str] | None = None,
    slab_factor: float = 1.0,
) -> SolveReport:
    """Solve a labelled ASCII MSH 2.2 mesh at each load (kPa, ascending) in one FreeFEM run.

    ``V0`` is Boyle's reference volume, ``area`` the base area for the force.
    ``gas``: ``"boyle"`` (the chamber's gas, default), ``"load"`` (the chamber
    walls carry the load itself, e.g. the analytic sphere), ``"none"``.
    A FreeFEM crash or a missing result raises :class:`SolveError`; a load that
    is not reached is a failed LoadResult with its reason.  A mesh with a
    ``slab`` region (soft substrate) has that region's moduli scaled by
    ``slab_factor`` and reports ``lift_mm`` per load.
    """
    from cupflow.solve import _Workdir, run_freefem

    fidelity = fidelity or Fidelity(name="hyperelastic")

    loads_l = sorted((float(render.num(p)) for p in loads), key=abs)
    t0 = time.perf_counter()
    src = Path(msh_path)
    if not src.is_file():
        raise SolveError(f"mesh {str(src)!r} does not exist.")
    _positive("area", area)
    script = render_hyperelastic(
        templates=templates,
        loads=loads_l,
        V0=V0,
        material=material,
        slab_factor=slab_factor,
        element=fidelity.element,
        solver=fidelity.solver,
        gas=gas,
        options=options,
        probes=probes,
        linear_check=linear_check,
        fd_check=fd_check,
        write_vtu=keep_vtu,
    )
    report = SolveReport(results=[])
    if options.assembly == "compiled":
        plugin.ensure()
    else:
        plugin.ensure_for(fidelity.solver)
    ff = tools.freefem()
    report.freefem_version = ff.version
    with _Workdir(workdir) as wd:
        report.workdir = str(wd) if workdir is not None else ""
        if src.resolve() != (wd / render.MESH_FILE).resolve():
            shutil.copyfile(src, wd / render.MESH_FILE)
        (wd / SCRIPT_FILE).write_text(script)
        result = wd / RESULT_FILE
        if result.exists():
            result.unlink()
        run = run_freefem(wd, SCRIPT_FILE, timeout=timeout, ff=ff)
        report.log_path = str(run.log_path) if workdir is not None else ""
        report.peak_memory_MB = run.peak_memory_MB
        if not result.exists():
            from cupflow.solve import log_tail

            raise SolveError(f"FreeFEM (exit {run.returncode}) wrote no result file. Log:\n{log_tail(run.log_path)}")
        rec = parse_result(result)
        if run.timed_out:
            from cupflow.solve import DEFAULT_TIMEOUT_S

            why = f"FreeFEM did not finish within {timeout or DEFAULT_TIMEOUT_S:g} s and was killed before this load"
        elif run.returncode != 0 or not rec.done:
            from cupflow.solve import log_tail

            if not rec.loads:
                raise SolveError(
                    f"FreeFEM exited with code {run.returncode} before any load. Log:\n{log_tail(run.log_path)}"
                )
            why = f"FreeFEM stopped (exit {run.returncode}) before this load"
        else:
            why = "the script wrote no record of this load"
        report.results = _load_results(rec, loads_l, float(V0), float(area), why)
        for r in report.results:
            r.extras.setdefault("fidelity", "hyperelastic")
        report.mesh = {
            "vertices": int(rec.header.get("vertices", 0)),
            "tetrahedra": int(rec.header.get("tetrahedra", 0)),
            "triangles": int(rec.header.get("triangles", 0)),
            "unknowns": int(rec.header.get("unknowns", 0)),
            "h": fidelity.mesh_size,
        }
        if rec.header.get("slab_volume"):
            report.mesh.update(slab_volume_mesh=rec.header["slab_volume"], slab_factor=rec.header.get("slab_factor"))
        report.timings = {
            "assembly_s": rec.timing.get("assembly_s", math.nan),
            "factor_s": rec.timing.get("factor_solve_s", math.nan),
            "qfields_s": rec.timing.get("qfields_s", math.nan),
            "tangents": rec.timing.get("tangents", math.nan),
            "broyden_steps": rec.timing.get("broyden_steps", 0.0),
            # Newton-Krylov only: factorisations (tangents counts the assemblies) and preconditioner solves
            "factorisations": rec.timing.get("factorisations", rec.timing.get("tangents", math.nan)),
            "precon_solves": rec.timing.get("precon_solves", 0.0),
            # single-precision solves refactorised in double (the plugin-kept tangent only)
            "solver_fallbacks": rec.timing.get("solver_fallbacks", 0.0),
            "freefem_s": run.seconds,
            "total_s": time.perf_counter() - t0,
        }
        # the job's solver effort, kept with each of its results (the results file's extras)
        effort = {k: report.timings[k] for k in SOLVER_COUNTS if math.isfinite(report.timings[k])}
        for r in report.results:
            r.extras.update(effort)
        report.record = rec  # type: ignore[attr-defined]
    return report
