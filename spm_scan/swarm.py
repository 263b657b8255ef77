"""Many climbs at once on one surface: the batch engine behind sweeps.

:func:`run_climbs` advances independent reactive climbs (different seeds, headings, gains,
noise) through one compiled call (:func:`spm_scan.engine.climb_many`), which shares the
surface and runs the very same per-tick math as a single climb.  The batch holds every
climb's controller and plant state in persistent arrays (the planners and stages hold views
of their rows), and the compiled loop writes each climb's rows straight into its lock
detector's ring-buffer history.  At the end of each block (cut as
:func:`spm_scan.runner.run_scan` cuts them) the loop runs the compiled lock pre-check
(:func:`spm_scan.lock.lock_precheck`); only when it passes -- or a refine deadline or the
budget is reached -- does the climb come back to Python, where its own
:class:`~spm_scan.planners.ReactivePlanner` runs the exact lock test and the orbit
refinement.  The pre-check is a necessary condition of that test, so a climb gives the same
rows, lock and stop here as through :func:`spm_scan.runner.run_scan` on a
:class:`~instruments.direct.DirectStage` with the same seed (tested bit for bit).

Memory is bounded by the batch: each climb's bounded lock history and a page of noise draws
(``noise_page`` rows of 3 floats); rows are not kept unless the caller asks
(``capture=True``: every row of every climb, in ``ROW`` layout, the caller's memory).  Each
stage's noise stream is drawn a page ahead, so after the call it may have handed out up to a
page more than was used (a stage is finished with its climb).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import get_num_threads, set_num_threads
from numba.typed import List

from instruments.direct import DirectStage
from spm_scan import engine as eng
from spm_scan.lock import LockResult
from spm_scan.planners import ReactivePlanner
from spm_scan.runner import StopRules

__all__ = ["ClimbOutcome", "run_climbs"]

_NEVER = np.iinfo(np.int64).max


@dataclass(frozen=True, kw_only=True)
class ClimbOutcome:
    """How one climb of a batch ended (as :class:`spm_scan.runner.ScanResult`, without files).

    ``rows``: every recorded row (``engine.ROW`` layout, ``(samples, 8)``) when the climb ran
    with ``capture=True``, else None (not part of equality).
    """

    samples: int
    path_nm: float
    stop: str
    lock: LockResult | None
    last_x_nm: float
    last_y_nm: float
    rows: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def time_s(self) -> float:
        """Time of the last recorded row, s (0 without rows), as ``ScanResult.time_s``."""
        if self.rows is None or self.rows.shape[0] == 0:
            return 0.0
        return float(self.rows[-1, 0])


def _joined(blocks: list[np.ndarray]) -> np.ndarray:
    """One climb's captured blocks as one ``(samples, len(ROW))`` array."""
    return np.concatenate(blocks) if blocks else np.empty((0, len(eng.ROW)))


def _sync(c: np.ndarray, planner: ReactivePlanner) -> None:
    """Copy the planner's block length and refine deadline into a probe's counters."""
    c[eng.B_BLOCK] = planner.block_ticks
    c[eng.B_LOOPS] = planner.config.lock.loops
    left = planner.ticks_to_deadline()
    c[eng.B_HORIZON] = _NEVER if left is None else c[eng.B_TICKS] + left


