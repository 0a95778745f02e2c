"""Run FreeFEM on a meshed cup and couple the structure with the chamber's gas.

The linear fidelity needs one FreeFEM run per design, whatever the loads: the
script (``templates/linear.edp``) factorises the stiffness once and solves two
unit cases, unit pressure on the channel walls and unit pressure on the
chamber walls.  Their fluxes into the chamber give

    dV(p_in, dP) = p_in * a + dP * b        (a, b in mm^3 / kPa)

and, with Boyle's law ``(dP + P0) (V0 + dV) = P0 V0``, each load's ``dP`` is
the root of a quadratic (:func:`coupled_dP`): exact, no fixed-point iteration.

Entry point: :func:`solve_mesh`, any gmsh mesh with the labels of
:mod:`cupflow.model.labels` (the analytic sphere uses it too).
"""

from __future__ import annotations

import math
import os
import shutil
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cupflow.errors import RenderError, SolveError
from cupflow.freefem import plugin, render, tools
from cupflow.freefem.render import (
    MESH_FILE,
    RESULT_FILE,
    VTU_CHAMBER,
    VTU_CHANNEL,
    fname,
    num,
    substrate_context,
)
from cupflow.freefem.runner import DEFAULT_TIMEOUT_S, LOG_FILE, SCRIPT_FILE, Workdir, log_tail, run_freefem
from cupflow.mesh import build_mesh
from cupflow.model.design import Design, Substrate
from cupflow.model.fidelity import Fidelity
from cupflow.model.labels import SURFACES
from cupflow.model.loads import check_loads
from cupflow.model.material import MU_KPA, NU, P0_KPA, lame_lambda
from cupflow.model.result import LoadResult, SolveReport, attachment_force
from cupflow.model.solvers import SOLVER_TABLE

#: The linear fidelity at its production setting, the default of this module's entry points.
LINEAR = Fidelity(name="linear")

#: A unit case whose relative residual ||A x - b|| / ||b|| exceeds this is a failure.
RESIDUAL_TOL = 1e-8


CASES = ("channel", "chamber")


def coupled_dP(p_in: float, a: float, b: float, V0: float, P0: float = P0_KPA) -> float:
    """The chamber pressure that satisfies structure and Boyle's law together.

    With ``dV = p_in a + dP b`` and ``(dP + P0) (V0 + dV) = P0 V0``::

        b dP^2 + (V0 + a p_in + P0 b) dP + P0 a p_in = 0

    The physical root is the one that tends to ``-P0 a p / (V0 + a p)`` as
    ``b -> 0`` (the rigid-chamber answer); it is computed as ``C / q`` with
    ``q = -(B + sign(B) sqrt(B^2 - 4 b C)) / 2``, which does not cancel.
    """
    for name, v in (("p_in", p_in), ("a", a), ("b", b), ("V0", V0), ("P0", P0)):
        if not math.isfinite(v):
            raise SolveError(f"coupled_dP: {name} = {v!r} is not finite.")
    if V0 <= 0:
        raise SolveError(f"coupled_dP: V0 = {V0!r} must be positive.")
    B = V0 + a * p_in + P0 * b
    C = P0 * a * p_in
    if C == 0.0:
        return 0.0
    disc = B * B - 4.0 * b * C
    if disc < 0:
        raise SolveError(
            f"the gas-structure equation has no real root (a = {a:.6g}, b = {b:.6g} mm^3/kPa, p = {p_in:g} kPa)."
        )
    q = -0.5 * (B + math.copysign(math.sqrt(disc), B))
    if q == 0.0:
        raise SolveError(f"the gas-structure equation is degenerate (a = {a:.6g}, b = {b:.6g}).")
    dP = C / q
    if not (dP + P0 > 0 and V0 + a * p_in + b * dP > 0):
        raise SolveError(f"the coupled root dP = {dP:.6g} kPa is unphysical (absolute pressure or volume <= 0).")
    return dP


