"""cupflow's own MUMPS plugin (plugins/cupflow_mumps.cpp), built with ff-c++ and run by the real FreeFEM.

Its answers are checked against FreeFEM's MUMPS_seq on the same systems (an
independent build of the same factorisation), its failures against matrices
that are singular by construction.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from cupflow.errors import RenderError
from cupflow.fidelities.hyperelastic.solve import solve_hyperelastic_mesh
from cupflow.fidelities.linear import solve_mesh
from cupflow.freefem import plugin, tools
from cupflow.freefem.render import ints
from cupflow.freefem.runner import run_freefem
from cupflow.mesh.cup import build_cup_mesh
from cupflow.mesh.sphere import build_sphere_octant_mesh
from cupflow.model.design import preset
from cupflow.model.fidelity import SCREENING, Fidelity
from cupflow.model.solvers import SOLVER_TABLE


@pytest.fixture(scope="module")
def ff() -> tools.FreeFem:
    plugin.ensure()
    return tools.freefem()


def _run(ff: tools.FreeFem, folder: Path, body: str) -> tuple[int, str]:
    """Run a FreeFEM script that loads the plugin, as cupflow runs its own: (exit code, log)."""
    (folder / "t.edp").write_text(f'load "msh3"\nload "{plugin.NAME}"\n' + body)
    run = run_freefem(folder, "t.edp", timeout=120, ff=ff)
    return run.returncode, run.log_path.read_text()


def _laplace(grid: int = 6) -> str:
    """A P1 Laplacian on a grid^3 cube with Dirichlet walls: SPD, its solution positive inside."""
    return f"""
mesh3 Th = cube({grid}, {grid}, {grid});
fespace Vh(Th, P1);
varf va(u, v) = int3d(Th)(dx(u)*dx(v) + dy(u)*dy(v) + dz(u)*dz(v)) + int3d(Th)(v) + on(1, 2, 3, 4, 5, 6, u = 0);
real[int] b = va(0, Vh);
"""


def _reference(grid: int = 6, tgv: str = "") -> str:
    """The same system solved by FreeFEM's MUMPS_seq: x0, the reference (``tgv``, e.g.
    ", tgv = -2", passed to the matrix's varf call)."""
    return (
        'load "MUMPS_seq"\n'
        + _laplace(grid)
        + f"""
matrix A0 = va(Vh, Vh, sym = 1{tgv});
set(A0, solver = "MUMPSSEQ", sym = 1);
real[int] x0 = A0^-1 * b;
"""
    )


_LAPLACE = _laplace()
_REFERENCE = _reference()


def _against_mumps_seq(
    ff: tools.FreeFem, folder: Path, lparams: str, grid: int = 6, tgv: str = ""
) -> tuple[str, float]:
    """Solve the grid^3 Laplacian with cupflow_mumps and ``lparams``, and with MUMPS_seq: (the
    log, the max-norm difference relative to MUMPS_seq's solution)."""
    body = (
        _reference(grid, tgv)
        + f"""
matrix A = va(Vh, Vh, sym = 1{tgv});
int[int] lp = [{lparams}];
set(A, solver = "CUPFLOWMUMPS", sym = 1, lparams = lp);
real[int] x = A^-1 * b;
x -= x0;
cout << "cupflow-diff " << x.linfty / x0.linfty << endl;
"""
    )
    code, out = _run(ff, folder, body)
    assert code == 0, out
    (diff,) = [float(line.split()[1]) for line in out.splitlines() if line.startswith("cupflow-diff")]
    return out, diff


def test_plugin_builds_once_into_its_folder(ff: tools.FreeFem) -> None:
    folder = plugin.ensure()
    so = folder / f"{plugin.NAME}.so"
    assert so.is_file() and plugin.built() == folder
    stamp = so.stat().st_mtime_ns
    assert plugin.ensure() == folder and so.stat().st_mtime_ns == stamp  # no rebuild
    assert str(folder) in ff.env()["FF_LOADPATH"]
    assert all(ff.env()[v] == "1" for v in tools.THREAD_VARS)


