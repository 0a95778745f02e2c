"""The results file: case ids, HDF5 round trips, schema checks, journal recovery."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import re
import warnings

import h5py
import numpy as np
import pytest

import cupflow
import cupflow.model.ids
from cupflow import Design, Fidelity, LoadResult, SolveReport, Substrate, preset
from cupflow.errors import SpecError, StoreError
from cupflow.model.ids import PullSettings, case_id
from cupflow.store.journal import journal_path
from cupflow.store.results import ResultsStore, export_csv, read_results, write_records
from cupflow.store.schema import COLUMN_NAMES, SCHEMA_NAME, SCHEMA_VERSION, case_record

SOFT = Substrate(kind="soft")


def _report(design: Design, loads: tuple[float, ...]) -> SolveReport:
    res = [
        LoadResult(
            p,
            "ok",
            dV_mm3=0.1 * p,
            dP_kPa=-0.02 * p,
            F_N=0.01 * p * design.R,
            V0_mm3=design.V0,
            load_steps=1,
            residual=1e-12,
            extras={"a_mm3_per_kPa": 5.0},
        )
        for p in loads
    ]
    return SolveReport(
        res,
        mesh={"h": 2.0, "nodes": 3630, "tetrahedra": 11823, "triangles": 6856, "unknowns": 71157},
        timings={"mesh_s": 2.3, "assembly_s": 1.5, "factor_s": 5.2, "solve_s": 0.1, "total_s": 9.9},
        peak_memory_MB=494.0,
        freefem_version="4.9",
    )


def _records(design: Design, substrate: Substrate | None = None, loads=(2.0, 9.0, 16.0), fid: Fidelity | None = None):
    substrate, fid = substrate or Substrate(), fid or Fidelity(name="linear")
    rep = _report(design, loads)
    return [
        case_record(design, substrate, fid, p, r, rep, wall_s=10.0, loads_in_job=len(loads))
        for p, r in zip(loads, rep.results, strict=True)
    ]


# Case ids ---------------------------------------------------------------------------------


def test_case_id_is_16_hex_and_ignores_the_label():
    d = preset("design1")
    cid = case_id(d, Substrate(), 16.0, Fidelity(name="linear"))
    assert len(cid) == 16 and int(cid, 16) >= 0
    assert case_id(dataclasses.replace(d, name="other"), Substrate(), 16, Fidelity(name="linear")) == cid


@pytest.mark.parametrize(
    "change",
    [
        lambda d, s, p, f: (dataclasses.replace(d, H1=1.5), s, p, f),
        lambda d, s, p, f: (d, SOFT, p, f),
        lambda d, s, p, f: (d, s, 9.0, f),
        lambda d, s, p, f: (d, s, p, Fidelity(name="linear", mesh_size=2.0)),
        lambda d, s, p, f: (d, s, p, Fidelity(name="hyperelastic")),
    ],
)
def test_case_id_changes_with_what_decides_the_numbers(change):
    args = (preset("design1"), Substrate(), 16.0, Fidelity(name="linear"))
    assert case_id(*change(*args)) != case_id(*args)


def test_case_id_changes_with_the_model_version(monkeypatch):
    args = (preset("design1"), Substrate(), 16.0, Fidelity(name="linear"))
    before = case_id(*args)
    monkeypatch.setattr(cupflow.model.ids, "MODEL_VERSION", "999")
    assert case_id(*args) != before


# Round trips --------------------------------------------------------------------------------


def test_round_trip(tmp_path):
    path = tmp_path / "r.h5"
    d1, d3 = preset("design1"), dataclasses.replace(preset("design3"), name="cupé ✓")
    recs = _records(d1) + _records(d3, SOFT, loads=(16.0,))
    write_records(path, recs)
    df = read_results(path)
    assert list(df.columns) == list(COLUMN_NAMES)
    assert len(df) == 4
    assert list(df["case_id"]) == [r["case_id"] for r in recs]
    assert list(df["design"]) == ["design1"] * 3 + ["cupé ✓"]
    assert list(df["substrate"]) == ["rigid"] * 3 + ["soft"]
    np.testing.assert_allclose(df["F_N"], [r["F_N"] for r in recs])
    np.testing.assert_allclose(df["p_in_kPa"], [2, 9, 16, 16])
    for k, v in d1.params().items():
        assert df[k].iloc[0] == v
    assert df["mesh_nodes"].iloc[0] == 3630 and df["mesh_unknowns"].iloc[3] == 71157
    assert df["freefem_version"].iloc[0] == "4.9" and df["cupflow_version"].iloc[0] == cupflow.__version__
    assert math.isnan(df["slab_size"].iloc[0]) and df["slab_size"].iloc[3] == 120.0
    assert math.isnan(df["min_detF"].iloc[0])
    assert json.loads(df["extras"].iloc[0]) == {"a_mm3_per_kPa": 5.0}
    assert df["timestamp"].iloc[0].endswith("+00:00")


def test_layout_is_versioned_and_resizable(tmp_path):
    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")))
    write_records(path, _records(preset("design2")))
    with h5py.File(path, "r") as f:
        assert f.attrs["schema"] == SCHEMA_NAME
        assert f.attrs["schema_version"] == SCHEMA_VERSION
        assert f.attrs["n_cases"] == 6
        ds = f["cases/F_N"]
        assert ds.maxshape == (None,) and ds.chunks is not None and ds.attrs["units"] == "N"
        assert h5py.check_string_dtype(f["cases/design"].dtype).encoding == "utf-8"
        assert set(f["cases"]) == set(COLUMN_NAMES)
    assert len(read_results(path)) == 6


def test_mesh_columns_and_a_file_written_before_them(tmp_path):
    """The edge refinement is in the file; a file written before those columns gets them, with
    its older rows missing (NaN / empty), not zero."""
    path = tmp_path / "r.h5"
    new_columns = ("edge_size", "edge_mesh", "rim_size", "rim_fallback")
    write_records(path, _records(preset("design1")))  # linear at production: isotropic edges 0.297 mm
    with h5py.File(path, "a") as f:  # as written by a cupflow before the columns
        for name in new_columns:
            del f["cases"][name]
    journal_path(path).unlink()
    aniso = Fidelity(name="hyperelastic")  # the rigid substrate's production: anisotropic, with the fallback
    write_records(path, _records(preset("design2"), fid=aniso))
    df = read_results(path)
    assert len(df) == 6
    old, new = df.iloc[:3], df.iloc[3:]
    assert old[["edge_size", "rim_size", "rim_fallback"]].isna().all().all()
    assert (old["edge_mesh"] == "").all()
    assert (new["edge_size"] == aniso.edge_size).all() and (new["edge_mesh"] == "aniso").all()
    assert new["rim_size"].isna().all() and (new["rim_fallback"] == aniso.rim_fallback).all()


#: The columns each schema version added.
ADDED = {
    2: ("scenario", "p_crit_kPa", "limit_kPa"),
    3: (
        "mu",
        "max_pull_mm",
        "pull_step_mm",
        "max_force_N",
        "detached_at_mm",
        "pull_end",
        "gap_x_mm",
        "gap_y_mm",
        "pull_curve",
    ),
    4: ("press_N",),
    5: ("mesher",),
}


def _as_version(path, version):
    """Make ``path`` as a cupflow of schema ``version`` wrote it: without the columns added since."""
    with h5py.File(path, "a") as f:
        for added, names in ADDED.items():
            for name in names if added > version else ():
                del f["cases"][name]
        f.attrs["schema_version"] = version
    journal_path(path).unlink()


def _pulls(design: Design):
    """A pull sweep's records of ``design``: ok at 9 kPa, not attached at 16 kPa."""
    fid = Fidelity(name="hyperelastic", mesh_size=3.0)
    ok = LoadResult(9.0, "ok", dV_mm3=1.0, dP_kPa=-2.0, F_N=0.2, V0_mm3=design.V0)
    common = {"scenario": "pull-normal", "pull": PullSettings(0.5, 5.0, 0.1)}
    return [
        dict(
            case_record(design, Substrate(), fid, 9.0, ok, **common),
            max_force_N=0.31,
            detached_at_mm=0.45,
            pull_end="seal_open",
            pull_curve=json.dumps({"displacement_mm": [0.0, 0.4], "force_N": [0.0, 0.31]}),
        ),
        dict(
            case_record(design, Substrate(), fid, 16.0, ok, status="not_attached", reason="not attached", **common),
            pull_end="not_attached",
            gap_x_mm=4.0,
            gap_y_mm=0.5,
        ),
    ]


