"""Many runs at once on one surface: the batch engine behind comparisons and sweeps.

:func:`run_climbs` advances independent runs of any compiled planners
(:class:`~spm_scan.engine.kernel.CompiledPlanner`: climbs, atom trackers, open-loop paths,
contours; different seeds, headings, gains, noise) through one compiled call per kind of
tick: the stages' batch (:class:`~instruments.stage.ProbeBatching`,
:class:`instruments.direct.ProbeBatch`) runs the plant and each planner's own compiled tick,
the very one :func:`spm_scan.engine.runner.run_scan` runs.  The planners' states are
persistent arrays (the planners hold views of their rows), and the ticks write their rows
straight into the planners' lock histories.  A run comes back to Python only at the end of a
block (cut as ``run_scan`` cuts them) where its tick asked for the planner, where the
planner reads every block (``reads_rows``) or where its budget is spent; the stop is decided
by :func:`spm_scan.engine.runner.verdict`, as in ``run_scan``.  So a run gives the same rows,
events, lock and stop here as through ``run_scan`` on a
:class:`~instruments.direct.DirectStage` with the same seed (tested bit for bit).

Each run may have its own sinks (``sinks=``): they receive the same documents as from
``run_scan`` (start, the rows when captured, the planner's events, close).

Memory is bounded by the batch: each planner's bounded lock history and a page of noise
draws (``noise_page`` rows of 3 floats); rows are not kept unless the caller asks
(``capture=True``: every row of every run, in ``ROW`` layout, the caller's memory) or the
planner reads them.  Each stage's noise stream is drawn a page ahead, so after the call it may
have handed out up to a page more than was used (a stage is finished with its run).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from instruments.stage import EVENT_LEFT_SAMPLE, EVENT_NOISE_USED, EVENT_SKIP, ProbeBatching
from spm_scan.base.rows import COL_T_S, COL_X_NM, COL_Y_NM, ROW
from spm_scan.engine.events import Sink
from spm_scan.engine.kernel import (
    B_BLOCK,
    B_BUDGET,
    B_EVERY,
    B_PATH_LEN,
    B_PATH_OFF,
    B_RING_CAP,
    B_RING_OFF,
    B_TICKS,
    N_COUNTERS,
    NO_PATH,
    NO_RING,
    P_DT,
    P_SPEED,
    CompiledPlanner,
    feed,
)
from spm_scan.engine.lock import History, LockResult
from spm_scan.engine.runner import StopRules, final_documents, result_reason, verdict

__all__ = [
    "ClimbOutcome",
    "run_climbs",
]


@dataclass(frozen=True, kw_only=True)
class ClimbOutcome:
    """How one run of a batch ended (as :class:`spm_scan.engine.runner.ScanResult`, without files).

    ``rows``: every recorded row (``engine.ROW`` layout, ``(samples, 8)``) when the batch ran
    with ``capture=True``, else None (not part of equality).
    """

    samples: int
    path_nm: float
    stop: str
    lock: LockResult | None
    last_x_nm: float
    last_y_nm: float
    rows: np.ndarray | None = field(default=None, compare=False, repr=False)
    reason: str = field(default="", compare=False)  # as ScanResult.reason
    time_s: float = 0.0  # time of the last recorded row, s (0 without rows), as ScanResult's


def _joined(blocks: list[np.ndarray]) -> np.ndarray:
    """One run's captured blocks as one ``(samples, len(ROW))`` array."""
    return np.concatenate(blocks) if blocks else np.empty((0, len(ROW)))


