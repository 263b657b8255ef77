"""``run_scan``: the tick loop, the stop rules, and a stage that is always parked.

The runner asks the planner for blocks of ticks, hands every block to the sinks (the HDF5
writer, an in-memory collector), and stops on the first rule that fires: the path or time
budget, the tip leaving the sample, or the orbit lock.  Whatever happens -- a stop rule, an
instrument error, Ctrl-C -- the stage is parked and every sink is closed with an exit status
(``success``, ``fail`` or ``abort``) and a one-line reason.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from instruments.stage import Stage
from spm_scan.base import signals
from spm_scan.base.errors import ConfigError, Terminated, check_positive
from spm_scan.engine.lock import LockResult
from spm_scan.engine.planners import Planner

__all__ = [
    "MemorySink",
    "ScanResult",
    "Sink",
    "StopRules",
    "run_scan",
]

log = logging.getLogger(__name__)


class Sink(Protocol):
    """Receives the rows of a scan (``engine.ROW`` layout) and its end."""

    def append(self, block: np.ndarray) -> None: ...

    def set_lock(self, lock: dict[str, Any]) -> None: ...

    def close(self, exit_status: str, reason: str = "") -> None: ...


class MemorySink:
    """Keeps every row in memory (figures, tests); use the HDF5 writer for long scans."""

    def __init__(self) -> None:
        self._blocks: list[np.ndarray] = []
        self.lock: dict[str, Any] | None = None
        self.exit_status: str | None = None
        self.reason = ""

    def append(self, block: np.ndarray) -> None:
        self._blocks.append(np.array(block, copy=True))

    def set_lock(self, lock: dict[str, Any]) -> None:
        self.lock = dict(lock)

    def close(self, exit_status: str, reason: str = "") -> None:
        self.exit_status = exit_status
        self.reason = reason

    @property
    def rows(self) -> np.ndarray:
        """All rows so far, shape ``(n, 8)``."""
        return np.concatenate(self._blocks) if self._blocks else np.empty((0, 8))


@dataclass(frozen=True, kw_only=True)
class StopRules:
    """When a scan stops.

    Attributes
    ----------
    max_path_nm : float or None
        Path budget (commanded path, ``ticks * V * dt``), nm.
    max_time_s : float or None
        Time budget, s.  At least one budget is required.
    stop_on_lock : bool
        Stop when the orbit lock is detected.
    """

    max_path_nm: float | None = None
    max_time_s: float | None = None
    stop_on_lock: bool = True

    def __post_init__(self) -> None:
        if self.max_path_nm is None and self.max_time_s is None:
            raise ConfigError("stop rules: a scan needs a budget: give max_path_nm or max_time_s")
        if self.max_path_nm is not None:
            check_positive("max_path_nm", self.max_path_nm)
        if self.max_time_s is not None:
            check_positive("max_time_s", self.max_time_s)

    def max_ticks(self, step_nm: float, dt_s: float) -> int:
        """The tick budget implied by the path and time budgets."""
        n = math.inf
        if self.max_path_nm is not None:
            n = min(n, math.floor(self.max_path_nm / step_nm + 1e-9))
        if self.max_time_s is not None:
            n = min(n, math.floor(self.max_time_s / dt_s + 1e-9))
        return int(n)


@dataclass(frozen=True, kw_only=True)
class ScanResult:
    """How a scan ended."""

    samples: int
    path_nm: float
    time_s: float
    exit_status: str
    stop: str
    reason: str
    lock: LockResult | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "lock": self.lock.to_dict() if self.lock else None,
            "path_nm": self.path_nm,
            "samples": self.samples,
            "time_s": self.time_s,
            "exit_status": self.exit_status,
            "stop": self.stop,
            "reason": self.reason,
        }


def _instrument_statistics(stage: Stage) -> dict[str, Any]:
    """The stage's counters at the end of the scan (CAN: frames, stale, duplicate, lost), if any."""
    try:
        stats = stage.describe().get("stats")
    except Exception:  # a dead bus must not mask the scan's own outcome
        return {}
    return (
        {k: v for k, v in stats.items() if isinstance(v, int | float)}
        if isinstance(stats, dict)
        else {}
    )


