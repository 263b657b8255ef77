"""``SWEEP.h5``: the sweep file, streamed like a scan record (SWMR, committed-row counts).

Layout (stable paths; :mod:`spm_scan.reports.sweep` describes the columns)::

    /                       NXroot, default="entry", creator="spm-scan"
    /entry                  NXentry, default="lock_rate", writer_pid, writer_host
        program_name        "spm-scan sweep", attr version
        run_uid             str, uuid4 hex (kept by a resumed sweep)
        start_time          str, ISO 8601 UTC
        end_time            str[0|1]   length 0 until the writer closes the file
        exit_status         str[0|1]   "success" | "abort" | "fail", length 0 = absent
        reason              str[0|1]   one line
        config_json         str: the sweep's configuration, targets, budget
        sample/             NXsample
        sweep/              NXcollection
            params          str[n]: the swept names, in grid order (first slowest)
            grid/<name>     float64: each name's values
            climbs_planned, points_planned   int64 scalars
            n_climbs, ticks int64 scalars, seconds float64 scalar: totals of the committed climbs
            resumed         int64 scalar: how many times ``--resume`` continued the file
            climbs/         one column per quantity, one row per climb, n_committed (int64)
            points/         one column per quantity, one row per grid point, n_committed
        lock_rate/          NXdata, signal="lock_rate", axes=params: the lock rate of every
                            grid point (NaN until its last climb is in), the NeXus default plot

Writing protocol (that of :class:`spm_scan.records.scan.ScanWriter`): the layout is built in
a sibling ``<name>.<run_uid>.creating``, SWMR is switched on, and only then is the file moved
to its name, so ``SWEEP.h5`` exists from the first climb on.  Each batch of climbs is one
commit: the climb rows, the point rows of the grid points it completes and their lock-rate
cells are written, the file is flushed, then both tables' ``n_committed`` and the totals are
written and the file is flushed again (SIGINT and SIGTERM are held for the commit's
duration), so ``n_committed`` never claims a row that is not on disk.  A killed sweep is
read by SWMR readers (:func:`read_sweep`, ``spm-scan inspect``), made openable by plain
readers with ``spm-scan recover`` (:func:`recover_sweep`), and continued with
:meth:`SweepWriter.resume`.  While it writes, the writer holds a shared ``flock`` on the file
(:func:`spm_scan.records.opening.hold_writer_lock`): ``recover`` and ``resume`` refuse a live
sweep.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import socket
import threading
import time
import uuid
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from spm_scan.base.errors import RecordingError
from spm_scan.base.files import publish, sibling
from spm_scan.records.atomic import ClosesOnExit
from spm_scan.records.nexus import (
    _fit_utf8,
    _one_line,
    _optional_string_dataset,
    _program_version,
    _read_optional_string,
    _set_one,
    _space_hint,
    _utc_now,
    nexus_root,
    set_units,
)
from spm_scan.records.opening import (
    H5_ERRORS,
    WriterState,
    hold_writer_lock,
    judge,
    open_record,
    probe_lock,
    recorded_writer,
    superblock_of,
)
from spm_scan.records.recovery import clear_status_flags

__all__ = [
    "SweepRecovery",
    "SweepState",
    "SweepWriter",
    "is_sweep_file",
    "read_for_resume",
    "read_sweep",
    "recover_sweep",
]

logger = logging.getLogger(__name__)

SWEEP_PROGRAM = "spm-scan sweep"
CLIMB_CHUNK_ROWS = 4096
POINT_CHUNK_ROWS = 256
_STATUS_BYTES = 16
_TIME_BYTES = 64
_REASON_BYTES = 4096
_EXIT_STATUSES = ("success", "abort", "fail")


# -- signals held during a commit -------------------------------------------------------------


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM until the block ends, then act on the first one that came.

    A commit is then all or nothing for the process itself (a SIGKILL still cuts it short:
    ``n_committed`` is written last, so it never claims a row that is not on disk).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[tuple[int, Any]] = []
    before: dict[int, Any] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        h = signal.getsignal(sig)
        if h is not None:  # None: installed outside Python, left alone
            before[int(sig)] = h

    def hold(signum: int, frame: Any) -> None:
        held.append((signum, frame))

    for num in before:
        signal.signal(num, hold)
    try:
        yield
    finally:
        for num, h in before.items():
            signal.signal(num, h)
        if held:
            signum, frame = held[0]
            h = before[signum]
            if callable(h):
                h(signum, frame)
            elif h == signal.SIG_DFL:
                signal.raise_signal(signum)


# -- the writer -------------------------------------------------------------------------------


def _string_dtype(kind: str) -> Any:
    return h5py.string_dtype("utf-8", length=int(kind[1:]))


class _Table:
    """A group of resizable columns with an ``n_committed`` row count."""

    def __init__(self, group: h5py.Group) -> None:
        self.group = group
        self.columns = {k: ds for k, ds in group.items() if k != "n_committed"}
        self.ds_committed: h5py.Dataset = group["n_committed"]
        self.committed = int(self.ds_committed[()])

    @staticmethod
    def create(
        group: h5py.Group, columns: Mapping[str, str], chunk_rows: int, long_name: str
    ) -> None:
        for name, kind in columns.items():
            dtype = _string_dtype(kind) if kind.startswith("S") else np.dtype(kind)
            ds = group.create_dataset(
                name,
                shape=(0,),
                maxshape=(None,),
                dtype=dtype,
                chunks=(chunk_rows,),
                compression="gzip",
                shuffle=True,
            )
            set_units(ds, name)
        n = group.create_dataset("n_committed", data=np.int64(0))
        set_units(n)
        n.attrs["long_name"] = f"{long_name} safely on disk (trust rows < n_committed)"

    def write(self, cols: Mapping[str, np.ndarray]) -> int:
        """Write rows after the committed ones (not committed yet); the new row count."""
        missing = set(self.columns) - set(cols)
        if missing:
            raise RecordingError(f"{self.group.name}: rows without columns {sorted(missing)}")
        n = len(next(iter(cols.values())))
        n0 = self.committed
        for name, ds in self.columns.items():
            data = np.asarray(cols[name])
            if ds.dtype.kind == "S":
                data = np.asarray([str(x).encode("utf-8") for x in data], dtype=ds.dtype)
            ds.resize((n0 + n,))
            ds[n0 : n0 + n] = data
        return n0 + n

    def truncate(self) -> None:
        """Drop rows beyond ``n_committed`` (a killed writer's uncommitted rows; not under SWMR)."""
        for ds in self.columns.values():
            if ds.shape[0] != self.committed:
                ds.resize((self.committed,))


class SweepWriter(ClosesOnExit):
    """Streams a sweep's per-climb and per-point rows into ``SWEEP.h5`` (SWMR HDF5).

    Create one with :meth:`create` (a new file) or :meth:`resume` (continue a killed or
    interrupted sweep in its file); use it as a context manager: leaving the block normally
    closes with ``"success"``, through :class:`KeyboardInterrupt` (Ctrl-C, SIGTERM) with
    ``"abort"``, through any other exception with ``"fail"``.  Not thread-safe.
    """

    _exit_what = "the sweep file"
    _exit_log = logger

    def __init__(self, path: Path, f: h5py.File, lock_fd: int | None) -> None:
        self._path = path
        self._file = f
        self._lock_fd = lock_fd
        self._closed = False
        sw = f["entry/sweep"]
        self._climbs = _Table(sw["climbs"])
        self._points = _Table(sw["points"])
        self._map: h5py.Dataset = f["entry/lock_rate/lock_rate"]
        self._totals = {k: sw[k] for k in ("n_climbs", "ticks", "seconds")}
        self.ticks = int(sw["ticks"][()])
        self.seconds = float(sw["seconds"][()])

    # -- creation ---------------------------------------------------------------------------

    @classmethod
    def create(
        cls,
        path: str | os.PathLike[str],
        *,
        overwrite: bool,
        config_json: str,
        sample: Mapping[str, Any],
        grid: Mapping[str, np.ndarray],
        climb_columns: Mapping[str, str],
        point_columns: Sequence[str],
        climbs_planned: int,
    ) -> SweepWriter:
        """Create ``path`` with the whole layout, SWMR on, and publish it under its name.

        ``climb_columns`` maps each per-climb column to its dtype (``"f8"``, ``"i8"``,
        ``"?"``, ``"S16"`` for a UTF-8 string of at most 16 bytes); ``point_columns`` are
        the per-point columns (float64).
        """
        p = Path(path)
        if not p.parent.is_dir():
            raise RecordingError(f"{p}: folder {p.parent} does not exist")
        if p.exists() and not overwrite:
            raise RecordingError(f"{p}: exists; pass --overwrite to replace it (or --resume)")
        run_uid = uuid.uuid4().hex
        creating = sibling(p, suffix=f".{run_uid}.creating")
        try:
            f = h5py.File(creating, "x", libver=("v110", "v110"))
        except OSError as exc:
            raise RecordingError(f"{p}: cannot create the sweep file: {exc}") from exc
        lock_fd: int | None = None
        try:
            _layout(
                f,
                run_uid=run_uid,
                config_json=config_json,
                sample=sample,
                grid=grid,
                climb_columns=climb_columns,
                point_columns=point_columns,
                climbs_planned=climbs_planned,
            )
            f.swmr_mode = True
            f.flush()
            lock_fd = hold_writer_lock(creating)
            publish(creating, p, overwrite, what="the sweep file")
        except BaseException as exc:
            if lock_fd is not None:
                os.close(lock_fd)
            f.close()
            with contextlib.suppress(OSError):
                creating.unlink()
            if isinstance(exc, (OSError, ValueError, RuntimeError, KeyError)) and not isinstance(
                exc, RecordingError
            ):
                raise RecordingError(f"{p}: cannot create the sweep file: {exc}") from exc
            raise
        logger.info("sweep %s: writing %s", run_uid, p)
        return cls(p, f, lock_fd)

    @classmethod
    def resume(cls, path: str | os.PathLike[str]) -> SweepWriter:
        """Continue the sweep in ``path``: rows beyond ``n_committed`` dropped, SWMR on again.

        The file's status flags (a killed writer's) are cleared as ``recover`` does; a sweep
        whose writer still runs is refused.  ``exit_status``, ``end_time`` and ``reason`` are
        emptied (the sweep is running again), ``resumed`` counts up, the writer's pid and host
        are this process's.
        """
        p = Path(path)
        read_for_resume(p)
        try:
            f = h5py.File(p, "r+", libver=("v110", "v110"))
        except OSError as exc:
            raise RecordingError(f"{p}: cannot open the sweep to resume it: {exc}") from exc
        lock_fd: int | None = None
        try:
            entry = f["entry"]
            entry.attrs["writer_pid"] = np.int64(os.getpid())
            entry.attrs["writer_host"] = socket.gethostname()
            for name in ("exit_status", "end_time", "reason"):
                entry[name].resize((0,))
            sw = entry["sweep"]
            sw["resumed"][()] = np.int64(int(sw["resumed"][()]) + 1)
            climbs, points = _Table(sw["climbs"]), _Table(sw["points"])
            climbs.truncate()
            points.truncate()
            sw["n_climbs"][()] = np.int64(climbs.committed)
            # the lock-rate cells of the committed points only
            m = entry["lock_rate/lock_rate"]
            m[...] = np.nan
            if points.committed:
                idx = points.columns["point"][: points.committed].astype(np.int64)
                flat = np.full(m.size, np.nan)
                flat[idx] = points.columns["lock_rate"][: points.committed]
                m[...] = flat.reshape(m.shape)
            f.swmr_mode = True
            f.flush()
            lock_fd = hold_writer_lock(p)
        except BaseException as exc:
            if lock_fd is not None:
                os.close(lock_fd)
            f.close()
            if isinstance(exc, H5_ERRORS) and not isinstance(exc, RecordingError):
                raise RecordingError(
                    f"{p}: cannot resume the sweep: {_one_line(str(exc))}"
                ) from exc
            raise
        logger.info("%s: resumed after %d committed climbs", p, climbs.committed)
        return cls(p, f, lock_fd)

    # -- state ------------------------------------------------------------------------------

    @property
    def path(self) -> Path:
        return self._path

    @property
    def climbs_committed(self) -> int:
        return self._climbs.committed

    @property
    def points_committed(self) -> int:
        return self._points.committed

    def committed_climbs(self, columns: Sequence[str], start: int = 0) -> dict[str, np.ndarray]:
        """Committed climb rows from ``start`` on (strings as ``str``)."""
        return {
            c: _decoded(self._climbs.columns[c][start : self._climbs.committed]) for c in columns
        }

    def committed_points(self) -> dict[str, np.ndarray]:
        """Every committed point row."""
        n = self._points.committed
        return {c: np.asarray(ds[:n], float) for c, ds in self._points.columns.items()}

    # -- streaming --------------------------------------------------------------------------

    def commit(
        self,
        climbs: Mapping[str, np.ndarray] | None,
        points: Mapping[str, np.ndarray] | None,
        *,
        ticks: int,
        seconds: float,
    ) -> None:
        """Write one batch: its climb rows, the point rows it completes, the totals; commit.

        ``ticks`` and ``seconds`` are the totals after this batch.  Rows are written, the
        file flushed, then ``n_committed`` of both tables and the totals written and the file
        flushed again.
        """
        if self._closed:
            raise RecordingError(f"{self._path}: cannot write: the sweep file is closed")
        with _signals_held():
            try:
                nc = self._climbs.write(climbs) if climbs is not None else self._climbs.committed
                npts = self._points.committed
                if points is not None and len(points["point"]):
                    npts = self._points.write(points)
                    flat = self._map.size
                    for p, rate in zip(points["point"], points["lock_rate"], strict=True):
                        if 0 <= int(p) < flat:
                            self._map[np.unravel_index(int(p), self._map.shape)] = rate
                self._file.flush()
                self._climbs.ds_committed[()] = np.int64(nc)
                self._points.ds_committed[()] = np.int64(npts)
                self._totals["n_climbs"][()] = np.int64(nc)
                self._totals["ticks"][()] = np.int64(ticks)
                self._totals["seconds"][()] = np.float64(seconds)
                self._file.flush()
            except (OSError, ValueError, RuntimeError, KeyError) as exc:
                raise RecordingError(
                    f"{self._path}: cannot write the sweep's rows{_space_hint(exc)}; the file "
                    f"keeps the {self._climbs.committed} climbs committed before "
                    f"({_one_line(str(exc))})"
                ) from exc
            # before a held signal acts (when the block ends)
            self._climbs.committed, self._points.committed = nc, npts
            self.ticks, self.seconds = ticks, seconds

    def close(self, exit_status: str, reason: str = "") -> None:
        """Write the end time, reason and ``exit_status`` (last), close the file.  Idempotent."""
        if self._closed:
            return
        if exit_status not in _EXIT_STATUSES:
            raise ValueError(f"exit_status: expected one of {_EXIT_STATUSES}, got {exit_status!r}")
        self._closed = True
        entry = self._file["entry"]
        try:
            try:
                _set_one(entry["end_time"], _fit_utf8(_utc_now(), _TIME_BYTES))
                _set_one(entry["reason"], _fit_utf8(_one_line(reason), _REASON_BYTES))
                self._file.flush()
                _set_one(entry["exit_status"], exit_status.encode("ascii"))
                self._file.flush()
            finally:
                self._file.close()
                fd, self._lock_fd = self._lock_fd, None
                if fd is not None:
                    with contextlib.suppress(OSError):
                        os.close(fd)
        except (OSError, ValueError, RuntimeError, KeyError) as exc:
            raise RecordingError(f"{self._path}: cannot finish the sweep file: {exc}") from exc
        logger.info("%s: closed (%s), %d climbs", self._path, exit_status, self.climbs_committed)


def _layout(
    f: h5py.File,
    *,
    run_uid: str,
    config_json: str,
    sample: Mapping[str, Any],
    grid: Mapping[str, np.ndarray],
    climb_columns: Mapping[str, str],
    point_columns: Sequence[str],
    climbs_planned: int,
) -> None:
    """Every object of the sweep file (SWMR allows no new object afterwards)."""
    vlen = h5py.string_dtype("utf-8")
    nexus_root(f, "entry")
    e = f.create_group("entry")
    e.attrs["NX_class"] = "NXentry"
    e.attrs["default"] = "lock_rate"
    e.attrs["writer_pid"] = np.int64(os.getpid())
    e.attrs["writer_host"] = socket.gethostname()
    prog = e.create_dataset("program_name", data=SWEEP_PROGRAM, dtype=vlen)
    prog.attrs["version"] = _program_version()
    e.create_dataset("run_uid", data=run_uid, dtype=vlen)
    e.create_dataset("start_time", data=_utc_now(), dtype=vlen)
    _optional_string_dataset(e, "end_time", _TIME_BYTES)
    _optional_string_dataset(e, "exit_status", _STATUS_BYTES)
    _optional_string_dataset(e, "reason", _REASON_BYTES)
    e.create_dataset("config_json", data=config_json, dtype=vlen)
    s = e.create_group("sample")
    s.attrs["NX_class"] = "NXsample"
    for k, v in sample.items():
        set_units(s.create_dataset(k, data=v), k)
    sw = e.create_group("sweep")
    sw.attrs["NX_class"] = "NXcollection"
    names = list(grid)
    sw.create_dataset("params", data=np.array(names, dtype=vlen))
    g = sw.create_group("grid")
    for k, v in grid.items():
        set_units(g.create_dataset(k, data=np.asarray(v, float)), k)
    shape = tuple(len(v) for v in grid.values()) or (1,)
    points_planned = int(np.prod(shape))
    for name, value in (
        ("climbs_planned", np.int64(climbs_planned)),
        ("points_planned", np.int64(points_planned)),
        ("n_climbs", np.int64(0)),
        ("ticks", np.int64(0)),
        ("seconds", np.float64(0.0)),
        ("resumed", np.int64(0)),
    ):
        set_units(sw.create_dataset(name, data=value))
    climbs = sw.create_group("climbs")
    climbs.attrs["NX_class"] = "NXcollection"
    _Table.create(climbs, climb_columns, CLIMB_CHUNK_ROWS, "climbs")
    points = sw.create_group("points")
    points.attrs["NX_class"] = "NXcollection"
    _Table.create(
        points, dict.fromkeys(point_columns, "f8"), min(POINT_CHUNK_ROWS, points_planned), "points"
    )
    # the NeXus default plot: the lock rate over the grid
    nx = e.create_group("lock_rate")
    nx.attrs["NX_class"] = "NXdata"
    nx.attrs["signal"] = "lock_rate"
    nx.attrs["title"] = "lock rate (locked climbs / climbs) per grid point"
    m = nx.create_dataset("lock_rate", shape=shape, dtype=np.float64, fillvalue=np.nan, chunks=True)
    set_units(m)
    m.attrs["long_name"] = "lock rate (NaN: grid point not complete)"
    if names:
        nx.attrs["axes"] = names
        for i, k in enumerate(names):
            nx[k] = g[k]  # hard links to the grid's values
            nx.attrs[f"{k}_indices"] = i


# -- reading ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepState:
    """How far a sweep file got.

    Attributes
    ----------
    exit_status : str or None
        ``success``, ``abort`` (interrupted: Ctrl-C, SIGTERM), ``fail``, or ``None``: still
        running, or killed.
    reason : str
        Why it ended (``""`` while running or after a kill).
    climbs_committed, climbs_planned, points_committed, points_planned : int
        Rows safely on disk, and how many the whole sweep has.
    climbs_on_disk : int
        Climb rows present (>= committed; the excess is untrusted).
    resumed : int
        How many times ``--resume`` continued it.
    writer : WriterState
        Whether its writer still has it open.
    flags : int
        The HDF5 superblock's status flags (a killed writer's; 0 once closed or recovered).
    """

    exit_status: str | None
    reason: str
    climbs_committed: int
    climbs_planned: int
    climbs_on_disk: int
    points_committed: int
    points_planned: int
    resumed: int
    start_time: str
    end_time: str | None
    writer: WriterState
    flags: int = 0

    @property
    def complete(self) -> bool:
        """Whether the sweep ran every planned climb (``exit_status`` success)."""
        return self.exit_status == "success"

    @property
    def closed(self) -> bool:
        """Whether the writer closed the file (an exit status was written; abort, fail: an
        interrupted sweep, closed cleanly, which ``--resume`` continues)."""
        return self.exit_status is not None


def _decoded(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind in "OS":
        return np.array([x.decode() if isinstance(x, bytes) else str(x) for x in a], dtype=str)
    return a


def _scalar(g: h5py.Group, name: str, default: Any) -> Any:
    ds = g.get(name)
    return ds[()] if isinstance(ds, h5py.Dataset) else default


def _committed(g: h5py.Group) -> tuple[int, int]:
    """(rows trusted, rows present) of a table (older files: every row, from ``rows``)."""
    cols = [ds for k, ds in g.items() if k != "n_committed" and isinstance(ds, h5py.Dataset)]
    on_disk = min((ds.shape[0] for ds in cols), default=0)
    if "n_committed" in g:
        n = int(g["n_committed"][()])
    else:
        n = int(g.attrs.get("rows", on_disk))
    return min(max(n, 0), on_disk), on_disk


def _read(p: Path, f: h5py.File, writer: WriterState, flags: int, climbs: bool) -> dict[str, Any]:
    entry = f.get("entry")
    sw = entry.get("sweep") if isinstance(entry, h5py.Group) else None
    if not isinstance(sw, h5py.Group) or not isinstance(sw.get("climbs"), h5py.Group):
        raise RecordingError(f"{p}: not a sweep file (no /entry/sweep/climbs)")
    n_climbs, on_disk = _committed(sw["climbs"])
    n_points, _ = _committed(sw["points"])

    def cols(g: h5py.Group, n: int) -> dict[str, np.ndarray]:
        return {
            k: _decoded(ds[:n])
            for k, ds in g.items()
            if k != "n_committed" and isinstance(ds, h5py.Dataset)
        }

    legacy = "exit_status" not in entry  # written whole or not at all, before streaming
    state = SweepState(
        exit_status="success" if legacy else _read_optional_string(entry, "exit_status"),
        reason=_read_optional_string(entry, "reason") or "",
        climbs_committed=n_climbs,
        climbs_planned=int(_scalar(sw, "climbs_planned", n_climbs)),
        climbs_on_disk=on_disk,
        points_committed=n_points,
        points_planned=int(_scalar(sw, "points_planned", n_points)),
        resumed=int(_scalar(sw, "resumed", 0)),
        start_time=_read_optional_string(entry, "start_time") or "",
        end_time=_read_optional_string(entry, "end_time"),
        writer=writer,
        flags=flags,
    )
    if "ticks" in sw:
        totals = {
            "n_climbs": n_climbs,
            "ticks": int(sw["ticks"][()]),
            "seconds": float(sw["seconds"][()]),
        }
    else:
        totals = {k: v for k, v in entry.attrs.items() if k != "NX_class"}
    config = entry["config_json"][()]
    return {
        "params": [x.decode() if isinstance(x, bytes) else str(x) for x in sw["params"][()]],
        "grid": {k: v[()] for k, v in sw["grid"].items()},
        "points": cols(sw["points"], n_points),
        "climbs": cols(sw["climbs"], n_climbs) if climbs else {},
        "config_json": config.decode() if isinstance(config, bytes) else str(config),
        "totals": totals,
        "state": state,
    }


_LIVE_READ_TRIES = 3


def read_sweep(path: str | os.PathLike[str], *, climbs: bool = True) -> dict[str, Any]:
    """A sweep file's committed content, complete, still being written, or left by a kill.

    Returns ``params``, ``grid``, ``points`` (committed rows), ``climbs`` (committed rows;
    ``{}`` unless ``climbs``), ``config_json``, ``totals`` and ``state`` (:class:`SweepState`).
    Opens bounded (:func:`spm_scan.records.opening.open_record`): a corrupt file fails at
    once with :class:`RecordingError` naming it.
    """
    p = Path(path)
    for attempt in range(1, _LIVE_READ_TRIES + 1):
        lock = probe_lock(p) if p.is_file() else None
        f, sb = open_record(p, "the sweep file")
        writer = WriterState("unknown")
        try:
            with f:
                pid, host = recorded_writer(f)
                writer = judge(lock, pid, host) if sb.flags else WriterState("gone", pid, host)
                return _read(p, f, writer, sb.flags, climbs)
        except RecordingError:
            raise
        except MemoryError:
            raise RecordingError(f"{p}: cannot read the sweep: larger than memory") from None
        except H5_ERRORS as exc:
            if sb.flags and writer.state == "live" and attempt < _LIVE_READ_TRIES:
                time.sleep(0.2)  # met a flush in progress
                continue
            raise RecordingError(
                f"{p}: cannot read the sweep file (corrupt?): {_one_line(str(exc))}"
            ) from None
    raise AssertionError("unreachable")  # pragma: no cover


def read_for_resume(path: str | os.PathLike[str]) -> dict[str, Any]:
    """:func:`read_sweep` (without the climbs) of a sweep about to be resumed.

    A killed writer's status flags are cleared first, as ``recover`` does (refused while the
    writer runs: :class:`RecordingError`), also those of a writer killed while it reopened
    the file (set without SWMR: unreadable until cleared).
    """
    p = Path(path)
    sb = superblock_of(p)
    if sb.flags:
        try:
            clear_status_flags(p, _read_plainly, what="sweep file")
        except RecordingError as exc:
            text = str(exc).removeprefix(f"{p}: ")
            raise RecordingError(f"{p}: cannot resume: {text}") from None
    return read_sweep(p, climbs=False)


def is_sweep_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` opens as HDF5 and holds ``/entry/sweep`` (False on any error)."""
    p = Path(path)
    try:
        f, _ = open_record(p, "the file")
    except RecordingError:
        return False
    try:
        with f:
            return isinstance(f.get("entry/sweep"), h5py.Group)
    except H5_ERRORS:
        return False


def _read_plainly(p: Path) -> SweepState:
    """Open without SWMR and read every committed row (the proof a recovery worked)."""
    with h5py.File(p, "r") as f:
        d = _read(p, f, WriterState("gone"), 0, True)
        json.loads(d["config_json"])
    state: SweepState = d["state"]
    return state


@dataclass(frozen=True)
class SweepRecovery:
    """What :func:`recover_sweep` did (as :class:`spm_scan.records.recovery.Recovery`)."""

    flags_before: int
    cleared: bool
    eoa_before: int
    eoa_after: int
    state: SweepState


def recover_sweep(path: str | os.PathLike[str]) -> SweepRecovery:
    """``spm-scan recover`` for a sweep file: clear a killed writer's status flags.

    The same operation as :func:`spm_scan.records.recovery.recover_scan` (no row removed;
    rows beyond ``n_committed`` stay, untrusted; refused while the writer runs); the proof is
    a plain (non-SWMR) read of every committed row of both tables.
    """
    flags, eoa, new_eoa, state = clear_status_flags(path, _read_plainly, what="sweep file")
    return SweepRecovery(
        flags_before=flags, cleared=bool(flags), eoa_before=eoa, eoa_after=new_eoa, state=state
    )