class _Rings:
    """The planners' lock histories as one pool (the feed's ring pool): each history's ring is a
    view of its rows of the pool and its meta a row of ``meta``.  A planner that replaced its
    history (a grown orbit) is picked up by :meth:`sync`: its new ring goes to the pool's free
    end, which grows geometrically, so that growing ``k`` histories of ``m`` climbs copies the
    pool ``O(log k)`` times, not ``k`` times (a 256-climb batch on a flat field, every climb
    growing its orbit three times, spent most of its time copying the pool)."""

    def __init__(self, planners: Sequence[CompiledPlanner], counters: np.ndarray) -> None:
        self.planners = planners
        self.counters = counters
        self.meta = np.zeros((len(planners), 2), dtype=np.int64)
        self.pool = NO_RING
        self.used = 0  # rows of the pool handed out
        self.held: list[History | None] = [None] * len(planners)
        self._place(range(len(planners)))

    def _place(self, changed: Sequence[int] | range) -> None:
        """Give the histories of planners ``changed`` rows at the pool's free end (a larger
        pool, with every held ring moved into it, only when they do not fit)."""
        hs = [self.planners[i].history for i in changed]
        need = sum(h.capacity for h in hs if h is not None)
        if self.used + need > self.pool.shape[0]:
            pool = np.empty((max(2 * self.pool.shape[0], self.used + need), NO_RING.shape[1]))
            pool[: self.used] = self.pool[: self.used]
            for i, h in enumerate(self.held):
                if h is not None and i not in changed:
                    o, cap = int(self.counters[i, B_RING_OFF]), int(self.counters[i, B_RING_CAP])
                    h.ring = pool[o : o + cap]
            self.pool = pool
        for i, h in zip(changed, hs, strict=True):
            self.held[i] = h
            if h is None:
                self.counters[i, B_RING_OFF], self.counters[i, B_RING_CAP] = 0, 0
                continue
            o, cap = self.used, h.capacity
            self.counters[i, B_RING_OFF], self.counters[i, B_RING_CAP] = o, cap
            self.pool[o : o + cap] = h.ring
            self.meta[i] = h.meta
            h.ring, h.meta = self.pool[o : o + cap], self.meta[i]
            self.used += cap

    def sync(self) -> None:
        """Take in the histories the planners replaced since the last call."""
        changed = [
            i
            for i, (p, h) in enumerate(zip(self.planners, self.held, strict=True))
            if p.history is not h
        ]
        if changed:
            self._place(changed)


def _paths(planners: Sequence[CompiledPlanner], counters: np.ndarray) -> np.ndarray:
    """The planners' open-loop paths as one pool (the feed's path pool)."""
    lens = [p.path.shape[0] for p in planners]
    counters[:, B_PATH_LEN] = lens
    counters[:, B_PATH_OFF] = np.concatenate([[0], np.cumsum(lens)[:-1]])
    return (
        np.ascontiguousarray(np.concatenate([p.path for p in planners])) if sum(lens) else NO_PATH
    )