def test_a_version_1_file_reads_as_attachment_cases_and_an_append_raises_its_version(tmp_path):
    """Schema 2 added the scenario, p_crit_kPa and limit_kPa columns: a version-1 file (without
    them) reads, its rows attachment cases with no p_crit; appending adds the columns and the
    version, and its case ids stay those of attachment cases."""
    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")))
    _as_version(path, 1)
    df = read_results(path)
    assert (df["scenario"] == "attachment").all() and df["p_crit_kPa"].isna().all()
    lin = Fidelity(name="linear")
    assert list(df["case_id"]) == [case_id(preset("design1"), Substrate(), p, lin) for p in (2.0, 9.0, 16.0)]
    env = [dict(r, scenario="envelope", p_crit_kPa=7.0) for r in _records(preset("design2"))]
    write_records(path, env)
    with h5py.File(path) as f:
        assert f.attrs["schema_version"] == SCHEMA_VERSION == 5
    df = read_results(path)
    assert list(df["scenario"]) == ["attachment"] * 3 + ["envelope"] * 3
    assert df["p_crit_kPa"].iloc[:3].isna().all() and (df["p_crit_kPa"].iloc[3:] == 7.0).all()
    # an envelope case has an id of its own at the same design, load and fidelity
    d, sub = preset("design1"), Substrate()
    assert case_id(d, sub, 16.0, lin, "envelope") != case_id(d, sub, 16.0, lin)


