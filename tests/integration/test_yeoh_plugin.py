"""cupflow's compiled hyperelastic assembly (plugins/cupflow_yeoh.cpp) against the interpreted one.

The two assemblies are independent codes for the same discrete equations: the
template's FreeFEM varfs over quadrature-point fields (``assembly =
"interpreted"``) and the plugin's element loops in C++ (the default).  Both
run the same Newton loop on the same mesh, so every number must agree to
rounding: F, dV and dP of each load, the Newton history (tangents, Broyden
steps), the linearised solve and the finite-difference check of the tangent.
The physics of the compiled path (closed-form stretch, the sphere, the slab)
is tested in test_hyperelastic.py and test_soft.py, which use the default.
"""

from __future__ import annotations

import dataclasses
from dataclasses import replace
from pathlib import Path

import pytest

from cupflow.fidelities.hyperelastic.options import NewtonOptions
from cupflow.fidelities.hyperelastic.solve import solve_hyperelastic_mesh
from cupflow.freefem import plugin, tools
from cupflow.freefem.runner import run_freefem
from cupflow.mesh.slab import build_soft_mesh
from cupflow.model.design import Substrate, preset
from cupflow.model.fidelity import Fidelity
from cupflow.model.solvers import SOLVER_TABLE

LOADS = [2.0, 9.0, 16.0]


@pytest.fixture
def cup(cup25: Path) -> Path:
    return cup25


def _pair(mesh: Path, tmp: Path, loads: list[float] = LOADS, **kw):  # type: ignore[no-untyped-def]
    """The same solve with both assemblies, with double-precision factors and Broyden steps (the
    interpreted assembly has no Newton-Krylov): the Newton histories are compared step by step,
    which single-precision factors' rounding can shift by an iteration near the tolerance."""
    d = preset("design1")
    newton = kw.pop("newton", {})
    kw["fidelity"] = replace(kw.pop("fidelity", Fidelity(name="hyperelastic")), solver="mumps-keep")
    return [
        solve_hyperelastic_mesh(
            mesh,
            loads,
            V0=d.V0,
            area=d.A,
            workdir=tmp / asm,
            options=NewtonOptions(assembly=asm, krylov=0, **newton),
            **kw,
        )
        for asm in ("interpreted", "compiled")
    ]


def _same(a, b, rel: float = 1e-10) -> None:  # type: ignore[no-untyped-def]
    for ra, rb in zip(a.results, b.results, strict=True):
        assert ra.ok and rb.ok, (ra.reason, rb.reason)
        for name in ("F_N", "dV_mm3", "dP_kPa"):
            assert getattr(rb, name) == pytest.approx(getattr(ra, name), rel=rel, abs=1e-14), name
        assert rb.iterations == ra.iterations and rb.load_steps == ra.load_steps
        # the chamber's volume by the z-form and by the full form (the plugin's yeohVolume 1 and 2)
        for name in ("Vchamber", "Vchamber_full"):
            assert rb.extras[name] == pytest.approx(ra.extras[name], rel=1e-12), name
        # where the smallest det F sits: the plugin's point against FreeFEM's quadrature space's
        assert rb.extras["min_detF_at_mm"] == pytest.approx(ra.extras["min_detF_at_mm"], abs=1e-9)
    assert b.timings["tangents"] == a.timings["tangents"]
    assert b.timings["broyden_steps"] == a.timings["broyden_steps"]


def test_compiled_matches_interpreted_cup(cup: Path, tmp_path: Path) -> None:
    """The cup with the gas (symmetric storage): same loads, Newton history, linear limit, FD check."""
    fid = Fidelity(name="hyperelastic", mesh_size=2.5)
    interp, comp = _pair(cup, tmp_path, fidelity=fid, linear_check=True, fd_check=True)
    _same(interp, comp)
    li, lc = interp.record.linear, comp.record.linear
    for key in ("dV", "dP", "dVchannel"):
        assert lc[key] == pytest.approx(li[key], rel=1e-10)
    # the finite-difference check of the compiled tangent: first-order error, as the interpreted
    # one's (the smallest steps are rounding, not truncation: left out)
    errs = [e[1] for e in comp.record.fdcheck][:4]
    assert errs == pytest.approx([e[1] for e in interp.record.fdcheck][:4], rel=1e-3)
    assert errs[2] < 0.02 * errs[0]
    # compiled assembly keeps no quadrature-point fields: less memory
    assert comp.peak_memory_MB < interp.peak_memory_MB


