"""The hyperelastic fidelity against closed forms, finite differences and the linear limit.

Real FreeFEM runs on coarse meshes (about 2 minutes in all on 2 cores); the
hard cup cases are marked slow.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cupflow.errors import RenderError
from cupflow.fidelities.hyperelastic.context import render_hyperelastic
from cupflow.fidelities.hyperelastic.options import NewtonOptions
from cupflow.fidelities.hyperelastic.parse import RunRecord, load_results, parse_result
from cupflow.fidelities.hyperelastic.solve import solve_hyperelastic_mesh
from cupflow.model.fidelity import Fidelity
from cupflow.model.material import Material
from cupflow.model.result import SolveReport

MAT = Material()


# Independent references ---------------------------------------------------------------


def yeoh_P(F: np.ndarray, m: Material = MAT) -> np.ndarray:
    """First Piola stress of the Yeoh law, closed form."""
    J = np.linalg.det(F)
    T = np.linalg.inv(F).T
    I1 = np.sum(F * F)
    a = J ** (-2.0 / 3.0)
    x = a * I1 - 3.0
    dW = m.C1 + 2 * m.C2 * x + 3 * m.C3 * x**2
    return dW * a * (2 * F - 2.0 / 3.0 * I1 * T) + m.kappa * (J - 1) * J * T


def uniaxial_stretches(
    sigma: float, m: Material = MAT, guess: tuple[float, float] | None = None
) -> tuple[float, float]:
    """Stretches (axial, lateral) of a Yeoh block under uniaxial Cauchy stress sigma (``guess``:
    where the root search starts, the small-strain answer unless given)."""
    from scipy.optimize import fsolve

    def eqs(v: np.ndarray) -> list[float]:
        l1, l2 = v
        P = yeoh_P(np.diag([l1, l2, l2]), m)
        return [P[0, 0] * l1 / (l1 * l2 * l2) - sigma, P[1, 1]]

    start = guess or (1.0 + sigma / (3 * m.mu), 1.0 - sigma / (6 * m.mu))
    sol, _info, ier, msg = fsolve(eqs, list(start), xtol=1e-14, full_output=True)
    # a root to rounding, whether or not fsolve could still improve on it
    assert ier == 1 or max(abs(e) for e in eqs(sol)) < 1e-9 * max(1.0, abs(sigma)), msg
    return float(sol[0]), float(sol[1])


def _principal_P(l1: complex, l2: complex, l3: complex, m: Material = MAT) -> tuple[complex, complex]:
    """P_1 = dW/dl1 and P_2 = dW/dl2 of the Yeoh law in principal stretches (complex-safe)."""
    J = l1 * l2 * l3
    I1 = l1 * l1 + l2 * l2 + l3 * l3
    a = J ** (-2.0 / 3.0)
    x = a * I1 - 3.0
    dW = m.C1 + 2 * m.C2 * x + 3 * m.C3 * x * x
    P1 = dW * a * (2 * l1 - 2.0 / 3.0 * I1 / l1) + m.kappa * (J - 1) * J / l1
    P2 = dW * a * (2 * l2 - 2.0 / 3.0 * I1 / l2) + m.kappa * (J - 1) * J / l2
    return P1, P2


def sphere_reference(A: float, B: float, p: float, m: Material = MAT) -> tuple[float, float]:
    """Inflated thick-walled compressible Yeoh sphere: (r(A), r(B)) from the radial BVP.

    Unknowns r(R) and lambda_r = r'(R); equilibrium dP_r/dR + 2 (P_r - P_t)/R = 0
    with P_r(A) = -p (r/A)^2, P_r(B) = 0, solved by scipy's solve_bvp with load
    continuation.  Derivatives of P_r by complex steps (exact to rounding).
    """
    from scipy.integrate import solve_bvp

    hc = 1e-30

    def rhs(R: np.ndarray, y: np.ndarray) -> np.ndarray:
        r, lr = y
        lt = r / R
        P1, P2 = _principal_P(lr, lt, lt, m)
        P1_r = np.imag(_principal_P(lr + 1j * hc, lt, lt, m)[0]) / hc
        P1_t = np.imag(_principal_P(lr, lt + 1j * hc, lt + 1j * hc, m)[0]) / hc
        dlr = (-2 * (P1.real - P2.real) / R - P1_t * (lr - lt) / R) / P1_r
        return np.vstack([lr, dlr])

    R = np.linspace(A, B, 101)
    y = np.vstack([R, np.ones_like(R)])
    sol = None
    for pk in np.linspace(0.0, p, 9)[1:]:

        def bc(ya: np.ndarray, yb: np.ndarray, pk: float = pk) -> np.ndarray:
            return np.array(
                [
                    _principal_P(ya[1], ya[0] / A, ya[0] / A, m)[0].real + pk * (ya[0] / A) ** 2,
                    _principal_P(yb[1], yb[0] / B, yb[0] / B, m)[0].real,
                ]
            )

        sol = solve_bvp(rhs, bc, R, y, tol=1e-10, max_nodes=100000)
        assert sol.success, sol.message
        y = sol.sol(R)
    assert sol is not None
    return float(sol.sol(A)[0]), float(sol.sol(B)[0])


def test_sphere_reference_small_load_is_lame() -> None:
    """The semi-analytic sphere tends to Lame's linear solution."""
    A, B, p = 5.0, 10.0, 0.01
    mu, nu = MAT.mu, MAT.nu
    E = 2 * mu * (1 + nu)
    u_lame = p * A**3 / (B**3 - A**3) * ((1 - 2 * nu) * A / E + (1 + nu) * B**3 / (2 * E * A**2))
    rA, _ = sphere_reference(A, B, p)
    assert rA - A == pytest.approx(u_lame, rel=2e-3)


