"""The house: no import cycles, no private names across modules, one way to resolve a fidelity."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from cupflow import fidelities, load_study
from cupflow.model.fidelity import FIDELITIES, SETTINGS, Fidelity, resolve_fidelity
from cupflow.model.solvers import SOLVER_TABLE, SOLVERS
from cupflow.study.plan import make_plan
from cupflow.study.stages import refinement_fidelity, screening_fidelity

PACKAGE = Path(__file__).parents[2] / "cupflow"
PAPER = Path(__file__).parents[2] / "workflows" / "paper.toml"


def _modules() -> dict[str, Path]:
    out = {}
    for p in PACKAGE.rglob("*.py"):
        parts = p.relative_to(PACKAGE.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def _imports() -> tuple[dict[str, set[str]], list[str]]:
    """Every module's cupflow imports (local ones too), and the private names taken across modules."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    private = []
    for m, p in mods.items():
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cupflow"):
                for a in node.names:
                    target = f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in mods else node.module
                    if target != m:
                        graph[m].add(target)
                    dunder = a.name.startswith("__") and a.name.endswith("__")
                    if a.name.startswith("_") and not dunder:
                        private.append(f"{m} imports {node.module}.{a.name}")
            elif isinstance(node, ast.Import):
                graph[m].update(a.name for a in node.names if a.name in mods and a.name != m)
    return graph, private


def test_the_package_has_no_import_cycle():
    graph, _ = _imports()
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                cycles.append(" -> ".join([*path[path.index(n) :], n]))
            elif n in graph and n not in state:
                visit(n, [*path, n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert cycles == []


def test_no_module_imports_another_modules_private_names():
    assert _imports()[1] == []


def test_every_fidelity_has_settings_and_a_runner():
    assert set(SETTINGS) == set(fidelities.REGISTRY) == set(FIDELITIES)
    for name in FIDELITIES:
        assert callable(fidelities.runner(name).run)
        s = SETTINGS[name]
        assert {s.production_solver, s.production_iso_solver, s.sized_solver} <= set(SOLVERS)


def test_the_solver_table_is_the_only_one():
    assert SOLVERS == tuple(SOLVER_TABLE)
    for name, how in SOLVER_TABLE.items():
        assert how.same_numbers_as in (None, *SOLVERS) and how.same_numbers_as != name
    assert SOLVER_TABLE["mumps-single-ooc"].single_factors and not SOLVER_TABLE["mumps-keep"].single_factors


@pytest.mark.parametrize("name", FIDELITIES)
def test_a_mesh_size_alone_is_a_uniform_sized_mesh_with_the_sized_solver(name):
    fid = resolve_fidelity(name, mesh_size=1.0)
    assert (fid.mesh_size, fid.h_channel, fid.edge_size, fid.edge_mesh) == (1.0, 1.0, None, "iso")
    assert fid.solver == SETTINGS[name].sized_solver and fid.rim_fallback is None


@pytest.mark.parametrize("name", FIDELITIES)
def test_solve_sweep_and_two_stage_resolve_the_same_options_alike(tmp_path, name):
    """``cupflow solve --mesh-size 1`` and ``cupflow sweep --mesh-size 1`` once disagreed on the
    solver (MUMPS_seq against the production solver), and a hyperelastic sweep with a mesh size
    asked for an edge size it had no option for."""
    study = load_study(PAPER)
    plan = make_plan(study, tmp_path / "r.h5", fidelity=name, mesh_size=1.0, limit=1)
    assert plan.fidelity == resolve_fidelity(name, mesh_size=1.0)
    assert make_plan(study, tmp_path / "r.h5", fidelity=name, limit=1).fidelity == Fidelity(name=name)
    assert screening_fidelity(name, 1.0) == resolve_fidelity(name, mesh_size=1.0)


def test_the_refinement_stage_resolves_its_sizes_as_every_command():
    assert refinement_fidelity() == resolve_fidelity("hyperelastic")
    assert refinement_fidelity([2.0, 1.0, 0.5]) == resolve_fidelity(
        "hyperelastic", mesh_size=2.0, channel_size=1.0, edge_size=0.5
    )


def test_the_soft_substrate_gets_the_isotropic_production_mesh():
    soft = resolve_fidelity("hyperelastic", substrate="soft")
    iso = SETTINGS["hyperelastic"].production_iso
    assert soft.edge_mesh == "iso" and (soft.mesh_size, soft.channel_size, soft.edge_size) == (
        iso.mesh_size,
        iso.channel_size,
        iso.edge_size,
    )


def test_sweep_refuses_best_without_best_of_and_the_results_alias(tmp_path):
    from click.testing import CliRunner

    from cupflow.cli import main

    out = str(tmp_path / "r.h5")
    r = CliRunner().invoke(main, ["sweep", str(PAPER), "-o", out, "--best", "3", "--dry-run"])
    assert r.exit_code == 2 and "--best needs --best-of" in r.output
    r = CliRunner().invoke(main, ["sweep", str(PAPER), "--results", out, "--dry-run"])
    assert r.exit_code == 2 and "No such option '--results'" in r.output
