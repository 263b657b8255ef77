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
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np

from spm_scan.base.rows import COL_T_S, ROW
from spm_scan.engine.lock import lock_test_columns

__all__ = [
    "LOCK_TESTS",
    "EventGroups",
    "MemorySink",
    "ProgressSink",
    "Sink",
]

#: the group of a record that holds the ``test`` events, one row each
LOCK_TESTS = "lock_tests"


class Sink(Protocol):
    """Receives a run's documents: start, rows, named events, close."""

    def start(self, document: Mapping[str, Any]) -> None: ...

    def append(self, block: np.ndarray) -> None: ...

    def event(self, name: str, document: Mapping[str, Any]) -> None: ...

    def close(self, exit_status: str, reason: str = "") -> None: ...


class EventGroups:
    """Named events folded into a record's groups (see the module docstring)."""

    def __init__(self) -> None:
        self.lock: dict[str, Any] | None = None
        self.groups: dict[str, dict[str, Any]] = {}
        self._tests: list[dict[str, Any]] = []

    def add(self, name: str, document: Mapping[str, Any]) -> str | None:
        """Fold one event in; returns the group it updated (None: the lock)."""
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