@pytest.mark.parametrize("version", [1, 2])
def test_an_older_file_reads_without_the_pull_columns_and_an_append_of_pulls_raises_its_version(tmp_path, version):
    """Schema 3 added a pull's settings and answer: a version-1 or -2 file reads with them missing
    (NaN, empty), its rows as they were; appending pulls adds the columns, described, and the
    version; the pulls read back with their answers, the older rows still without."""
    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")))
    _as_version(path, version)
    before = read_results(path)
    assert before[["mu", "max_force_N", "detached_at_mm", "gap_x_mm"]].isna().all().all()
    assert (before["pull_end"] == "").all() and (before["pull_curve"] == "").all()
    write_records(path, _pulls(preset("design2")))
    with h5py.File(path) as f:
        assert f.attrs["schema_version"] == SCHEMA_VERSION
        assert "largest force on the mount" in f["cases"]["max_force_N"].attrs["description"]
        assert f["cases"]["max_force_N"].attrs["units"] == "N"
    df = read_results(path)
    assert list(df["case_id"].iloc[:3]) == list(before["case_id"])
    assert list(df["scenario"]) == ["attachment"] * 3 + ["pull-normal"] * 2
    assert list(df["status"].iloc[3:]) == ["ok", "not_attached"]
    assert df["max_force_N"].iloc[3] == 0.31 and math.isnan(df["max_force_N"].iloc[4])
    assert (df["mu"].iloc[3:] == 0.5).all() and (df["max_pull_mm"].iloc[3:] == 5.0).all()
    assert list(df["pull_end"]) == [""] * 3 + ["seal_open", "not_attached"]
    assert (df["gap_x_mm"].iloc[4], df["gap_y_mm"].iloc[4]) == (4.0, 0.5)
    assert json.loads(df["pull_curve"].iloc[3])["force_N"] == [0.0, 0.31]
    assert df[["mu", "max_force_N"]].iloc[:3].isna().all().all()


