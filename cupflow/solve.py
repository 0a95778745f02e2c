"""Run FreeFEM on a meshed cup and couple the structure with the chamber's gas.

The linear fidelity needs one FreeFEM run per design, whatever the loads: the
script (``templates/linear.edp``) factorises the stiffness once and solves two
unit cases, unit pressure on the channel walls and unit pressure on the
chamber walls.  Their fluxes into the chamber give

    dV(p_in, dP) = p_in * a + dP * b        (a, b in mm^3 / kPa)

and, with Boyle's law ``(dP + P0) (V0 + dV) = P0 V0``, each load's ``dP`` is
the root of a quadratic (:func:`coupled_dP`): exact, no fixed-point iteration.

Entry points:

* :func:`solve` -- one design, raises :class:`~cupflow.errors.SolveError` when
  FreeFEM fails (message: the log's path and its last lines);
* :func:`solve_cases` -- the same, but a failed mesh or run becomes failed
  :class:`~cupflow.result.LoadResult` objects (for sweeps);
* :func:`solve_mesh` -- any gmsh mesh with the labels of :mod:`cupflow.labels`
  (the analytic sphere uses it).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from cupflow import plugin, render, tools
from cupflow.design import Design, Substrate
from cupflow.errors import DesignError, MeshError, SolveError
from cupflow.result import P0_KPA, Fidelity, LoadResult, SolveReport, attachment_force

#: Ecoflex 00-30 (MODEL.md section 4): Yeoh C1 (kPa) and Poisson's ratio.
C1_KPA = 17.0
NU = 0.49
#: Small-strain shear modulus mu = 2 C1 (kPa).
MU_KPA = 2.0 * C1_KPA

#: A unit case whose relative residual ||A x - b|| / ||b|| exceeds this is a failure.
RESIDUAL_TOL = 1e-8

#: Seconds a FreeFEM run may take when no timeout is given.
DEFAULT_TIMEOUT_S = 3600.0

#: Lines of the log quoted in a SolveError.
LOG_TAIL_LINES = 15

#: Defaults of the entry points (frozen, so one shared instance is safe).
DEFAULT_FIDELITY = Fidelity()
RIGID = Substrate()

SCRIPT_FILE = "script.edp"
LOG_FILE = "freefem.log"
CASES = ("channel", "chamber")


# The gas ---------------------------------------------------------------------------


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


# Running FreeFEM ---------------------------------------------------------------------


@dataclass
class Run:
    """One FreeFEM run: exit code, wall time, peak memory, its files."""

    returncode: int
    seconds: float
    peak_memory_MB: float | None
    log_path: Path
    timed_out: bool = False


#: Linux's prctl option that sends a signal to a child when its parent dies.
_PR_SET_PDEATHSIG = 1
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def _die_with_parent(parent: int) -> None:
    """In the child before ``exec``: SIGKILL when the parent dies (Linux), so FreeFEM never
    outlives a killed worker; it exits at once if the parent is already gone."""
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:
        os._exit(1)


def _kill(proc: subprocess.Popen[bytes]) -> tuple[int, int, Any]:
    """Kill the child's process group (its session) and reap it: ``os.wait4``'s answer."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    return os.wait4(proc.pid, 0)