def couple(p_in: float, a: float, b: float, V0: float, area: float) -> tuple[float, float, float]:
    """(dV, dP, F) of one load from the unit coefficients."""
    dP = coupled_dP(p_in, a, b, V0)
    dV = p_in * a + dP * b
    return dV, dP, attachment_force(dP, area)


def read_result(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``key value`` lines of a result file; numbers become floats."""
    out: dict[str, Any] = {}
    with Path(path).open() as fh:
        for line in fh:
            key, _, value = line.strip().partition(" ")
            if not key:
                continue
            value = value.strip()
            try:
                out[key] = float(value)
            except ValueError:
                out[key] = value
    return out


@dataclass
class Coefficients:
    """What the linear script found: dV per unit pressure of each case, and its checks."""

    a: float  # mm^3 / kPa of channel pressure
    b: float  # mm^3 / kPa of chamber pressure
    residuals: dict[str, float] = field(default_factory=dict)  # relative, per case
    raw: dict[str, Any] = field(default_factory=dict)

    @property
    def residual(self) -> float:
        return max(self.residuals.values(), default=0.0)


def check_result(raw: dict[str, Any]) -> Coefficients:
    """Trust a result only after its residuals and norms: a SolveError says why not."""
    if raw.get("status") != "done":
        raise SolveError("the script stopped before writing its last line (status done).")
    residuals: dict[str, float] = {}
    for case in CASES:
        try:
            rhs = float(raw[f"rhs_norm_{case}"])
            res = float(raw[f"residual_norm_{case}"])
            sol = float(raw[f"solution_norm_{case}"])
        except (KeyError, TypeError, ValueError) as err:
            raise SolveError(f"the result file lacks the {case} case's norms ({err}).") from err
        if not all(math.isfinite(v) for v in (rhs, res, sol)):
            raise SolveError(f"the {case} case has a non-finite norm: rhs {rhs}, residual {res}, solution {sol}.")
        if rhs == 0.0:  # the label is absent from this mesh: no load, zero answer
            residuals[case] = 0.0
            continue
        rel = res / rhs
        residuals[case] = rel
        if sol == 0.0:
            raise SolveError(f"the {case} case returned a zero solution for a nonzero load: the solver failed.")
        if rel > RESIDUAL_TOL:
            raise SolveError(
                f"the {case} case's relative residual ||Ax - b||/||b|| = {rel:.3g} exceeds {RESIDUAL_TOL:g}."
            )
    a, b = raw.get("a"), raw.get("b")
    if not isinstance(a, float) or not isinstance(b, float) or not (math.isfinite(a) and math.isfinite(b)):
        raise SolveError(f"the result file has no finite coefficients (a = {a!r}, b = {b!r}).")
    return Coefficients(a=a + 0.0, b=b + 0.0, residuals=residuals, raw=raw)


def lift_coefficients(raw: dict[str, Any]) -> tuple[float, float] | None:
    """The slab's lift at the chamber's centre per unit channel and chamber pressure (mm/kPa).

    None when the mesh has no slab (rigid substrate).
    """
    if "lift_channel" not in raw and "lift_chamber" not in raw:
        return None
    lc, lk = raw.get("lift_channel"), raw.get("lift_chamber")
    if not isinstance(lc, float) or not isinstance(lk, float) or not (math.isfinite(lc) and math.isfinite(lk)):
        raise SolveError(f"the result file's lift at the chamber's centre is not finite ({lc!r}, {lk!r}).")
    return lc, lk


def coupled_results(
    coef: Coefficients, loads: Iterable[float], V0: float, area: float, lift: tuple[float, float] | None = None
) -> list[LoadResult]:
    """One LoadResult per load; ``lift`` (soft substrate) adds ``lift_mm = p uz_c + dP uz_k``."""
    out = []
    for p in loads:
        extras: dict[str, Any] = {"a_mm3_per_kPa": coef.a, "b_mm3_per_kPa": coef.b}
        if lift is not None:
            extras["lift_channel_mm_per_kPa"], extras["lift_chamber_mm_per_kPa"] = lift
        try:
            dV, dP, F = couple(float(p), coef.a, coef.b, V0, area)
        except SolveError as err:
            out.append(LoadResult(p_in_kPa=float(p), status="failed", V0_mm3=V0, reason=str(err), extras=extras))
            continue
        if lift is not None:
            extras["lift_mm"] = float(p) * lift[0] + dP * lift[1]
        out.append(
            LoadResult(
                p_in_kPa=float(p),
                status="ok",
                dV_mm3=dV,
                dP_kPa=dP,
                F_N=F,
                V0_mm3=V0,
                load_steps=1,
                residual=coef.residual,
                extras=extras,
            )
        )
    return out


def vtu_name(p: float) -> str:
    """The file name of the coupled displacement at load ``p`` (kPa) that ``keep`` writes."""
    return render.fname(f"displacement_p{p:g}.vtu", quote=False)


def write_coupled_vtu(workdir: Path, dest: Path, results: Sequence[LoadResult]) -> list[Path]:
    """One VTU per ok load of the coupled displacement ``p_in u_channel + dP u_chamber``."""
    import meshio

    try:
        mc = meshio.read(workdir / render.VTU_CHANNEL)
        mk = meshio.read(workdir / render.VTU_CHAMBER)
    except Exception as err:
        raise SolveError(f"could not read the unit displacement fields in {workdir}: {err}") from err
    uc, uk = mc.point_data["u"], mk.point_data["u"]
    written = []
    for r in results:
        if not r.ok or r.dP_kPa is None:
            continue
        u = r.p_in_kPa * uc + r.dP_kPa * uk
        cells = [c for c in mc.cells if c.type == "tetra"]
        mesh = meshio.Mesh(mc.points, cells, point_data={"displacement": u})
        path = dest / vtu_name(r.p_in_kPa)
        mesh.write(path)
        written.append(path)
    return written


def _keep(workdir: Path, keep: Path, results: Sequence[LoadResult], vtu: bool) -> None:
    keep.mkdir(parents=True, exist_ok=True)
    if keep.resolve() != workdir.resolve():
        for name in (SCRIPT_FILE, render.MESH_FILE, LOG_FILE, render.RESULT_FILE):
            if (workdir / name).is_file():
                shutil.copy2(workdir / name, keep / name)
    if vtu:
        write_coupled_vtu(workdir, keep, results)


def linear_script(
    fidelity: Fidelity = LINEAR,
    write_vtu: bool = False,
    templates: str | os.PathLike[str] | None = None,
    mu: float = MU_KPA,
    nu: float = NU,
    slab_factor: float = 1.0,
) -> str:
    """The script a linear solve runs (the same for every mesh: it names ``mesh.msh``).

    ``slab_factor`` scales the moduli of the mesh's slab region, if it has one.
    ``fidelity.quadrature == "exact"`` integrates the stiffness with the 4-point
    rule exact for its degree-2 integrand (``exact_quadrature`` in the template's
    context; the default script is rendered exactly as before).
    """
    context = linear_context(
        mu=mu,
        nu=nu,
        slab_factor=slab_factor,
        element=fidelity.element,
        solver=fidelity.solver,
        write_vtu=write_vtu,
    )
    if fidelity.quadrature == "exact":
        context["exact_quadrature"] = True
    return render.render("linear.edp", context, templates=templates)


def _run_linear(
    workdir: Path,
    loads: Sequence[float],
    V0: float,
    area: float,
    fidelity: Fidelity,
    keep: Path | None,
    templates: str | os.PathLike[str] | None,
    timeout: float | None,
    mu: float,
    nu: float,
    report: SolveReport,
    t_start: float,
    slab_factor: float = 1.0,
) -> SolveReport:
    """Render, run, check, couple.  Raises SolveError on a FreeFEM failure."""
    plugin.ensure_for(fidelity.solver)
    ff = tools.freefem()
    report.freefem_version = ff.version
    script = linear_script(
        fidelity, write_vtu=keep is not None, templates=templates, mu=mu, nu=nu, slab_factor=slab_factor
    )
    (workdir / SCRIPT_FILE).write_text(script)
    run = run_freefem(workdir, SCRIPT_FILE, timeout=timeout, ff=ff)
    report.log_path = str(keep / LOG_FILE if keep is not None else run.log_path)
    report.peak_memory_MB = run.peak_memory_MB
    report.timings["freefem_s"] = run.seconds
    result_path = workdir / render.RESULT_FILE

    def fail(why: str) -> SolveError:
        if keep is not None:
            _keep(workdir, keep, [], vtu=False)
        return SolveError(f"{why}\nFreeFEM log: {report.log_path}\n--- last lines ---\n{log_tail(run.log_path)}")

    if run.timed_out:
        raise fail(f"FreeFEM did not finish within {timeout or DEFAULT_TIMEOUT_S:g} s and was killed.")
    if run.returncode != 0:
        raise fail(f"FreeFEM exited with code {run.returncode}.")
    if not result_path.is_file():
        raise fail(f"FreeFEM exited 0 but wrote no {render.RESULT_FILE}.")
    raw = read_result(result_path)
    try:
        coef = check_result(raw)
        lift = lift_coefficients(raw)
    except SolveError as err:
        raise fail(str(err)) from err
    solve1, solve2 = float(raw.get("solve1_s", 0.0)), float(raw.get("solve2_s", 0.0))
    report.timings.update(
        assembly_s=float(raw.get("assembly_s", 0.0)),
        factor_s=max(solve1 - solve2, 0.0) + float(raw.get("set_s", 0.0)),
        solve_s=2.0 * min(solve1, solve2),
    )
    report.mesh.update(
        unknowns=int(raw.get("unknowns", 0)),
        vertices=int(raw.get("vertices", 0)),
        nonzeros=int(raw.get("nonzeros", 0)),
        chamber_volume_mesh=raw.get("chamber_volume"),
        body_volume_mesh=raw.get("volume"),
        areas={k[5:]: v for k, v in raw.items() if k.startswith("area_")},
        element=fidelity.element,
        solver=fidelity.solver,
    )
    if raw.get("slab_volume"):
        report.mesh.update(slab_volume_mesh=raw["slab_volume"], slab_factor=raw.get("slab_factor"))
    report.results = coupled_results(coef, loads, V0, area, lift)
    if keep is not None:
        _keep(workdir, keep, report.results, vtu=True)
    report.timings["total_s"] = time.perf_counter() - t_start
    return report


def run(
    design: Design,
    substrate: Substrate,
    loads: list[float],
    fidelity: Fidelity,
    wd: Path,
    *,
    keep: str | os.PathLike[str] | None,
    templates: str | os.PathLike[str] | None,
    timeout: float | None,
    t0: float,
) -> SolveReport:
    """The linear fidelity on the design's mesh, built in ``wd``: one FreeFEM run, every load
    coupled exactly."""
    info = build_mesh(design, substrate, fidelity, wd / MESH_FILE)
    report = SolveReport(results=[])
    report.mesh.update(info.to_dict())
    report.mesh.pop("mesh_s", None)
    report.mesh["h_channel"] = fidelity.h_channel
    report.timings["mesh_s"] = info.seconds
    return _run_linear(
        wd,
        loads,
        design.V0,
        design.A,
        fidelity,
        Path(keep) if keep else None,
        templates,
        timeout,
        MU_KPA,
        NU,
        report,
        t0,
        slab_factor=substrate.slab_factor,
    )


def solve_mesh(
    msh_path: str | os.PathLike[str],
    loads: Iterable[float],
    V0: float,
    area: float,
    *,
    fidelity: Fidelity = LINEAR,
    workdir: str | os.PathLike[str] | None = None,
    keep: str | os.PathLike[str] | None = None,
    templates: str | os.PathLike[str] | None = None,
    timeout: float | None = None,
    mu: float = MU_KPA,
    nu: float = NU,
    slab_factor: float = 1.0,
) -> SolveReport:
    """Solve any ASCII MSH 2.2 mesh carrying the labels of :mod:`cupflow.model.labels`.

    ``V0`` is the reference chamber volume of Boyle's law, ``area`` the base
    area that turns ``dP`` into a force.  A mesh with a ``slab`` region (soft
    substrate) has that region's moduli scaled by ``slab_factor`` and reports
    ``lift_mm`` per load.  The mesh is copied into the work
    folder as ``mesh.msh``, so its own path never reaches the script.
    """
    if fidelity.name != "linear":
        raise SolveError(f"fidelity {fidelity.name!r} is not the linear one; this solves the linear fidelity only.")
    loads_l = check_loads(loads)
    t0 = time.perf_counter()
    src = Path(msh_path)
    if not src.is_file():
        raise SolveError(f"mesh {str(src)!r} does not exist.")
    report = SolveReport(results=[])
    with Workdir(workdir) as wd:
        report.workdir = str(wd) if workdir is not None else ""
        if src.resolve() != (wd / render.MESH_FILE).resolve():
            shutil.copyfile(src, wd / render.MESH_FILE)
        report.timings["mesh_s"] = 0.0
        return _run_linear(
            wd,
            loads_l,
            V0,
            area,
            fidelity,
            Path(keep) if keep else None,
            templates,
            timeout,
            mu,
            nu,
            report,
            t0,
            slab_factor=slab_factor,
        )


def linear_context(
    *,
    mu: float,
    nu: float,
    slab_factor: float = 1.0,
    element: str = "p2p1",
    solver: str = "mumps",
    write_vtu: bool = False,
    mesh_file: str = MESH_FILE,
    result_file: str = RESULT_FILE,
) -> dict[str, Any]:
    """The values of ``linear.edp``: checked here, printed by the filters."""
    num(mu)
    num(nu)
    if not mu > 0:
        raise RenderError(f"shear modulus mu = {mu!r} kPa must be positive.")
    if not -1.0 < nu < 0.5:
        raise RenderError(f"Poisson's ratio nu = {nu!r} must lie in (-1, 0.5).")
    if element not in ("p2p1", "p2"):
        raise RenderError(f"element {element!r} is unknown; pick p2p1 or p2.")
    if solver not in SOLVER_TABLE:
        raise RenderError(f"solver {solver!r} is unknown; pick one of {', '.join(SOLVER_TABLE)}.")
    if not isinstance(write_vtu, bool):
        raise RenderError(f"write_vtu = {write_vtu!r} must be True or False.")
    plugin, sym = SOLVER_TABLE[solver].plugin, SOLVER_TABLE[solver].symmetric
    return {
        "mesh_file": fname(mesh_file, quote=False),
        "result_file": fname(result_file, quote=False),
        "vtu_channel": VTU_CHANNEL,
        "vtu_chamber": VTU_CHAMBER,
        "write_vtu": write_vtu,
        "mu": float(mu),
        "nu": float(nu),
        "lam": lame_lambda(float(mu), float(nu)),
        "kappa": lame_lambda(float(mu), float(nu)) + 2.0 * float(mu) / 3.0,
        "element": element,
        "solver": solver,
        "solver_plugin": plugin,
        "solver_lparams": list(SOLVER_TABLE[solver].lparams),
        "sym": sym,
        "all_labels": sorted(SURFACES.values()),
        **{name: SURFACES[name] for name in ("base", "channel", "chamber", "sym_x", "sym_y", "sym_z")},
        **substrate_context(slab_factor),
    }
