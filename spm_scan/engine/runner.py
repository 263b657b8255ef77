"""``run_scan``: the tick loop, the stop rules, and a stage that is always parked.

The runner asks the planner for blocks of ticks and hands the sinks (the HDF5 writer, an
in-memory collector, a progress report) the run's documents (:mod:`spm_scan.engine.events`):
start, every block of rows, the planner's named events, close.  It stops on the first rule
that fires (:func:`verdict`, which the batch engine uses too): the tip leaving the sample, an
open-loop path complete, the orbit lock, or the path or time budget.  Whatever happens -- a
stop rule, an instrument error, Ctrl-C -- the stage is parked and every sink is closed with
an exit status (``success``, ``fail`` or ``abort``) and a one-line reason.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from instruments.stage import Stage
from spm_scan.base import signals
from spm_scan.base.errors import ConfigError, Terminated, check_positive
from spm_scan.base.rows import COL_X_SET_NM, COL_Y_SET_NM
from spm_scan.engine.events import HasTables, MemorySink, ProgressSink, Sink
from spm_scan.engine.lock import LockResult
from spm_scan.engine.planners import Planner

__all__ = [
    "MemorySink",
    "ProgressSink",
    "ScanResult",
    "Sink",
    "StopRules",
    "run_scan",
    "verdict",
]

log = logging.getLogger(__name__)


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


def verdict(
    planner: Planner,
    rules: StopRules,
    *,
    ticks: int,
    budget: int,
    on_sample: bool,
    step_nm: float,
    dt_s: float,
    last: np.ndarray | None = None,
) -> tuple[str, str] | None:
    """Whether a run stops after a block, and why: ``(stop, reason)`` or None (go on).

    The first rule that fires: the tip left the sample (``last``: the block's last row, whose
    set-point the reason names), the open-loop path is complete, the planner refused the lock
    it found (:attr:`Planner.refusal`), the lock is reached (with ``stop_on_lock``), the budget
    of ``budget`` ticks is spent.  Both runners decide with it.
    """
    if not on_sample:
        where = (
            f" after ({last[COL_X_SET_NM]:.6g}, {last[COL_Y_SET_NM]:.6g}) nm"
            if last is not None
            else ""
        )
        return "left-sample", f"the tip left the sample{where}"
    if planner.finished:
        return "path-complete", f"path complete: {ticks * step_nm:.6g} nm in {ticks} samples"
    if planner.refusal is not None:
        return "refused", planner.refusal
    lk = planner.lock if rules.stop_on_lock and planner.locked else None
    if lk is not None:
        return "lock", f"locked on ({lk.x_nm:.6g}, {lk.y_nm:.6g}) nm +- {lk.uncertainty_nm:.3g} nm"
    if ticks >= budget:
        return "budget", f"budget spent: {ticks * step_nm:.6g} nm path, {ticks * dt_s:.6g} s"
    return None


def final_documents(planner: Planner, stage: Stage | None) -> list[tuple[str, dict[str, Any]]]:
    """The events a run ends with: the planner's own (what it has not handed out yet, its
    summaries), ``lock`` (the record's lock: the final one, or the running estimate) and
    ``instrument_end`` (the stage's counters, if any)."""
    out = planner.events() + planner.final_events()
    lock = planner.lock
    if lock is not None:
        out.append(("lock", lock.to_dict()))
    stats = _instrument_statistics(stage) if stage is not None else {}
    if stats:
        out.append(("instrument_end", stats))
    return out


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
        Receive the run's documents (:mod:`spm_scan.engine.events`).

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

    def forward(events: list[tuple[str, dict[str, Any]]]) -> None:
        for name, doc in events:
            for s in sinks:
                s.event(name, doc)

    # Ctrl-C and SIGTERM stop the loop between blocks (blocks last milliseconds, every
    # instrument wait has a deadline): raised where the signal lands, inside a weakref callback
    # or ``__del__`` (h5py runs many) it was lost, and the scan ran on
    latch = signals.deferred()
    interrupted = latch.__enter__()
    try:
        start = {"planner": planner.describe(), "step_nm": step_nm, "dt_s": stage.dt_s}
        if isinstance(planner, HasTables):  # its events fill these (engine.events, Tables)
            start["tables"] = dict(planner.tables)
        for s in sinks:
            s.start({**start, "budget_ticks": budget})
        on_sample, last = True, None
        while True:
            if (caught := interrupted() or signals.pending()) is not None:
                raise caught
            v = verdict(
                planner, rules, ticks=ticks, budget=budget, on_sample=on_sample,
                step_nm=step_nm, dt_s=stage.dt_s, last=last,
            )  # fmt: skip
            if v is not None:
                (stop, reason), status = v, "success"
                break
            rows, on_sample, error = planner.advance(
                stage, min(planner.block_ticks, budget - ticks)
            )
            last = rows[-1] if rows.shape[0] else None
            if rows.shape[0]:
                for s in sinks:
                    s.append(rows)
                ticks += rows.shape[0]
                t_s = float(rows[-1, 0])
            forward(planner.events())
            if error is not None:
                raise error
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
        forward(final_documents(planner, stage))
        for s in sinks:
            s.close(status, reason)
    return ScanResult(
        samples=ticks,
        path_nm=ticks * step_nm,
        time_s=t_s,
        exit_status=status,
        stop=stop,
        reason=result_reason(planner, stop, reason),
        lock=planner.lock,
    )


def result_reason(planner: Planner, stop: str, reason: str) -> str:
    """A run's reason as its result says it: where the planner had locked, if the run
    stopped for another reason."""
    lk = planner.lock
    if lk is not None and stop != "lock":
        return f"{reason}; locked on ({lk.x_nm:.6g}, {lk.y_nm:.6g}) nm"
    return reason
