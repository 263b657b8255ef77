"""Reading a scan record back: :func:`read_scan` and :class:`ScanRecord`.

The record's paths: :mod:`spm_scan.records.scan_layout`; how it is written (and how absence is
represented): :mod:`spm_scan.records.scan`.

Readers must open with ``swmr=True`` while a run is being written and after a crash: HDF5
refuses a plain read-only open of such a file until :func:`recover_scan` (``spm-scan recover
FILE.h5``) has cleared the superblock's status flags (nothing else is changed: rows from
``n_committed`` on stay in the file, untrusted).  :func:`read_scan` opens through
:func:`spm_scan.records.opening.open_record`: SWMR only when the flags say a writer has the
file, with HDF5's metadata read retries bounded, so a corrupt record fails in well under a
second instead of sleeping in the retries for hours.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from spm_scan.base.errors import RecordingError
from spm_scan.base.rows import ROW
from spm_scan.records.nexus import _decode, _one_line, _read_items, _read_optional_string
from spm_scan.records.opening import (
    H5_ERRORS,
    WriterState,
    judge,
    open_record,
    probe_lock,
    recorded_writer,
)
from spm_scan.records.scan_layout import _RESERVED

__all__ = ["UNKNOWN_WRITER", "ScanRecord", "read_scan"]

logger = logging.getLogger(__name__)

UNKNOWN_WRITER = WriterState("unknown")
"""The writer state of a record read without the test (e.g. built in memory)."""


@dataclass(frozen=True)
class ScanRecord:
    """A scan record as read from disk.

    Attributes
    ----------
    columns : dict[str, numpy.ndarray]
        Each of :data:`spm_scan.base.rows.ROW`, float64, shape (n_committed,), in
        :data:`spm_scan.base.rows.UNITS`.
    n_committed : int
        Rows trusted (the file's ``n_committed``, capped by the rows present).
    n_rows_on_disk : int
        Rows present in every column dataset (>= n_committed; the excess is untrusted).
    exit_status : str or None
        ``"success"``, ``"abort"``, ``"fail"``, or ``None`` while running / after a crash.
    reason : str
        Why the run ended (``""`` if not written).
    config : dict
        The run configuration (from ``config_json``).
    instrument, sample, controller : dict
        The metadata groups.
    lock : dict[str, float] or None
        The lock, or ``None`` if none was written.
    extras : dict[str, dict]
        Further groups under ``/entry`` (e.g. ``track``, ``contour``).
    run_uid, start_time : str
        uuid4 hex and ISO 8601 UTC start.
    end_time : str or None
        ISO 8601 UTC end, ``None`` if not written.
    writer : WriterState
        Whether the process that wrote it still has it open (``state == "live"``), with its
        recorded pid and host (``None`` in records made before they were recorded).
    """

    columns: dict[str, np.ndarray]
    n_committed: int
    n_rows_on_disk: int
    exit_status: str | None
    reason: str
    config: dict[str, Any]
    instrument: dict[str, Any]
    sample: dict[str, Any]
    controller: dict[str, Any]
    lock: dict[str, float] | None
    extras: dict[str, dict[str, Any]]
    run_uid: str
    start_time: str
    end_time: str | None
    writer: WriterState = UNKNOWN_WRITER

    @property
    def writer_pid(self) -> int | None:
        """The recording process's pid (``None`` if not recorded)."""
        return self.writer.pid

    @property
    def writer_host(self) -> str | None:
        """The recording process's host name (``None`` if not recorded)."""
        return self.writer.host

    @property
    def complete(self) -> bool:
        """Whether the writer finished (an exit status was written)."""
        return self.exit_status is not None

    @property
    def n_rows(self) -> int:
        """Trusted rows, the length of every column."""
        return self.n_committed


def _read_lock(group: h5py.Group | None) -> dict[str, float] | None:
    if not isinstance(group, h5py.Group):
        return None
    present = group.get("present")
    if not isinstance(present, h5py.Dataset) or int(present[()]) != 1:
        return None
    lock: dict[str, float] = {}
    for key, ds in group.items():
        if key == "present" or not isinstance(ds, h5py.Dataset):
            continue
        value = np.asarray(ds[()], dtype=np.float64)
        if value.size == 1:
            lock[key] = float(value.reshape(()))
    return lock


_LIVE_READ_TRIES = 3
"""Reads of a live record: a read can meet a flush in progress (checksum failures beyond the
bounded retries); it is tried again, 0.2 s later, up to this many times in all."""


def read_scan(path: str | os.PathLike[str]) -> ScanRecord:
    """Read a scan record, complete, still being written, or left by a crash.

    Parameters
    ----------
    path : str or os.PathLike
        The scan file.

    Returns
    -------
    ScanRecord
        Columns truncated to ``n_committed`` rows; ``exit_status`` ``None`` if the run has not
        finished (or crashed); ``lock`` ``None`` if no lock was written.

    Raises
    ------
    RecordingError
        The file is missing, is not HDF5, is truncated or corrupt, or is not a scan record
        (the message names the file and what is wrong).  Bounded: a corrupt file fails in
        well under a second (see :mod:`spm_scan.records.opening`).
    """
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p}: no such scan file")
    if not p.is_file():
        raise RecordingError(f"{p}: not a file")
    for attempt in range(1, _LIVE_READ_TRIES + 1):
        lock = probe_lock(p)  # before HDF5 opens it (HDF5 holds a shared lock while open)
        f, sb = open_record(p)
        writer = WriterState("unknown")
        try:
            with f:
                pid, host = recorded_writer(f)
                writer = judge(lock, pid, host) if sb.flags else WriterState("gone", pid, host)
                return _read_record(p, f, writer)
        except RecordingError:
            raise
        except MemoryError:
            raise RecordingError(
                f"{p}: cannot read the scan record: it claims more data than fits in memory"
            ) from None
        except H5_ERRORS as exc:
            if sb.flags and writer.state == "live" and attempt < _LIVE_READ_TRIES:
                logger.info("%s: read during a flush failed (%s); again", p, exc)
                time.sleep(0.2)
                continue
            raise RecordingError(
                f"{p}: cannot read the scan record (corrupt?): {_one_line(str(exc))}"
            ) from None
    raise AssertionError("unreachable")  # pragma: no cover