def run_scan(
    planner: Planner,
    stage: Stage,
    rules: StopRules,
    *,
    step_nm: float,
    sinks: tuple[Sink, ...] = (),
) -> ScanResult:
    """Drive ``planner`` on ``stage`` until a stop rule fires; park; close the sinks.

    Parameters
    ----------
    planner : Planner
        Produces the set-points (closed or open loop).
    stage : Stage
        Executes them.
    rules : StopRules
        Budgets and lock rule.
    step_nm : float
        Commanded path per tick (``V dt``), nm.
    sinks : tuple of Sink
        Receive every row and the end of the scan.

    Returns
    -------
    ScanResult
        Raises the instrument's error (after parking and closing with ``fail``) or
        ``KeyboardInterrupt`` (after closing with ``abort``).
    """
    budget = rules.max_ticks(step_nm, stage.dt_s)
    ticks = 0
    t_s = 0.0
    status, stop, reason = "fail", "error", ""
    # Ctrl-C and SIGTERM stop the loop between blocks (blocks last milliseconds, every
    # instrument wait has a deadline): raised where the signal lands, inside a weakref callback
    # or ``__del__`` (h5py runs many) it was lost, and the scan ran on
    latch = signals.deferred()
    interrupted = latch.__enter__()
    try:
        while True:
            if (caught := interrupted() or signals.pending()) is not None:
                raise caught
            n = min(planner.block_ticks, budget - ticks)
            if n <= 0:
                stop, reason = (
                    "budget",
                    f"budget spent: {ticks * step_nm:.6g} nm path, {ticks * stage.dt_s:.6g} s",
                )
                status = "success"
                break
            rows, on_sample, error = planner.advance(stage, n)
            if rows.shape[0]:
                for s in sinks:
                    s.append(rows)
                ticks += rows.shape[0]
                t_s = float(rows[-1, 0])
            if error is not None:
                raise error
            if not on_sample:
                last = rows[-1] if rows.shape[0] else None
                where = f" after ({last[1]:.6g}, {last[2]:.6g}) nm" if last is not None else ""
                stop, reason, status = "left-sample", f"the tip left the sample{where}", "success"
                break
            if planner.finished:
                stop, status = "path-complete", "success"
                reason = f"path complete: {ticks * step_nm:.6g} nm in {ticks} samples"
                break
            lk = planner.lock
            if planner.locked and rules.stop_on_lock and lk is not None:
                stop, status = "lock", "success"
                reason = (
                    f"locked on ({lk.x_nm:.6g}, {lk.y_nm:.6g}) nm +- {lk.uncertainty_nm:.3g} nm"
                )
                break
    except Terminated:
        status, stop, reason = "abort", "interrupted", "terminated (SIGTERM)"
        raise
    except KeyboardInterrupt:
        status, stop, reason = "abort", "interrupted", "interrupted by the user (Ctrl-C)"
        raise
    except Exception as exc:
        status, stop = "fail", "error"
        reason = f"{type(exc).__name__}: {exc}".splitlines()[0]
        raise
    finally:
        latch.__exit__(None, None, None)
        try:
            stage.park()
        except Exception as exc:  # parking must not mask the scan's own outcome
            log.warning("parking the stage failed: %s", exc)
        lock = planner.lock
        end_stats = _instrument_statistics(stage)
        records = getattr(planner, "records", None)
        groups = records() if records is not None else {}
        if end_stats:
            groups["instrument_end"] = end_stats
        for s in sinks:
            if lock is not None:
                s.set_lock(lock.to_dict())
            if hasattr(s, "set_extra"):
                for name, items in groups.items():
                    s.set_extra(name, items)
            s.close(status, reason)
    if planner.lock is not None and stop != "lock":
        reason += f"; locked on ({planner.lock.x_nm:.6g}, {planner.lock.y_nm:.6g}) nm"
    return ScanResult(
        samples=ticks,
        path_nm=ticks * step_nm,
        time_s=t_s,
        exit_status=status,
        stop=stop,
        reason=reason,
        lock=planner.lock,
    )