@pytest.mark.slow  # not a production element (docs/performance.md): the default suite's time goes to those
def test_compiled_matches_interpreted_p2(cup: Path, tmp_path: Path) -> None:
    """The pure-displacement P2 element (no pressure unknowns, kappa in the tangent)."""
    interp, comp = _pair(cup, tmp_path, [2.0, 9.0], fidelity=Fidelity(name="hyperelastic", mesh_size=2.5, element="p2"))
    _same(interp, comp)


@pytest.mark.slow  # no command solves without the gas: the default suite's time goes to those that do
def test_compiled_matches_interpreted_unsymmetric(cup: Path, tmp_path: Path) -> None:
    """Full (unsymmetric) storage: no gas, the channel's follower load alone."""
    interp, comp = _pair(cup, tmp_path, [2.0, 9.0], gas="none")
    _same(interp, comp)


@pytest.mark.slow  # by default the soft slab's compiled solves run in test_contact.py and test_soft.py
def test_compiled_matches_interpreted_soft_slab(tmp_path: Path) -> None:
    """A soft substrate: the moduli scaled element by element, the chamber floor on the slab."""
    mesh = tmp_path / "soft.msh"
    build_soft_mesh(preset("design1"), Substrate(kind="soft"), mesh, h=3.0)
    interp, comp = _pair(mesh, tmp_path, [2.0, 9.0], slab_factor=0.5)
    _same(interp, comp)
    for ra, rb in zip(interp.results, comp.results, strict=True):
        assert rb.extras["lift_mm"] == pytest.approx(ra.extras["lift_mm"], rel=1e-9)


# UMFPACK64 is no production solver: its case runs with the slow tests
@pytest.mark.parametrize("solver", ["mumps", pytest.param("umfpack64", marks=pytest.mark.slow), "mumps-ooc"])
def test_compiled_matrix_suits_every_solver(cup: Path, tmp_path: Path, solver: str) -> None:
    """The plugin's matrix (lower triangle, sorted; full for UMFPACK64) goes to each solver as
    FreeFEM's own would."""
    d = preset("design1")
    fid = Fidelity(name="hyperelastic", mesh_size=2.5)
    ref = solve_hyperelastic_mesh(cup, [2.0, 9.0], V0=d.V0, area=d.A, workdir=tmp_path / "ref", fidelity=fid)
    other = solve_hyperelastic_mesh(
        cup, [2.0, 9.0], V0=d.V0, area=d.A, workdir=tmp_path / solver, fidelity=replace(fid, solver=solver)
    )
    for a, b in zip(ref.results, other.results, strict=True):
        assert a.ok and b.ok
        assert b.F_N == pytest.approx(a.F_N, rel=1e-8)


# the production solver's single precision in the default suite, the double one's with the slow tests
@pytest.mark.parametrize("solver", [pytest.param("mumps-keep", marks=pytest.mark.slow), "mumps-single"])
def test_tangent_kept_by_the_plugin_matches_freefem_s_matrix(cup: Path, tmp_path: Path, solver: str) -> None:
    """The tangent kept and factorised in the plugin (the default) against the same tangent handed
    to FreeFEM's matrix and cupflow_mumps's set(): the same factorisation, so the same numbers and
    Newton history; one copy of the matrix instead of three, so less memory."""
    d = preset("design1")
    fid = Fidelity(name="hyperelastic", mesh_size=2.5, solver=solver)
    runs = [
        solve_hyperelastic_mesh(
            cup,
            LOADS,
            V0=d.V0,
            area=d.A,
            workdir=tmp_path / storage,
            fidelity=fid,
            options=NewtonOptions(tangent_storage=storage, krylov=0),
            fd_check=True,
        )
        for storage in ("freefem", "plugin")
    ]
    ff, own = runs
    _same(ff, own, rel=1e-12 if solver == "mumps-keep" else 1e-8)
    assert "yeohSolver" in (tmp_path / "plugin" / "hyperelastic.edp").read_text()
    assert "set(K" in (tmp_path / "freefem" / "hyperelastic.edp").read_text()
    # the product K x of the finite-difference check: the plugin's yeohMul against FreeFEM's K*x
    errs = [e[1] for e in own.record.fdcheck][:4]
    assert errs == pytest.approx([e[1] for e in ff.record.fdcheck][:4], rel=1e-6)
    assert own.timings["solver_fallbacks"] == 0
    assert own.peak_memory_MB < ff.peak_memory_MB