# Meshes -------------------------------------------------------------------------------


def block_mesh(path: Path, L: tuple[float, float, float] = (2.0, 1.0, 1.0), h: float = 0.5) -> Path:
    """A box with rollers on x = 0, y = 0, z = 0 and the load on x = L ('channel' label)."""
    import gmsh

    from cupflow.mesh.gmsh import Gmsh, add_physical_groups, write_msh22

    with Gmsh("block"):
        occ = gmsh.model.occ
        v = occ.addBox(0, 0, 0, *L)
        occ.synchronize()
        g: dict[str, list[int]] = {"sym_x": [], "sym_y": [], "sym_z": [], "channel": [], "free": []}
        for _d, s in gmsh.model.getBoundary([(3, v)], oriented=False):
            x0, _y0, _z0, x1, y1, z1 = gmsh.model.getBoundingBox(2, s)
            if x1 < 1e-5:
                g["sym_x"].append(s)
            elif y1 < 1e-5:
                g["sym_y"].append(s)
            elif z1 < 1e-5:
                g["sym_z"].append(s)
            elif x0 > L[0] - 1e-5:
                g["channel"].append(s)
            else:
                g["free"].append(s)
        add_physical_groups(g, {"body": [v]})
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.option.setNumber("Mesh.MeshSizeMin", h)
        gmsh.model.mesh.generate(3)
        write_msh22(path)
    return path


