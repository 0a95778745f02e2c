"""The results file: a versioned HDF5 schema plus an append-only journal.

Layout (schema ``cupflow-results``, version :data:`SCHEMA_VERSION`; the full
description with units is in ``docs/results.md``)::

    /                      attrs: schema, schema_version, n_cases, created, cupflow_version
    /cases/<column>        one resizable 1-D dataset per column, chunked;
                           row i of every column is case record i

Only rows ``[0, n_cases)`` are valid: an append resizes and fills every column
first and bumps ``n_cases`` last, so a write cut short leaves the old count.

Durability.  Next to ``results.h5`` lives ``results.h5.journal.jsonl``: one
JSON line per record, appended and ``fsync``-ed *before* the HDF5 append.  A
case is durable once its journal line is on disk.  The HDF5 file is opened
only for the few milliseconds of each append, flushed and closed after it, and
the journal line and the HDF5 append are bracketed by a marker file
``results.h5.dirty``.  A ``kill -9``
during an append (the marker is left behind) or any damage makes
:meth:`ResultsStore.recover` rebuild the HDF5 file from the journal (into a
temporary file, then an atomic rename); a file lagging the journal is caught
up.  :func:`read_results` reads the journal instead while the marker exists.

Records are append-only: re-running a case (``--retry-failed``) adds a new
record, and :func:`read_results` keeps the last record of each ``case_id``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import math
import os
import socket
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pandas as pd

from cupflow import MODEL_VERSION, __version__
from cupflow.design import DESIGN_COLUMNS, Design, Substrate
from cupflow.errors import StoreError
from cupflow.ids import case_id
from cupflow.result import Fidelity, LoadResult, SolveReport

SCHEMA_NAME = "cupflow-results"
SCHEMA_VERSION = 1
JOURNAL_SUFFIX = ".journal.jsonl"
LOCK_SUFFIX = ".lock"
DIRTY_SUFFIX = ".dirty"  # exists while an HDF5 append is under way
_CHUNK = 256

# (name, kind, unit).  kind: "str" (variable-length UTF-8), "f8" (NaN = missing),
# "i8" (-1 = missing).  The order is the column order of read_results().
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("case_id", "str", ""),
    ("design", "str", ""),
    *(
        (name, "f8", "" if name == "R" else ("mm^2" if name == "A" else ("turns" if name == "N" else "mm")))
        for name in DESIGN_COLUMNS
    ),
    ("substrate", "str", ""),
    ("slab_size", "f8", "mm"),
    ("slab_thickness", "f8", "mm"),
    ("stiffness_factor", "f8", ""),
    ("p_in_kPa", "f8", "kPa"),
    ("fidelity", "str", ""),
    ("mesh_size", "f8", "mm"),
    ("channel_size", "f8", "mm"),
    ("edge_size", "f8", "mm"),
    ("edge_mesh", "str", ""),
    ("rim_size", "f8", "mm"),
    ("rim_fallback", "f8", "mm"),
    ("element", "str", ""),
    ("solver", "str", ""),
    ("status", "str", ""),
    ("reason", "str", ""),
    ("dV_mm3", "f8", "mm^3"),
    ("dP_kPa", "f8", "kPa"),
    ("F_N", "f8", "N"),
    ("V0_mm3", "f8", "mm^3"),
    ("iterations", "i8", ""),
    ("load_steps", "i8", ""),
    ("residual", "f8", ""),
    ("min_detF", "f8", ""),
    ("mesh_h", "f8", "mm"),
    ("mesh_nodes", "i8", ""),
    ("mesh_tetrahedra", "i8", ""),
    ("mesh_triangles", "i8", ""),
    ("mesh_unknowns", "i8", ""),
    ("loads_in_job", "i8", ""),
    ("mesh_s", "f8", "s"),
    ("freefem_s", "f8", "s"),
    ("assembly_s", "f8", "s"),
    ("factor_s", "f8", "s"),
    ("solve_s", "f8", "s"),
    ("total_s", "f8", "s"),
    ("wall_s", "f8", "s"),
    ("peak_memory_MB", "f8", "MB"),
    ("cupflow_version", "str", ""),
    ("model_version", "str", ""),
    ("freefem_version", "str", ""),
    ("host", "str", ""),
    ("timestamp", "str", ""),
    ("extras", "str", ""),
)
COLUMN_NAMES = tuple(c[0] for c in COLUMNS)
_KIND = {name: kind for name, kind, _ in COLUMNS}


class _Damaged(Exception):
    """The HDF5 file opened but its columns are inconsistent."""


# Records ------------------------------------------------------------------------------


def _utcnow() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _float_or_none(v: Any) -> float | None:
    if v is None:
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def case_record(
    design: Design,
    substrate: Substrate,
    fidelity: Fidelity,
    load_kPa: float,
    result: LoadResult | None = None,
    report: SolveReport | None = None,
    *,
    status: str | None = None,
    reason: str = "",
    wall_s: float | None = None,
    loads_in_job: int = 1,
    host: str | None = None,
) -> dict[str, Any]:
    """One row of the results file, as a plain dict (``None`` = missing).

    Without ``result`` the case is recorded as failed with ``reason``.
    """
    rec: dict[str, Any] = {
        "case_id": case_id(design, substrate, load_kPa, fidelity),
        "design": design.label(),
        **design.params(),
        "substrate": substrate.kind,
        "slab_size": substrate.slab_size if substrate.kind != "rigid" else None,
        "slab_thickness": substrate.slab_thickness if substrate.kind != "rigid" else None,
        "stiffness_factor": substrate.stiffness_factor if substrate.kind != "rigid" else None,
        "p_in_kPa": float(load_kPa),
        "fidelity": fidelity.name,
        "mesh_size": fidelity.mesh_size,
        "channel_size": fidelity.channel_size,
        "edge_size": fidelity.edge_size,
        "edge_mesh": fidelity.edge_mesh,
        "rim_size": fidelity.rim_size,
        "rim_fallback": fidelity.rim_fallback,
        "element": fidelity.element,
        "solver": fidelity.solver,
        "status": "failed",
        "reason": reason,
        "loads_in_job": int(loads_in_job),
        "wall_s": wall_s,
        "cupflow_version": __version__,
        "model_version": MODEL_VERSION,
        "host": host if host is not None else socket.gethostname(),
        "timestamp": _utcnow(),
        "extras": "",
    }
    if result is not None:
        rec.update(
            status=result.status,
            reason=result.reason if result.status != "ok" else "",
            dV_mm3=result.dV_mm3,
            dP_kPa=result.dP_kPa,
            F_N=result.F_N,
            V0_mm3=result.V0_mm3,
            iterations=result.iterations,
            load_steps=result.load_steps,
            residual=result.residual,
            min_detF=result.min_detF,
            extras=json.dumps(result.extras, sort_keys=True, default=str) if result.extras else "",
        )
    if report is not None:
        mesh = report.mesh or {}
        rec.update(
            mesh_h=_float_or_none(mesh.get("h")),
            mesh_nodes=mesh.get("nodes"),
            mesh_tetrahedra=mesh.get("tetrahedra"),
            mesh_triangles=mesh.get("triangles"),
            mesh_unknowns=mesh.get("unknowns"),
            peak_memory_MB=report.peak_memory_MB,
            freefem_version=report.freefem_version or "",
        )
        for key in ("mesh_s", "freefem_s", "assembly_s", "factor_s", "solve_s", "total_s"):
            rec[key] = _float_or_none((report.timings or {}).get(key))
    if status is not None:
        rec["status"] = status
    if reason:
        rec["reason"] = reason
    return rec


def _column_values(name: str, records: Sequence[Mapping[str, Any]]) -> np.ndarray:
    kind = _KIND[name]
    raw = [r.get(name) for r in records]
    if kind == "str":
        return np.array(["" if v is None else str(v) for v in raw], dtype=object)
    if kind == "i8":
        out = []
        for v in raw:
            try:
                out.append(-1 if v is None else int(v))
            except (TypeError, ValueError):
                out.append(-1)
        return np.array(out, dtype=np.int64)
    vals = []
    for v in raw:
        f = _float_or_none(v)
        vals.append(math.nan if f is None else f)
    return np.array(vals, dtype=np.float64)


# HDF5 ---------------------------------------------------------------------------------


def _h5_dtype(kind: str) -> Any:
    return h5py.string_dtype("utf-8") if kind == "str" else np.dtype(kind)


def _create(path: Path) -> None:
    with h5py.File(path, "w") as f:
        f.attrs["schema"] = SCHEMA_NAME
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["n_cases"] = 0
        f.attrs["created"] = _utcnow()
        f.attrs["cupflow_version"] = __version__
        g = f.create_group("cases")
        for name, kind, unit in COLUMNS:
            ds = g.create_dataset(name, shape=(0,), maxshape=(None,), chunks=(_CHUNK,), dtype=_h5_dtype(kind))
            if unit:
                ds.attrs["units"] = unit


def _check_schema(f: h5py.File, path: Path) -> None:
    name = f.attrs.get("schema")
    if isinstance(name, bytes):
        name = name.decode()
    if name != SCHEMA_NAME:
        raise StoreError(
            f"{path} is an HDF5 file but not a cupflow results file (its schema attribute is {name!r}, "
            f"expected {SCHEMA_NAME!r}); give a results file written by `cupflow sweep`."
        )
    version = int(f.attrs.get("schema_version", -1))
    if version != SCHEMA_VERSION:
        raise StoreError(
            f"{path} uses results schema version {version}; this cupflow ({__version__}) reads version "
            f"{SCHEMA_VERSION} only. Use a matching cupflow or re-run the sweep into a new file."
        )


def _h5_append(path: Path, records: Sequence[Mapping[str, Any]]) -> None:
    if not path.exists():
        _create(path)
    with h5py.File(path, "a") as f:
        _check_schema(f, path)
        g = f["cases"]
        n = int(f.attrs["n_cases"])
        m = len(records)
        for name, kind, unit in COLUMNS:
            if name not in g:  # a column added within the same schema version: missing in the older rows
                ds = g.create_dataset(name, shape=(n,), maxshape=(None,), chunks=(_CHUNK,), dtype=_h5_dtype(kind))
                if n:
                    ds[:n] = _column_values(name, [{}] * n)
                if unit:
                    ds.attrs["units"] = unit
            ds = g[name]
            ds.resize((n + m,))
            ds[n : n + m] = _column_values(name, records)
        f.attrs["n_cases"] = n + m  # last: a write cut short leaves the old count
        f.flush()


def _open_read(path: Path) -> h5py.File:
    """Open for reading, waiting out a writer's brief append (HDF5 file locking)."""
    for attempt in range(40):
        try:
            return h5py.File(path, "r")
        except OSError as err:
            if "lock" not in str(err).lower() or attempt == 39:
                raise
            time.sleep(0.05)
    raise AssertionError("unreachable")