def run_climbs(
    planners: Sequence[CompiledPlanner],
    stages: Sequence[Any],
    rules: StopRules | Sequence[StopRules],
    *,
    sinks: Sequence[Sequence[Sink]] | None = None,
    threads: int | None = None,
    noise_page: int = 2048,
    capture: bool = False,
) -> list[ClimbOutcome]:
    """Run every ``planners[p]`` on ``stages[p]`` (all on one surface) until its stop rule fires.

    Parameters
    ----------
    planners, stages : sequence
        One fresh compiled planner (:class:`~spm_scan.engine.kernel.CompiledPlanner`: a climb,
        atom tracker, path, contour) per stage; the stages run many probes in one compiled
        call (:class:`~instruments.stage.ProbeBatching`: :class:`instruments.direct.DirectStage`
        on one Surface).  Planners of different kinds run one kind after the other.
    rules : StopRules or sequence of StopRules
        Budgets and lock rule: one shared by every run, or one per run.
    sinks : sequence of sequences of Sink, optional
        Each run's sinks: the documents ``run_scan`` hands its sinks, its rows included.
    threads : int, optional
        Spread the runs over this many numba threads (``prange``); default one thread
        (the serial loop).  Results do not depend on it.
    noise_page : int
        Noise rows drawn ahead per run (memory: ``24 * noise_page`` bytes per run, and
        ``64 * noise_page`` more with ``capture``).
    capture : bool
        Keep every row of every run (:attr:`ClimbOutcome.rows`, the rows ``run_scan`` would
        hand its sinks).  Off, the engine copies no row (but to sinks, and for planners that
        read them).
    """
    m = len(planners)
    if len(stages) != m or not planners:
        raise ValueError("run_climbs: one stage per planner, at least one")
    if not all(isinstance(s, ProbeBatching) for s in stages):
        raise ValueError(
            "run_climbs: the stages must run many probes in one compiled call (probe_batch: "
            "DirectStage); use run_scan for any other stage"
        )
    if threads is not None and threads < 1:
        raise ValueError(f"run_climbs: threads: expected an integer >= 1, got {threads!r}")
    if noise_page < 1:
        raise ValueError(f"run_climbs: noise_page: expected an integer >= 1, got {noise_page!r}")
    per_run = [rules] * m if isinstance(rules, StopRules) else list(rules)
    if len(per_run) != m:
        raise ValueError(
            f"run_climbs: rules: expected one StopRules or {m} (one per climb), got {len(per_run)}"
        )
    per_sinks = [()] * m if sinks is None else [tuple(s) for s in sinks]
    if len(per_sinks) != m:
        raise ValueError(f"run_climbs: sinks: expected one sequence of sinks per run ({m})")
    out: list[ClimbOutcome | None] = [None] * m
    kinds: dict[Any, list[int]] = {}
    for i, p in enumerate(planners):
        kinds.setdefault(type(p).tick, []).append(i)
    for idx in kinds.values():
        got = _run_kind(
            [planners[i] for i in idx],
            [stages[i] for i in idx],
            [per_run[i] for i in idx],
            [per_sinks[i] for i in idx],
            threads=threads,
            noise_page=noise_page,
            capture=capture,
        )
        for i, o in zip(idx, got, strict=True):
            out[i] = o
    return [o for o in out if o is not None]


