"""Shared test fixtures: tiny inline data, the spec of twelve designs the sweep tests rank, the
coarse cup mesh the solver tests share, and the ``freefem`` marker (a test that runs FreeFEM is
skipped, with the reason, where it is missing)."""

from __future__ import annotations

import dataclasses
import importlib
import os
from pathlib import Path

import pytest

from cupflow import Design, Fidelity, LoadResult, Substrate
from cupflow.errors import InstallError
from cupflow.store.schema import case_record

# Synthetic results: F = p (0.01 R + 0.02 H2 - 0.01 H1 + 0.005 W), soft = 0.8 rigid (R = 2.5 only).
HEIGHTS = [(1.0, 4.0, 1.0, 1.0), (4.0, 1.0, 1.0, 1.0), (2.5, 2.0, 1.0, 1.5), (2.0, 2.0, 2.0, 1.0)]


def _F(d, p):
    return p * (0.01 * d.R + 0.02 * d.H2 - 0.01 * d.H1 + 0.005 * d.W)


def synthetic_records():
    designs = [
        Design(R=R, W=W, H1=h[0], H2=h[1], H3=h[2], H4=h[3])
        for R in (1.0, 2.0, 2.5)
        for W in (1.0, 1.3)
        for h in HEIGHTS
    ]
    designs[0] = dataclasses.replace(designs[0], name="design3")  # a label of its own
    fid = Fidelity(name="linear", mesh_size=2.0)
    recs = []
    for sub, factor in ((Substrate(), 1.0), (Substrate(kind="soft"), 0.8)):
        for d in designs:
            if sub.kind == "soft" and d.R != 2.5:
                continue
            for p in (2.0, 9.0, 16.0):
                F = factor * _F(d, p)
                dP = -F / (d.A * 1e-3)
                res = LoadResult(p, "ok", dV_mm3=1.0, dP_kPa=dP, F_N=F, V0_mm3=d.V0)
                recs.append(case_record(d, sub, fid, p, res))
    # one failed case, which must not count
    recs.append(
        case_record(Design(R=1.5, W=1.0, H1=1, H2=4, H3=1, H4=1), Substrate(), fid, 16.0, None, reason="timed out")
    )
    return recs


# Two fidelities: linear and hyperelastic F per design, for the agreement statistics.
LINEAR = Fidelity(name="linear", mesh_size=2.0)
HYPERELASTIC = Fidelity(name="hyperelastic")


def numbered_design(i):
    """Design number i (distinct parameters for i = 0..29)."""
    return Design(R=1.0, W=1.0, H1=1.0 + 0.1 * i, H2=2.0, H3=1.0, H4=1.0)


def two_fidelity_records(linear, hyperelastic, load=16.0, *, failed=()):
    """Records of designs ``numbered_design(i)`` with F = linear[i] / hyperelastic[i] at ``load``.

    ``linear`` and ``hyperelastic`` map a design number to F (N); ``failed`` lists
    (fidelity name, design number) pairs stored as failed cases at ``load``.
    """
    recs = []
    for fid, table in ((LINEAR, linear), (HYPERELASTIC, hyperelastic)):
        for i, F in table.items():
            d = numbered_design(i)
            res = LoadResult(load, "ok", dV_mm3=1.0, dP_kPa=-F / (d.A * 1e-3), F_N=F, V0_mm3=d.V0)
            recs.append(case_record(d, Substrate(), fid, load, res))
    for name, i in failed:
        fid = LINEAR if name == "linear" else HYPERELASTIC
        recs.append(case_record(numbered_design(i), Substrate(), fid, load, None, reason="timed out"))
    return recs


RANKED_SPEC = """
[study]
name = "ranked"
loads_kPa = [2.0, 16.0]

[parameters]
R = [1.0, 1.25]
W = 1.0
H1 = [1.0, 1.5, 2.0, 2.5, 3.0, 3.5]
H2 = 2.0
H3 = 1.0
H4 = 1.0
"""  # 12 designs x 2 loads; the sweep tests' fake solvers give each design a force of its own


@pytest.fixture
def ranked_spec(tmp_path: Path) -> Path:
    """RANKED_SPEC in a file (a path with a space in it)."""
    p = tmp_path / "ranked spec.toml"
    p.write_text(RANKED_SPEC)
    return p


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch, request: pytest.FixtureRequest):
    """``fake(name)``: the fake solver ``name`` of the requesting test module, which the spawned
    workers of a sweep import by the module's name to unpickle it."""
    here = Path(request.path).parent

    def use(name: str):
        path = [str(here), str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH", "")]
        monkeypatch.setenv("PYTHONPATH", os.pathsep.join(path))
        monkeypatch.syspath_prepend(str(here))
        return getattr(importlib.import_module(request.module.__name__), name)

    return use


@pytest.fixture(scope="session")
def cup25(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """design1 at a uniform 2.5 mm (gmsh): the hyperelastic solver tests' coarse cup."""
    from cupflow.mesh.cup import build_cup_mesh
    from cupflow.model.design import preset

    path = tmp_path_factory.mktemp("cup25") / "cup.msh"
    build_cup_mesh(preset("design1"), path, h=2.5, h_channel=2.5)
    return path


def _freefem_missing() -> str:
    """Why FreeFEM cannot run here ("" when it can)."""
    from cupflow.freefem import tools

    try:
        tools.freefem()
    except InstallError as err:
        return str(err)
    return ""


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "freefem: runs the real FreeFEM (skipped where it is not installed)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    marked = [item for item in items if item.get_closest_marker("freefem")]
    why = _freefem_missing() if marked else ""
    for item in marked if why else ():
        item.add_marker(pytest.mark.skip(reason=f"FreeFEM is not installed: {why}"))