def _h5_read_columns(path: Path, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """The valid rows of every column (raises OSError/KeyError/... on a damaged file)."""
    with _open_read(path) as f:
        _check_schema(f, path)
        n = int(f.attrs["n_cases"])
        g = f["cases"]
        out: dict[str, np.ndarray] = {}
        for name in names or COLUMN_NAMES:
            kind = _KIND.get(name)
            if name not in g:
                out[name] = _column_values(name, [{}] * n) if kind else np.full(n, None)
                continue
            ds = g[name]
            if ds.shape[0] < n:
                raise _Damaged(f"{path}: column {name} holds {ds.shape[0]} rows, fewer than n_cases = {n}.")
            if kind == "str":
                out[name] = np.array(ds.asstr()[:n], dtype=object)
            else:
                out[name] = ds[:n]
        return out


def _is_foreign(path: Path) -> bool:
    """True when path is a readable HDF5 file of another schema (never to be overwritten)."""
    try:
        with h5py.File(path, "r") as f:
            name = f.attrs.get("schema")
            if isinstance(name, bytes):
                name = name.decode()
            return name != SCHEMA_NAME
    except OSError:
        return False


# Journal ------------------------------------------------------------------------------


def journal_path(path: str | Path) -> Path:
    return Path(str(path) + JOURNAL_SUFFIX)


def dirty_path(path: str | Path) -> Path:
    return Path(str(path) + DIRTY_SUFFIX)


def _read_journal(jpath: Path, repair: bool = False) -> list[dict[str, Any]]:
    """Records in the journal; a torn last line (killed mid-write) is dropped (and cut off if repair)."""
    if not jpath.exists():
        return []
    data = jpath.read_bytes()
    records: list[dict[str, Any]] = []
    good = 0
    pos = 0
    while pos < len(data):
        end = data.find(b"\n", pos)
        if end < 0:
            break
        line = data[pos:end]
        try:
            rec = json.loads(line)
        except ValueError:
            break
        if not isinstance(rec, dict):
            break
        records.append(rec)
        pos = end + 1
        good = pos
    if repair and good < len(data):
        with jpath.open("r+b") as fh:
            fh.truncate(good)
            fh.flush()
            os.fsync(fh.fileno())
    return records


def _journal_append(jpath: Path, records: Sequence[Mapping[str, Any]]) -> None:
    lines = "".join(json.dumps(dict(r), sort_keys=True, default=str, allow_nan=False) + "\n" for r in _clean(records))
    with jpath.open("a", encoding="utf-8") as fh:
        fh.write(lines)
        fh.flush()
        os.fsync(fh.fileno())


def _clean(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Non-finite floats -> None, so the journal is strict JSON."""
    out = []
    for r in records:
        d = {}
        for k, v in r.items():
            if isinstance(v, float) and not math.isfinite(v):
                v = None
            elif isinstance(v, np.generic):
                v = v.item()
                if isinstance(v, float) and not math.isfinite(v):
                    v = None
            d[k] = v
        out.append(d)
    return out


def _columns_to_records(cols: Mapping[str, np.ndarray]) -> list[dict[str, Any]]:
    n = len(next(iter(cols.values()))) if cols else 0
    recs = []
    for i in range(n):
        rec = {}
        for name in COLUMN_NAMES:
            v = cols[name][i]
            kind = _KIND[name]
            if kind == "f8":
                v = None if not math.isfinite(float(v)) else float(v)
            elif kind == "i8":
                v = None if int(v) == -1 else int(v)
            rec[name] = v
        recs.append(rec)
    return recs


# The store ----------------------------------------------------------------------------


class ResultsStore:
    """A results file with its journal.  Only one process writes at a time.

    ``with ResultsStore(path).writer() as store: store.append(records)`` takes
    an exclusive lock, brings the HDF5 file in line with the journal, and lets
    records be appended (each append durable when it returns).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.journal = journal_path(self.path)
        self._lock_fh: Any = None

    # writing ----------------------------------------------------------------------
    @contextlib.contextmanager
    def writer(self) -> Iterator[ResultsStore]:
        lock_path = Path(str(self.path) + LOCK_SUFFIX)
        if self.path.parent and not self.path.parent.exists():
            raise StoreError(f"cannot write {self.path}: folder {self.path.parent} does not exist.")
        fh = lock_path.open("a")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            raise StoreError(
                f"another cupflow process is writing {self.path} (lock {lock_path} is held); wait for it to finish."
            ) from None
        self._lock_fh = fh
        try:
            self.recover()
            yield self
        finally:
            self._lock_fh = None
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
            fh.close()
            with contextlib.suppress(OSError):
                lock_path.unlink()

    def append(self, records: Sequence[Mapping[str, Any]]) -> None:
        """Append records: journal line (fsync) first, then the HDF5 columns (flushed, closed)."""
        if not records:
            return
        unknown = set().union(*(r.keys() for r in records)) - set(COLUMN_NAMES)
        if unknown:
            raise StoreError(
                f"unknown record field(s) {', '.join(sorted(unknown))}; columns are {', '.join(COLUMN_NAMES)}."
            )
        records = _clean(records)
        # The marker brackets the journal line and the HDF5 write: found later, it
        # means they were cut short (kill -9, power loss), the journal is the truth
        # (readers use it) and the file is rebuilt from it.  Touched before the
        # journal line, so a kill between the two never leaves the HDF5 file
        # silently behind its journal.
        dirty = dirty_path(self.path)
        dirty.touch()
        _journal_append(self.journal, records)
        self._h5_write(records)
        dirty.unlink()

    def _h5_write(self, records: Sequence[Mapping[str, Any]]) -> None:
        try:
            _h5_append(self.path, records)
        except StoreError:
            raise
        except Exception:  # a damaged HDF5 file: rebuild it from the journal
            self._rebuild(_read_journal(self.journal))

    def recover(self) -> str:
        """Bring the HDF5 file in line with the journal; return what was done (for logs/tests)."""
        path, jpath = self.path, self.journal
        if path.exists() and _is_foreign(path):
            with h5py.File(path, "r") as f:
                _check_schema(f, path)
        journal = _read_journal(jpath, repair=True)
        dirty = dirty_path(path)
        if dirty.exists() and journal:
            self._rebuild(journal)
            dirty.unlink()
            return "rebuilt from journal (an HDF5 write was interrupted)"
        with contextlib.suppress(OSError):
            dirty.unlink()
        if not path.exists():
            if journal:
                self._rebuild(journal)
                return "rebuilt from journal (results file missing)"
            return "new"
        try:
            cols = _h5_read_columns(path)
        except StoreError:
            raise
        except Exception:
            cols = None
        if cols is None:
            if not journal:
                if not h5py.is_hdf5(path):
                    raise StoreError(
                        f"{path} exists but is not an HDF5 file; give a new path or a cupflow results file."
                    )
                raise StoreError(f"{path} is damaged and has no journal ({jpath.name}) to rebuild it from.")
            self._rebuild(journal)
            return "rebuilt from journal (results file damaged)"
        n = len(cols["case_id"])
        if n == len(journal):
            return "ok"
        if n < len(journal):
            dirty.touch()
            self._h5_write(journal[n:])
            dirty.unlink()
            return f"appended {len(journal) - n} journal record(s)"
        # The journal is behind (deleted or from elsewhere): rewrite it from the HDF5 file.
        tmp = jpath.with_name(jpath.name + ".tmp")
        with contextlib.suppress(OSError):
            tmp.unlink()
        _journal_append(tmp, _columns_to_records(cols))
        os.replace(tmp, jpath)
        return "journal rewritten from results file"

    def _rebuild(self, journal: list[dict[str, Any]]) -> None:
        tmp = self.path.with_name(self.path.name + ".rebuild.tmp")
        with contextlib.suppress(OSError):
            tmp.unlink()
        _create(tmp)
        if journal:
            _h5_append(tmp, journal)
        os.replace(tmp, self.path)

    # reading ----------------------------------------------------------------------
    def case_status(self) -> dict[str, str]:
        """case_id -> status of its latest record."""
        if not self.path.exists() or (dirty_path(self.path).exists() and self.journal.exists()):
            recs = _read_journal(self.journal)
            return {r["case_id"]: r.get("status", "") for r in recs}
        cols = _h5_read_columns(self.path, ["case_id", "status"])
        return dict(zip(cols["case_id"].tolist(), cols["status"].tolist(), strict=True))


def write_records(path: str | Path, records: Sequence[Mapping[str, Any]]) -> None:
    """Append records to a results file (created if missing)."""
    with ResultsStore(path).writer() as store:
        store.append(records)


def _frame(cols: Mapping[str, np.ndarray]) -> pd.DataFrame:
    data: dict[str, Any] = {}
    for name in COLUMN_NAMES:
        v = cols[name]
        kind = _KIND[name]
        if kind == "i8":
            s = pd.array(v, dtype="Int64")
            s[np.asarray(v) == -1] = pd.NA
            data[name] = s
        elif kind == "f8":
            data[name] = np.asarray(v, dtype=np.float64)
        else:
            data[name] = np.asarray(v, dtype=object)
    return pd.DataFrame(data, columns=list(COLUMN_NAMES))


def read_results(path: str | Path, *, superseded: bool = False) -> pd.DataFrame:
    """Read a results file into a DataFrame, one row per case.

    Columns are named as in ``cupflow solve --json`` (``p_in_kPa``, ``dV_mm3``,
    ``dP_kPa``, ``F_N``, ``V0_mm3``, ``status``, ``reason``, ...) plus
    ``case_id``, ``design`` (label), the design parameters, ``substrate``,
    ``fidelity`` and the run facts listed in ``docs/results.md``.  Missing
    numbers are NaN (floats) or <NA> (integers).  When a case was run more than
    once, only its latest record is kept unless ``superseded=True``.
    """
    path = Path(path)
    jpath = journal_path(path)
    if dirty_path(path).exists() and jpath.exists():
        # An HDF5 append is under way (a sweep is running) or was cut short: the
        # journal, written first, is complete and never torn.
        cols = {k: _column_values(k, _read_journal(jpath)) for k in COLUMN_NAMES}
    elif not path.exists():
        if jpath.exists():
            warnings.warn(f"{path} is missing; reading its journal {jpath.name}.", stacklevel=2)
            cols = {k: _column_values(k, _read_journal(jpath)) for k in COLUMN_NAMES}
        else:
            raise StoreError(f"results file {str(path)!r} does not exist.")
    else:
        try:
            cols = _h5_read_columns(path)
        except StoreError:
            raise
        except Exception as err:
            if not h5py.is_hdf5(path) and not jpath.exists():
                raise StoreError(
                    f"{path} is not an HDF5 file; give a results file written by `cupflow sweep`."
                ) from err
            if not jpath.exists():
                raise StoreError(f"{path} is damaged ({err}) and has no journal to rebuild it from.") from err
            warnings.warn(
                f"{path} is damaged ({err}); reading its journal {jpath.name}. Re-run the sweep to rebuild it.",
                stacklevel=2,
            )
            cols = {k: _column_values(k, _read_journal(jpath)) for k in COLUMN_NAMES}
    df = _frame(cols)
    if not superseded and len(df):
        df = df.drop_duplicates("case_id", keep="last").reset_index(drop=True)
    return df


def export_csv(path: str | Path, out: str | Path | None = None, *, superseded: bool = False) -> str:
    """Write the results as CSV to ``out`` (returns the CSV text when out is None)."""
    df = read_results(path, superseded=superseded)
    if out is None:
        return df.to_csv(index=False)
    try:
        df.to_csv(out, index=False)
    except OSError as err:
        raise StoreError(f"cannot write {out}: {err.strerror or err}") from err
    return ""