def run_freefem(
    workdir: str | os.PathLike[str],
    script: str = SCRIPT_FILE,
    timeout: float | None = None,
    ff: tools.FreeFem | None = None,
) -> Run:
    """``FreeFem++ -nw -v 0 script`` in ``workdir`` (its cwd), output to ``freefem.log``.

    The child's own peak resident memory is its ``VmHWM`` (``/proc/<pid>/status``),
    read while it runs: ``ru_maxrss`` from ``os.wait4`` also counts the memory
    the child had before ``exec``, a copy of this (Python) process, which hid
    the peak of every solve smaller than its parent.  ``ru_maxrss`` is the
    fallback where ``/proc`` is missing.  On timeout the child's process group
    is killed; so it is when this call is interrupted (Ctrl-C, which the child,
    in its own session, does not see; or any other exception), and the child
    dies with this process if it is killed (Linux: ``PR_SET_PDEATHSIG``).
    """
    ff = ff or tools.freefem()
    wd = Path(workdir)
    log_path = wd / LOG_FILE
    limit = DEFAULT_TIMEOUT_S if timeout is None else float(timeout)
    t0 = time.perf_counter()
    with log_path.open("wb") as log:
        try:
            proc = subprocess.Popen(
                [ff.binary, "-nw", "-v", "0", render.fname(script, quote=False)],
                cwd=wd,
                env=ff.env(),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=functools.partial(_die_with_parent, os.getpid()),
            )
        except OSError as err:
            raise SolveError(f"could not start {ff.binary}: {err}") from err
        timed_out = False
        hwm_kb = 0
        name = Path(ff.binary).name[:15]  # the kernel's comm field: 15 characters
        try:
            while True:
                hwm_kb = max(hwm_kb, _vm_hwm_kb(proc.pid, name))
                pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
                if pid == proc.pid:
                    break
                if time.perf_counter() - t0 > limit:
                    timed_out = True
                    pid, status, usage = _kill(proc)
                    break
                # often at first: a short script (a tiny one ends within 0.1 s) must be seen running
                time.sleep(0.002 if time.perf_counter() - t0 < 1.0 else 0.02)
        except BaseException:
            with contextlib.suppress(ChildProcessError):  # already reaped
                _kill(proc)
            raise
    code = os.waitstatus_to_exitcode(status)
    proc.returncode = code  # reaped here: keep Popen from waiting again
    peak_kb = hwm_kb or usage.ru_maxrss
    return Run(
        returncode=code,
        seconds=time.perf_counter() - t0,
        peak_memory_MB=peak_kb / 1024.0 if peak_kb else None,
        log_path=log_path,
        timed_out=timed_out,
    )


