"""Reading a scan record while it is written, a chunk at a time: :class:`RecordTail`.

``spm-scan plot --follow`` redraws a record as the writer appends to it; reading it again
whole for every frame would cost more with every sample.  A tail keeps the file open (through
:func:`spm_scan.records.opening.open_record`: bounded, SWMR when a writer has it) and each
:meth:`RecordTail.poll` reads only the rows committed since the previous one (the rows below
``/entry/samples/n_committed``, which the writer never claims before they are on disk), in
chunks of at most ``chunk_rows``, so memory is bounded too.  A complete record (or one left by
a killed writer) is read the same way, once.

The end of a record:

* the writer closes it with an exit status: the next poll sees it (``done``);
* a writer that adds groups at close (track, contour) renames a finished copy over the file
  (:mod:`spm_scan.records.scan`, "How absence is represented"): the open file never gets its
  exit status, so a poll that finds another file under the name reopens it and goes on from
  the rows already read;
* the writer is killed: its recorded pid is gone or a zombie (same host; a writer on another
  host is never known gone: follow it until Ctrl-C), the poll says ``writer gone``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from spm_scan.base.errors import RecordingError
from spm_scan.base.rows import ROW
from spm_scan.records.nexus import _decode, _read_items, _read_optional_string
from spm_scan.records.opening import H5_ERRORS, judge, open_record, recorded_writer
from spm_scan.records.scan_layout import _RESERVED
from spm_scan.records.scan_reader import _read_lock

__all__ = [
    "RecordTail",
    "TailState",
]

logger = logging.getLogger(__name__)

_FAILED_POLLS = 5
"""Consecutive polls that may fail (a read meeting a writer's flush) before it is an error."""


@dataclass(frozen=True)
class TailState:
    """What a poll found.

    Attributes
    ----------
    n_committed : int
        Rows committed so far (all of them read by now).
    exit_status : str or None
        ``success``, ``abort``, ``fail``, or None while it is written (or after a kill).
    reason : str
        Why the run ended (``""`` until it has).
    writer : str
        ``live`` (a writer has it), ``done`` (closed with an exit status) or ``gone`` (no exit
        status and no writer: killed or crashed).
    lock : dict or None
        ``/entry/lock`` once written.
    extras : dict
        The further groups under ``/entry`` (track, contour, ...), once written.
    """

    n_committed: int
    exit_status: str | None
    reason: str
    writer: str
    lock: dict[str, float] | None = None
    extras: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def done(self) -> bool:
        """No row will be added: closed, or its writer gone."""
        return self.writer != "live"


class RecordTail:
    """A scan record read as it grows: :meth:`poll` yields the new rows.

    Parameters
    ----------
    path : str or os.PathLike
        The record.
    chunk_rows : int
        The most rows one block of :meth:`poll` holds.

    Raises
    ------
    RecordingError
        Not a readable scan record (bounded: a corrupt file fails at once).
    """

    def __init__(self, path: str | os.PathLike[str], *, chunk_rows: int = 1 << 18) -> None:
        self.path = Path(path)
        self.chunk_rows = int(chunk_rows)
        self.rows_read = 0
        self.config: dict[str, Any] = {}
        self.sample: dict[str, Any] = {}
        self.controller: dict[str, Any] = {}
        self._failed = 0
        self._f: h5py.File | None = None
        self._open()

    # -- the file ---------------------------------------------------------------------------

    def _open(self) -> None:
        f, sb = open_record(self.path, "the scan record")
        try:
            samples = f.get("entry/samples")
            if not isinstance(samples, h5py.Group) or "n_committed" not in samples:
                raise RecordingError(
                    f"{self.path}: not an spm-scan record (no /entry/samples/n_committed)"
                )
            missing = [c for c in ROW if not isinstance(samples.get(c), h5py.Dataset)]
            if missing:
                raise RecordingError(f"{self.path}: not an spm-scan record (missing {missing})")
            entry = f["entry"]
            cfg = entry.get("config_json")
            self.config = json.loads(_decode(cfg[()])) if isinstance(cfg, h5py.Dataset) else {}
            for name in ("sample", "controller"):
                g = entry.get(name)
                setattr(self, name, _read_items(g) if isinstance(g, h5py.Group) else {})
            self._pid, self._host = recorded_writer(f)
        except H5_ERRORS as exc:
            f.close()
            raise RecordingError(f"{self.path}: cannot read the scan record: {exc}") from None
        except BaseException:
            f.close()
            raise
        self._f = f
        self._swmr = bool(sb.flags)
        self._ino = os.fstat(f.id.get_vfd_handle()).st_ino if self._swmr else None

    def close(self) -> None:
        """Close the file (idempotent)."""
        f, self._f = self._f, None
        if f is not None:
            with contextlib.suppress(Exception):
                f.close()

    def __enter__(self) -> RecordTail:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _replaced(self) -> bool:
        """Whether another file now has the record's name (a writer's finished copy)."""
        if self._ino is None:
            return False
        try:
            return os.stat(self.path).st_ino != self._ino
        except OSError:
            return False

    # -- polling ----------------------------------------------------------------------------

    def poll(self) -> tuple[list[np.ndarray], TailState]:
        """The rows committed since the last poll, as blocks of shape ``(m, len(ROW))`` (ROW
        order, at most ``chunk_rows`` each), and the record's state now.

        Raises
        ------
        RecordingError
            The record became unreadable (several polls in a row failed), or was cut short.
        """
        if self._f is None:
            raise RecordingError(f"{self.path}: the tail is closed")
        if self._replaced():
            logger.info("%s: the writer replaced the file (finished copy): reopened", self.path)
            self.close()
            self._open()
        try:
            blocks = list(self._new_rows())
            state = self._state()
        except H5_ERRORS as exc:
            self._failed += 1
            if self._failed >= _FAILED_POLLS:
                raise RecordingError(
                    f"{self.path}: cannot read the scan record ({_FAILED_POLLS} polls failed): "
                    f"{exc}"
                ) from None
            logger.info("%s: a poll met a flush (%s); next time", self.path, exc)
            return [], TailState(self.rows_read, None, "", "live")
        self._failed = 0
        return blocks, state

    def _new_rows(self) -> Iterator[np.ndarray]:
        assert self._f is not None
        samples = self._f["entry/samples"]
        ds_n = samples["n_committed"]
        if self._swmr:
            ds_n.refresh()
        n = int(ds_n[()])  # before the columns: they are never shorter
        cols = [samples[c] for c in ROW]
        if self._swmr:
            for ds in cols:
                ds.refresh()
        on_disk = min(ds.shape[0] for ds in cols)
        if n > on_disk:
            logger.warning("%s: n_committed=%d but only %d rows on disk", self.path, n, on_disk)
            n = on_disk
        while self.rows_read < n:
            a = self.rows_read
            b = min(n, a + self.chunk_rows)
            block = np.empty((b - a, len(ROW)))
            for k, ds in enumerate(cols):
                block[:, k] = ds[a:b]
            self.rows_read = b
            yield block

    def _state(self) -> TailState:
        assert self._f is not None
        entry = self._f["entry"]
        for name in ("exit_status", "reason", "end_time"):
            ds = entry.get(name)
            if self._swmr and isinstance(ds, h5py.Dataset):
                ds.refresh()
        status = _read_optional_string(entry, "exit_status")
        if status is not None:
            extras = {
                k: _read_items(g)
                for k, g in entry.items()
                if isinstance(g, h5py.Group) and k not in _RESERVED
            }
            return TailState(
                self.rows_read,
                status,
                _read_optional_string(entry, "reason") or "",
                "done",
                _read_lock(entry.get("lock")),
                extras,
            )
        live = (
            self._swmr
            and judge(None, self._pid, self._host).state != "gone"
            and not _zombie(self._pid)
        )
        # a writer that renamed its finished copy over the file, then ended: read it next poll
        live = live or self._replaced()
        return TailState(self.rows_read, None, "", "live" if live else "gone")


def _zombie(pid: int | None) -> bool:
    """Whether ``pid`` is a process that has ended but not been reaped by its parent (Linux's
    ``/proc``; False where unknown): a killed writer whose parent has not waited for it yet
    still answers ``kill(pid, 0)``."""
    if pid is None:
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rpartition(")")[2].split()[:1] == ["Z"]
