"""Many climbs at once on one surface: the batch engine behind sweeps.

:func:`run_climbs` advances independent reactive climbs (different seeds, headings, gains,
noise) block by block through one compiled call (:func:`spm_scan.engine.climb_many`), which
shares the surface and runs the very same per-tick math as a single climb; lock detection
and orbit refinement are each climb's own :class:`~spm_scan.planners.ReactivePlanner`.  So a
climb gives the same rows, lock and stop here as through :func:`spm_scan.runner.run_scan`
on a :class:`~instruments.direct.DirectStage` with the same seed (tested bit for bit).

Memory is bounded by the batch: one block of rows per climb, and each climb's bounded lock
history.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from instruments.direct import DirectStage
from spm_scan.engine import climb_many
from spm_scan.lock import LockResult
from spm_scan.planners import ReactivePlanner
from spm_scan.runner import StopRules

__all__ = ["ClimbOutcome", "run_climbs"]


@dataclass(frozen=True, kw_only=True)
class ClimbOutcome:
    """How one climb of a batch ended (as :class:`spm_scan.runner.ScanResult`, without files)."""

    samples: int
    path_nm: float
    stop: str
    lock: LockResult | None
    last_x_nm: float
    last_y_nm: float


def run_climbs(
    planners: list[ReactivePlanner], stages: list[DirectStage], rules: StopRules
) -> list[ClimbOutcome]:
    """Run every ``planners[p]`` on ``stages[p]`` (all on one surface) until its stop rule fires."""
    if len(planners) != len(stages) or not planners:
        raise ValueError("run_climbs: one DirectStage per planner, at least one")
    surface = stages[0].surface
    if any(s.surface is not surface for s in stages):
        raise ValueError("run_climbs: every stage must share one Surface object")
    m = len(planners)
    steps = np.array([p.config.controller.speed_nm_s * p.config.controller.dt_s for p in planners])
    budgets = np.array([rules.max_ticks(st, s.dt_s) for st, s in zip(steps, stages, strict=True)])
    ticks = np.zeros(m, dtype=np.int64)
    active = np.ones(m, dtype=bool)
    stop = [""] * m
    last = np.zeros((m, 2))
    while active.any():
        idx = np.flatnonzero(active)
        n = np.array(
            [min(planners[i].block_ticks, budgets[i] - ticks[i]) for i in idx], dtype=np.int64
        )
        for i, k in zip(idx, n, strict=True):
            if k <= 0:
                active[i] = False
                stop[i] = "budget"
        keep = n > 0
        idx, n = idx[keep], n[keep]
        if idx.size == 0:
            break
        width = int(n.max())
        cs = np.stack([planners[i].cstate for i in idx])
        cp = np.stack([planners[i].cparams for i in idx])
        ps = np.stack([stages[i].state for i in idx])
        pp = np.stack([stages[i].params for i in idx])
        noise = np.zeros((idx.size, width, stages[idx[0]].noise._width))
        for j, i in enumerate(idx):
            noise[j, : n[j]] = stages[i].noise.take(int(n[j]))
        tick0 = np.array([stages[i].tick for i in idx], dtype=np.int64)
        out = np.empty((idx.size, width, 8))
        done = np.zeros(idx.size, dtype=np.int64)
        climb_many(
            cs, cp, ps, pp, surface.kernel, surface.data, surface.params, noise, tick0, n, out, done
        )
        for j, i in enumerate(idx):
            pl, st = planners[i], stages[i]
            pl.cstate[:] = cs[j]
            st.state[:] = ps[j]
            d = int(done[j])
            st.tick += min(d + 1, int(n[j]))
            rows = out[j, :d]
            pl.after_block(rows)
            ticks[i] += d
            if d:
                last[i] = rows[-1, 3:5]
            if d < n[j]:
                active[i], stop[i] = False, "left-sample"
            elif pl.locked and rules.stop_on_lock:
                active[i], stop[i] = False, "lock"
    return [
        ClimbOutcome(
            samples=int(ticks[i]),
            path_nm=float(ticks[i] * steps[i]),
            stop=stop[i],
            lock=planners[i].lock,
            last_x_nm=float(last[i, 0]),
            last_y_nm=float(last[i, 1]),
        )
        for i in range(m)
    ]