def test_plugin_solves_as_mumps_seq_and_reuses_the_analysis(ff: tools.FreeFem, tmp_path: Path) -> None:
    body = (
        _REFERENCE
        + """
int[int] lp = [0, 1, -2, 2, 22, 1];
for (int k = 1; k <= 2; k++) {
    matrix A = va(Vh, Vh, sym = 1);
    A = (1. * k) * A;
    set(A, solver = "CUPFLOWMUMPS", sym = 1, lparams = lp);
    real[int] x = A^-1 * b;
    x = (1. * k) * x - x0;
    cout << "cupflow-diff " << k << " " << x.linfty / x0.linfty << endl;
}
"""
    )
    code, out = _run(ff, tmp_path, body)
    assert code == 0, out
    diffs = [float(line.split()[2]) for line in out.splitlines() if line.startswith("cupflow-diff")]
    assert len(diffs) == 2 and max(diffs) < 1e-12
    # the second matrix has the first's pattern: its analysis is reused, the first's was not
    assert out.count("analysis reused") == 1
    assert not list(tmp_path.glob("cupflow_ooc_*"))  # the out-of-core files are gone at the end


def test_single_precision_factors_refine_to_the_double_answer(ff: tools.FreeFem, tmp_path: Path) -> None:
    """SMUMPS factors with refinement in double reach MUMPS_seq's solution (index -3 of
    lparams), and the refinement reports its steps."""
    out, diff = _against_mumps_seq(ff, tmp_path, "-3, 1, -2, 2")
    assert diff < 1e-10
    assert "refinement 0" in out and "(single)" in out


def test_plugin_poisons_the_solution_of_a_singular_matrix(ff: tools.FreeFem, tmp_path: Path) -> None:
    """A zero matrix: MUMPS's factorisation fails, the solution is NaN (never b or zero)."""
    body = """
mesh3 Th = cube(3, 3, 3);
fespace Vh(Th, P1);
varf va(u, v) = int3d(Th)(dx(u)*dx(v) + dy(u)*dy(v) + dz(u)*dz(v));
matrix A = va(Vh, Vh);
A = 0. * A;
int[int] lp = [22, 1];
set(A, solver = "CUPFLOWMUMPS", lparams = lp);
real[int] b(Vh.ndof);
b = 1.;
real[int] x = A^-1 * b;
if (x[0] != x[0]) exit(3);  // NaN: the failure reached the script
cout << "cupflow-solved " << x.linfty << endl;
"""
    code, out = _run(ff, tmp_path, body)
    assert code == 3, out
    assert "cupflow-solved" not in out
    assert "cupflow_mumps: factorisation failed" in out


@pytest.mark.parametrize(
    ("bad", "why"),
    [
        ("[1, 2, 3]", "cupflow_mumps:"),
        ("[61, 1]", "cupflow_mumps:"),
        ("[-5, 0]", "cupflow_mumps: the low-rank tolerance's exponent must be 1..16"),
    ],
)
def test_plugin_refuses_bad_parameters(ff: tools.FreeFem, tmp_path: Path, bad: str, why: str) -> None:
    body = _LAPLACE + f'matrix A = va(Vh, Vh);\nint[int] lp = {bad};\nset(A, solver = "CUPFLOWMUMPS", lparams = lp);\n'
    code, out = _run(ff, tmp_path, body)
    assert code != 0
    assert "cupflow_mumps:" in out
    assert why in out