def _vm_hwm_kb(pid: int, name: str) -> int:
    """A running process's peak resident memory (kB) once it runs ``name``; 0 when unknown
    (not yet exec'd, gone, or no ``/proc``)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return 0
    fields = dict(line.split(":", 1) for line in text.splitlines() if ":" in line)
    if fields.get("Name", "").strip() != name or "VmHWM" not in fields:
        return 0
    return int(fields["VmHWM"].split()[0])


def log_tail(path: str | os.PathLike[str], lines: int = LOG_TAIL_LINES) -> str:
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return "(no log)"
    return "\n".join(text.rstrip().splitlines()[-lines:])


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


# Checking and coupling -----------------------------------------------------------------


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


def _failed(loads: Iterable[float], V0: float, reason: str) -> list[LoadResult]:
    return [LoadResult(p_in_kPa=float(p), status="failed", V0_mm3=V0, reason=reason) for p in loads]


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


# Keeping files -------------------------------------------------------------------------


def _vtu_name(p: float) -> str:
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
        path = dest / _vtu_name(r.p_in_kPa)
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


# The solve ----------------------------------------------------------------------------


def linear_script(
    fidelity: Fidelity = DEFAULT_FIDELITY,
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
    context = render.linear_context(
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


def _check_loads(loads: Iterable[float]) -> list[float]:
    out = []
    for p in loads:
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not math.isfinite(p):
            raise SolveError(f"load {p!r} is not a finite number of kPa.")
        out.append(float(p))
    if not out:
        raise SolveError("give at least one load (kPa).")
    return out


class _Workdir:
    """A given folder, or a temporary one removed on exit (after a SolveError its log stays)."""

    def __init__(self, workdir: str | os.PathLike[str] | None) -> None:
        self.given = workdir
        self.path: Path | None = None

    def __enter__(self) -> Path:
        if self.given is None:
            self.path = Path(tempfile.mkdtemp(prefix="cupflow-"))
        else:
            self.path = Path(self.given)
            self.path.mkdir(parents=True, exist_ok=True)
        return self.path

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if self.given is not None or self.path is None:
            return
        if exc_type is not None and issubclass(exc_type, SolveError):
            # the error names the log: keep it and the script, drop the bulky rest
            for f in self.path.iterdir():
                if f.name not in (SCRIPT_FILE, LOG_FILE, render.RESULT_FILE):
                    f.unlink(missing_ok=True)
            return
        shutil.rmtree(self.path, ignore_errors=True)


def solve_mesh(
    msh_path: str | os.PathLike[str],
    loads: Iterable[float],
    V0: float,
    area: float,
    *,
    fidelity: Fidelity = DEFAULT_FIDELITY,
    workdir: str | os.PathLike[str] | None = None,
    keep: str | os.PathLike[str] | None = None,
    templates: str | os.PathLike[str] | None = None,
    timeout: float | None = None,
    mu: float = MU_KPA,
    nu: float = NU,
    slab_factor: float = 1.0,
) -> SolveReport:
    """Solve any ASCII MSH 2.2 mesh carrying the labels of :mod:`cupflow.labels`.

    ``V0`` is the reference chamber volume of Boyle's law, ``area`` the base
    area that turns ``dP`` into a force.  A mesh with a ``slab`` region (soft
    substrate) has that region's moduli scaled by ``slab_factor`` and reports
    ``lift_mm`` per load.  The mesh is copied into the work
    folder as ``mesh.msh``, so its own path never reaches the script.
    """
    if fidelity.name != "linear":
        raise SolveError(f"fidelity {fidelity.name!r} is not implemented by cupflow.solve yet; use 'linear'.")
    loads_l = _check_loads(loads)
    t0 = time.perf_counter()
    src = Path(msh_path)
    if not src.is_file():
        raise SolveError(f"mesh {str(src)!r} does not exist.")
    report = SolveReport(results=[])
    with _Workdir(workdir) as wd:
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
    """Solve one design at each load (kPa).  A FreeFEM failure raises SolveError.

    Meshes with :func:`cupflow.mesh.build_cup_mesh` at ``fidelity.mesh_size`` /
    ``fidelity.h_channel`` / ``fidelity.h_edge`` (with Netgen's optimiser when
    ``fidelity.netgen``), runs ``templates/linear.edp`` once and couples each
    load with the gas exactly.  ``substrate.kind == "soft"`` meshes the cup on
    its slab with :func:`cupflow.mesh.build_soft_mesh` instead (the slab's
    moduli scaled by ``substrate.stiffness_factor``; each result's extras
    carry ``lift_mm``, the slab surface's lift at the chamber's centre).
    ``fidelity.name == "hyperelastic"`` hands the
    same mesh to :func:`cupflow.hyperelastic.solve_hyperelastic_mesh`.  ``keep=DIR`` keeps the script, mesh, log and
    result file there, with a VTU of the coupled displacement per load.
    """
    from cupflow.mesh import build_soft_mesh

    soft = substrate.kind == "soft"
    slab_factor = substrate.stiffness_factor if soft else 1.0
    fidelity = fidelity.for_substrate(substrate.kind)
    loads_l = _check_loads(loads)
    t0 = time.perf_counter()
    report = SolveReport(results=[])
    with _Workdir(workdir) as wd:
        report.workdir = str(wd) if workdir is not None else ""
        path = wd / render.MESH_FILE
        h, hc, he = fidelity.mesh_size, fidelity.h_channel, fidelity.h_edge
        ng = fidelity.netgen
        if soft:
            if fidelity.edge_mesh != "iso":
                raise DesignError(f"edge_mesh {fidelity.edge_mesh!r} is for the rigid substrate only; use 'iso'.")
            info = build_soft_mesh(design, substrate, path, h=h, h_channel=hc, h_edge=he, netgen=ng)
        else:
            info = _cup_mesh(design, path, fidelity)
        if fidelity.name == "hyperelastic":
            report = _hyperelastic(design, loads_l, fidelity, wd, keep, templates, timeout, info, t0, slab_factor)
            if fidelity.rim_fallback is not None:
                report = _rim_fallback(design, fidelity, wd, keep, templates, timeout, report, t0)
            return report
        report.mesh.update(info.to_dict())
        report.mesh.pop("mesh_s", None)
        report.mesh["h_channel"] = fidelity.h_channel
        report.timings["mesh_s"] = info.seconds
        return _run_linear(
            wd,
            loads_l,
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
            slab_factor=slab_factor,
        )


def _cup_mesh(design: Design, path: Path, fidelity: Fidelity) -> Any:
    """The rigid-substrate cup meshed at ``fidelity``'s sizes, edge refinement and rim."""
    from cupflow.mesh import build_cup_mesh

    return build_cup_mesh(
        design,
        path,
        h=fidelity.mesh_size,
        h_channel=fidelity.h_channel,
        h_edge=fidelity.h_edge,
        netgen=fidelity.netgen,
        edge_mesh=fidelity.edge_mesh,
        rim_size=fidelity.rim_size,
    )


