"""Appendable tables inside a scan record: rows that must reach the disk as they happen.

A *table* is a group of 1-D column datasets of equal length, created with the record's layout
(SWMR allows no new object later) at length 0 and unlimited, plus ``n_rows``, the number of
rows safely on disk (``/entry/samples/n_committed``'s rule: every append writes the columns,
flushes, then ``n_rows``, and flushes again, so ``n_rows`` never claims a row that is not
there).  The group has the attribute ``table = "rows"``; readers take the first ``n_rows``
rows of each column (:func:`spm_scan.records.nexus._read_items`).  A planner declares its
tables and fills them with events (:mod:`spm_scan.engine.events`, "Tables"); the scan writer
writes each event here at once (:class:`spm_scan.records.scan.ScanWriter`): a killed run keeps
every row it appended.  Rewriting rows (a count that grew, positions corrected at the end)
overwrites them in place, which SWMR permits.

Columns are float64 (``f``), int64 (``i``) or fixed-length UTF-8 strings (``s<bytes>``; SWMR
cannot append variable-length data); their units come from the one table
(:mod:`spm_scan.records.units`).
"""

from __future__ import annotations

from typing import Any

import h5py
import numpy as np

from spm_scan.base.errors import ConfigError
from spm_scan.engine.events import TableSpec
from spm_scan.records.nexus import _check_name, _fit_utf8, set_units

__all__ = ["TABLE_ATTR", "create_table", "table_length", "write_rows"]

TABLE_ATTR = "table"
"""Group attribute marking a table (value ``"rows"``)."""


def _dtype(kind: str) -> Any:
    if kind == "f":
        return np.float64
    if kind == "i":
        return np.int64
    if kind.startswith("s") and kind[1:].isdigit() and int(kind[1:]) > 0:
        return h5py.string_dtype("utf-8", length=int(kind[1:]))
    raise ConfigError(f"table column kind: expected 'f', 'i' or 's<bytes>', got {kind!r}")


def create_table(parent: h5py.Group, name: str, columns: TableSpec) -> h5py.Group:
    """Create the table ``parent/name`` (``name`` may hold ``/``: a subgroup of a new or
    existing group) with ``columns``, empty."""
    for part in name.split("/"):
        _check_name("table", part)
    g = parent.create_group(name)  # and the groups above it, if new
    up = g.parent
    while up.name != parent.name:
        up.attrs.setdefault("NX_class", "NXcollection")
        up = up.parent
    g.attrs["NX_class"] = "NXcollection"
    g.attrs[TABLE_ATTR] = "rows"
    seen = set()
    for col, kind in columns:
        _check_name(f"{name} column", col)
        if col in seen or col == "n_rows":
            raise ConfigError(f"table {name}: column {col!r} given twice or reserved")
        seen.add(col)
        ds = g.create_dataset(col, shape=(0,), maxshape=(None,), chunks=(64,), dtype=_dtype(kind))
        set_units(ds)
    set_units(g.create_dataset("n_rows", data=np.int64(0)))
    return g


def table_length(group: h5py.Group) -> int:
    """Rows committed to a table (its ``n_rows``)."""
    return int(group["n_rows"][()])


def write_rows(group: h5py.Group, where: np.ndarray | None, values: dict[str, np.ndarray]) -> int:
    """Commit a table event's rows (:func:`spm_scan.engine.events.table_rows`): appended
    (``where`` None: columns, flush, ``n_rows``, flush) or rewritten in place (``where``: the
    rows); returns the table's row count."""
    n0 = table_length(group)
    for col, v in values.items():
        ds = group[col]
        if h5py.check_string_dtype(ds.dtype) is not None:
            size = h5py.check_string_dtype(ds.dtype).length or 256
            data = np.array([_fit_utf8(str(x), size) for x in v], dtype=ds.dtype)
        else:
            data = np.asarray(v, dtype=ds.dtype)
        if where is None:
            ds.resize((n0 + data.shape[0],))
            ds[n0:] = data
        else:
            for k, row in enumerate(where):  # h5py's fancy writes want increasing indices
                ds[int(row)] = data[k]
    group.file.flush()
    if where is not None or not values:
        return n0
    n = n0 + len(next(iter(values.values())))
    group["n_rows"][()] = np.int64(n)
    group.file.flush()
    return n
