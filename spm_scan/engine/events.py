"""The data path of a run: documents to sinks (as bluesky's RunEngine emits them to callbacks).

A runner (:func:`spm_scan.engine.runner.run_scan`, the batch engine
:func:`spm_scan.engine.swarm.run_climbs`) hands every :class:`Sink` the run's documents in
order: :meth:`Sink.start` (what runs: the planner's description, the tick's path and period,
the budget), :meth:`Sink.append` for every block of rows (:data:`spm_scan.base.rows.ROW`),
:meth:`Sink.event` for every named event the planner emits (``probe``, ``design``, ``test``,
``lock``, ...) and the runner's own (``lock``: the record's lock at the end;
``instrument_end``: the stage's counters), and :meth:`Sink.close` with the exit status and a
one-line reason, however the run ends.  Sinks: the HDF5 record
(:class:`spm_scan.records.scan.ScanWriter`), :class:`MemorySink`, :class:`ProgressSink`.

:class:`EventGroups` folds the named events into the groups of a scan record: each name is a
group (``/entry/<name>``; a later document adds to it), the ``test`` events are the rows of
``/entry/lock_tests`` and ``lock`` is ``/entry/lock``.

Tables
------
A planner that keeps rows of its own as the run goes (``explore``: its features, candidates,
climbs) declares them (:class:`HasTables`: ``tables``, name -> columns); the runner hands the
declaration to the sinks in the start document (``tables``), and an event named after a table
is rows of it (:func:`table_rows`): its document maps columns to a value or a 1-D sequence,
appended in order (a missing column is NaN, -1 or ""); with :data:`ROWS_KEY` (row indices
below the rows so far) it rewrites those rows' given columns instead (a count that grew, a
position corrected at the end).  The HDF5 writer commits every such event at once, after the
samples so far (:class:`spm_scan.records.scan.ScanWriter`): a row survives ``kill -9``.
:class:`Emitter` is how a planner emits events at all: the queue the runner empties after
every block (:meth:`Emitter.events`) and the run's last ones (:meth:`Emitter.final_events`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from spm_scan.base.errors import ConfigError
from spm_scan.base.rows import COL_T_S, ROW
from spm_scan.engine.lock import lock_test_columns

__all__ = [
    "LOCK_TESTS",
    "ROWS_KEY",
    "Emitter",
    "EventGroups",
    "HasTables",
    "MemorySink",
    "ProgressSink",
    "Sink",
    "TableSpec",
    "table_rows",
]

#: the group of a record that holds the ``test`` events, one row each
LOCK_TESTS = "lock_tests"


#: a table event's key holding the indices of the rows it rewrites (none: it appends)
ROWS_KEY = "row"

TableSpec = tuple[tuple[str, str], ...]
"""A table's columns: ``(name, kind)``, kind ``f`` (float64), ``i`` (int64) or ``s<bytes>`` (a
UTF-8 string of at most that many bytes: SWMR appends fixed-length data only)."""


@runtime_checkable
class HasTables(Protocol):
    """A planner whose events fill tables (the module docstring): their names and columns."""

    @property
    def tables(self) -> Mapping[str, TableSpec]: ...


def _kind_dtype(kind: str) -> Any:
    if kind == "f":
        return np.float64
    if kind == "i":
        return np.int64
    if kind.startswith("s") and kind[1:].isdigit() and int(kind[1:]) > 0:
        return object
    raise ConfigError(f"table column kind: expected 'f', 'i' or 's<bytes>', got {kind!r}")


_FILL = {"f": math.nan, "i": -1}


def table_rows(
    name: str, columns: TableSpec, document: Mapping[str, Any], n_rows: int
) -> tuple[np.ndarray | None, dict[str, np.ndarray]]:
    """The rows one table event holds (the module docstring), checked against the table.

    Parameters
    ----------
    name : str
        The table (for messages).
    columns : TableSpec
        Its columns.
    document : Mapping
        The event: column -> a 1-D sequence (all of one length) or a single value (each
        row's), and optionally :data:`ROWS_KEY` -> the row indices rewritten.
    n_rows : int
        Rows the table holds so far.

    Returns
    -------
    rows : ndarray of int64, shape (m,), or None
        The rows rewritten (None: ``m`` rows appended).
    values : dict of str to ndarray, shape (m,)
        float64, int64 or str (object) arrays: every column when appending, the given ones
        when rewriting.
    """
    kinds = dict(columns)
    given = {k: v for k, v in document.items() if k != ROWS_KEY}
    unknown = sorted(set(given) - set(kinds))
    if unknown:
        raise ConfigError(f"table {name}: no column {unknown[0]!r}")
    arrays = {k: np.asarray(v, dtype=object) for k, v in given.items()}
    where = None
    if ROWS_KEY in document:
        where = np.atleast_1d(np.asarray(document[ROWS_KEY], dtype=np.int64))
        if where.size and not (0 <= int(where.min()) and int(where.max()) < n_rows):
            raise ConfigError(f"table {name}: rows {where.tolist()} not among its {n_rows}")
    shapes = [a.shape for a in arrays.values() if a.ndim] + (
        [where.shape] if where is not None else []
    )
    if len(set(shapes)) > 1 or any(len(sh) != 1 for sh in shapes):
        raise ConfigError(f"table {name}: columns of different shapes {sorted(set(shapes))}")
    m = shapes[0][0] if shapes else 1  # single values: one row (or each row's, beside others)
    arrays = {k: np.full(m, a.item(), dtype=object) if not a.ndim else a for k, a in arrays.items()}
    out: dict[str, np.ndarray] = {}
    for col, kind in columns:
        if col not in arrays and where is not None:
            continue
        dtype = _kind_dtype(kind)
        if dtype is object:
            v = arrays.get(col, np.full(m, "", dtype=object))
            out[col] = np.array([str(x) for x in v], dtype=object)
        else:
            v = arrays.get(col, np.full(m, _FILL[kind], dtype=object))
            out[col] = np.asarray([dtype(x) for x in v], dtype=dtype)
    return where, out


class Emitter:
    """How a planner emits named events: a queue the runner empties after every block
    (:meth:`events`), and the events of the run's end (:meth:`final_events`)."""

    def __init__(self) -> None:
        self._events: list[tuple[str, dict[str, Any]]] = []

    def emit(self, name: str, document: dict[str, Any]) -> None:
        """A named event for the sinks (``probe``, ``design``, ``test``, a table's rows...)."""
        self._events.append((name, document))

    def events(self) -> list[tuple[str, dict[str, Any]]]:
        """The named events emitted since the last call (``(name, document)``, oldest first)."""
        out, self._events = self._events, []
        return out

    def final_events(self) -> list[tuple[str, dict[str, Any]]]:
        """Events of the run's end (summaries of the whole run), emitted by the runner at stop."""
        return []


class Sink(Protocol):
    """Receives a run's documents: start, rows, named events, close."""

    def start(self, document: Mapping[str, Any]) -> None: ...

    def append(self, block: np.ndarray) -> None: ...

    def event(self, name: str, document: Mapping[str, Any]) -> None: ...

    def close(self, exit_status: str, reason: str = "") -> None: ...


class EventGroups:
    """Named events folded into a record's groups (see the module docstring); a declared
    table's events into its columns."""

    def __init__(self) -> None:
        self.lock: dict[str, Any] | None = None
        self.groups: dict[str, dict[str, Any]] = {}
        self.tables: dict[str, TableSpec] = {}
        self._tests: list[dict[str, Any]] = []

    def declare(self, tables: Mapping[str, TableSpec]) -> None:
        """The run's tables (its start document's ``tables``), each empty."""
        for name, columns in tables.items():
            self.tables[name] = tuple(columns)
            self.groups[name] = {c: np.empty(0, dtype=_kind_dtype(k)) for c, k in self.tables[name]}

    def add(self, name: str, document: Mapping[str, Any]) -> str | None:
        """Fold one event in; returns the group it updated (None: the lock)."""
        if name in self.tables:
            table = self.groups[name]
            n = len(next(iter(table.values()))) if table else 0
            where, values = table_rows(name, self.tables[name], document, n)
            for col, v in values.items():
                if where is None:
                    table[col] = np.concatenate([table[col], v])
                else:
                    table[col][where] = v
            return name
        if name == "lock":
            self.lock = dict(document)
            return None
        if name == "test":
            self._tests.append(dict(document))
            self.groups[LOCK_TESTS] = lock_test_columns(self._tests)
            return LOCK_TESTS
        self.groups[name] = {**self.groups.get(name, {}), **document}
        return name


class MemorySink:
    """Keeps every row and event in memory (figures, tests); use the HDF5 writer for long scans."""

    def __init__(self) -> None:
        self._blocks: list[np.ndarray] = []
        self.started: dict[str, Any] = {}
        self.events: list[tuple[str, dict[str, Any]]] = []
        self._groups = EventGroups()
        self.exit_status: str | None = None
        self.reason = ""

    def start(self, document: Mapping[str, Any]) -> None:
        self.started = dict(document)
        self._groups.declare(document.get("tables", {}))

    def append(self, block: np.ndarray) -> None:
        self._blocks.append(np.array(block, copy=True))

    def event(self, name: str, document: Mapping[str, Any]) -> None:
        self.events.append((name, dict(document)))
        self._groups.add(name, document)

    def close(self, exit_status: str, reason: str = "") -> None:
        self.exit_status = exit_status
        self.reason = reason

    @property
    def rows(self) -> np.ndarray:
        """All rows so far, shape ``(n, 8)``."""
        return np.concatenate(self._blocks) if self._blocks else np.empty((0, len(ROW)))

    @property
    def lock(self) -> dict[str, Any] | None:
        """The last ``lock`` event (the record's lock once the run ended), or None."""
        return self._groups.lock

    @property
    def groups(self) -> dict[str, dict[str, Any]]:
        """The events as a record's groups (``probe``, ``design``, ``lock_tests``, ...)."""
        return self._groups.groups


class ProgressSink:
    """Reports the simulated time of the last row of every block, s (a run's progress)."""

    def __init__(self, report: Callable[[float], None]) -> None:
        self._report = report

    def start(self, document: Mapping[str, Any]) -> None:
        pass

    def append(self, block: np.ndarray) -> None:
        if block.shape[0]:
            self._report(float(block[-1, COL_T_S]))

    def event(self, name: str, document: Mapping[str, Any]) -> None:
        pass

    def close(self, exit_status: str, reason: str = "") -> None:
        pass