def _hyperelastic(
    design: Design,
    loads: list[float],
    fidelity: Fidelity,
    wd: Path,
    keep: str | os.PathLike[str] | None,
    templates: str | os.PathLike[str] | None,
    timeout: float | None,
    info: Any,
    t0: float,
    slab_factor: float = 1.0,
) -> SolveReport:
    """The hyperelastic fidelity on the same mesh (:mod:`cupflow.hyperelastic`); ``slab_factor``
    scales the soft slab's moduli."""
    from cupflow.hyperelastic import solve_hyperelastic_mesh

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
            slab_factor=slab_factor,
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

#: The folder of the rim fallback's mesh and run, inside the design's work folder (and ``keep``).
FALLBACK_DIR = "rim_fallback"


def _rim_fallback(
    design: Design,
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
    rim = fidelity.rim_fallback
    assert rim is not None
    fid = replace(fidelity, rim_size=rim, rim_fallback=None)
    sub = wd / FALLBACK_DIR
    sub.mkdir(exist_ok=True)
    keep_sub = Path(keep) / FALLBACK_DIR if keep is not None else None
    try:
        info = _cup_mesh(design, sub / render.MESH_FILE, fid)
        second = _hyperelastic(design, retry, fid, sub, keep_sub, templates, timeout, info, time.perf_counter())
    except (MeshError, SolveError) as err:
        for r in report.results:
            if not r.ok:
                r.reason += f"; the retry with the rim at {rim:g} mm failed too: {err}"
        report.timings["total_s"] = time.perf_counter() - t0
        return report
    by_p = {round(r.p_in_kPa, 9): r for r in second.results}
    facts = {
        "rim_size_mm": rim,
        "first_reason": first.reason,
        "unknowns": second.mesh.get("unknowns"),
        "tetrahedra": second.mesh.get("tetrahedra"),
        "mesh_s": second.timings.get("mesh_s"),
        "freefem_s": second.timings.get("freefem_s"),
    }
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


def solve_cases(
    design: Design,
    loads: Iterable[float],
    fidelity: Fidelity = DEFAULT_FIDELITY,
    substrate: Substrate = RIGID,
    workdir: str | os.PathLike[str] | None = None,
    keep: str | os.PathLike[str] | None = None,
    templates: str | os.PathLike[str] | None = None,
    timeout: float | None = None,
) -> SolveReport:
    """Like :func:`solve`, but a failed mesh or FreeFEM run gives failed LoadResults.

    Only a broken installation (:class:`~cupflow.errors.InstallError`) still
    raises: it would fail every case alike.
    """
    loads_l = _check_loads(loads)
    t0 = time.perf_counter()
    try:
        return solve(design, loads_l, fidelity, substrate, workdir, keep, templates, timeout)
    except (MeshError, SolveError) as err:
        kind = "mesh" if isinstance(err, MeshError) else "solve"
        report = SolveReport(results=_failed(loads_l, design.V0, f"{kind}: {err}"))
        report.timings["total_s"] = time.perf_counter() - t0
        report.workdir = str(workdir) if workdir is not None else ""
        return report
