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

Entry points: :func:`run` (a meshed design, with the rim fallback) and
:func:`solve_hyperelastic_mesh` (any labelled mesh).  A load that is not reached is a
``failed`` :class:`~cupflow.model.result.LoadResult` with its reason: never a number.
"""

from __future__ import annotations

import math
import os
import shutil
import time
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cupflow.errors import MeshError, SolveError
from cupflow.fidelities.hyperelastic import fold
from cupflow.fidelities.hyperelastic.context import positive, render_hyperelastic
from cupflow.fidelities.hyperelastic.options import PULL_NEWTON, SOLVER_COUNTS, ContactOptions, NewtonOptions, PullPath
from cupflow.fidelities.hyperelastic.parse import RunRecord, load_results, parse_result
from cupflow.freefem import plugin, render, tools
from cupflow.freefem.render import RESULT_FILE
from cupflow.mesh import build_mesh
from cupflow.mesh.gmsh import MeshInfo
from cupflow.model.design import Design, Substrate
from cupflow.model.fidelity import Fidelity
from cupflow.model.material import Material
from cupflow.model.result import SolveReport

if TYPE_CHECKING:
    from cupflow.freefem.runner import Run

SCRIPT_FILE = "hyperelastic.edp"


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
    contact: ContactOptions | None = None,
    pull: PullPath | None = None,
    chamber_pressure: float = 0.0,
) -> SolveReport:
    """Solve a labelled ASCII MSH 2.2 mesh at each load (kPa, ascending) in one FreeFEM run.

    ``V0`` is Boyle's reference volume, ``area`` the base area for the force.
    ``gas``: ``"boyle"`` (the chamber's gas, default), ``"load"`` (the chamber
    walls carry the load itself, e.g. the analytic sphere), ``"none"``.
    A FreeFEM crash or a missing result raises :class:`SolveError`; a load that
    is not reached is a failed LoadResult with its reason.  A mesh with a
    ``slab`` region (soft substrate) has that region's moduli scaled by
    ``slab_factor`` and reports ``lift_mm`` per load.  ``contact`` puts the base in
    unilateral contact with the rigid plane z = 0 instead of bonding it; ``pull`` then moves
    the top plane from the state at the last load (``report.record.pull``);
    ``chamber_pressure`` (kPa, gas ``"none"`` only) holds the chamber's walls at that gauge pressure.
    """
    from cupflow.freefem.runner import Workdir, run_freefem

    fidelity = fidelity or Fidelity(name="hyperelastic")

    loads_l = sorted((float(render.num(p)) for p in loads), key=abs)
    t0 = time.perf_counter()
    src = Path(msh_path)
    if not src.is_file():
        raise SolveError(f"mesh {str(src)!r} does not exist.")
    positive("area", area)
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
        contact=contact,
        pull=pull,
        chamber_pressure=chamber_pressure,
    )
    report = SolveReport(results=[])
    if options.assembly == "compiled":
        plugin.ensure()
    else:
        plugin.ensure_for(fidelity.solver)
    ff = tools.freefem()
    report.freefem_version = ff.version
    with Workdir(workdir) as wd:
        report.workdir = str(wd) if workdir is not None else ""
        result = _stage(wd, src, script)
        run = run_freefem(wd, SCRIPT_FILE, timeout=timeout, ff=ff)
        report.log_path = str(run.log_path) if workdir is not None else ""
        report.peak_memory_MB = run.peak_memory_MB
        rec = _read_record(run, result)
        report.results = load_results(rec, loads_l, float(V0), float(area), _why_missing(run, rec, timeout))
        for r in report.results:
            r.extras.setdefault("fidelity", "hyperelastic")
        report.mesh = _mesh_facts(rec, fidelity.mesh_size)
        report.timings = _timings(rec, run, t0)
        # the job's solver effort, kept with each of its results (the results file's extras)
        effort = {k: report.timings[k] for k in SOLVER_COUNTS if math.isfinite(report.timings[k])}
        for r in report.results:
            r.extras.update(effort)
        report.record = rec  # type: ignore[attr-defined]
    return report


def _stage(wd: Path, src: Path, script: str) -> Path:
    """Put the mesh and the script in ``wd`` and clear an old result; the result file's path."""
    if src.resolve() != (wd / render.MESH_FILE).resolve():
        shutil.copyfile(src, wd / render.MESH_FILE)
    (wd / SCRIPT_FILE).write_text(script)
    result = wd / RESULT_FILE
    if result.exists():
        result.unlink()
    return result


