"""Newton-Krylov (``NewtonOptions.krylov``): the true tangent at every iteration, each Newton
step solved by GMRES preconditioned by an older factorisation.

The reference is full Newton (``krylov = 0, broyden = 0``: a tangent factorised at every
iteration, each step a direct solve), an independent path through the same equations: both
converge to the same tolerance, so F, dV and dP must agree to the tolerance's effect (about
1e-8), while Newton-Krylov factorises far less often.  The analytic checks (the sphere, the
stretch) run through the default, which is Newton-Krylov where the tangent is kept in the
plugin (test_hyperelastic.py).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from cupflow.errors import RenderError
from cupflow.fidelities.hyperelastic.context import hyperelastic_context
from cupflow.fidelities.hyperelastic.options import DEFAULT_KRYLOV, NewtonOptions
from cupflow.fidelities.hyperelastic.solve import solve_hyperelastic_mesh
from cupflow.model.design import preset
from cupflow.model.fidelity import Fidelity

LOADS = [2.0, 9.0, 16.0]


@pytest.fixture(scope="module")
def solved(cup25: Path, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """``solved(solver, **newton)``: design1's coarse cup at LOADS, each (solver, options) solved
    once in this module (several tests compare the same full-Newton and default runs); the
    report's ``workdir`` keeps the run's files."""
    root = tmp_path_factory.mktemp("newton_krylov")
    d = preset("design1")
    done: dict[tuple[str, NewtonOptions], object] = {}

    def run(solver: str = "mumps-single", **newton):  # type: ignore[no-untyped-def]
        opts = NewtonOptions(**newton)
        if (solver, opts) not in done:
            fid = Fidelity(name="hyperelastic", mesh_size=2.5, solver=solver)
            done[(solver, opts)] = solve_hyperelastic_mesh(
                cup25, LOADS, V0=d.V0, area=d.A, workdir=root / f"run{len(done)}", fidelity=fid, options=opts
            )
        return done[(solver, opts)]

    return run


def _log(report) -> str:  # type: ignore[no-untyped-def]
    """The run's result file (its newton and krylov lines)."""
    return (Path(report.workdir) / "result.txt").read_text()


def _agree(ref, other, rel: float) -> None:  # type: ignore[no-untyped-def]
    for a, b in zip(ref.results, other.results, strict=True):
        assert a.ok and b.ok, (a.reason, b.reason)
        for name in ("F_N", "dV_mm3", "dP_kPa"):
            assert getattr(b, name) == pytest.approx(getattr(a, name), rel=rel), name


# the production solver's single precision in the default suite, the double one's with the slow tests
@pytest.mark.parametrize("solver", [pytest.param("mumps-keep", marks=pytest.mark.slow), "mumps-single"])
def test_newton_krylov_matches_full_newton(solved, solver: str) -> None:  # type: ignore[no-untyped-def]
    """The same answers as a new factorisation at every iteration, from far fewer factorisations;
    Newton's convergence kept: no load takes more iterations than full Newton's plus one."""
    full = solved(solver, krylov=0, broyden=0)
    kry = solved(solver, krylov=DEFAULT_KRYLOV)
    _agree(full, kry, rel=1e-7)
    assert kry.timings["factorisations"] < full.timings["tangents"] / 2
    # the tangent is assembled at every iteration; GMRES took at least one iteration on each
    assert kry.timings["tangents"] > kry.timings["factorisations"]
    assert kry.timings["precon_solves"] >= kry.timings["tangents"]
    for a, b in zip(full.results, kry.results, strict=True):
        assert b.iterations <= a.iterations + 1
    log = _log(kry)
    assert "krylov " in log and "broyden_revert" not in log


def test_gmres_limit_reached_factorises_the_current_tangent(solved) -> None:  # type: ignore[no-untyped-def]
    """GMRES allowed two iterations: on an old factorisation it falls short, the tangent at the
    iterate is factorised and the step solved again; the answers do not change."""
    ref = solved(krylov=DEFAULT_KRYLOV)
    short = solved(krylov=2, krylov_refactor=2)
    _agree(ref, short, rel=1e-7)
    assert short.timings["factorisations"] > ref.timings["factorisations"]


def test_single_factors_short_of_the_tolerance_fall_back_to_double(solved) -> None:  # type: ignore[no-untyped-def]
    """One GMRES iteration to 1e-9: single-precision factors of the very tangent cannot do it, so
    every step factorises that tangent in double (counted as fallbacks), and the answers are full
    Newton's, not failures."""
    full = solved(krylov=0, broyden=0)
    capped = solved(krylov=1, krylov_refactor=1, krylov_eta=1e-9, krylov_forcing="fixed")
    _agree(full, capped, rel=1e-8)
    assert capped.timings["solver_fallbacks"] == capped.timings["tangents"] > 0


def _etas(log: str) -> dict[tuple[int, int], float]:
    """GMRES's tolerance at each (load, Newton iteration) from the result file's krylov lines."""
    out = {}
    for line in log.splitlines():
        if line.startswith("krylov "):
            f = line.split()
            out[(int(f[1]), int(f[2]))] = float(f[5])
    return out


