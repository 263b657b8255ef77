"""Appendable tables inside a scan record: rows that must reach the disk as they happen.

A *table* is a group of 1-D column datasets of equal length, created with the record's layout
(SWMR allows no new object later) at length 0 and unlimited, plus ``n_rows``, the number of
rows safely on disk (``/entry/samples/n_committed``'s rule: every append writes the columns,
flushes, then ``n_rows``, and flushes again, so ``n_rows`` never claims a row that is not
there).  The group has the attribute ``table = "rows"``; readers take the first ``n_rows``
rows of each column (:func:`spm_scan.records.nexus._read_items`).  ``explore`` keeps its
features, candidates, climbs, segments and reference locks in such tables: a killed run keeps
every row it appended.

Columns are float64 (``f``), int64 (``i``) or fixed-length UTF-8 strings (``s<bytes>``; SWMR
cannot append variable-length data); units come from the column's name (``x_nm`` -> nm).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import h5py
import numpy as np

from spm_scan.base.errors import ConfigError
from spm_scan.records.nexus import _check_name, _fit_utf8, units_of

__all__ = ["TABLE_ATTR", "TableSpec", "append_rows", "create_table", "overwrite_column"]

TABLE_ATTR = "table"
"""Group attribute marking a table (value ``"rows"``)."""

TableSpec = Sequence[tuple[str, str]]
"""A table's columns: ``(name, kind)`` with kind ``f``, ``i`` or ``s<bytes>``."""


def _dtype(kind: str) -> Any:
    if kind == "f":
        return np.float64
    if kind == "i":
        return np.int64
    if kind.startswith("s") and kind[1:].isdigit() and int(kind[1:]) > 0:
        return h5py.string_dtype("utf-8", length=int(kind[1:]))
    raise ConfigError(f"table column kind: expected 'f', 'i' or 's<bytes>', got {kind!r}")


def create_table(parent: h5py.Group, name: str, columns: TableSpec) -> h5py.Group:
    """Create the table ``parent/name`` (``name`` may hold one ``/``: a subgroup of a new or
    existing group) with ``columns``, empty."""
    for part in name.split("/"):
        _check_name("table", part)
    g = parent.create_group(name)  # and the group above it, if new
    if "/" in name and "NX_class" not in g.parent.attrs:
        g.parent.attrs["NX_class"] = "NXcollection"
    g.attrs["NX_class"] = "NXcollection"
    g.attrs[TABLE_ATTR] = "rows"
    seen = set()
    for col, kind in columns:
        _check_name(f"{name} column", col)
        if col in seen or col == "n_rows":
            raise ConfigError(f"table {name}: column {col!r} given twice or reserved")
        seen.add(col)
        ds = g.create_dataset(col, shape=(0,), maxshape=(None,), chunks=(64,), dtype=_dtype(kind))
        units = units_of(col)
        if units is not None:
            ds.attrs["units"] = units
    g.create_dataset("n_rows", data=np.int64(0))
    return g


def append_rows(group: h5py.Group, rows: Mapping[str, Any]) -> int:
    """Append rows to a table: ``rows`` maps each column to a value or a 1-D sequence (all of
    one length; a missing column is NaN, -1 or ""); columns, flush, ``n_rows``, flush.
    Returns the table's row count."""
    names = [k for k, v in group.items() if isinstance(v, h5py.Dataset) and k != "n_rows"]
    unknown = sorted(set(rows) - set(names))
    if unknown:
        raise ConfigError(f"table {group.name}: no column {unknown[0]!r}")
    arrays = {k: np.atleast_1d(np.asarray(v, dtype=object)) for k, v in rows.items()}
    lengths = {a.shape[0] for a in arrays.values()}
    if len(lengths) > 1:
        raise ConfigError(f"table {group.name}: columns of different lengths {sorted(lengths)}")
    m = lengths.pop() if lengths else 0
    if m == 0:
        return int(group["n_rows"][()])
    n0 = int(group["n_rows"][()])
    for name in names:
        ds = group[name]
        if ds.dtype.kind in "SO" or h5py.check_string_dtype(ds.dtype) is not None:
            size = h5py.check_string_dtype(ds.dtype).length or 256
            col = arrays.get(name, np.full(m, "", dtype=object))
            data = np.array([_fit_utf8(str(v), size) for v in col], dtype=ds.dtype)
        elif ds.dtype.kind == "i":
            col = arrays.get(name, np.full(m, -1, dtype=object))
            data = np.array([int(v) for v in col], dtype=np.int64)
        else:
            col = arrays.get(name, np.full(m, np.nan, dtype=object))
            data = np.array([float(v) for v in col], dtype=np.float64)
        ds.resize((n0 + m,))
        ds[n0 : n0 + m] = data
    group.file.flush()
    group["n_rows"][()] = np.int64(n0 + m)
    group.file.flush()
    return n0 + m


def overwrite_column(group: h5py.Group, name: str, values: Any) -> None:
    """Replace the first ``len(values)`` rows of a float column (SWMR allows overwriting)."""
    v = np.asarray(values, dtype=np.float64)
    ds = group[name]
    n = min(v.size, ds.shape[0])
    if n:
        ds[:n] = v[:n]