def _read_record(run: Run, result: Path) -> RunRecord:
    """What the script wrote; no result file at all is a :class:`SolveError` with the log's tail."""
    if not result.exists():
        from cupflow.freefem.runner import log_tail

        raise SolveError(f"FreeFEM (exit {run.returncode}) wrote no result file. Log:\n{log_tail(run.log_path)}")
    return parse_result(result)


def _why_missing(run: Run, rec: RunRecord, timeout: float | None) -> str:
    """The reason given to each load the record does not have; a run that stopped before any load raises."""
    if run.timed_out:
        from cupflow.freefem.runner import DEFAULT_TIMEOUT_S

        return f"FreeFEM did not finish within {timeout or DEFAULT_TIMEOUT_S:g} s and was killed before this load"
    if run.returncode != 0 or not rec.done:
        from cupflow.freefem.runner import log_tail

        if not rec.loads:
            raise SolveError(
                f"FreeFEM exited with code {run.returncode} before any load. Log:\n{log_tail(run.log_path)}"
            )
        return f"FreeFEM stopped (exit {run.returncode}) before this load"
    return "the script wrote no record of this load"


def _mesh_facts(rec: RunRecord, h: float) -> dict[str, Any]:
    """The report's mesh: the sizes the script counted, and the slab's when the mesh has one."""
    mesh: dict[str, Any] = {
        "vertices": int(rec.header.get("vertices", 0)),
        "tetrahedra": int(rec.header.get("tetrahedra", 0)),
        "triangles": int(rec.header.get("triangles", 0)),
        "unknowns": int(rec.header.get("unknowns", 0)),
        "h": h,
    }
    if rec.header.get("slab_volume"):
        mesh.update(slab_volume_mesh=rec.header["slab_volume"], slab_factor=rec.header.get("slab_factor"))
    return mesh


def _timings(rec: RunRecord, run: Run, t0: float) -> dict[str, float]:
    """The report's timings and solver counts; ``total_s`` runs from ``t0`` to now."""
    return {
        "assembly_s": rec.timing.get("assembly_s", math.nan),
        "factor_s": rec.timing.get("factor_solve_s", math.nan),
        "qfields_s": rec.timing.get("qfields_s", math.nan),
        "tangents": rec.timing.get("tangents", math.nan),
        "broyden_steps": rec.timing.get("broyden_steps", 0.0),
        # Newton-Krylov only: factorisations (tangents counts the assemblies) and preconditioner solves
        "factorisations": _factorisations(rec.timing),
        "precon_solves": rec.timing.get("precon_solves", 0.0),
        # of factor_s: the factorisations alone, and the preconditioner solves (Newton-Krylov)
        "factorise_s": rec.timing.get("factorise_s", math.nan),
        "precon_s": rec.timing.get("precon_s", math.nan),
        # single-precision solves refactorised in double (the plugin-kept tangent only)
        "solver_fallbacks": rec.timing.get("solver_fallbacks", 0.0),
        "freefem_s": run.seconds,
        "total_s": time.perf_counter() - t0,
        **_actuation(rec),
    }


def _factorisations(line: dict[str, float]) -> float:
    """A timing line's factorisations: Newton-Krylov counts them, full Newton factorises every tangent."""
    return line.get("factorisations", line.get("tangents", math.nan))