def test_a_pull_case_has_an_id_of_its_own_for_each_setting_and_the_others_keep_theirs():
    """An attachment case hashes what it hashed before scenarios existed (its state point, hashed
    here by hand), an envelope case adds its scenario, a pull case its scenario and settings."""
    d, sub, fid = preset("design1"), Substrate(), Fidelity(name="hyperelastic")
    point = {
        "design": d.params(),
        "substrate": sub.params(),
        "load_kPa": 16.0,
        "fidelity": fid.params(),
        "model_version": cupflow.MODEL_VERSION,
    }

    def digest(p):
        return hashlib.sha256(json.dumps(p, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]

    assert case_id(d, sub, 16.0, fid) == digest(point)
    assert case_id(d, sub, 16.0, fid, "envelope") == digest({**point, "scenario": "envelope"})
    pulled = PullSettings(0.5, 5.0, 0.1)
    assert case_id(d, sub, 16.0, fid, "pull-shear", pulled) == digest(
        {**point, "scenario": "pull-shear", "pull": {"mu": 0.5, "max_mm": 5.0, "step_mm": 0.1}}
    )
    variants = [("pull-normal", pulled), ("pull-shear", pulled)]
    variants += [("pull-normal", PullSettings(*s)) for s in ((0.8, 5.0, 0.1), (0.5, 2.0, 0.1), (0.5, 5.0, 0.05))]
    variants += [("pull-normal", PullSettings(0.5, 5.0, 0.1, 0.5))]
    ids = {case_id(d, sub, 16.0, fid, scenario, s) for scenario, s in variants}
    assert len(ids) == 6 and case_id(d, sub, 16.0, fid) not in ids
    # an unpressed pull keeps the id it had before presses existed; a pressed one hashes its press
    assert case_id(d, sub, 16.0, fid, "pull-shear", PullSettings(0.5, 5.0, 0.1, 0.0)) == case_id(
        d, sub, 16.0, fid, "pull-shear", pulled
    )
    assert case_id(d, sub, 16.0, fid, "pull-shear", PullSettings(0.5, 5.0, 0.1, 0.5)) == digest(
        {**point, "scenario": "pull-shear", "pull": {"mu": 0.5, "max_mm": 5.0, "step_mm": 0.1, "press_N": 0.5}}
    )
    with pytest.raises(SpecError, match="take settings"):
        case_id(d, sub, 16.0, fid, "pull-normal")
    with pytest.raises(SpecError, match="take settings"):
        case_id(d, sub, 16.0, fid, "attachment", pulled)


def test_a_rerun_supersedes_the_old_record(tmp_path):
    path = tmp_path / "r.h5"
    d = preset("design1")
    failed = case_record(d, Substrate(), Fidelity(name="linear"), 16.0, None, status="failed", reason="timed out")
    write_records(path, [failed])
    write_records(path, _records(d, loads=(16.0,)))
    df = read_results(path)
    assert len(df) == 1 and df["status"].iloc[0] == "ok" and df["reason"].iloc[0] == ""
    all_df = read_results(path, superseded=True)
    assert list(all_df["status"]) == ["failed", "ok"]
    assert ResultsStore(path).case_status() == {failed["case_id"]: "ok"}


def test_failed_record_keeps_its_reason(tmp_path):
    path = tmp_path / "r.h5"
    rec = case_record(
        preset("design2"), Substrate(), Fidelity(name="linear"), 9.0, None, reason="worker process died (SIGSEGV)"
    )
    write_records(path, [rec])
    row = read_results(path).iloc[0]
    assert row["status"] == "failed" and "SIGSEGV" in row["reason"] and math.isnan(row["F_N"])


def test_export_csv(tmp_path):
    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")))
    out = tmp_path / "r.csv"
    export_csv(path, out)
    lines = out.read_text().splitlines()
    assert lines[0].startswith("case_id,design,R,W,N,A,H1,H2,H3,H4") and len(lines) == 4
    assert "F_N" in export_csv(path)


# Bad files ----------------------------------------------------------------------------------


def test_missing_file(tmp_path):
    with pytest.raises(StoreError, match="does not exist"):
        read_results(tmp_path / "nope.h5")


def test_foreign_hdf5(tmp_path):
    path = tmp_path / "foreign.h5"
    with h5py.File(path, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(StoreError, match="not a cupflow results file"):
        read_results(path)
    with pytest.raises(StoreError, match="not a cupflow results file"):
        write_records(path, _records(preset("design1")))
    with h5py.File(path, "r") as f:  # untouched
        assert list(f) == ["x"]


def test_other_schema_version(tmp_path):
    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")))
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(StoreError, match=f"schema version {SCHEMA_VERSION + 1}"):
        read_results(path)


def test_not_hdf5(tmp_path):
    path = tmp_path / "r.h5"
    path.write_text("a,b\n1,2\n")
    with pytest.raises(StoreError, match="not an HDF5 file"):
        read_results(path)
    with pytest.raises(StoreError, match="not an HDF5 file"):
        write_records(path, _records(preset("design1")))


def test_unknown_field_is_refused(tmp_path):
    rec = {**_records(preset("design1"))[0], "colour": "red"}
    with pytest.raises(StoreError, match="colour"):
        write_records(tmp_path / "r.h5", [rec])


# Durability ---------------------------------------------------------------------------------


def test_damaged_file_is_read_from_and_rebuilt_from_the_journal(tmp_path, caplog):
    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")) + _records(preset("design2")))
    size = path.stat().st_size
    with path.open("r+b") as fh:  # clobber the superblock and the metadata after it
        fh.write(b"\0" * min(size, 4096))
    with caplog.at_level(logging.WARNING, logger="cupflow"):
        df = read_results(path)
    assert len(df) == 6 and df.attrs["read_from"] == "journal"
    assert [r.getMessage() for r in caplog.records] == [
        f"{path}: damaged; read 6 cases from its journal r.h5.journal.jsonl"
    ]
    caplog.clear()
    with ResultsStore(path).writer() as store:  # rebuilds, then appends
        store.append(_records(preset("design3")))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(read_results(path)) == 9
    assert not caplog.records


def test_an_append_cut_short_leaves_the_old_count(tmp_path):
    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")))
    with h5py.File(path, "a") as f:  # as if killed after resizing, before n_cases was bumped
        for name in ("case_id", "F_N"):
            f["cases"][name].resize((5,))
    assert len(read_results(path)) == 3
    write_records(path, _records(preset("design2")))
    assert len(read_results(path)) == 6


def test_results_file_lagging_the_journal_is_caught_up(tmp_path):
    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")))
    extra = _records(preset("design2"))
    with journal_path(path).open("a") as fh:  # as if killed between the journal and the HDF5 append
        for r in extra:
            fh.write(json.dumps(r) + "\n")
        fh.write('{"case_id": "torn li')  # and a torn last line
    assert len(read_results(path)) == 3
    with ResultsStore(path).writer() as store:
        assert store.path == path
    assert len(read_results(path)) == 6
    assert journal_path(path).read_text().endswith("\n")


def test_lost_journal_is_rewritten_from_the_file(tmp_path):
    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")))
    journal_path(path).unlink()
    write_records(path, _records(preset("design2")))
    lines = journal_path(path).read_text().splitlines()
    assert len(lines) == 6
    assert [json.loads(x)["case_id"] for x in lines] == list(read_results(path)["case_id"])


def test_missing_results_file_is_rebuilt_from_the_journal(tmp_path, caplog):
    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")))
    path.unlink()
    with caplog.at_level(logging.WARNING, logger="cupflow"):
        assert len(read_results(path)) == 3
    assert caplog.messages == [f"{path}: missing; read 3 cases from its journal r.h5.journal.jsonl"]
    write_records(path, [])
    assert len(read_results(path)) == 3


def test_one_writer_at_a_time(tmp_path):
    path = tmp_path / "r.h5"
    with ResultsStore(path).writer():
        with pytest.raises(StoreError, match="another cupflow process"):
            with ResultsStore(path).writer():
                pass
    write_records(path, _records(preset("design1")))  # released


def test_an_interrupted_append_is_rebuilt_from_the_journal(tmp_path):
    from cupflow.store.journal import dirty_path

    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")))
    with journal_path(path).open("a") as fh:  # killed mid-append: journal written, HDF5 half written
        for r in _records(preset("design2")):
            fh.write(json.dumps(r) + "\n")
    dirty_path(path).touch()
    with h5py.File(path, "a") as f:
        f["cases"]["design"].resize((6,))
        f["cases"]["design"][3:] = ["garbage"] * 3
    assert len(read_results(path)) == 6  # the journal is read while the marker is there
    with ResultsStore(path).writer():
        pass
    assert not dirty_path(path).exists()
    df = read_results(path)
    assert list(df["design"]) == ["design1"] * 3 + ["design2"] * 3


def test_the_cli_says_a_file_was_read_from_its_journal_in_one_line(tmp_path):
    from click.testing import CliRunner

    from cupflow.cli import main

    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")) + _records(preset("design2")))
    with path.open("r+b") as fh:
        fh.write(b"\0" * 4096)
    r = CliRunner().invoke(main, ["rank", str(path)])
    assert r.exit_code == 0, r.output
    assert r.stderr == f"{path}: damaged; read 6 cases from its journal r.h5.journal.jsonl\n"
    assert "Warning" not in r.output and "design1" in r.stdout


# Self-describing files ---------------------------------------------------------------------

SPEC = """[study]
loads_kPa = [16.0]

[parameters]
R = 2.5
W = 1.3
H1 = 1
H2 = 4
H3 = 1
H4 = 1
"""


def _write_with_spec(path, spec_path, records):
    with ResultsStore(path, spec=spec_path).writer() as store:
        store.append(records)


def test_the_file_carries_its_columns_spec_material_and_model_version(tmp_path):
    from cupflow.model import material
    from cupflow.store.schema import COLUMN_DESCRIPTIONS

    spec = tmp_path / "study.toml"
    spec.write_text(SPEC)
    path = tmp_path / "r.h5"
    _write_with_spec(path, spec, _records(preset("design1")))
    with h5py.File(path, "r") as f:  # for any HDF5 reader
        assert f.attrs["spec"] == SPEC and f.attrs["spec_path"] == str(spec)
        assert f.attrs["model_version"] == cupflow.MODEL_VERSION
        assert json.loads(f.attrs["material"])["C1_kPa"] == material.C1_KPA
        assert f["cases/F_N"].attrs["description"].endswith("[N]")
        assert "attachment force" in f["cases/F_N"].attrs["description"]
        assert all("description" in f["cases"][c].attrs for c in COLUMN_NAMES)
    attrs = read_results(path).attrs
    assert attrs["spec"] == SPEC and attrs["model_version"] == cupflow.MODEL_VERSION
    assert attrs["material"] == {
        "C1_kPa": material.C1_KPA,
        "C2_kPa": material.C2_KPA,
        "C3_kPa": material.C3_KPA,
        "nu": material.NU,
        "P0_kPa": material.P0_KPA,
    }
    assert attrs["columns"]["F_N"] == {"unit": "N", "description": f"{COLUMN_DESCRIPTIONS['F_N']} [N]"}
    assert attrs["columns"]["R"]["unit"] == "" and set(attrs["columns"]) == set(COLUMN_NAMES)
    assert attrs["schema_version"] == SCHEMA_VERSION and attrs["read_from"] == "hdf5"
    # a second sweep of another spec into the same file: the first stays, the other is listed
    other = tmp_path / "soft.toml"
    other.write_text(SPEC.replace("[study]", "[study]\nsubstrate = 'soft'"))
    _write_with_spec(path, other, _records(preset("design1"), SOFT))
    attrs = read_results(path).attrs
    assert attrs["spec"] == SPEC and attrs["other_specs"] == [{"path": str(other), "text": other.read_text()}]


def test_an_older_file_without_the_attributes_reads_and_gets_them_on_the_next_write(tmp_path):
    path = tmp_path / "r.h5"
    write_records(path, _records(preset("design1")))
    with h5py.File(path, "a") as f:  # as written before the attributes
        for key in ("model_version", "material"):
            del f.attrs[key]
        for name in COLUMN_NAMES:
            del f["cases"][name].attrs["description"]
    df = read_results(path)
    assert len(df) == 3 and "model_version" not in df.attrs and "columns" not in df.attrs
    write_records(path, _records(preset("design2")))
    attrs = read_results(path).attrs
    assert attrs["model_version"] == cupflow.MODEL_VERSION and "C1_kPa" in attrs["material"]
    assert "description" in attrs["columns"]["F_N"] and "spec" not in attrs


def test_a_rebuilt_file_keeps_its_spec(tmp_path):
    spec = tmp_path / "study.toml"
    spec.write_text(SPEC)
    path = tmp_path / "r.h5"
    _write_with_spec(path, spec, _records(preset("design1")))
    from cupflow.store.journal import dirty_path

    dirty_path(path).touch()  # a write cut short: the next writer rebuilds from the journal
    write_records(path, _records(preset("design2")))
    attrs = read_results(path).attrs
    assert len(read_results(path)) == 6 and attrs["spec"] == SPEC


def test_merge_metadata_lists_every_model_version():
    from cupflow.store.results import merge_metadata

    assert merge_metadata({"model_version": "2"}, {"model_version": "2"}) == {}
    assert merge_metadata({"model_version": "1"}, {"model_version": "2"}) == {"model_version": "1, 2"}
    assert merge_metadata({"model_version": "1, 2"}, {"model_version": "2"}) == {}


def test_a_version_3_file_reads_its_pulls_as_unpressed_and_ranks_them_beside_pressed_ones(tmp_path):
    """Schema 4 added a pull's press: a version-3 file's pulls read with it missing (NaN, pulled
    without a press); appended pressed pulls carry theirs, and a ranking of the file takes one
    press: refused without --press while two are present, each press's own cases with it."""
    from cupflow.analysis.groups import choose

    path = tmp_path / "r.h5"
    write_records(path, _pulls(preset("design1")))
    _as_version(path, 3)
    assert read_results(path)["press_N"].isna().all()
    pressed = [dict(r, press_N=0.5) for r in _pulls(preset("design2"))]
    for r in pressed:
        r["case_id"] = case_id(preset("design2"), Substrate(), r["p_in_kPa"], Fidelity(name="hyperelastic",
                               mesh_size=3.0), "pull-normal", PullSettings(0.5, 5.0, 0.1, 0.5))  # fmt: skip
    write_records(path, pressed)
    with h5py.File(path) as f:
        assert f.attrs["schema_version"] == SCHEMA_VERSION == 5 and f["cases"]["press_N"].attrs["units"] == "N"
    df = read_results(path)
    assert df["press_N"].iloc[:2].isna().all() and (df["press_N"].iloc[2:] == 0.5).all()
    with pytest.raises(SpecError, match=re.escape("pressed on with 0 N, 0.5 N; choose one with --press")):
        choose(df, scenario="pull-normal")
    plain = choose(df, scenario="pull-normal", press=0)
    assert set(plain.cases["design"]) == {preset("design1").label()} and plain.pull.press_N == 0.0
    assert "with another press" in " ".join(plain.other_pulls)
    firm = choose(df, scenario="pull-normal", press=0.5)
    assert set(firm.cases["design"]) == {preset("design2").label()} and "pressed on with 0.5 N" in firm.pulled
    with pytest.raises(SpecError, match=re.escape("no pull-normal cases at mu 0.5 pressed on with 1 N")):
        choose(df, scenario="pull-normal", press=1)


def test_a_version_4_file_reads_its_meshes_as_gmshs_and_an_append_names_the_mesher(tmp_path):
    """Schema 5 added the mesher: a version-4 file's rows read with it empty and are labelled as
    gmsh's meshes; an appended layered case says so in its column and its mesh label."""
    from cupflow.analysis.groups import mesh_labels
    from cupflow.model.fidelity import SCREENING

    path = tmp_path / "r.h5"
    gmsh_screen = Fidelity(name="linear", mesh_size=4.0, channel_size=3.0)
    d = preset("design3")
    res = LoadResult(16.0, "ok", dV_mm3=1.0, dP_kPa=0.1, F_N=-0.05, V0_mm3=d.V0)
    write_records(path, [case_record(d, Substrate(), gmsh_screen, 16.0, res)])
    _as_version(path, 4)
    assert list(read_results(path)["mesher"]) == [""]
    write_records(path, [case_record(d, Substrate(), SCREENING, 16.0, res)])
    with h5py.File(path) as f:
        assert f.attrs["schema_version"] == SCHEMA_VERSION == 5
    df = read_results(path)
    assert list(df["mesher"]) == ["", "layers"]
    assert list(mesh_labels(df)) == ["4 / 3 mm", "4 / 3 mm (layers)"]
    assert df["case_id"].nunique() == 2  # the two meshes are two cases
