"""The HDF5 scan record: a crash-safe streaming writer (:class:`ScanWriter`) and a reader.

The record's paths (an external contract: outside tools read them) are those of
:mod:`spm_scan.records.scan_layout`; reading it back is :mod:`spm_scan.records.scan_reader`
(:func:`read_scan`, re-exported here).

Writing protocol
----------------
The file is created with ``libver=('v110', 'v110')`` as a sibling ``<name>.<run_uid>.creating``,
the whole layout is created, SWMR mode is switched on, and only then is the file moved
to its name (exclusively, by a hard link, unless ``overwrite``): a crash while the layout is
built leaves an orphan ``*.creating`` file, never an unreadable record.  From then on the writer only
appends along unlimited dimensions and overwrites existing data, the two operations SWMR
permits.  Rows are buffered in RAM up to ``page_rows`` and written as a page; every page
write is ``columns -> flush -> n_committed -> flush``, so ``n_committed`` never claims a row
that is not on disk.  A page is also written whenever ``flush_interval_s`` has elapsed since
the last flush; that check runs on every :meth:`ScanWriter.append` (there is no timer thread:
h5py must not be driven from two threads), so the guarantee "on disk within
``flush_interval_s``" holds as long as the caller appends at least every control block, which
the runner does.  :meth:`ScanWriter.flush` forces it.  Flushes hand the data to the operating
system (they survive a killed process); they do not ``fsync`` (no power-loss guarantee).

How absence is represented (and why)
------------------------------------
SWMR forbids creating objects once it is on, and a file that HDF5 had open for writing
*without* SWMR is unreadable after a crash (its superblock keeps the "open for write" flag;
only ``h5clear --status`` or :func:`recover_scan` (``spm-scan recover``) removes it - measured
with HDF5 2.0).  Re-opening the file in
``r+`` at the end to add the final items would therefore turn a crash during close into a
lost record.  So:

* ``exit_status``, ``end_time`` and ``reason`` are pre-created 1-D fixed-length UTF-8 string
  datasets of shape ``(0,)`` (unlimited maxshape); :meth:`ScanWriter.close` resizes each to
  ``(1,)`` and fills it, ``exit_status`` last.  Length 0 means absent: the reader returns
  ``None`` (``reason`` then reads as ``""``).  A run that was killed has no ``exit_status``.
* ``/entry/lock`` is pre-created with ``present = 0`` and the six standard fields at length 0;
  :meth:`ScanWriter.close` fills them and sets ``present = 1``.  The reader returns
  ``lock=None`` unless ``present == 1``.
* Only items that need *new* objects (extra groups from :meth:`ScanWriter.set_extra`: every
  climb's ``probe``, ``design`` and ``lock_tests``; lock fields beyond the standard six)
  cannot be written under SWMR: SWMR's ordered flushes cover appends and overwrites only, an
  object created under it may be half on disk when the writer dies.  So close first
  finishes the SWMR file (everything but ``reason`` and ``exit_status``) and closes it.
  Where the disk has room for a copy, it copies it to a temporary sibling, adds the new
  objects and ``exit_status`` to the copy without SWMR, and atomically renames the copy over
  the original: a crash at any instant leaves a readable record, either the original without
  ``exit_status`` (plus an orphan ``*.partial`` file) or the finished one; the rename gives
  the finished file a new inode (a reader that kept the old file open sees the unfinished
  record until it reopens).  Where the disk has no room for the copy (a full disk at close
  lost the exit status), the objects are added in place, which needs only their own few
  kilobytes: a crash in those milliseconds leaves the file open for writing without SWMR
  (``spm-scan recover`` clears it).  HDF5 has no way to add an object to a file
  transactionally; the copy is the price of crash safety at close, paid only while the disk
  can pay it.

Readers open with ``swmr=True`` while a run is being written and after a crash
(:mod:`spm_scan.records.scan_reader`).

While it records, the writer holds a shared ``flock`` on the file (taken once SWMR is on,
released when the file is closed; the kernel drops it when the process dies), which SWMR
readers share and ``recover`` needs exclusively: ``recover`` refuses a live record.

Only :mod:`spm_scan.records` imports :mod:`h5py`.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import shutil
import socket
import time
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from spm_scan.base import signals
from spm_scan.base.errors import ConfigError, RecordingError, Terminated, check_positive
from spm_scan.base.files import refuse_to_replace, sibling
from spm_scan.base.rows import LONG_NAMES, ROW, UNITS
from spm_scan.engine.events import EventGroups, TableSpec, table_rows
from spm_scan.records.atomic import ClosesOnExit, _publish
from spm_scan.records.nexus import (
    CHUNK_ROWS,
    PROGRAM_NAME,
    _check_items,
    _check_name,
    _fit_utf8,
    _one_line,
    _optional_string_dataset,
    _program_version,
    _set_one,
    _space_hint,
    _to_json,
    _utc_now,
    _write_items,
    set_units,
)
from spm_scan.records.opening import hold_writer_lock
from spm_scan.records.scan_layout import (
    _META_GROUPS,
    _REASON_BYTES,
    _RESERVED,
    _STATUS_BYTES,
    _TIME_BYTES,
    _TOP_LEVEL,
    EXIT_STATUSES,
    LOCK_FIELDS,
)
from spm_scan.records.scan_reader import ScanRecord, read_scan
from spm_scan.records.tables import create_table, table_length, write_rows

__all__ = [
    "EXIT_STATUSES",
    "LOCK_FIELDS",
    "ScanRecord",
    "ScanWriter",
    "read_scan",
]

logger = logging.getLogger(__name__)

_clock = time.monotonic  # module-level so tests can substitute a fake clock

COPY_HEADROOM_BYTES = 16 << 20
"""Free space beyond the record's size for which closing copies it (crash-safe) rather than
adding its final groups in place."""
NO_SPACE = frozenset({errno.ENOSPC, errno.EFBIG, errno.EDQUOT})
"""The errors of a copy that found no room: the close then writes in place."""


def _final_status(exit_status: str, reason: str) -> tuple[str, str]:
    """The status a record closes with: ``abort`` once Ctrl-C or SIGTERM came (a success
    cut short by a signal during its close is not a success)."""
    lost = signals.pending()
    if lost is None or exit_status != "success":
        return exit_status, reason
    why = "terminated (SIGTERM)" if isinstance(lost, Terminated) else "interrupted (Ctrl-C)"
    return "abort", f"{why} while closing; {reason}" if reason else f"{why} while closing"


class ScanWriter(ClosesOnExit):
    """Streaming, crash-safe writer of one scan record (SWMR HDF5).

    Parameters
    ----------
    path : str or os.PathLike
        File to create.  Its folder must exist.
    config : Mapping
        Full run configuration, stored as ``/entry/config_json`` (must be JSON-serialisable;
        numpy values and paths are converted).
    instrument, sample, controller : Mapping
        Metadata written to ``/entry/instrument`` (NXinstrument), ``/entry/sample``
        (NXsample) and ``/entry/controller`` (NXcollection), one dataset per key.
    overwrite : bool, default False
        Replace an existing file instead of refusing to (``--overwrite`` in the CLI).
    flush_interval_s : float, default 1.0
        Buffered rows older than this (s) are written by the next :meth:`append`.  0 writes on
        every append.
    page_rows : int, default 8192
        Rows buffered in RAM before a page is written; bounds the writer's memory.
    tables : Mapping[str, TableSpec], optional
        Appendable tables created with the layout under ``/entry/<name>`` (``name`` may be
        ``group/table``), filled by the run's events of their names (:meth:`event`), each
        committed at once (:mod:`spm_scan.records.tables`).

    Raises
    ------
    RecordingError
        The file exists (and ``overwrite`` is false), its folder is missing, or HDF5 fails.
    ConfigError
        An argument or a metadata value is invalid.

    Notes
    -----
    Use as a context manager: leaving the block normally closes with ``"success"``, through
    :class:`KeyboardInterrupt` with ``"abort"`` and through any other exception with
    ``"fail"`` (reason: the exception, on one line), unless :meth:`close` was already called.
    Not thread-safe: call it from one thread.
    """

    _exit_what = "the record"
    _exit_log = logger

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        config: Mapping[str, Any],
        instrument: Mapping[str, Any],
        sample: Mapping[str, Any],
        controller: Mapping[str, Any],
        overwrite: bool = False,
        flush_interval_s: float = 1.0,
        page_rows: int = 8192,
        tables: Mapping[str, TableSpec] | None = None,
    ) -> None:
        self._path = Path(path)
        self._tables: dict[str, TableSpec] = {k: tuple(v) for k, v in (tables or {}).items()}
        for name in self._tables:
            if name.split("/")[0] in _RESERVED | _TOP_LEVEL:
                raise ConfigError(f"tables: {name!r} is one of the record's own names")
        self._flush_interval_s = check_positive(
            "flush_interval_s", flush_interval_s, allow_zero=True
        )
        if (
            isinstance(page_rows, bool)
            or not isinstance(page_rows, (int, np.integer))
            or page_rows < 1
        ):
            raise ConfigError(f"page_rows: expected an integer >= 1, got {page_rows!r}")
        self._page_rows = int(page_rows)
        for name, value in (
            ("config", config),
            ("instrument", instrument),
            ("sample", sample),
            ("controller", controller),
        ):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{name}: expected a mapping, got {type(value).__name__}")
        config_json = _to_json("config", dict(config))

        self._buffer = np.empty((len(ROW), self._page_rows), dtype=np.float64)
        self._n_buffered = 0
        self._n_committed = 0
        self._lock: dict[str, float] | None = None
        self._extras: dict[str, tuple[str, dict[str, Any]]] = {}
        self._groups = EventGroups()
        self._closed = False
        self._write_failed = False
        self._lock_fd: int | None = None
        self._run_uid = uuid.uuid4().hex
        self._file = self._create(overwrite, config_json, instrument, sample, controller)
        self._last_flush = _clock()
        logger.info("recording scan %s to %s", self._run_uid, self._path)

    # -- creation ---------------------------------------------------------------------------

    def _create(
        self,
        overwrite: bool,
        config_json: str,
        instrument: Mapping[str, Any],
        sample: Mapping[str, Any],
        controller: Mapping[str, Any],
    ) -> h5py.File:
        path = self._path
        if not path.parent.is_dir():
            raise RecordingError(f"{path}: folder {path.parent} does not exist")
        if os.path.lexists(path) and not overwrite:
            raise RecordingError(f"{path}: exists; pass --overwrite to replace it")
        if overwrite:  # never a device, a FIFO, or a record a live scan is writing
            refuse_to_replace(path, RecordingError)
        # The layout is built in a sibling file and published under ``path`` only once SWMR
        # is on: a crash while the layout is created (HDF5 open without SWMR) leaves an
        # orphan ``*.creating`` file, never an unreadable ``path``.  The open file keeps
        # its descriptor across the rename.
        creating = sibling(path, suffix=f".{self._run_uid}.creating")
        try:
            # No raw-data chunk cache: pages are whole chunks, written once; under SWMR with
            # gzip the default cache kept every compressed chunk resident (measured: +30 B per
            # row, 300 MB per 10^7 rows; with rdcc_nbytes=0, +3.6 B per row).
            f = h5py.File(creating, "x", libver=("v110", "v110"), rdcc_nbytes=0)
        except OSError as exc:
            raise RecordingError(f"{path}: cannot create the scan file: {exc}") from exc
        try:
            self._layout(f, config_json, instrument, sample, controller)
            f.swmr_mode = True
            f.flush()
            # HDF5 released its own lock when SWMR writing started; this one says "live"
            # from before the file has its name until it is closed.
            self._lock_fd = hold_writer_lock(creating)
            _publish(creating, path, overwrite)
        except BaseException:
            self._release_lock()
            f.close()
            with contextlib.suppress(OSError):
                creating.unlink()
            raise
        return f

    def _layout(
        self,
        f: h5py.File,
        config_json: str,
        instrument: Mapping[str, Any],
        sample: Mapping[str, Any],
        controller: Mapping[str, Any],
    ) -> None:
        """Create every object of the record (SWMR allows no new object afterwards)."""
        vlen = h5py.string_dtype("utf-8")
        f.attrs["NX_class"] = "NXroot"
        f.attrs["default"] = "entry"
        f.attrs["creator"] = PROGRAM_NAME
        f.attrs["HDF5_Version"] = h5py.version.hdf5_version
        f.attrs["h5py_version"] = h5py.version.version

        entry = f.create_group("entry")
        entry.attrs["NX_class"] = "NXentry"
        entry.attrs["default"] = "samples"
        entry.attrs["writer_pid"] = np.int64(os.getpid())
        entry.attrs["writer_host"] = socket.gethostname()
        entry.create_dataset("run_uid", data=self._run_uid, dtype=vlen)
        entry.create_dataset("start_time", data=_utc_now(), dtype=vlen)
        _optional_string_dataset(entry, "end_time", _TIME_BYTES)
        _optional_string_dataset(entry, "exit_status", _STATUS_BYTES)
        _optional_string_dataset(entry, "reason", _REASON_BYTES)
        entry.create_dataset("config_json", data=config_json, dtype=vlen)
        prog = entry.create_dataset("program_name", data=PROGRAM_NAME, dtype=vlen)
        prog.attrs["version"] = _program_version()

        samples = entry.create_group("samples")
        samples.attrs["NX_class"] = "NXdata"
        samples.attrs["signal"] = "z_nm"
        samples.attrs["axes"] = ["x_nm", "y_nm"]
        # Scattered data: both coordinates index the one sample dimension.
        samples.attrs["x_nm_indices"] = 0
        samples.attrs["y_nm_indices"] = 0
        self._columns: list[h5py.Dataset] = []
        for name in ROW:
            ds = samples.create_dataset(
                name,
                shape=(0,),
                maxshape=(None,),
                chunks=(CHUNK_ROWS,),
                dtype=np.float64,
                compression="gzip",
                compression_opts=4,
                shuffle=True,
            )
            ds.attrs["units"] = UNITS[name]
            ds.attrs["long_name"] = LONG_NAMES[name]
            self._columns.append(ds)
        self._ds_committed = samples.create_dataset("n_committed", data=np.int64(0))
        set_units(self._ds_committed)
        self._ds_committed.attrs["long_name"] = "rows safely on disk (trust rows < n_committed)"

        for name, items in (
            ("instrument", instrument),
            ("sample", sample),
            ("controller", controller),
        ):
            group = entry.create_group(name)
            group.attrs["NX_class"] = _META_GROUPS[name]
            _write_items(group, items, name)

        lock = entry.create_group("lock")
        lock.attrs["NX_class"] = "NXcollection"
        set_units(lock.create_dataset("present", data=np.int8(0)))
        for name in LOCK_FIELDS:
            set_units(
                lock.create_dataset(
                    name, shape=(0,), maxshape=(None,), chunks=(1,), dtype=np.float64
                )
            )
        for name, columns in self._tables.items():
            create_table(entry, name, columns)

    # -- properties -------------------------------------------------------------------------

    @property
    def path(self) -> Path:
        """The record's file."""
        return self._path

    @property
    def run_uid(self) -> str:
        """The run's uuid4 hex, as in ``/entry/run_uid``."""
        return self._run_uid

    @property
    def rows_committed(self) -> int:
        """Rows safely on disk (the value of ``/entry/samples/n_committed``)."""
        return self._n_committed

    @property
    def rows_buffered(self) -> int:
        """Rows held in RAM, not yet written (never more than ``page_rows``)."""
        return self._n_buffered

    @property
    def page_rows(self) -> int:
        """Capacity of the RAM buffer (rows)."""
        return self._page_rows

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has run."""
        return self._closed

    # -- streaming --------------------------------------------------------------------------

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise RecordingError(f"{self._path}: cannot {what}: the record is closed")

    def append(self, block: np.ndarray) -> None:
        """Append sample rows.

        Parameters
        ----------
        block : numpy.ndarray, shape (n, 8)
            Rows in :data:`spm_scan.base.rows.ROW` order and units (converted to float64).  A 1-D array of
            length 8 is one row.

        Notes
        -----
        Rows are buffered; a page is written when ``page_rows`` rows are buffered, and the
        buffer is written whenever ``flush_interval_s`` has elapsed since the last flush
        (checked on every call).
        """
        self._check_open("append")
        arr = np.asarray(block, dtype=np.float64)
        if arr.ndim == 1 and arr.shape[0] == len(ROW):
            arr = arr[np.newaxis, :]
        if arr.ndim != 2 or arr.shape[1] != len(ROW):
            raise ConfigError(
                f"block: expected shape (n, {len(ROW)}) in ROW order, got {np.shape(block)}"
            )
        n = arr.shape[0]
        start = 0
        page = self._page_rows
        while start < n:
            if self._n_buffered == 0 and n - start >= page:
                # Whole pages straight from the caller's block: no copy through the buffer.
                stop = start + (n - start) // page * page
                self._write_rows(arr[start:stop].T)
                start = stop
                continue
            take = min(page - self._n_buffered, n - start)
            self._buffer[:, self._n_buffered : self._n_buffered + take] = arr[
                start : start + take
            ].T
            self._n_buffered += take
            start += take
            if self._n_buffered == page:
                self._write_buffer()
        if self._n_buffered and _clock() - self._last_flush >= self._flush_interval_s:
            self._write_buffer()

    def flush(self) -> None:
        """Write the buffered rows, update ``n_committed`` and flush the file."""
        self._check_open("flush")
        if self._n_buffered:
            self._write_buffer()
        else:
            self._hdf5_flush()
            self._last_flush = _clock()

    def write_table(self, table: str, document: Mapping[str, Any]) -> int:
        """Commit one event's rows of ``/entry/<table>`` (:func:`spm_scan.engine.events.
        table_rows`: appended, or rewritten with ``row``) after the samples buffered so far (a
        row that points at sample rows finds them on disk); returns the table's row count."""
        self._check_open(f"write {table}")
        if table not in self._tables:
            raise ConfigError(f"table: expected one of {sorted(self._tables)}, got {table!r}")
        group = self._file["entry"][table]
        where, values = table_rows(table, self._tables[table], document, table_length(group))
        self.flush()
        try:
            return write_rows(group, where, values)
        except (OSError, ValueError, RuntimeError) as exc:
            self._write_failed = True
            raise RecordingError(
                f"{self._path}: cannot write {table}{_space_hint(exc)} ({_one_line(str(exc))})"
            ) from exc

    def _write_buffer(self) -> None:
        self._write_rows(self._buffer[:, : self._n_buffered])
        self._n_buffered = 0

    def _write_rows(self, cols: np.ndarray) -> None:
        """Write ``cols`` (shape (8, m)) then commit: columns, flush, n_committed, flush."""
        m = cols.shape[1]
        n0 = self._n_committed
        try:
            for ds, col in zip(self._columns, cols, strict=True):
                ds.resize((n0 + m,))
                ds[n0 : n0 + m] = col
            self._file.flush()
            self._ds_committed[()] = np.int64(n0 + m)
            self._file.flush()
        except (OSError, ValueError, RuntimeError) as exc:
            self._write_failed = True
            raise RecordingError(
                f"{self._path}: cannot write samples{_space_hint(exc)}; the record keeps the "
                f"{n0} rows committed before ({_one_line(str(exc))})"
            ) from exc
        self._n_committed = n0 + m
        self._last_flush = _clock()
        logger.debug("%s: committed %d rows (total %d)", self._path, m, self._n_committed)

    def _release_lock(self) -> None:
        fd, self._lock_fd = self._lock_fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)

    def _hdf5_flush(self) -> None:
        try:
            self._file.flush()
        except (OSError, RuntimeError) as exc:
            raise RecordingError(f"{self._path}: cannot flush: {exc}") from exc

    # -- final items ------------------------------------------------------------------------

    def set_lock(self, lock: Mapping[str, float]) -> None:
        """Record where the controller locked (written by :meth:`close`).

        Parameters
        ----------
        lock : Mapping[str, float]
            Usually the :data:`LOCK_FIELDS` (``x_nm``, ``y_nm``, ``orbit_radius_nm``,
            ``uncertainty_nm``, ``t_lock_s``, ``path_to_lock_nm``); further float fields are
            kept too.  Calling again replaces the previous lock.
        """
        self._check_open("set the lock")
        if not isinstance(lock, Mapping):
            raise ConfigError(f"lock: expected a mapping, got {type(lock).__name__}")
        values: dict[str, float] = {}
        for key, value in lock.items():
            _check_name("lock key", key)
            if isinstance(value, bool):
                raise ConfigError(f"lock.{key}: expected a number, got {value!r}")
            try:
                values[key] = float(value)
            except (TypeError, ValueError):
                raise ConfigError(f"lock.{key}: expected a number, got {value!r}") from None
        self._lock = values

    def set_extra(
        self, group: str, items: Mapping[str, Any], *, nx_class: str = "NXcollection"
    ) -> None:
        """Add results to write under ``/entry/<group>`` at :meth:`close`.

        Parameters
        ----------
        group : str
            Group name (not one of the record's own groups).  Calling again with the same
            name adds to (and overrides keys of) that group.
        items : Mapping
            One dataset per key, as for the metadata groups (arrays welcome).
        nx_class : str, default "NXcollection"
            NeXus class attribute of the group.
        """
        self._check_open("set an extra group")
        parent, _, leaf = group.rpartition("/")
        entry = self._file["entry"]
        if parent:  # a group inside one of the layout's tables' groups (explore/drift)
            _check_name("group", leaf)
            if not isinstance(entry.get(parent), h5py.Group) or parent in self._tables:
                raise ConfigError(f"group: {parent!r} is not a group of the record's layout")
        else:
            _check_name("group", group)
        if group.split("/")[0] in _RESERVED or group in entry:
            raise ConfigError(f"group: expected a name not used by the record, got {group!r}")
        _check_items(items, group)
        previous = self._extras.get(group, (nx_class, {}))[1]
        self._extras[group] = (nx_class, {**previous, **items})

    # -- a run's documents (the Sink of spm_scan.engine.events) ---------------------------

    def start(self, document: Mapping[str, Any]) -> None:
        """A run starts (its metadata was given when the record was created; the tables its
        planner fills, ``tables``, must be the layout's)."""
        self._check_open("start a run")
        for name, columns in dict(document.get("tables", {})).items():
            if self._tables.get(name) != tuple(columns):
                raise ConfigError(
                    f"tables: the planner fills {name!r}, which the record's layout "
                    "does not have as such (give the planner's tables to the writer)"
                )

    def event(self, name: str, document: Mapping[str, Any]) -> None:
        """A named event of the run: a table's rows are committed at once
        (:meth:`write_table`), ``lock`` is ``/entry/lock``, ``test`` a row of
        ``/entry/lock_tests``, any other name the group ``/entry/<name>`` (written by
        :meth:`close`; a later event of that name adds to it)."""
        if name in self._tables:
            self.write_table(name, document)
            return
        group = self._groups.add(name, document)
        if group is None:
            self.set_lock(document)
        else:
            self.set_extra(group, self._groups.groups[group])

    def close(self, exit_status: str, reason: str = "") -> None:
        """Finish the record: flush, then write end time, reason, lock, extras, exit status.

        Parameters
        ----------
        exit_status : {"success", "abort", "fail"}
            How the run ended.
        reason : str, default ""
            Why (one line; whitespace is collapsed and long text truncated to 4 KiB).

        Notes
        -----
        Idempotent: later calls do nothing.  ``exit_status`` is written last, so its presence
        means the record is complete.  On an error the file is still closed, the record stays
        without ``exit_status`` and :class:`RecordingError` is raised.

        Ctrl-C and SIGTERM wait until the record is closed (:func:`spm_scan.base.signals.
        deferred`); a record closing after one came (before or during the close) is closed
        ``abort`` (a ``success`` becomes ``abort``), and the signal's exception is raised once
        the file is closed.
        """
        if self._closed:
            logger.debug("%s: close() again ignored", self._path)
            return
        if exit_status not in EXIT_STATUSES:
            raise ConfigError(
                f"exit_status: expected one of {', '.join(EXIT_STATUSES)}, got {exit_status!r}"
            )
        with signals.deferred() as caught:
            self._close(exit_status, _one_line(reason))
        if (exc := caught()) is not None:
            raise exc

    def _close(self, exit_status: str, reason: str) -> None:
        self._closed = True
        lock = self._lock or {}
        lock_extra = {k: v for k, v in lock.items() if k not in LOCK_FIELDS}
        needs_new_objects = bool(self._extras or lock_extra)
        f = self._file
        try:
            try:
                if self._n_buffered:
                    self._write_buffer()
                entry = f["entry"]
                if self._lock is not None:
                    for name in LOCK_FIELDS:
                        if name in lock:
                            _set_one(entry["lock"][name], lock[name])
                    entry["lock"]["present"][()] = np.int8(1)
                _set_one(entry["end_time"], _fit_utf8(_utc_now(), _TIME_BYTES))
                if not needs_new_objects:
                    exit_status, reason = _final_status(exit_status, reason)
                    _set_one(entry["reason"], _fit_utf8(reason, _REASON_BYTES))
                    f.flush()
                    _set_one(entry["exit_status"], exit_status.encode("ascii"))
                f.flush()
            finally:
                f.close()
                if not needs_new_objects:
                    self._release_lock()
            if needs_new_objects:
                try:
                    exit_status, reason = self._finish_with_new_objects(
                        exit_status, reason, lock_extra
                    )
                finally:
                    self._release_lock()
        except (OSError, ValueError, RuntimeError, KeyError) as exc:
            if self._write_failed:
                # The write error already went to the caller (and ends the run): do not
                # replace it by this consequence of it (a full disk fails the close too).
                logger.info("%s: cannot finish the record either: %s", self._path, exc)
                return
            if isinstance(exc, RecordingError):
                raise
            raise RecordingError(
                f"{self._path}: cannot finish the record{_space_hint(exc)}: {exc}"
            ) from exc
        logger.info(
            "%s: closed (%s) with %d rows%s",
            self._path,
            exit_status,
            self._n_committed,
            f": {reason}" if reason else "",
        )

    def _finish_with_new_objects(
        self, exit_status: str, reason: str, lock_extra: Mapping[str, float]
    ) -> tuple[str, str]:
        """Add the objects SWMR cannot create (the extra groups, lock fields beyond the
        standard ones), then ``reason`` and ``exit_status``; returns the status written.

        Where the disk has room for a copy of the record, the objects are added to a copy,
        which then replaces the record (``os.replace``): a crash at any instant leaves the
        record without ``exit_status`` (and an orphan ``*.partial``) or the finished one.
        Where it has not (or the copy runs out of space), they are added to the record in
        place: no space beyond the new objects (kilobytes), at the price of a window of a few
        milliseconds in which a crash leaves the file open-for-write (``spm-scan recover``).
        """
        size = self._path.stat().st_size
        try:
            free = shutil.disk_usage(self._path.parent).free
        except OSError:
            free = 0
        if free >= size + COPY_HEADROOM_BYTES:
            partial = sibling(self._path, suffix=f".{self._run_uid}.partial")
            try:
                shutil.copyfile(self._path, partial)
                done = self._add_final_objects(partial, exit_status, reason, lock_extra)
                with open(partial, "rb") as fh:
                    os.fsync(fh.fileno())
                os.replace(partial, self._path)
                return done
            except RecordingError:
                with contextlib.suppress(OSError):
                    partial.unlink()
                raise
            except OSError as exc:
                with contextlib.suppress(OSError):
                    partial.unlink()
                if getattr(exc, "errno", None) not in NO_SPACE and not _space_hint(exc):
                    raise self._final_error(exc) from exc
                logger.info("%s: no room for a copy at close (%s): in place", self._path, exc)
            except BaseException:
                with contextlib.suppress(OSError):
                    partial.unlink()
                raise
        logger.info(
            "%s: %d B free for a %d B record: the final groups are written in place",
            self._path,
            free,
            size,
        )
        return self._add_final_objects(self._path, exit_status, reason, lock_extra)

    def _add_final_objects(
        self, target: Path, exit_status: str, reason: str, lock_extra: Mapping[str, float]
    ) -> tuple[str, str]:
        """Open ``target`` without SWMR and write the new objects, the reason and the status
        (without HDF5's own file lock: the record itself is held by the writer's lock)."""
        try:
            with h5py.File(target, "r+", libver=("v110", "v110"), locking=False) as f:
                entry = f["entry"]
                lock = entry["lock"]
                for key, value in lock_extra.items():
                    set_units(lock.create_dataset(key, data=np.float64(value)))
                for group, (nx_class, items) in self._extras.items():
                    g = entry.create_group(group)
                    g.attrs["NX_class"] = nx_class
                    _write_items(g, items, group)
                exit_status, reason = _final_status(exit_status, reason)
                _set_one(entry["reason"], _fit_utf8(reason, _REASON_BYTES))
                f.flush()
                _set_one(entry["exit_status"], exit_status.encode("ascii"))
        except (ConfigError, RecordingError):
            raise
        except OSError as exc:
            if target != self._path:  # the copy's: the caller decides (no space: in place)
                raise
            raise self._final_error(exc) from exc
        except (ValueError, RuntimeError, KeyError, TypeError) as exc:
            raise self._final_error(exc) from exc
        return exit_status, reason

    def _final_error(self, exc: BaseException) -> RecordingError:
        return RecordingError(
            f"{self._path}: cannot write the final groups{_space_hint(exc)} "
            f"(record left without exit_status): {exc}"
        )

    def __del__(self) -> None:  # pragma: no cover - best effort, depends on GC timing
        f = getattr(self, "_file", None)
        if f is not None and not getattr(self, "_closed", True):
            with contextlib.suppress(Exception):
                f.close()  # leaves the record without exit_status, like a crash
        with contextlib.suppress(Exception):
            self._release_lock()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"ScanWriter({str(self._path)!r}, {state}, rows_committed={self._n_committed})"
