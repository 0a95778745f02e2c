"""The HDF5 half of the results file: create, check the schema, append, read columns."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from cupflow.errors import StoreError
from cupflow.store.schema import (
    COLUMN_KINDS,
    COLUMN_NAMES,
    COLUMNS,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    column_description,
    column_values,
    utcnow,
)
from cupflow.version import __version__

CHUNK = 256


class Damaged(Exception):
    """The HDF5 file opened but its columns are inconsistent."""


def h5_dtype(kind: str) -> Any:
    return h5py.string_dtype("utf-8") if kind == "str" else np.dtype(kind)


#: Root attributes every file has (the rest describe how its cases were made: ``metadata``).
BASE_ATTRIBUTES = ("schema", "schema_version", "n_cases", "created", "cupflow_version")


def create_file(path: Path, metadata: Mapping[str, str] | None = None) -> None:
    """A new, empty results file; ``metadata`` becomes root attributes (text)."""
    with h5py.File(path, "w") as f:
        f.attrs["schema"] = SCHEMA_NAME
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["n_cases"] = 0
        f.attrs["created"] = utcnow()
        f.attrs["cupflow_version"] = __version__
        for key, value in (metadata or {}).items():
            if key not in BASE_ATTRIBUTES:
                f.attrs[key] = value
        g = f.create_group("cases")
        for name, kind, unit in COLUMNS:
            ds = g.create_dataset(name, shape=(0,), maxshape=(None,), chunks=(CHUNK,), dtype=h5_dtype(kind))
            describe_column(ds, name, unit)


def describe_column(ds: h5py.Dataset, name: str, unit: str) -> None:
    if unit:
        ds.attrs["units"] = unit
    ds.attrs["description"] = column_description(name)


def read_metadata(path: Path) -> dict[str, Any]:
    """The root attributes (text and numbers) and each column's ``units`` and ``description``."""
    with open_read(path) as f:
        out: dict[str, Any] = {k: _plain(v) for k, v in f.attrs.items()}
        cases = f.get("cases")
        columns = {}
        for name in COLUMN_NAMES if cases is not None else ():
            if name in cases:
                attrs = cases[name].attrs
                columns[name] = {k: _plain(attrs[k]) for k in ("units", "description") if k in attrs}
        out["columns"] = columns
        return out


def write_metadata(path: Path, metadata: Mapping[str, str]) -> None:
    """Set root attributes, and the columns' descriptions where they are missing (an older file)."""
    with h5py.File(path, "a") as f:
        check_schema(f, path)
        for key, value in metadata.items():
            if key not in BASE_ATTRIBUTES:
                f.attrs[key] = value
        g = f["cases"]
        for name, _kind, unit in COLUMNS:
            if name in g and "description" not in g[name].attrs:
                describe_column(g[name], name, unit)
        f.flush()


def _plain(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def check_schema(f: h5py.File, path: Path) -> None:
    name = f.attrs.get("schema")
    if isinstance(name, bytes):
        name = name.decode()
    if name != SCHEMA_NAME:
        raise StoreError(
            f"{path} is an HDF5 file but not a cupflow results file (its schema attribute is {name!r}, "
            f"expected {SCHEMA_NAME!r}); give a results file written by `cupflow sweep`."
        )
    version = int(f.attrs.get("schema_version", -1))
    if not 1 <= version <= SCHEMA_VERSION:
        raise StoreError(
            f"{path} uses results schema version {version}; this cupflow ({__version__}) reads versions "
            f"1 to {SCHEMA_VERSION}. Use a matching cupflow or re-run the sweep into a new file."
        )


def h5_append(path: Path, records: Sequence[Mapping[str, Any]], metadata: Mapping[str, str] | None = None) -> None:
    """Append records (``metadata``: the root attributes of a file this creates)."""
    if not path.exists():
        create_file(path, metadata)
    with h5py.File(path, "a") as f:
        check_schema(f, path)
        g = f["cases"]
        n = int(f.attrs["n_cases"])
        m = len(records)
        for name, kind, unit in COLUMNS:
            if name not in g:  # a column added within the same schema version: missing in the older rows
                ds = g.create_dataset(name, shape=(n,), maxshape=(None,), chunks=(CHUNK,), dtype=h5_dtype(kind))
                if n:
                    ds[:n] = column_values(name, [{}] * n)
                describe_column(ds, name, unit)
            ds = g[name]
            ds.resize((n + m,))
            ds[n : n + m] = column_values(name, records)
        f.attrs["schema_version"] = SCHEMA_VERSION  # its missing columns were added above
        f.attrs["n_cases"] = n + m  # last: a write cut short leaves the old count
        f.flush()


def open_read(path: Path) -> h5py.File:
    """Open for reading, waiting out a writer's brief append (HDF5 file locking)."""
    for attempt in range(40):
        try:
            return h5py.File(path, "r")
        except OSError as err:
            if "lock" not in str(err).lower() or attempt == 39:
                raise
            time.sleep(0.05)
    raise AssertionError("unreachable")


def h5_read_columns(path: Path, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """The valid rows of every column (raises OSError/KeyError/... on a damaged file)."""
    with open_read(path) as f:
        check_schema(f, path)
        n = int(f.attrs["n_cases"])
        g = f["cases"]
        out: dict[str, np.ndarray] = {}
        for name in names or COLUMN_NAMES:
            kind = COLUMN_KINDS.get(name)
            if name not in g:
                out[name] = column_values(name, [{}] * n) if kind else np.full(n, None)
                continue
            ds = g[name]
            if ds.shape[0] < n:
                raise Damaged(f"{path}: column {name} holds {ds.shape[0]} rows, fewer than n_cases = {n}.")
            if kind == "str":
                out[name] = np.array(ds.asstr()[:n], dtype=object)
            else:
                out[name] = ds[:n]
        return out


def is_foreign(path: Path) -> bool:
    """True when path is a readable HDF5 file of another schema (never to be overwritten)."""
    try:
        with h5py.File(path, "r") as f:
            name = f.attrs.get("schema")
            if isinstance(name, bytes):
                name = name.decode()
            return name != SCHEMA_NAME
    except OSError:
        return False