def _actuation(rec: RunRecord) -> dict[str, float]:
    """A pull's actuation alone (its first timing line; the last is the whole run's), so that its
    cost is told from the walk's; nothing for a solve."""
    if not rec.pull_end or len(rec.timing_lines) < 2:
        return {}
    first = rec.timing_lines[0]
    return {
        "actuation_s": first.get("total_s", math.nan),
        "actuation_tangents": first.get("tangents", math.nan),
        "actuation_factorisations": _factorisations(first),
    }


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
    """The hyperelastic fidelity on the design's mesh, built in ``wd``.

    With ``fidelity.rim_fallback``, a design whose rim the screening forecasts to fold
    (:mod:`~cupflow.fidelities.hyperelastic.fold`) is solved on the coarser rim at once; any other
    is solved on its own mesh, and the loads a folding rim stops are solved again on the coarser rim.
    """
    if fidelity.rim_fallback is None:
        info = build_mesh(design, substrate, fidelity, wd / render.MESH_FILE)
        return _run_mesh(design, substrate, loads, fidelity, wd, info, keep, templates, timeout, t0)
    ahead: fold.Forecast | None
    try:
        ahead = fold.forecast(design, substrate, max(loads), wd, templates=templates, timeout=timeout)
    except (MeshError, SolveError):
        ahead = None  # no forecast: the first mesh finds out
    if ahead is not None and ahead.folds:
        return _forecast_fold(design, substrate, loads, fidelity, wd, keep, templates, timeout, ahead, t0)
    info = build_mesh(design, substrate, fidelity, wd / render.MESH_FILE)
    # with a coarser rim to go to, a walk cut below FOLD_DP_KPA gives up at once
    first = replace(NewtonOptions(), dp_min=FOLD_DP_KPA)
    report = _run_mesh(design, substrate, loads, fidelity, wd, info, keep, templates, timeout, t0, first)
    if ahead is not None:
        report.timings["forecast_s"] = ahead.seconds
    return _rim_fallback(design, substrate, fidelity, wd, keep, templates, timeout, report, t0)


def _forecast_fold(
    design: Design,
    substrate: Substrate,
    loads: list[float],
    fidelity: Fidelity,
    wd: Path,
    keep: str | os.PathLike[str] | None,
    templates: str | os.PathLike[str] | None,
    timeout: float | None,
    ahead: fold.Forecast,
    t0: float,
) -> SolveReport:
    """Every load of a design whose rim is forecast to fold, on the coarser rim; each ok load
    says so in ``extras["rim_fallback"]``, with the forecast as its first reason."""
    rim = float(fidelity.rim_fallback or 0.0)
    fid, sub, keep_sub, info = _coarser_rim(design, substrate, fidelity, wd, keep)
    walk = replace(NewtonOptions(), dp2_max=FORECAST_DP2_MAX)
    report = _run_mesh(design, substrate, loads, fid, sub, info, keep_sub, templates, timeout, t0, walk)
    facts = _fallback_facts(rim, ahead.reason(), report, forecast=ahead.to_dict())
    for r in report.results:
        if r.ok:
            r.extras["rim_fallback"] = facts
        else:
            r.reason += f" (the rim at {rim:g} mm: {ahead.reason()})"
    report.timings["forecast_s"] = ahead.seconds
    report.timings["total_s"] = time.perf_counter() - t0
    return report


def _run_mesh(
    design: Design,
    substrate: Substrate,
    loads: list[float],
    fidelity: Fidelity,
    wd: Path,
    info: MeshInfo,
    keep: str | os.PathLike[str] | None,
    templates: str | os.PathLike[str] | None,
    timeout: float | None,
    t0: float,
    options: NewtonOptions = NewtonOptions(),
    contact: ContactOptions | None = None,
    pull: PullPath | None = None,
) -> SolveReport:
    """One FreeFEM run on the mesh in ``wd``, with the mesh's facts; ``keep`` gets its files."""
    try:
        report = solve_hyperelastic_mesh(
            wd / render.MESH_FILE,
            loads,
            design.V0,
            design.A,
            workdir=wd,
            fidelity=fidelity,
            timeout=timeout,
            keep_vtu=keep is not None,
            templates=templates,
            slab_factor=substrate.slab_factor,
            options=options,
            contact=contact,
            pull=pull,
        )
    finally:
        if keep is not None:
            dest = Path(keep)
            dest.mkdir(parents=True, exist_ok=True)
            if dest.resolve() != wd.resolve():
                for f in wd.iterdir():
                    if f.is_file():
                        shutil.copy2(f, dest / f.name)
    report.mesh = {**info.to_dict(), "h_channel": fidelity.h_channel, **report.mesh}
    report.mesh.pop("mesh_s", None)
    report.timings["mesh_s"] = info.seconds
    report.timings["total_s"] = time.perf_counter() - t0
    return report