def test_eisenstat_walker_forcing(solved) -> None:  # type: ignore[no-untyped-def]
    """The default forcing (Eisenstat-Walker choice 2): loose GMRES far from the solution, tight
    near it, never tighter than reaching rtol needs.  The answers are the fixed tolerance's, from
    fewer preconditioner solves, and each iteration's tolerance follows the formula from the
    residuals the run printed."""
    opts = NewtonOptions()
    assert opts.krylov_forcing == "ew"
    fixed = solved(krylov_forcing="fixed")
    ew = solved()
    _agree(fixed, ew, rel=1e-7)
    assert ew.timings["precon_solves"] < fixed.timings["precon_solves"]
    for a, b in zip(fixed.results, ew.results, strict=True):
        assert b.iterations <= a.iterations + 1
    etas = _etas(_log(ew))
    res = {(li, it): r for li, _p, it, r, *_ in ew.record.newton}  # the record's parse of the newton lines
    assert etas and all(opts.krylov_eta_min <= e <= opts.krylov_eta_max for e in etas.values())
    for (li, it), eta in etas.items():
        r = res[(li, it)]
        if it == 0:
            want = opts.krylov_eta_max
        else:
            want = 0.9 * (r / res[(li, it - 1)]) ** 2
            guard = 0.9 * etas[(li, it - 1)] ** 2
            if guard > 0.1:
                want = max(want, guard)
        want = min(max(want, 0.5 * opts.rtol / r, opts.krylov_eta_min), opts.krylov_eta_max)
        assert eta == pytest.approx(want, rel=1e-5), (li, it)
    # each result carries its job's counts (the results file's extras)
    for r in ew.results:
        assert r.extras["precon_solves"] == ew.timings["precon_solves"] > 0
        assert r.extras["factorisations"] == ew.timings["factorisations"] >= 1
    # the fixed tolerance prints krylov_eta at every iteration
    assert set(_etas(_log(fixed)).values()) == {opts.krylov_eta}


def test_right_preconditioning_bounds_the_true_residual(solved) -> None:  # type: ignore[no-untyped-def]
    """The default side, right: GMRES on J P^-1, so each Newton step's true linear residual
    |b - J x| / |b|, which the run computes apart from GMRES with one product by the tangent,
    is within that step's tolerance.  Left preconditioning bounds |P^-1 r| instead; both reach
    the same answers."""
    assert NewtonOptions().krylov_side == "right"
    right = solved()
    left = solved(krylov_side="left")
    _agree(left, right, rel=1e-7)
    steps = [line.split() for line in _log(right).splitlines() if line.startswith("krylov ")]
    assert steps
    for f in steps:
        eta, true_rel = float(f[5]), float(f[6])
        assert true_rel <= eta * (1 + 1e-3), f


def test_broyden_path_stays_available(solved) -> None:  # type: ignore[no-untyped-def]
    """krylov = 0: Broyden steps on each factorisation, the same answers."""
    ref = solved()
    bro = solved(krylov=0)
    _agree(ref, bro, rel=1e-7)
    assert bro.timings["broyden_steps"] > 0
    assert "factorisations" not in _log(bro)


def test_krylov_default_only_where_the_tangent_is_kept() -> None:
    """The default (None) is Newton-Krylov with the plugin-kept tangent and Broyden elsewhere; an
    explicit Newton-Krylov request the path cannot serve, or a bad tolerance, is refused by name."""
    d = preset("design1")
    base = dict(mesh_file="m.msh", result_file="r.txt", loads=[2.0], V0=d.V0)
    kept = hyperelastic_context(**base, solver="mumps-single")
    assert kept["owned"] and kept["krylov"] == DEFAULT_KRYLOV and kept["single_factors"]
    # the double fallback only where the factors are single
    assert not hyperelastic_context(**base, solver="mumps-keep")["single_factors"]
    assert hyperelastic_context(**base, solver="mumps-single-ooc")["single_factors"]
    ff = hyperelastic_context(**base, solver="mumps")
    assert not ff["owned"] and ff["krylov"] == 0
    with pytest.raises(RenderError, match="krylov = 30 needs the tangent kept in the plugin"):
        hyperelastic_context(**base, solver="mumps", options=NewtonOptions(krylov=30))
    with pytest.raises(RenderError, match="krylov = 30 needs"):
        hyperelastic_context(**base, solver="mumps-single", options=NewtonOptions(krylov=30, tangent_storage="freefem"))
    for bad in (0.0, 1.0, -1e-3, float("nan"), True):
        with pytest.raises(RenderError, match="krylov_eta"):
            NewtonOptions(krylov_eta=bad).check()  # type: ignore[arg-type]
    for name in ("krylov_eta_max", "krylov_eta_min"):
        with pytest.raises(RenderError, match=name):
            NewtonOptions(**{name: 1.5}).check()
    with pytest.raises(RenderError, match="krylov_eta_min <= krylov_eta_max"):
        NewtonOptions(krylov_eta_min=1e-2, krylov_eta_max=1e-3).check()
    with pytest.raises(RenderError, match="krylov_forcing = 'eisenstat' is unknown; pick one of fixed, ew"):
        NewtonOptions(krylov_forcing="eisenstat").check()
    with pytest.raises(RenderError, match="krylov_side = 'both' is unknown; pick one of left, right"):
        NewtonOptions(krylov_side="both").check()
    for bad_k in (-1, 201, 2.5, True):
        with pytest.raises(RenderError, match="Newton option krylov = "):
            NewtonOptions(krylov=bad_k).check()  # type: ignore[arg-type]
    assert replace(NewtonOptions(), krylov=0).krylov == 0