def _run_kind(
    planners: list[CompiledPlanner],
    stages: list[Any],
    rules: list[StopRules],
    sinks: list[tuple[Sink, ...]],
    *,
    threads: int | None,
    noise_page: int,
    capture: bool,
) -> list[ClimbOutcome]:
    """:func:`run_climbs` for planners of one kind of tick."""
    m = len(planners)
    tick = type(planners[0]).tick
    batch = stages[0].probe_batch(stages, noise_page)
    steps = np.array([p.cparams[P_SPEED] * p.cparams[P_DT] for p in planners])
    # persistent controller arrays; the planners hold views of their rows from here on
    cs = np.stack([p.cstate for p in planners])
    cp = np.stack([p.cparams for p in planners])
    for i, p in enumerate(planners):
        p.cstate, p.cparams = cs[i], cp[i]
    counters = np.zeros((m, N_COUNTERS), dtype=np.int64)
    rings = _Rings(planners, counters)
    paths = _paths(planners, counters)
    reads = np.array([p.reads_rows for p in planners])
    keep = capture or bool(reads.any()) or any(sinks)
    page = np.zeros((m, noise_page if keep else 1, len(ROW)))  # the rows since a refill
    ev = np.zeros(m, dtype=np.int64)
    blocks: list[list[np.ndarray]] = [[] for _ in range(m)]  # captured rows
    unread: list[list[np.ndarray]] = [[] for _ in range(m)]  # rows the planner has not read
    drained = np.zeros(m, dtype=np.int64)  # rows of the page handed out so far
    last: list[np.ndarray | None] = [None] * m  # each run's latest row
    stop, reason = [""] * m, [""] * m
    dt = float(batch.dt_s)

    def finish_run(i: int, kind: str, why: str, status: str = "success") -> None:
        ev[i], stop[i], reason[i] = EVENT_SKIP, kind, why
        docs = final_documents(planners[i], stages[i])
        for s in sinks[i]:
            for name, doc in docs:
                s.event(name, doc)
            s.close(status, why)

    for i, p in enumerate(planners):
        c = counters[i]
        c[B_BUDGET] = rules[i].max_ticks(steps[i], dt)
        c[B_BLOCK] = p.block_ticks
        c[B_EVERY] = int(p.reads_rows)
        start = {"planner": p.describe(), "step_nm": float(steps[i]), "dt_s": dt}
        for s in sinks[i]:
            s.start({**start, "budget_ticks": int(c[B_BUDGET])})
        ev[i] = EVENT_NOISE_USED  # its first page is drawn before the first call
    for i in range(m):
        v = verdict(
            planners[i], rules[i], ticks=0, budget=int(counters[i, B_BUDGET]), on_sample=True,
            step_nm=float(steps[i]), dt_s=dt,
        )  # fmt: skip
        if v is not None:
            finish_run(i, *v)
    fd = feed(counters, rings.pool, rings.meta, paths)
    try:
        while (ev != EVENT_SKIP).any():
            for i in np.flatnonzero(ev == EVENT_NOISE_USED).tolist():  # refill used-up pages
                c = counters[i]
                batch.refill(i, int(min(noise_page, c[B_BUDGET] - c[B_TICKS])))
                drained[i] = 0
                ev[i] = 0
            batch.run(tick, cs, cp, fd, page, ev, threads=threads)
            for i in np.flatnonzero((ev != 0) & (ev != EVENT_SKIP)).tolist():
                got = batch.rows_done(i) - int(ev[i] == EVENT_LEFT_SAMPLE)
                if got > drained[i]:
                    last[i] = page[i, min(got, page.shape[1]) - 1].copy()
                    if keep:
                        rows = page[i, drained[i] : got]  # a view: whoever keeps it copies
                        if capture:
                            blocks[i].append(rows.copy())
                        for s in sinks[i]:
                            s.append(rows)
                        if reads[i]:
                            unread[i].append(rows.copy())
                    drained[i] = got
                if ev[i] == EVENT_NOISE_USED:
                    continue
                pl, c = planners[i], counters[i]
                pl.after_block(_joined(unread[i]) if reads[i] else _joined([]))
                unread[i] = []
                for name, doc in pl.events():
                    for s in sinks[i]:
                        s.event(name, doc)
                v = verdict(
                    pl, rules[i], ticks=int(c[B_TICKS]), budget=int(c[B_BUDGET]),
                    on_sample=ev[i] != EVENT_LEFT_SAMPLE, step_nm=float(steps[i]), dt_s=dt,
                    last=last[i] if ev[i] == EVENT_LEFT_SAMPLE else None,
                )  # fmt: skip
                if v is not None:
                    finish_run(i, *v)
                    continue
                ev[i] = 0
                c[B_BLOCK] = pl.block_ticks
                pool = rings.pool
                rings.sync()  # the planner may have grown its history
                if rings.pool is not pool:
                    fd = feed(counters, rings.pool, rings.meta, paths)
    except BaseException as exc:
        for i in np.flatnonzero(ev != EVENT_SKIP).tolist():
            aborted = isinstance(exc, KeyboardInterrupt)
            why = f"{type(exc).__name__}: {exc}".splitlines()[0]
            finish_run(
                i, "interrupted" if aborted else "error", why, "abort" if aborted else "fail"
            )
        raise
    finally:
        batch.finish()
    ticks = counters[:, B_TICKS]
    ends = [
        (float(r[COL_X_NM]), float(r[COL_Y_NM]), float(r[COL_T_S])) if r is not None else (0.0,) * 3
        for r in last
    ]
    return [
        ClimbOutcome(
            samples=int(ticks[i]),
            path_nm=float(ticks[i] * steps[i]),
            stop=stop[i],
            lock=planners[i].lock,
            last_x_nm=ends[i][0],
            last_y_nm=ends[i][1],
            time_s=ends[i][2],
            rows=_joined(blocks[i]) if capture else None,
            reason=result_reason(planners[i], stop[i], reason[i]),
        )
        for i in range(m)
    ]