#: Reason codes of a hyperelastic load whose Newton walk broke down with the smallest load
#: step, what a folding rim gives (docs/performance.md, "design1 and the chamber's rim"); a
#: limit point, a solver failure or a timeout is not retried on a coarser rim.
FOLD_CODES = frozenset({"inversion", "diverged", "maxit", "step_budget"})


#: With a rim fallback to go to, the first run's smallest load step (kPa; the walk's own is
#: NewtonOptions.dp_min, 0.01): a walk cut below it is taken for a folding rim, and the loads left
#: go to the coarser rim at once instead of creeping on, each cut step there costing a
#: factorisation and dozens of preconditioner solves.  design1 alone, `benchmarks/solve_one.py`:
#: 747.7 s at 0.5 kPa (five cuts past 13.375 kPa), 542.0 s at 2 kPa (two cuts, 12.5 kPa), the same
#: F(16) = 0.7460 N; design3, which does not fold and never cuts, 135.9 s.
FOLD_DP_KPA = 2.0


#: The largest step in p^2 (kPa^2) of a fold forecast's walk on the coarser rim.  A 7 kPa step
#: from 9 kPa inverts an element there and is cut, and a cut step costs more than a cap; 2 -> 9
#: kPa (77 kPa^2) converges.  120 walks 0 -> 2 -> 9 -> 12.98 -> 16 kPa (docs/performance.md, "The
#: hyperelastic production setting").
FORECAST_DP2_MAX = 120.0


#: The folder of the rim fallback's mesh and run, inside the design's work folder (and ``keep``).
FALLBACK_DIR = "rim_fallback"


def _fallback_facts(rim: float, first_reason: str, run: SolveReport, **more: Any) -> dict[str, Any]:
    """What a load solved on the coarser rim keeps of it in ``extras["rim_fallback"]``: the rim,
    why it went there, ``more``, and the mesh and times of ``run``, the coarser rim's run."""
    return {
        "rim_size_mm": rim,
        "first_reason": first_reason,
        **more,
        "unknowns": run.mesh.get("unknowns"),
        "tetrahedra": run.mesh.get("tetrahedra"),
        "mesh_s": run.timings.get("mesh_s"),
        "freefem_s": run.timings.get("freefem_s"),
    }


def _coarser_rim(
    design: Design, substrate: Substrate, fidelity: Fidelity, wd: Path, keep: str | os.PathLike[str] | None
) -> tuple[Fidelity, Path, Path | None, MeshInfo]:
    """The rim fallback's fidelity, its folder in ``wd`` (and in ``keep``) and its mesh there."""
    fid = replace(fidelity, rim_size=float(fidelity.rim_fallback or 0.0), rim_fallback=None)
    sub = wd / FALLBACK_DIR
    sub.mkdir(exist_ok=True)
    keep_sub = Path(keep) / FALLBACK_DIR if keep is not None else None
    return fid, sub, keep_sub, build_mesh(design, substrate, fid, sub / render.MESH_FILE)