@pytest.mark.parametrize("exponent", [6, 3])
def test_low_rank_factors_refine_or_fall_back_to_the_exact_answer(
    ff: tools.FreeFem, tmp_path: Path, exponent: int
) -> None:
    """Block low-rank single-precision factors (ICNTL(35) = 2, the tolerance 10^-k as the pair
    [-5, k]) keep fewer entries than the full ones.  At 1e-6 refinement in double reaches
    MUMPS_seq's answer; at 1e-3 one solve's error, about the tolerance times the condition
    number, leaves a residual as large as b, the refinement stalls, and the fallback factorises in
    double without compression, so the answer is still exact.  A 3-D Laplacian on a 30^3 grid:
    fronts wide enough to compress, whose grouping builds graphs with SCOTCH (the
    SCOTCHFGRAPHBUILD of cupflow_mumps.hpp).  Its Dirichlet rows are exact (tgv = -2): with the
    1e30 penalty in them, even the 1e-6 factors' solve left a residual as large as b."""
    out, diff = _against_mumps_seq(
        ff, tmp_path, f"-1, 1, 22, 1, -3, 1, 35, 2, -5, {exponent}, -2, 2", grid=30, tgv=", tgv = -2"
    )
    factorised = [li for li in out.splitlines() if "cupflow_mumps: factorised" in li]
    full = int(factorised[0].split("factor entries ")[1].split()[0])
    kept = int(factorised[0].split(", ")[-1].split()[0])
    assert "after the low-rank compression" in factorised[0] and 0 < kept < full
    assert diff < 1e-10
    fell_back = "factorising in double" in out
    assert fell_back == (exponent == 3)
    if fell_back:
        assert len(factorised) == 2 and "low-rank" not in factorised[1]


def test_ints_filter_refuses_what_is_not_an_integer() -> None:
    assert ints([22, 1, -1]) == "22, 1, -1"
    for bad in ("22", [True], [1.5], [2**40], 7):
        with pytest.raises(RenderError):
            ints(bad)


def test_linear_mumps_ooc_gives_the_mumps_answer(tmp_path: Path) -> None:
    mesh = build_sphere_octant_mesh(tmp_path / "octant.msh", 5.0, 10.0, 1.0).path
    out = {}
    for solver in ("mumps", "mumps-ooc", "mumps-single", "mumps-single-ooc", "mumps-blr-ooc"):
        rep = solve_mesh(
            mesh, [1.0], V0=1e6, area=1.0, fidelity=Fidelity(name="linear", solver=solver), workdir=tmp_path / solver
        )
        (r,) = rep.results
        assert r.ok, r.reason
        out[solver] = r.extras["b_mm3_per_kPa"]
        assert not list((tmp_path / solver).glob("cupflow_ooc_*"))
    assert out["mumps-ooc"] == pytest.approx(out["mumps"], rel=1e-10)
    assert out["mumps-single"] == pytest.approx(out["mumps"], rel=1e-8)
    assert out["mumps-single-ooc"] == pytest.approx(out["mumps"], rel=1e-8)
    assert out["mumps-blr-ooc"] == pytest.approx(out["mumps"], rel=1e-8)


