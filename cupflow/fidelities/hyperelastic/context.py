"""The values of ``templates/hyperelastic.edp``, each checked before it reaches the script."""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

from cupflow.errors import RenderError
from cupflow.fidelities.hyperelastic.options import DEFAULT_KRYLOV, GAS_MODES, ContactOptions, NewtonOptions, PullPath
from cupflow.freefem import render
from cupflow.freefem.render import RESULT_FILE
from cupflow.model.labels import SURFACES
from cupflow.model.material import P0_KPA, Material
from cupflow.model.solvers import SOLVER_TABLE, Solver

TEMPLATE = "hyperelastic.edp"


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


def positive(name: str, v: Any) -> float:
    render.num(v)
    if not v > 0:
        raise RenderError(f"{name} = {v!r} must be positive.")
    return float(v)


def _load_magnitudes(loads: Sequence[float]) -> tuple[list[float], float]:
    """The loads' magnitudes (the script walks them upward) and their common sign."""
    loads_l = [float(render.num(p)) for p in loads]
    if not loads_l:
        raise RenderError("give at least one load (kPa).")
    sign = 1.0 if loads_l[0] > 0 else -1.0
    mags = [sign * p for p in loads_l]
    if any(m <= 0 for m in mags) or any(b <= a for a, b in itertools.pairwise(mags)):
        raise RenderError(f"loads {loads_l} must be nonzero, of one sign and strictly ascending in magnitude.")
    return mags, sign


def _check_material(material: Material) -> None:
    for name in ("C1", "C2", "C3"):
        v = getattr(material, name)
        render.num(v)
        if v < 0 or (name == "C1" and v == 0):
            raise RenderError(f"Yeoh constant {name} = {v!r} must be {'positive' if name == 'C1' else '>= 0'}.")
    if not 0.0 <= material.nu < 0.5:
        raise RenderError(f"Poisson's ratio nu = {material.nu!r} must lie in [0, 0.5).")


def _check_choices(element: str, solver: str, gas: str) -> Solver:
    """The solver's table entry, once element, solver and gas mode are known names."""
    if element not in ("p2p1", "p2"):
        raise RenderError(f"element {element!r} is unknown; pick p2p1 or p2.")
    if solver not in SOLVER_TABLE:
        raise RenderError(f"solver {solver!r} is unknown; pick one of {', '.join(SOLVER_TABLE)}.")
    how = SOLVER_TABLE[solver]
    if gas not in GAS_MODES:
        raise RenderError(f"gas mode {gas!r} is unknown; pick one of {', '.join(GAS_MODES)}.")
    return how


def _checked_probes(probes: Sequence[Sequence[float]]) -> list[list[float]]:
    probes_l = []
    for pr in probes:
        if len(pr) != 3:
            raise RenderError(f"probe {pr!r} must be a point (x, y, z).")
        probes_l.append([float(render.num(c)) for c in pr])
    return probes_l


def _owned_krylov(options: NewtonOptions, how: Solver, solver: str) -> tuple[bool, int]:
    """Whether the plugin keeps the tangent, and the Krylov iterations (which need it)."""
    owned = options.assembly == "compiled" and options.tangent_storage == "plugin" and how.plugin == "cupflow_mumps"
    krylov = options.krylov if options.krylov is not None else (DEFAULT_KRYLOV if owned else 0)
    if krylov and not owned:
        raise RenderError(
            f"Newton option krylov = {options.krylov} needs the tangent kept in the plugin: assembly "
            f"'compiled', tangent_storage 'plugin' and one of cupflow_mumps's solvers (got {options.assembly!r}, "
            f"{options.tangent_storage!r}, solver {solver!r})."
        )
    return owned, krylov