def test_single_precision_stall_falls_back_to_double(
    cup: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One refinement step cannot reach 1e-8 |b|: every solve stalls, the plugin factorises the
    same tangent in double and the answers are the double solver's, not NaN.  Broyden steps
    (krylov = 0): Newton-Krylov's fallback is tested in test_newton_krylov.py."""

    d = preset("design1")
    fid = Fidelity(name="hyperelastic", mesh_size=2.5)
    bro = NewtonOptions(krylov=0)
    ref = solve_hyperelastic_mesh(
        cup, [2.0, 9.0], V0=d.V0, area=d.A, workdir=tmp_path / "ref", fidelity=fid, options=bro
    )
    monkeypatch.setitem(
        SOLVER_TABLE,
        "mumps-single",
        dataclasses.replace(SOLVER_TABLE["mumps-single"], lparams=(-1, 1, 0, 1, -3, 1, -4, 1)),
    )
    stalled = solve_hyperelastic_mesh(
        cup,
        [2.0, 9.0],
        V0=d.V0,
        area=d.A,
        workdir=tmp_path / "single",
        fidelity=replace(fid, solver="mumps-single"),
        options=bro,
    )
    assert stalled.timings["solver_fallbacks"] == stalled.timings["tangents"] > 0
    assert "factorising in double" in Path(stalled.log_path).read_text()
    _same(ref, stalled, rel=1e-12)


def test_plugin_refuses_data_that_does_not_match_the_mesh(tmp_path: Path) -> None:
    """Wrong sizes, and P2 dofs that are not the element's nodes, stop the script (exit 1)."""
    plugin.ensure()
    ff = tools.freefem()
    body = """
mesh3 Th = cube(2, 2, 2);
fespace Vs(Th, P2);
int[int] el(Th.nt*10);
for (int k = 0; k < Th.nt; k++) for (int i = 0; i < 10; i++) el[10*k + i] = Vs(k, i);
Vs xs = x, ys = y, zs = z;
real[int] xyz(3*Vs.ndof);
xyz(0:Vs.ndof - 1) = xs[]; xyz(Vs.ndof:2*Vs.ndof - 1) = ys[]; xyz(2*Vs.ndof:3*Vs.ndof - 1) = zs[];
real[int] wmap(3*Vs.ndof);
for (int i = 0; i < 3*Vs.ndof; i++) wmap[i] = i;
int[int] pel(0);
real[int] sc(Th.nt);
sc = 1.;
real[int] mat = [1., 0., 0., 10., 3*Vs.ndof];
BREAK
yeohSetup(Th, el, xyz, wmap, pel, sc, mat);
cout << "setup ok" << endl;
"""
    cases = {
        "": (0, "setup ok"),
        "sc.resize(3);": (1, "scale must hold one value per tetrahedron"),
        "xyz[0] += 0.01;": (1, "neither a vertex nor an edge midpoint"),
        "mat[4] = 5;": (1, "out of range"),
    }
    for i, (brk, (code, text)) in enumerate(cases.items()):
        folder = tmp_path / f"case{i}"
        folder.mkdir()
        (folder / "t.edp").write_text('load "msh3"\nload "cupflow_yeoh"\n' + body.replace("BREAK", brk))
        run = run_freefem(folder, "t.edp", timeout=60, ff=ff)
        assert run.returncode == code, brk
        assert text in run.log_path.read_text(), brk