def test_linear_single_precision_stall_falls_back_to_double(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """One refinement step cannot reach 1e-8 |b|: cupflow_mumps factorises the matrix again in
    double and the answer is MUMPS_seq's, not NaN."""

    mesh = build_sphere_octant_mesh(tmp_path / "octant.msh", 5.0, 10.0, 1.0).path
    ref = solve_mesh(
        mesh, [1.0], V0=1e6, area=1.0, fidelity=Fidelity(name="linear", solver="mumps"), workdir=tmp_path / "ref"
    )
    monkeypatch.setitem(
        SOLVER_TABLE,
        "mumps-single",
        dataclasses.replace(SOLVER_TABLE["mumps-single"], lparams=(-1, 1, 0, 1, -3, 1, -4, 1)),
    )
    rep = solve_mesh(
        mesh, [1.0], V0=1e6, area=1.0, fidelity=Fidelity(name="linear", solver="mumps-single"), workdir=tmp_path / "s"
    )
    (r,), (r0,) = rep.results, ref.results
    assert r.ok, r.reason
    assert r.extras["b_mm3_per_kPa"] == pytest.approx(r0.extras["b_mm3_per_kPa"], rel=1e-10)
    assert "factorising in double" in (tmp_path / "s" / "freefem.log").read_text()


def test_hyperelastic_plugin_solvers_give_the_mumps_answer(tmp_path: Path) -> None:
    d = preset("design1")
    mesh = tmp_path / "cup.msh"
    build_cup_mesh(d, mesh, h=2.5, h_channel=2.5)
    reps = {
        s: solve_hyperelastic_mesh(
            mesh,
            [2.0, 16.0],
            V0=d.V0,
            area=d.A,
            workdir=tmp_path / s,
            fidelity=Fidelity(name="hyperelastic", mesh_size=2.5, solver=s),
        )
        for s in ("mumps", "mumps-keep", "mumps-ooc", "mumps-single", "mumps-single-ooc", "mumps-blr-ooc")
    }
    for s in ("mumps-keep", "mumps-ooc", "mumps-single", "mumps-single-ooc", "mumps-blr-ooc"):
        for a, b in zip(reps[s].results, reps["mumps"].results, strict=True):
            assert a.ok and b.ok, (a.reason, b.reason)
            assert a.F_N == pytest.approx(b.F_N, rel=1e-8)
        # the out-of-core factors' files go when the plugin's MUMPS instances end
        assert not list((tmp_path / s).glob("cupflow_ooc_*")), s
    # cupflow_mumps's solvers keep the tangent in the plugin: Newton-Krylov on few factorisations
    # (FreeFEM's MUMPS_seq: Broyden); out of core the same factors, so the same history
    assert reps["mumps"].timings["precon_solves"] == 0
    for core, ooc in (("mumps-keep", "mumps-ooc"), ("mumps-single", "mumps-single-ooc")):
        for key in ("tangents", "factorisations", "precon_solves"):
            assert reps[ooc].timings[key] == reps[core].timings[key] > 0, (ooc, key)
        assert reps[core].timings["factorisations"] < reps[core].timings["tangents"]


def test_solver_defaults_and_the_ids_they_share() -> None:
    from cupflow.model.design import Substrate
    from cupflow.model.ids import case_id

    # the production sizes (left out): single-precision factors out of core, both fidelities,
    # compressed as the hyperelastic anisotropic mesh's preconditioner
    assert Fidelity(name="linear").solver == Fidelity(name="hyperelastic", edge_mesh="iso").solver == "mumps-single-ooc"
    assert Fidelity(name="hyperelastic").solver == "mumps-blr-ooc"
    # a mesh the caller sized: in core
    assert Fidelity(name="hyperelastic", mesh_size=2.0).solver == "mumps-single"
    assert Fidelity(name="linear", mesh_size=2.0).solver == "mumps"
    # the screening: single-precision factors refined in double, its cases MUMPS_seq's
    assert SCREENING.solver == "mumps-single"
    d, sub = preset("design1"), Substrate()
    assert case_id(d, sub, 16.0, SCREENING) == case_id(d, sub, 16.0, dataclasses.replace(SCREENING, solver="mumps"))
    plugin_solvers = ("mumps-keep", "mumps-ooc", "mumps-single", "mumps-single-ooc", "mumps-blr-ooc")
    ids = {s: case_id(d, sub, 16.0, Fidelity(name="linear", solver=s)) for s in ("mumps", *plugin_solvers, "umfpack64")}
    # the same answers (the same factorisation, or refined to 1e-12 |b|): files resume across them
    assert {ids[s] for s in plugin_solvers} == {ids["mumps"]}
    assert ids["umfpack64"] != ids["mumps"]


def test_the_production_solver_gives_the_same_bits_run_after_run(tmp_path: Path) -> None:
    """SCOTCH 7 orders MUMPS's matrix and groups the block low-rank factors' variables, and with
    a thread a core its threads' order of arrival changed the factors from run to run (design3
    at 2 mm: four runs of one script, four answers, the first GMRES residual already apart).
    With one thread (tools.THREAD_VARS) two runs are the same to the bit."""
    d = preset("design3")
    mesh = tmp_path / "cup.msh"
    build_cup_mesh(d, mesh, h=2.0, h_channel=2.0)
    fid = Fidelity(name="hyperelastic", mesh_size=2.0, solver="mumps-blr-ooc")
    a, b = (
        solve_hyperelastic_mesh(mesh, [2.0, 16.0], V0=d.V0, area=d.A, workdir=tmp_path / w, fidelity=fid)
        for w in ("a", "b")
    )
    for ra, rb in zip(a.results, b.results, strict=True):
        assert ra.ok and rb.ok, (ra.reason, rb.reason)
        assert (ra.dP_kPa, ra.dV_mm3, ra.residual) == (rb.dP_kPa, rb.dV_mm3, rb.residual)
    assert a.timings["precon_solves"] == b.timings["precon_solves"]