def _solver_values(options: NewtonOptions, how: Solver, gas: str, owned: bool, krylov: int) -> dict[str, Any]:
    """The values derived from the Newton options and the solver; they override the raw options."""
    return {
        "compiled": options.assembly == "compiled",
        # the plugin keeps the tangent and drives MUMPS (cupflow_mumps.hpp) itself
        "owned": owned,
        "krylov": krylov,
        # single-precision factors (cupflow_mumps's control [-3, 1]): Newton-Krylov's double fallback
        "single_factors": how.single_factors,
        # symmetric storage only where the solver takes it: UMFPACK64 given a half matrix
        # returned wrong solutions (every load step inverted an element)
        "sym": how.symmetric and ((gas != "none") if options.symmetric is None else options.symmetric),
    }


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
    contact: ContactOptions | None = None,
    pull: PullPath | None = None,
    chamber_pressure: float = 0.0,
) -> dict[str, Any]:
    """The values of ``hyperelastic.edp``, each checked here and printed through a filter.

    ``slab_factor`` scales every modulus of the mesh's ``slab`` region (soft
    substrate); it has no effect on a mesh without one.
    """
    mags, sign = _load_magnitudes(loads)
    positive("V0", V0)
    _check_material(material)
    how = _check_choices(element, solver, gas)
    options.check()
    probes_l = _checked_probes(probes)
    eps_l = [positive("fd_eps", e) for e in fd_eps]
    owned, krylov = _owned_krylov(options, how, solver)
    render.num(chamber_pressure)
    if chamber_pressure != 0.0 and gas != "none":
        raise RenderError(f"a chamber pressure held at {chamber_pressure!r} kPa needs gas mode 'none' (got {gas!r}).")
    ctx: dict[str, Any] = {
        "mesh_file": render.fname(mesh_file, quote=False),
        "result_file": render.fname(result_file, quote=False),
        "solver_plugin": how.plugin,
        "solver_lparams": list(how.lparams),
        "all_labels": sorted(SURFACES.values()),
        **{name: SURFACES[name] for name in ("base", "channel", "chamber", "sym_x", "sym_y", "sym_z", "slab_contact")},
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
        "fd_scale": positive("fd_scale", fd_scale),
        "write_vtu": bool(write_vtu),
        **asdict(options),
        **_solver_values(options, how, gas, owned, krylov),
        **_tables(),
        **render.substrate_context(slab_factor),
        "chamber_pressure": float(chamber_pressure),
        **_contact_values(contact, pull, krylov),
    }
    return ctx


def _contact_values(contact: ContactOptions | None, pull: PullPath | None, krylov: int) -> dict[str, Any]:
    """The values of contact.idp and pull.idp: a pull always has contact at its base."""
    if pull is not None and contact is None:
        contact = ContactOptions()
    if contact is None:
        return {"contact": False, "pull": False}
    contact.check()
    if not krylov:
        raise RenderError(
            "contact at the base needs Newton-Krylov with the tangent kept in the plugin (cupflow_mumps's solvers)."
        )
    out: dict[str, Any] = {
        "contact": True,
        "pull": pull is not None,
        "free": SURFACES["free"],
        "mu": float(contact.mu),
        "contact_kn": float(contact.kn),
        "contact_kt": float(contact.kt),
        "contact_iterations": contact.iterations,
        "contact_pass_loosen": float(contact.pass_loosen),
        "contact_nodes": bool(contact.write_nodes),
        "actuation_friction": bool(contact.actuation_friction),
    }
    if pull is not None:
        pull.check()
        out.update(
            pull_dir=[float(c) for c in pull.direction],
            mount_held=list(pull.held),
            pull_max=float(pull.max_mm),
            pull_step=float(pull.step_mm),
            pull_step_min=float(pull.step_min_mm),
            pull_step_max=float(pull.step_max_mm),
            pull_tol=float(pull.tol_mm),
            pull_budget=pull.budget,
            release_factor=float(pull.release_factor),
            release_steps=pull.release_steps,
            pair_share=float(pull.pair_share),
            pull_press=float(pull.press_N),
        )
    return out


def render_hyperelastic(templates: str | os.PathLike[str] | None = None, **kwargs: Any) -> str:
    """The hyperelastic script (arguments: :func:`hyperelastic_context`)."""
    return render.render(TEMPLATE, hyperelastic_context(**kwargs), templates)