def _read_record(p: Path, f: h5py.File, writer: WriterState) -> ScanRecord:
    entry = f.get("entry")
    samples = entry.get("samples") if isinstance(entry, h5py.Group) else None
    if not isinstance(samples, h5py.Group) or "n_committed" not in samples:
        raise RecordingError(f"{p}: not an spm-scan record (no /entry/samples/n_committed)")
    missing = [c for c in ROW if not isinstance(samples.get(c), h5py.Dataset)]
    if missing:
        raise RecordingError(f"{p}: not an spm-scan record (missing columns {missing})")
    shaped = [c for c in ROW if samples[c].ndim != 1]
    if shaped:
        raise RecordingError(f"{p}: corrupt: /entry/samples columns {shaped} are not 1-D")

    ds_n = samples["n_committed"]
    ds_n.refresh()
    n_claimed = int(ds_n[()])  # read before the columns: they are never shorter
    cols = [samples[c] for c in ROW]
    for ds in cols:
        ds.refresh()
    n_on_disk = min(ds.shape[0] for ds in cols)
    n = min(max(n_claimed, 0), n_on_disk)
    if n < n_claimed:
        logger.warning("%s: n_committed=%d but only %d rows on disk", p, n_claimed, n_on_disk)
    columns = {c: np.asarray(ds[:n], dtype=np.float64) for c, ds in zip(ROW, cols, strict=True)}

    def group_items(name: str) -> dict[str, Any]:
        g = entry.get(name)
        return _read_items(g) if isinstance(g, h5py.Group) else {}

    config_ds = entry.get("config_json")
    config = json.loads(_decode(config_ds[()])) if isinstance(config_ds, h5py.Dataset) else {}
    if not isinstance(config, dict):
        raise RecordingError(f"{p}: corrupt: /entry/config_json is not a JSON object")
    extras = {
        name: _read_items(g)
        for name, g in entry.items()
        if isinstance(g, h5py.Group) and name not in _RESERVED
    }
    return ScanRecord(
        columns=columns,
        n_committed=n,
        n_rows_on_disk=n_on_disk,
        exit_status=_read_optional_string(entry, "exit_status"),
        reason=_read_optional_string(entry, "reason") or "",
        config=config,
        instrument=group_items("instrument"),
        sample=group_items("sample"),
        controller=group_items("controller"),
        lock=_read_lock(entry.get("lock")),
        extras=extras,
        run_uid=_read_optional_string(entry, "run_uid") or "",
        start_time=_read_optional_string(entry, "start_time") or "",
        end_time=_read_optional_string(entry, "end_time"),
        writer=writer,
    )