def _rim_fallback(
    design: Design,
    substrate: Substrate,
    fidelity: Fidelity,
    wd: Path,
    keep: str | os.PathLike[str] | None,
    templates: str | os.PathLike[str] | None,
    timeout: float | None,
    report: SolveReport,
    t0: float,
) -> SolveReport:
    """Solve the loads the first run could not reach (a fold, :data:`FOLD_CODES`) again on a
    mesh whose rim is ``fidelity.rim_fallback`` mm across.

    A load solved on the fallback mesh keeps its own mesh facts in ``extras["rim_fallback"]``
    (the rim size, its mesh, why the first run failed); one that fails there too stays failed,
    with both reasons.  The loads the first run solved keep its numbers.
    """
    first = next((r for r in report.results if not r.ok), None)
    if first is None or first.extras.get("reason_code") not in FOLD_CODES:
        return report
    retry = [r.p_in_kPa for r in report.results if not r.ok]
    rim = float(fidelity.rim_fallback or 0.0)
    try:
        fid, sub, keep_sub, info = _coarser_rim(design, substrate, fidelity, wd, keep)
        second = _run_mesh(design, substrate, retry, fid, sub, info, keep_sub, templates, timeout, time.perf_counter())
    except (MeshError, SolveError) as err:
        for r in report.results:
            if not r.ok:
                r.reason += f"; the retry with the rim at {rim:g} mm failed too: {err}"
        report.timings["total_s"] = time.perf_counter() - t0
        return report
    by_p = {round(r.p_in_kPa, 9): r for r in second.results}
    facts = _fallback_facts(rim, first.reason, second)
    merged = []
    for r in report.results:
        again = by_p.get(round(r.p_in_kPa, 9)) if not r.ok else None
        if again is None:
            merged.append(r)
        elif again.ok:
            again.extras["rim_fallback"] = facts
            merged.append(again)
        else:
            r.reason += f"; with the rim at {rim:g} mm: {again.reason}"
            merged.append(r)
    report.results = merged
    for key in ("mesh_s", "freefem_s", "assembly_s", "factor_s"):
        if key in second.timings and key in report.timings:
            report.timings[key] += second.timings[key]
    if second.peak_memory_MB is not None:
        report.peak_memory_MB = max(report.peak_memory_MB or 0.0, second.peak_memory_MB)
    report.timings["total_s"] = time.perf_counter() - t0
    return report


def run_pull(
    design: Design,
    substrate: Substrate,
    load: float,
    fidelity: Fidelity,
    wd: Path,
    info: MeshInfo,
    *,
    contact: ContactOptions,
    pull: PullPath,
    keep: str | os.PathLike[str] | None,
    templates: str | os.PathLike[str] | None,
    timeout: float | None,
    t0: float,
    options: NewtonOptions = PULL_NEWTON,
) -> SolveReport:
    """Actuate the design on the mesh in ``wd`` to ``load`` with its base in contact, then pull
    (``report.record.pull``).  An actuation a folding rim stops (:data:`FOLD_CODES`) is run
    again, pull and all, on the coarser rim of ``fidelity.rim_fallback``.

    ``options``: by default :data:`PULL_NEWTON`, the bonded solve's symmetric storage.  The contact's own terms are
    symmetric (a slipping point's friction is frozen, cupflow_yeoh), but with the base free the
    follower pressure's stiffness is not, at the chamber's rim: the lower triangle leaves that
    part out, which slows Newton without moving its answer.  ``NewtonOptions(symmetric=False)``
    makes the tangent exact yet costs more in factorisations than it saves in iterations
    (docs/performance.md, "Pull-off")."""

    def once(fid: Fidelity, folder: Path, keep_in: str | os.PathLike[str] | None, mesh: MeshInfo) -> SolveReport:
        return _run_mesh(
            design,
            substrate,
            [load],
            fid,
            folder,
            mesh,
            keep_in,
            templates,
            timeout,
            t0,
            options,
            contact=contact,
            pull=pull,
        )

    report = once(fidelity, wd, keep, info)
    first = report.results[0]
    if first.ok or fidelity.rim_fallback is None or first.extras.get("reason_code") not in FOLD_CODES:
        return report
    second = once(*_coarser_rim(design, substrate, fidelity, wd, keep))
    second.results[0].extras["rim_fallback"] = {
        "rim_size_mm": float(fidelity.rim_fallback),
        "first_reason": first.reason,
    }
    second.timings["mesh_s"] += report.timings.get("mesh_s", 0.0)
    second.timings["freefem_s"] += report.timings.get("freefem_s", 0.0)
    return second