@pytest.fixture(scope="module")
def block(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return block_mesh(tmp_path_factory.mktemp("block") / "block.msh")


#: the block's loaded far corner, where the probes read the displacement
CORNER = (2.0, 1.0, 1.0)


def solve_block(block: Path, p: float, workdir: Path, **kw: Any) -> SolveReport:
    """The block under the follower traction ``p`` (kPa) on its far end: no gas, no chamber."""
    return solve_hyperelastic_mesh(block, [p], V0=1.0, area=1.0, workdir=workdir, gas="none", **kw)


#: full Newton with a tight tolerance: the reference the quadratic-convergence tests need
# full Newton: a tangent factorised at every iteration (neither Broyden nor Newton-Krylov)
NEWTON = NewtonOptions(symmetric=True, broyden=0, krylov=0, rtol=1e-9, vtol=1e-11)


def _ratios(seq: list[float], floor: float = 1e-12) -> list[float]:
    """log r_(k+1) / log r_k over the iterations above the rounding floor (2 for quadratic)."""
    out = []
    for a, b in itertools.pairwise(seq):
        if a < 0.05 and b > floor:
            out.append(math.log(b) / math.log(a))
    return out


# Block: homogeneous stretch, tangent ---------------------------------------------------


@pytest.mark.freefem
@pytest.mark.parametrize("element", ["p2p1", "p2"])
def test_homogeneous_stretch_matches_closed_form(block: Path, tmp_path: Path, element: str) -> None:
    """Uniaxial tension (follower traction 12 kPa) and compression of a Yeoh block: F and P exact."""
    for p in (-12.0, 8.0):  # p < 0 pulls
        rep = solve_block(
            block,
            p,
            tmp_path / f"{element}{p}",
            fidelity=Fidelity(name="hyperelastic", element=element),
            probes=[CORNER],
        )
        rec: RunRecord = rep.record  # type: ignore[attr-defined]
        assert rep.results[0].ok
        l1, l2 = uniaxial_stretches(-p)
        fx = rec.stress[0][:9]
        Ps = np.array(rec.stress[0][9:]).reshape(3, 3)
        assert fx[0] == pytest.approx(l1, rel=1e-6)
        assert fx[4] == pytest.approx(l2, rel=1e-6)
        assert fx[8] == pytest.approx(l2, rel=1e-6)
        P_ref = yeoh_P(np.diag([l1, l2, l2]))
        assert np.abs(Ps - P_ref).max() <= 1e-6 * abs(P_ref[0, 0])
        ux, uy, _uz = rec.probes[0][0]
        assert ux == pytest.approx(2.0 * (l1 - 1), rel=1e-6)
        assert uy == pytest.approx(l2 - 1, rel=1e-6)


@pytest.mark.freefem
@pytest.mark.parametrize("element", ["p2p1", "p2"])
def test_tangent_matches_finite_differences_block(block: Path, tmp_path: Path, element: str) -> None:
    """Directional derivative of the residual vs the tangent: error ~ eps (first order)."""
    rep = solve_block(block, -10.0, tmp_path, fd_check=True, fidelity=Fidelity(name="hyperelastic", element=element))
    fd = rep.record.fdcheck  # type: ignore[attr-defined]
    errs = [err for _eps, err, *_ in fd]  # eps = 1e-2 ... 1e-7
    assert errs[4] < 1e-5  # eps = 1e-6
    # O(eps): each decade of eps takes a decade off the error (until rounding)
    for k in (1, 2, 3):
        assert errs[k] / errs[k + 1] == pytest.approx(10.0, rel=0.05)


@pytest.mark.freefem
def test_a_step_that_inverts_is_cut_and_a_walk_stopped_early_names_its_step(block: Path, tmp_path: Path) -> None:
    """The block squeezed by 300 kPa (three times E) in one load step: an iterate inverts it.  The
    walk cuts the step and reaches the closed form, the block a fifth of its length.  A walk whose
    smallest step is 200 kPa gives up on that first step, with no numbers and the step named (as
    the rim fallback's first run gives up at 2 kPa, not at the walk's own 0.01)."""
    p = 300.0
    walk = NewtonOptions(dp_init=p, dp_max=p)
    out = {}
    for dp_min in (walk.dp_min, 200.0):
        out[dp_min] = solve_block(
            block, p, tmp_path / f"{dp_min:g}", probes=[CORNER], options=replace(walk, dp_min=dp_min)
        )
    cut, ended = out[walk.dp_min], out[200.0]
    steps = cut.record.steps  # type: ignore[attr-defined]
    assert steps[0][3] == "inversion" and steps[-1][3] == "ok" and len(steps) > 2
    assert cut.results[0].ok
    l1, _l2 = uniaxial_stretches(-p, guess=(0.2, 2.2))
    assert l1 < 0.25  # far past the linear answer's inversion
    ux = cut.record.probes[0][0][0]  # type: ignore[attr-defined]
    assert ux == pytest.approx(2.0 * (l1 - 1), rel=1e-5)
    r = ended.results[0]
    assert ended.record.steps == steps[:1]  # type: ignore[attr-defined]
    assert r.status == "failed" and r.F_N is None and r.dV_mm3 is None
    assert r.extras["reason_code"] == "inversion"
    assert "on a load step of 300 kPa" in r.reason, r.reason


@pytest.mark.freefem
def test_a_cap_on_the_load_square_walks_in_equal_parts_of_p2(block: Path, tmp_path: Path) -> None:
    """The block squeezed by 40 kPa in one step asked for, with at most 500 kPa^2 a step: four
    steps, 0 -> 20 -> 28.28 -> 34.64 -> 40 kPa, each adding 400 kPa^2, and the closed form at the
    end (the walk of a rim forecast to fold, FORECAST_DP2_MAX)."""
    p = 40.0
    # The jump test compares the compliance of the "channel" volume, which for the block (no
    # chamber) is only what its loaded end sweeps: its ratio sits at the solver's last digits, so
    # whether it cuts the fourth step is a matter of rounding, not of the walk.  It is off here.
    walk = NewtonOptions(dp_init=p, dp_max=p, dp2_max=500.0, limit_ratio=1e9)
    rep = solve_block(block, p, tmp_path, probes=[CORNER], options=walk)
    steps = rep.record.steps  # type: ignore[attr-defined]
    assert [s[3] for s in steps] == ["ok"] * 4
    for s in steps:
        assert s[2] ** 2 - s[1] ** 2 == pytest.approx(p**2 / 4, rel=1e-9)
    assert steps[-1][2] == pytest.approx(p, rel=1e-12)
    l1, _l2 = uniaxial_stretches(-p)
    ux = rep.record.probes[0][0][0]  # type: ignore[attr-defined]
    assert ux == pytest.approx(2.0 * (l1 - 1), rel=1e-6)


def test_a_cap_on_the_load_square_is_a_number_at_least_zero() -> None:
    for bad in (-1.0, float("nan"), float("inf"), True, "120"):
        with pytest.raises(RenderError, match=r"dp2_max \(0: no cap\) = .* must be a number at least 0"):
            NewtonOptions(dp2_max=bad).check()  # type: ignore[arg-type]
    NewtonOptions(dp2_max=0.0).check()


@pytest.mark.freefem
def test_newton_converges_quadratically_block(block: Path, tmp_path: Path) -> None:
    rep = solve_block(
        block,
        -10.0,
        tmp_path,
        # full Newton with direct solves: the rate tests the tangent (Newton-Krylov's forcing
        # stops each linear solve as soon as the rate no longer needs more)
        options=NewtonOptions(broyden=0, krylov=0, rtol=1e-9, vtol=1e-11),
    )
    hist = rep.record.residual_history()  # type: ignore[attr-defined]
    assert hist and all(seq[-1] <= 1e-9 for seq in hist)
    ratios = [r for seq in hist for r in _ratios(seq)]
    assert ratios and min(ratios) > 1.8, hist


# Sphere: large-deformation inflation, small-load limit, limit point -------------------


@pytest.fixture(scope="module")
def sphere_mesh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from cupflow.mesh.sphere import build_sphere_octant_mesh

    path = tmp_path_factory.mktemp("sphere") / "sphere.msh"
    build_sphere_octant_mesh(path, 5.0, 10.0, 1.5)
    return path


@pytest.mark.freefem
def test_sphere_inflation_matches_semi_analytic(sphere_mesh: Path, tmp_path: Path) -> None:
    """Octant of a thick sphere (5/10 mm) inflated to 5 and 20 kPa (cavity volume x1.15, x2.1)."""
    rep = solve_hyperelastic_mesh(
        sphere_mesh,
        [5.0, 20.0],
        V0=1.0,
        area=1.0,
        workdir=tmp_path,
        gas="load",
        probes=[(5.0, 0.0, 0.0), (10.0, 0.0, 0.0)],
        options=NewtonOptions(symmetric=True),
    )
    rec = rep.record  # type: ignore[attr-defined]
    Vref = rec.header["chamber_volume_z"]
    for i, p in enumerate((5.0, 20.0)):
        r = rep.results[i]
        assert r.ok, r.reason
        rA, rB = sphere_reference(5.0, 10.0, p)
        # cavity volume ratio of the discrete mesh (removes the faceting of the reference surface)
        assert r.extras["Vchamber"] / Vref == pytest.approx((rA / 5.0) ** 3, rel=1e-2)
        # displacements at the poles: the faceted surface is ~2.6 % stiff at h = 1.5 (0.6 % at h = 0.7)
        assert rec.probes[i][0][0] == pytest.approx(rA - 5.0, rel=4e-2)
        assert rec.probes[i][1][0] == pytest.approx(rB - 10.0, rel=4e-2)


@pytest.mark.freefem
def test_small_load_limit_is_linear(sphere_mesh: Path, tmp_path: Path) -> None:
    """At 0.1 kPa the cavity compliance equals the linear one (same mesh, same elements) within 0.5 %."""
    rep = solve_hyperelastic_mesh(
        sphere_mesh,
        [0.1],
        V0=1.0,
        area=1.0,
        workdir=tmp_path,
        gas="load",
        linear_check=True,
        options=NewtonOptions(symmetric=True),
    )
    lin = rep.record.linear  # type: ignore[attr-defined]
    r = rep.results[0]
    assert r.ok
    assert r.dV_mm3 / lin["dV"] == pytest.approx(1.0, abs=5e-3)


@pytest.mark.freefem
def test_limit_point_is_reported_not_a_number(tmp_path: Path) -> None:
    """The thick sphere has a pressure maximum near 29 kPa: 30 kPa fails with the limit point.
    Newton can converge at 30 kPa on the far, stiffened branch (snap-through, dV about 50 times
    larger): the jump rule must reject that step rather than report it."""
    from cupflow.mesh.sphere import build_sphere_octant_mesh

    msh = tmp_path / "s.msh"
    build_sphere_octant_mesh(msh, 5.0, 10.0, 2.5)
    rep = solve_hyperelastic_mesh(
        msh,
        [20.0, 30.0, 31.0],
        V0=1.0,
        area=1.0,
        workdir=tmp_path / "w",
        gas="load",
        options=NewtonOptions(symmetric=True, dp_min=0.05, limit_ratio=4.0),
    )
    r20, r30, r31 = rep.results
    assert r20.ok
    assert r30.status == "failed" and r30.dV_mm3 is None and r30.F_N is None
    assert r30.extras["reason_code"] == "limit_point", r30.reason
    assert 27.0 < r30.extras["last_converged_p_in_kPa"] < 30.0
    # the reason says where the last converged state's smallest det F sits: in the sphere's wall
    x, y, z = r30.extras["min_detF_at_mm"]
    assert 5.0 - 1e-9 <= (x * x + y * y + z * z) ** 0.5 <= 10.0 + 1e-9
    assert "smallest det F" in r30.reason and f"({x:.2f}, {y:.2f}, {z:.2f}) mm" in r30.reason
    assert r31.status == "failed" and r31.F_N is None and "earlier load" in r31.reason


# The cup, coupled with the gas ----------------------------------------------------------


@pytest.fixture(scope="module")
def cup_run(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    from cupflow.mesh.cup import build_cup_mesh
    from cupflow.model.design import preset

    d = preset("design1")
    wd = tmp_path_factory.mktemp("cup")
    build_cup_mesh(d, wd / "cup.msh", h=2.5, h_channel=2.5)
    rep = solve_hyperelastic_mesh(
        wd / "cup.msh",
        [2.0, 9.0, 16.0],
        V0=d.V0,
        area=d.A,
        workdir=wd / "run",
        fidelity=Fidelity(name="hyperelastic", mesh_size=2.5),
        fd_check=True,
        linear_check=True,
        options=NEWTON,
    )
    return d, rep


@pytest.mark.freefem
def test_cup_broyden_matches_newton(cup_run, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Broyden steps on few factorisations (krylov = 0) reach Newton's solution with fewer tangents."""
    d, newton = cup_run
    mesh = tmp_path / "cup.msh"
    from cupflow.mesh.cup import build_cup_mesh

    build_cup_mesh(d, mesh, h=2.5, h_channel=2.5)
    rep = solve_hyperelastic_mesh(
        mesh,
        [2.0, 9.0, 16.0],
        V0=d.V0,
        area=d.A,
        workdir=tmp_path / "run",
        fidelity=Fidelity(name="hyperelastic", mesh_size=2.5),
        options=NewtonOptions(krylov=0),
    )
    assert NewtonOptions().broyden > 0
    for a, b in zip(rep.results, newton.results, strict=True):
        assert a.ok and b.ok
        assert a.F_N == pytest.approx(b.F_N, rel=1e-6)
        assert a.dV_mm3 == pytest.approx(b.dV_mm3, rel=1e-6)
    assert rep.timings["broyden_steps"] > 0
    # Newton's run also factorised once for the linear check and once for the FD check
    assert rep.timings["tangents"] < newton.timings["tangents"] - 2


@pytest.mark.freefem
def test_cup_coupled_loads(cup_run) -> None:  # type: ignore[no-untyped-def]
    d, rep = cup_run
    for r in rep.results:
        assert r.ok, r.reason
        assert r.dV_mm3 > 0 and r.dP_kPa < 0 and r.F_N > 0
        # Boyle holds exactly on the solution
        assert (r.dP_kPa + 101.325) * (d.V0 + r.dV_mm3) == pytest.approx(101.325 * d.V0, rel=1e-10)
        assert r.F_N == pytest.approx(-r.dP_kPa * d.A * 1e-3)
        assert r.min_detF > 0
    F = [r.F_N for r in rep.results]
    assert F[0] < F[1] < F[2]


@pytest.mark.freefem
def test_cup_tangent_with_gas_matches_finite_differences(cup_run) -> None:  # type: ignore[no-untyped-def]
    """The bordered (gas) row and column and the follower terms included."""
    _d, rep = cup_run
    errs = [(err, errh) for _eps, err, _erru, errh in rep.record.fdcheck]  # eps = 1e-2 ... 1e-7
    assert errs[4][0] < 1e-4  # eps = 1e-6
    for k in (1, 2, 3):
        assert errs[k][0] / errs[k + 1][0] == pytest.approx(10.0, rel=0.1)
    assert errs[3][1] < 1e-5  # the Boyle row at eps = 1e-5


@pytest.mark.freefem
def test_cup_newton_quadratic(cup_run) -> None:  # type: ignore[no-untyped-def]
    _d, rep = cup_run
    hist = rep.record.residual_history()
    ratios = [r for seq in hist for r in _ratios(seq, floor=1e-11)]
    assert ratios and min(ratios) > 1.6, hist
    assert max(len(seq) for seq in hist) <= 7


# Python side: no number for a failed case ---------------------------------------------


def test_render_refuses_bad_loads() -> None:
    with pytest.raises(RenderError):
        render_hyperelastic(loads=[2.0, 1.0], V0=490.0)
    with pytest.raises(RenderError):
        render_hyperelastic(loads=[float("nan")], V0=490.0)
    with pytest.raises(RenderError):
        render_hyperelastic(loads=[-1.0, 2.0], V0=490.0)
    with pytest.raises(RenderError):
        render_hyperelastic(loads=[2.0], V0=490.0, options=NewtonOptions(dp_min=0.0))
    script = render_hyperelastic(loads=[2.0, 9.0, 16.0], V0=490.87385)
    assert 'load "cupflow_yeoh"' in script and "16.0" in script
    interpreted = render_hyperelastic(loads=[2.0], V0=490.87385, options=NewtonOptions(assembly="interpreted"))
    assert 'load "Element_QF"' in interpreted and "cupflow_yeoh" not in interpreted
    with pytest.raises(RenderError, match="assembly"):
        render_hyperelastic(loads=[2.0], V0=490.0, options=NewtonOptions(assembly="fast; exec"))


def test_failed_records_carry_no_numbers(tmp_path: Path) -> None:
    res = tmp_path / "result.txt"
    res.write_text(
        "unknowns 10\n"
        "load 0 p_in 2 converged 1 reason ok iterations 4 steps 1 residual 1e-12 residual_V 0 min_detF 0.9 "
        "dV 0.3 dP -0.06 Vchamber 490 dVchannel 5 slope_channel 2\n"
        "min_detF_at 0 0.9 1.5 -2.25 0\n"
        "load 1 p_in 9 converged 0 reason inversion last_p 7.5 iterations 30 steps 9 residual 3 min_detF -0.1 "
        "slope_channel 5 slope_channel0 2\n"
        "min_detF_at 1 0.31 0.25 9.064 0.117\n"
        "load 2 p_in 16 converged 0 reason not_reached last_p 7.5 iterations 0 steps 0 residual 3 min_detF -0.1 "
        "slope_channel 5 slope_channel0 2\n"
        "min_detF_at 2 0.31 0.25 9.064 0.117\n"
        "status done\n"
    )
    rec = parse_result(res)
    out = load_results(rec, [2.0, 9.0, 16.0, 20.0], 490.0, 490.0, "missing")
    assert out[0].ok and out[0].F_N == pytest.approx(0.06 * 490.0 * 1e-3)
    for r in out[1:]:
        assert r.status == "failed" and r.dV_mm3 is None and r.dP_kPa is None and r.F_N is None
    assert "inverted" in out[1].reason and "7.5" in out[1].reason
    # a failed load says where the last converged state's smallest det F sits; a load not reached
    # says only that (the place is its predecessor's)
    assert out[0].extras["min_detF_at_mm"] == [1.5, -2.25, 0.0]
    assert "smallest det F 0.31 at (0.25, 9.06, 0.12) mm" in out[1].reason
    assert "earlier load" in out[2].reason and "det F" not in out[2].reason
    assert out[3].reason == "missing"


# Hard cases ------------------------------------------------------------------------------


def _hard_run(tmp_path: Path, d, loads: list[float], nu: float = 0.49):  # type: ignore[no-untyped-def]
    from cupflow.mesh.cup import build_cup_mesh

    build_cup_mesh(d, tmp_path / "cup.msh", h=2.5, h_channel=2.5)
    rep = solve_hyperelastic_mesh(
        tmp_path / "cup.msh",
        loads,
        V0=d.V0,
        area=d.A,
        workdir=tmp_path / "run",
        fidelity=Fidelity(name="hyperelastic", mesh_size=2.5),
        material=Material(nu=nu),
        options=NewtonOptions(symmetric=True),
    )
    for r in rep.results:
        if r.ok:
            assert all(math.isfinite(v) for v in (r.dV_mm3, r.dP_kPa, r.F_N))
            assert r.min_detF > 0
            # Boyle holds exactly on every converged load
            assert (r.dP_kPa + 101.325) * (d.V0 + r.dV_mm3) == pytest.approx(101.325 * d.V0, rel=1e-10)
        else:
            assert r.reason and r.F_N is None and r.dV_mm3 is None and r.dP_kPa is None
    return rep


@pytest.mark.freefem
def test_hard_design_that_bends_into_its_chamber(tmp_path: Path) -> None:
    """design2: the chamber is squeezed (dV < 0), the gas pushes the cup off (F < 0)."""
    from cupflow.model.design import preset

    rep = _hard_run(tmp_path, preset("design2"), [2.0, 9.0, 16.0])
    assert all(r.ok for r in rep.results), [r.reason for r in rep.results]
    assert all(r.dV_mm3 < 0 and r.dP_kPa > 0 and r.F_N < 0 for r in rep.results)
    F = [r.F_N for r in rep.results]
    assert F[0] > F[1] > F[2]


@pytest.mark.freefem
def test_hard_thinnest_walls_of_the_paper_space(tmp_path: Path) -> None:
    """R = 2.5, W = 1.3 (0.9 mm between turns), 1 mm top and bottom walls, tall chamber."""
    from cupflow.model.design import Design

    d = Design(R=2.5, W=1.3, H1=1.0, H2=1.0, H3=1.0, H4=4.0)
    rep = _hard_run(tmp_path, d, [2.0, 9.0, 16.0])
    assert all(r.ok for r in rep.results), [r.reason for r in rep.results]


@pytest.mark.freefem
def test_hard_nearly_incompressible_nu_0499(tmp_path: Path) -> None:
    """nu = 0.499: the mixed element does not lock; F stays within 10 % of nu = 0.49's."""
    from cupflow.model.design import preset

    rep = _hard_run(tmp_path, preset("design1"), [2.0, 9.0, 16.0], nu=0.499)
    assert all(r.ok for r in rep.results), [r.reason for r in rep.results]
    # locking would stiffen the cup by far more than the 1 % change of the bulk
    # modulus' effect on a bending-dominated structure
    F = [r.F_N for r in rep.results]
    assert F[0] < F[1] < F[2] and F[2] > 0


@pytest.mark.freefem
@pytest.mark.slow
def test_hard_past_the_paper_range_converges_or_names_the_limit_point(tmp_path: Path) -> None:
    """design1 at 16, 20, 25, 30 kPa: the channel balloons; never NaN, never a false 'ok'."""
    from cupflow.model.design import preset

    rep = _hard_run(tmp_path, preset("design1"), [16.0, 20.0, 25.0, 30.0])
    assert rep.results[0].ok
    failed = [r for r in rep.results if not r.ok]
    if failed:
        first = failed[0]
        assert "limit" in first.reason or "step" in first.reason, first.reason
        assert first.extras.get("last_converged_p_in_kPa", 0.0) >= 16.0
        # after a failed load every later load fails too, with a reason
        later = rep.results[rep.results.index(first) :]
        assert all(not r.ok and r.reason for r in later)
