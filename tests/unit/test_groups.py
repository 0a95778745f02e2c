"""One substrate, fidelity and mesh at a time: the default group, the options that choose
another, the note naming what was left out, and the rigid-soft pairing of two meshes."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner
from conftest import numbered_design

from cupflow import Fidelity, LoadResult, Substrate
from cupflow.analysis import plots
from cupflow.analysis.groups import choose, groups, pull_scenario, row_mesh_label
from cupflow.analysis.rank import paired_substrates, rank, unranked
from cupflow.cli import main
from cupflow.errors import SpecError
from cupflow.model.fidelity import SCREENING, mesh_label
from cupflow.model.ids import PullSettings
from cupflow.store.results import read_results, write_records
from cupflow.store.schema import case_record

HYPER = Fidelity(name="hyperelastic")  # production: 2 / 1 / 0.065 mm (aniso), rim fallback
LINEAR_PROD = Fidelity(name="linear")  # production: 1.19 / 0.595 / 0.297 mm
UNIFORM = Fidelity(name="linear", mesh_size=2.0)
UNIFORM3 = Fidelity(name="hyperelastic", mesh_size=3.0)  # a pull's coarse mesh
GMSH_SCREEN = Fidelity(name="linear", mesh_size=4.0, channel_size=1.5, netgen=False, quadrature="exact")


def _records(fid, designs=range(6), substrate=None, scale=1.0, loads=(9.0, 16.0)):
    sub = substrate or Substrate()
    out = []
    for i in designs:
        d = numbered_design(i)
        for p in loads:
            F = scale * p * (0.01 * i - 0.02)  # design 5 best; 0 and 1 push themselves off
            res = LoadResult(p, "ok", dV_mm3=1.0, dP_kPa=-F / (d.A * 1e-3), F_N=F, V0_mm3=d.V0)
            out.append(case_record(d, sub, fid, p, res))
    return out


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    """Like a two-stage study: every design screened on two linear meshes, a few hyperelastic."""
    path = tmp_path_factory.mktemp("groups") / "mixed.h5"
    write_records(
        path,
        _records(GMSH_SCREEN)
        + _records(UNIFORM, scale=0.9)
        + _records(LINEAR_PROD, scale=0.95)
        + _records(HYPER, designs=(3, 4, 5), scale=1.1),
    )
    return path


def test_mesh_labels_are_those_of_the_model():
    assert row_mesh_label(4.0, 1.5, float("nan"), "iso", float("nan"), "p2p1") == "4 / 1.5 mm"
    assert row_mesh_label(2.0, float("nan"), float("nan"), "", float("nan"), "p2p1") == "uniform 2 mm"
    assert row_mesh_label(2.0, 1.0, 0.065, "aniso", float("nan"), "p2p1") == mesh_label(2.0, 1.0, 0.065, "aniso")
    assert row_mesh_label(2.0, 1.0, 0.065, "aniso", 0.25, "p2") == "2 / 1 / 0.065 mm (aniso), rim 0.25 mm, p2"
    # the screening's layered mesh says so; a file of schema 4 or older has no mesher: gmsh's
    assert row_mesh_label(4.0, 3.0, float("nan"), "iso", float("nan"), "p2p1", "layers") == "4 / 3 mm (layers)"
    assert SCREENING.mesh_label() == "4 / 3 mm (layers)"
    assert row_mesh_label(4.0, 3.0, float("nan"), "iso", float("nan"), "p2p1", "") == "4 / 3 mm"


def test_the_most_accurate_group_is_the_default(mixed):
    df = read_results(mixed)
    order = [(g.fidelity, g.mesh, g.production) for g in groups(df)]
    assert order == [
        ("hyperelastic", "2 / 1 / 0.065 mm (aniso)", True),
        ("linear", "1.19 / 0.595 / 0.297 mm", True),  # production first
        ("linear", "4 / 1.5 mm", False),  # then the finest: 1.5 mm channel walls
        ("linear", "uniform 2 mm", False),
    ]
    sel = choose(df)
    assert (sel.substrate, sel.fidelity, sel.mesh) == ("rigid", "hyperelastic", "2 / 1 / 0.065 mm (aniso)")
    assert len(sel.cases) == 6
    assert sel.note == (
        "also in the file: linear on 1.19 / 0.595 / 0.297 mm (12 cases); linear on 4 / 1.5 mm (12 cases); "
        "linear on uniform 2 mm (12 cases); choose with --fidelity/--mesh"
    )
    lin = choose(df, fidelity="linear")
    assert lin.mesh == "1.19 / 0.595 / 0.297 mm"
    assert sel.describe() == "rigid substrate, hyperelastic fidelity, mesh 2 / 1 / 0.065 mm (aniso)"


@pytest.mark.parametrize("text", ["4 / 1.5 mm", "4/1.5mm", "4:1.5", "4 1.5"])
def test_a_mesh_by_its_label_or_its_sizes(mixed, text):
    sel = choose(read_results(mixed), fidelity="linear", mesh=text)
    assert sel.mesh == "4 / 1.5 mm" and set(sel.cases["mesh_size"]) == {4.0}


def test_choice_errors_name_what_is_there(mixed):
    df = read_results(mixed)
    with pytest.raises(SpecError, match=r"no ok results on the mesh '3 mm'; the meshes there are: 1.19 / 0.595"):
        choose(df, fidelity="linear", mesh="3 mm")
    with pytest.raises(SpecError, match="no ok results on the soft substrate; the file holds rigid"):
        choose(df, substrate="soft")


def test_rank_lists_each_design_once_and_names_its_mesh(mixed):
    table = rank(read_results(mixed), fidelity="linear", top=None)
    assert len(table) == 6 and not table.duplicated(["R", "W", "H1", "H2", "H3", "H4"]).any()
    assert set(table["mesh"]) == {"1.19 / 0.595 / 0.297 mm"}
    assert list(rank(read_results(mixed), top=None)["design"]) == [numbered_design(i).label() for i in (5, 4, 3)]


def test_cli_rank_says_what_it_left_out(mixed):
    r = CliRunner().invoke(main, ["rank", str(mixed), "--top", "2"])
    assert r.exit_code == 0, r.output
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("also in the file: linear on 1.19")
    assert r.stdout.splitlines()[0] == (
        "top 2 of 3 designs at 16 kPa: rigid substrate, hyperelastic fidelity, mesh 2 / 1 / 0.065 mm (aniso) "
        "(large deformation, Yeoh)"
    )
    r = CliRunner().invoke(main, ["rank", str(mixed), "--fidelity", "linear", "--mesh", "uniform 2 mm", "--json"])
    rows = json.loads(r.stdout)
    assert len(rows) == 6 and {row["mesh"] for row in rows} == {"uniform 2 mm"}
    assert "also in the file: hyperelastic on 2 / 1 / 0.065 mm (aniso) (6 cases)" in r.stderr
    r = CliRunner().invoke(main, ["trends", str(mixed), "--fidelity", "linear", "--mesh", "9 mm"])
    assert r.exit_code == 1 and "no ok results on the mesh '9 mm'" in r.output


def test_rigid_and_soft_pair_on_each_substrates_own_production_mesh(tmp_path):
    """The hyperelastic production mesh is anisotropic on the rigid substrate and isotropic on
    the soft one (Fidelity.for_substrate): the pairing takes each substrate's own."""
    soft_fid = HYPER.for_substrate("soft")
    assert soft_fid.mesh_label() != HYPER.mesh_label()
    rigid_path, soft_path = tmp_path / "rigid.h5", tmp_path / "soft.h5"
    write_records(rigid_path, _records(HYPER) + _records(GMSH_SCREEN))
    write_records(soft_path, _records(soft_fid, designs=(4, 5), substrate=Substrate(kind="soft"), scale=0.8))
    import pandas as pd

    df = pd.concat([read_results(rigid_path), read_results(soft_path)], ignore_index=True)
    pairing = paired_substrates(df)
    assert pairing.fidelity == "hyperelastic" and len(pairing.pairs) == 2
    assert pairing.rigid.mesh == "2 / 1 / 0.065 mm (aniso)" and pairing.soft.mesh == "1.19 / 0.595 / 0.297 mm"
    assert pairing.describe() == (
        "hyperelastic fidelity, rigid mesh 2 / 1 / 0.065 mm (aniso), soft mesh 1.19 / 0.595 / 0.297 mm"
    )
    assert pairing.note.startswith("also in the files: linear on 4 / 1.5 mm, rigid substrate (12 cases)")
    out = tmp_path / "sub.png"
    r = CliRunner().invoke(main, ["plot", "substrates", str(rigid_path), str(soft_path), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert out.exists() and "also in the files: linear on 4 / 1.5 mm" in r.stderr
    r = CliRunner().invoke(
        main, ["plot", "substrates", str(rigid_path), str(soft_path), "-o", str(out), "--fidelity", "linear"]
    )
    assert r.exit_code == 1 and "no ok results with fidelity 'linear' on the soft substrate" in r.output


def _pull_records(step, designs=range(4), mu=0.5, forces=None):
    """Normal pulls of numbered designs at 9 kPa with one setting; design 0 not attached."""
    out = []
    settings = PullSettings(mu, 5.0, step)
    for i in designs:
        d = numbered_design(i)
        res = LoadResult(9.0, "ok", dV_mm3=1.0, dP_kPa=-1.0, F_N=0.1, V0_mm3=d.V0)
        rec = case_record(d, Substrate(), UNIFORM3, 9.0, res, scenario="pull-normal", pull=settings)
        if i == 0:
            rec.update(status="not_attached", pull_end="not_attached")
        else:
            rec.update(max_force_N=(forces or {}).get(i, 0.1 * i), pull_end="seal_open", detached_at_mm=0.3)
        out.append(rec)
    return out


def test_pulls_are_ranked_by_the_force_resisted_one_setting_at_a_time(tmp_path):
    """A file of attachment solves and two walks of normal pulls at one friction: the pulls are
    apart from the attachment cases, the finest step is taken by default (a note names the
    other), the not-attached design is counted, never ranked; the attachment figures refuse them."""
    path = tmp_path / "pulls.h5"
    coarse = _pull_records(0.1, forces={1: 9.0})  # design 1 would win on the coarse walk
    write_records(path, _records(UNIFORM) + coarse + _pull_records(0.05))
    df = read_results(path)
    sel = choose(df, scenario="pull-normal")
    assert sel.pull == PullSettings(0.5, 5.0, 0.05) and sel.force == "max_force_N"
    assert sel.describe() == (
        "rigid substrate, hyperelastic fidelity, mesh uniform 3 mm, normal pull at mu 0.5 (to 5 mm, first step 0.05 mm)"
    )
    assert "4 pull-normal case(s) at mu 0.5 pulled to 5 mm in first steps of 0.1 mm, left out" in sel.note
    assert "12 attachment case(s), left out" in sel.note
    table = rank(sel, top=None)
    assert list(table["design"]) == [numbered_design(i).label() for i in (3, 2, 1)]
    assert list(table["max_force_N"]) == pytest.approx([0.3, 0.2, 0.1]) and set(table["pull_end"]) == {"seal_open"}
    assert unranked(sel, 9.0) == {"not_attached": 1}
    assert list(rank(df, top=None)["F_N"]) == sorted(rank(df, top=None)["F_N"], reverse=True)  # attachment by F
    with pytest.raises(SpecError, match=r"no pull-normal cases at mu 0\.8; they were pulled at mu 0\.5"):
        choose(df, scenario="pull-normal", mu=0.8)
    with pytest.raises(SpecError, match="no pull-shear cases"):
        choose(df, scenario="pull-shear")
    with pytest.raises(SpecError, match="these are pull-normal cases: `cupflow plot pulls` draws"):
        plots.parallel(sel)
    with pytest.raises(SpecError, match="plot loads draws attachment forces"):
        plots.loads(sel, top=2)
    assert pull_scenario(df) == "pull-normal"
    ax = plots.pulls(df, top=2)
    assert "normal pull at mu 0.5" in ax.get_title() and len(ax.get_legend().get_texts()) == 2