def run_climbs(
    planners: list[ReactivePlanner],
    stages: list[DirectStage],
    rules: StopRules | Sequence[StopRules],
    *,
    threads: int | None = None,
    noise_page: int = 2048,
    capture: bool = False,
) -> list[ClimbOutcome]:
    """Run every ``planners[p]`` on ``stages[p]`` (all on one surface) until its stop rule fires.

    Parameters
    ----------
    planners, stages : list
        One fresh :class:`ReactivePlanner` per :class:`DirectStage`, all stages on one Surface.
    rules : StopRules or sequence of StopRules
        Budgets and lock rule: one shared by every climb, or one per climb.
    threads : int, optional
        Spread the climbs over this many numba threads (``prange``); default one thread
        (the serial loop).  Results do not depend on it.
    noise_page : int
        Noise rows drawn ahead per climb (memory: ``24 * noise_page`` bytes per climb, and
        ``64 * noise_page`` more with ``capture``).
    capture : bool
        Keep every row of every climb (:attr:`ClimbOutcome.rows`, the rows ``run_scan`` would
        hand its sinks).  Off, the engine copies no row.
    """
    if len(planners) != len(stages) or not planners:
        raise ValueError("run_climbs: one DirectStage per planner, at least one")
    surface = stages[0].surface
    if any(s.surface is not surface for s in stages):
        raise ValueError("run_climbs: every stage must share one Surface object")
    if threads is not None and threads < 1:
        raise ValueError(f"run_climbs: threads: expected an integer >= 1, got {threads!r}")
    if noise_page < 1:
        raise ValueError(f"run_climbs: noise_page: expected an integer >= 1, got {noise_page!r}")
    m = len(planners)
    per_climb = [rules] * m if isinstance(rules, StopRules) else list(rules)
    if len(per_climb) != m:
        raise ValueError(
            f"run_climbs: rules: expected one StopRules or {m} (one per climb), got {len(per_climb)}"
        )
    steps = np.array([p.config.controller.speed_nm_s * p.config.controller.dt_s for p in planners])
    # persistent batch arrays; planners and stages hold views of their rows from here on
    cs = np.stack([p.cstate for p in planners])
    cp = np.stack([p.cparams for p in planners])
    ps = np.stack([s.state for s in stages])
    pp = np.stack([s.params for s in stages])
    for i in range(m):
        planners[i].cstate, planners[i].cparams = cs[i], cp[i]
        stages[i].state = ps[i]
    counters = np.zeros((m, eng.N_COUNTERS), dtype=np.int64)
    noise = np.zeros((m, noise_page, stages[0].noise._width))
    check = np.zeros(m, dtype=np.bool_)
    closure = np.zeros(m)
    last = np.zeros((m, 2))
    ev = np.zeros(m, dtype=np.int64)
    cap = np.zeros((m, noise_page if capture else 0, len(eng.ROW)))  # rows between two calls
    blocks: list[list[np.ndarray]] = [[] for _ in range(m)]
    rings, metas = List(), List()
    stop = [""] * m
    for i, (pl, st) in enumerate(zip(planners, stages, strict=True)):
        c = counters[i]
        c[eng.B_BUDGET] = per_climb[i].max_ticks(steps[i], st.dt_s)
        c[eng.B_STAGE_TICK] = st.tick
        _sync(c, pl)
        check[i] = pl.detector.result is None
        closure[i] = pl.detector.closure_limit_nm
        rings.append(pl.detector.ring)
        metas.append(pl.detector.meta)
        ev[i] = eng.EV_NOISE  # its first page is drawn before the first call
        if c[eng.B_BUDGET] <= 0:
            ev[i], stop[i] = eng.EV_IDLE, "budget"
    synced = np.zeros(m, dtype=np.int64)  # ticks handed to each planner so far
    run = eng.climb_many if threads is None else eng.climb_many_parallel
    saved = get_num_threads()
    if threads is not None:
        set_num_threads(threads)
    try:
        while (ev != eng.EV_IDLE).any():
            for i in np.flatnonzero(ev == eng.EV_NOISE).tolist():  # refill used-up pages
                c = counters[i]
                k = int(min(noise_page, c[eng.B_BUDGET] - c[eng.B_TICKS]))
                noise[i, :k] = stages[i].noise.take(k)
                c[eng.B_NOISE_POS], c[eng.B_NOISE_LEN] = 0, k
                ev[i] = 0
            run(
                cs, cp, ps, pp, surface.kernel, surface.data, surface.params, noise, counters,
                check, closure, rings, metas, last, ev, cap,
            )  # fmt: skip
            if capture:  # at most one page of rows since the last call: one per noise row
                for i in np.flatnonzero(counters[:, eng.B_CAPTURED]).tolist():
                    blocks[i].append(cap[i, : counters[i, eng.B_CAPTURED]].copy())
                    counters[i, eng.B_CAPTURED] = 0
            for i in np.flatnonzero((ev == eng.EV_BLOCK_END) | (ev == eng.EV_LEFT)).tolist():
                pl, c = planners[i], counters[i]
                pl.after_pushed(int(c[eng.B_TICKS] - synced[i]))
                synced[i] = c[eng.B_TICKS]
                if ev[i] == eng.EV_LEFT:
                    ev[i], stop[i] = eng.EV_IDLE, "left-sample"
                elif pl.locked and per_climb[i].stop_on_lock:
                    ev[i], stop[i] = eng.EV_IDLE, "lock"
                elif c[eng.B_TICKS] >= c[eng.B_BUDGET]:
                    ev[i], stop[i] = eng.EV_IDLE, "budget"
                else:
                    ev[i] = 0
                    _sync(c, pl)
                    det = pl.detector
                    check[i] = det.result is None
                    closure[i] = det.closure_limit_nm
                    rings[i], metas[i] = det.ring, det.meta  # a refinement makes a new one
    finally:
        if threads is not None:
            set_num_threads(saved)
        for i, st in enumerate(stages):
            st.tick = int(counters[i, eng.B_STAGE_TICK])
    ticks = counters[:, eng.B_TICKS]
    return [
        ClimbOutcome(
            samples=int(ticks[i]),
            path_nm=float(ticks[i] * steps[i]),
            stop=stop[i],
            lock=planners[i].lock,
            last_x_nm=float(last[i, 0]),
            last_y_nm=float(last[i, 1]),
            rows=_joined(blocks[i]) if capture else None,
        )
        for i in range(m)
    ]
