"""The compiled tick loop of the reactive climb: one implementation of the per-tick math.

A tick: the stage executes the current set-point and answers (measured x, y, z); the
controller updates its dS/dt estimate from the new height, evaluates the law, turns the
unicycle (paper eqs. 8, 9) and moves the set-point one step ``V dt`` along the new heading.

:func:`controller_tick` is that controller step.  Three drivers call it:

* :func:`climb_direct` runs the whole tick loop compiled, with the plant's step
  (:func:`instruments.sim.plant_step_into`) in the loop (a :class:`instruments.direct.DirectStage`);
* :func:`climb_many` (and :func:`climb_many_parallel`) does the same for many climbs at once,
  each until its next event (the batch engine, :mod:`spm_scan.swarm`);
* :func:`climb_stage` calls any :class:`instruments.stage.Stage` once per tick (CAN).

The compiled tick loops run without reference counting (:mod:`spm_scan.compiled`).

Open-loop baselines (raster, serpentine, spiral) follow a precomputed set-point path with
:func:`follow_tick`, driven the same two ways (:func:`follow_direct`, :func:`follow_stage`);
they record the same columns, with the path's direction as heading and the same dS/dt
estimator.

Both give bit-identical rows for the same stage, seed and configuration (tested).

Row layout (``ROW``): ``t_s, x_set_nm, y_set_nm, x_nm, y_nm, z_nm, heading_rad, dsdt_nm_s``
-- the columns of ``/entry/samples``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit, prange

from instruments.sim import plant_step, plant_step_into
from instruments.stage import Stage
from spm_scan.compiled import NO_REFCOUNTS
from spm_scan.control import (
    ContourConfig,
    ControllerConfig,
    estimate_dsdt,
    estimator_alpha,
    isoline_gains,
    isoline_omega_rad_s,
    omega_rad_s,
)
from spm_scan.lock import history_push, lock_precheck_into

__all__ = [
    "ROW",
    "climb_direct",
    "climb_many",
    "climb_many_parallel",
    "climb_stage",
    "contour_direct",
    "contour_params",
    "contour_stage",
    "contour_state",
    "contour_tick",
    "controller_params",
    "controller_state",
    "controller_tick",
    "follow_direct",
    "follow_stage",
    "follow_tick",
]

ROW = ("t_s", "x_set_nm", "y_set_nm", "x_nm", "y_nm", "z_nm", "heading_rad", "dsdt_nm_s")

# controller state vector
C_X = 0  # current set-point, nm
C_Y = 1
C_HEADING = 2  # unwrapped heading, rad
C_ZPREV = 3  # previous height, nm
C_DSDT = 4  # dS/dt estimate, nm/s
C_HASPREV = 5  # 1 once a height has been seen
N_CSTATE = 6

# controller parameter vector
K_A = 0  # omega = A (1 - B sign dS/dt)
K_B = 1
K_SIGN = 2
K_SPEED = 3  # nm/s
K_DT = 4  # s
K_ALPHA = 5  # estimator low-pass coefficient
N_CPARAMS = 6


def controller_params(config: ControllerConfig) -> np.ndarray:
    """Parameter vector of the compiled controller for a configuration."""
    a, b, sign = config.coefficients()
    p = np.zeros(N_CPARAMS)
    p[K_A] = a
    p[K_B] = b
    p[K_SIGN] = sign
    p[K_SPEED] = config.speed_nm_s
    p[K_DT] = config.dt_s
    p[K_ALPHA] = estimator_alpha(config.estimator_tau_s, config.dt_s)
    return p


def controller_state(x0_nm: float, y0_nm: float, heading_rad: float) -> np.ndarray:
    """Initial controller state: set-point at the start, heading, no height seen yet."""
    s = np.zeros(N_CSTATE)
    s[C_X] = x0_nm
    s[C_Y] = y0_nm
    s[C_HEADING] = heading_rad
    return s


@njit(cache=True, **NO_REFCOUNTS)
def controller_tick(
    cs: np.ndarray,
    cp: np.ndarray,
    t_s: float,
    x_nm: float,
    y_nm: float,
    z_nm: float,
    row: np.ndarray,
) -> None:
    """Record the tick's row and advance the controller to the next set-point."""
    dt = cp[K_DT]
    if cs[C_HASPREV] > 0.0:
        cs[C_DSDT] = estimate_dsdt(z_nm, cs[C_ZPREV], cs[C_DSDT], cp[K_ALPHA], dt)
    cs[C_ZPREV] = z_nm
    cs[C_HASPREV] = 1.0
    row[0] = t_s
    row[1] = cs[C_X]
    row[2] = cs[C_Y]
    row[3] = x_nm
    row[4] = y_nm
    row[5] = z_nm
    row[6] = cs[C_HEADING]
    row[7] = cs[C_DSDT]
    w = omega_rad_s(cp[K_A], cp[K_B], cp[K_SIGN], cs[C_DSDT])
    h = cs[C_HEADING] + w * dt
    cs[C_HEADING] = h
    step = cp[K_SPEED] * dt
    cs[C_X] += step * math.cos(h)
    cs[C_Y] += step * math.sin(h)


# not cached: numba's cache does not track the kernel passed in (stale code, vanished refs)
@njit(cache=False)
def climb_direct(
    cs: np.ndarray,
    cp: np.ndarray,
    ps: np.ndarray,
    pp: np.ndarray,
    kernel: object,
    sdata: np.ndarray,
    sparams: np.ndarray,
    noise: np.ndarray,
    tick0: int,
    out: np.ndarray,
) -> int:
    """Run ``out.shape[0]`` ticks against the in-process plant; return the ticks done.

    Fewer than requested means the tip left the sample on the next tick (that tick is not
    recorded: it has no height).
    """
    return _climb_direct_ticks(
        cs, cp, ps, pp, kernel, sdata, sparams, noise, tick0, out, np.empty(3), np.empty(6)
    )


@njit(cache=False, **NO_REFCOUNTS)
def _climb_direct_ticks(
    cs: np.ndarray,
    cp: np.ndarray,
    ps: np.ndarray,
    pp: np.ndarray,
    kernel: object,
    sdata: np.ndarray,
    sparams: np.ndarray,
    noise: np.ndarray,
    tick0: int,
    out: np.ndarray,
    meas: np.ndarray,
    scratch: np.ndarray,
) -> int:
    """:func:`climb_direct`'s loop, without reference counting (the caller owns every array)."""
    dt = cp[K_DT]
    n = out.shape[0]
    for k in range(n):
        if not plant_step_into(
            ps, pp, cs[C_X], cs[C_Y], noise[k], kernel, sdata, sparams, meas, scratch
        ):
            return k
        controller_tick(cs, cp, (tick0 + k + 1) * dt, meas[0], meas[1], meas[2], out[k])
    return n


# events of the batch engine: why :func:`climb_many` handed a probe back
EV_IDLE = -1  # (input) the probe is finished: skip it
EV_NOISE = 1  # its noise draws are used up: refill and call again
EV_BLOCK_END = 2  # a block ended that needs the planner: lock possible, deadline or budget
EV_LEFT = 3  # the tip left the sample (the failing tick executed, not recorded)

# counters of each probe of the batch engine (int64 columns)
B_TICKS = 0  # ticks recorded so far
B_BUDGET = 1  # tick budget
B_BLOCK = 2  # ticks per block (the planner's block_ticks)
B_IN_BLOCK = 3  # ticks into the current block
B_HORIZON = 4  # a block ending beyond this tick count needs the planner (refine deadline)
B_STAGE_TICK = 5  # the stage's tick counter (the failing tick counts)
B_NOISE_POS = 6  # next noise row
B_NOISE_LEN = 7  # noise rows held
B_LOOPS = 8  # loops of the lock test
B_CAPTURED = 9  # rows written to the capture buffer since the caller last emptied it
N_COUNTERS = 10


@njit(cache=False, **NO_REFCOUNTS)
def _climb_ticks(
    csp: np.ndarray,
    cpp: np.ndarray,
    psp: np.ndarray,
    ppp: np.ndarray,
    kernel: object,
    sdata: np.ndarray,
    sparams: np.ndarray,
    noisep: np.ndarray,
    c: np.ndarray,
    checking: bool,
    closure: float,
    ring: np.ndarray,
    meta: np.ndarray,
    lastp: np.ndarray,
    capp: np.ndarray,
    bounds: np.ndarray,
    row: np.ndarray,
    meas: np.ndarray,
    scratch: np.ndarray,
) -> int:
    """The tick loop of one probe until its next event (no reference counting: the caller owns
    every array for the whole call).  ``capp``: rows ``(k, len(ROW))`` receiving a copy of each
    row (at ``c[B_CAPTURED]``), or ``k = 0`` for none; ``k`` at least the noise rows held."""
    capture = capp.shape[0] > 0
    dt = cpp[K_DT]
    loops = c[B_LOOPS]
    while True:
        if c[B_NOISE_POS] >= c[B_NOISE_LEN]:
            return EV_NOISE
        row_noise = noisep[c[B_NOISE_POS]]
        on = plant_step_into(
            psp, ppp, csp[C_X], csp[C_Y], row_noise, kernel, sdata, sparams, meas, scratch
        )
        c[B_NOISE_POS] += 1
        c[B_STAGE_TICK] += 1
        if not on:
            return EV_LEFT
        controller_tick(csp, cpp, c[B_STAGE_TICK] * dt, meas[0], meas[1], meas[2], row)
        history_push(ring, meta, row)
        if capture:
            k = c[B_CAPTURED]
            for j in range(row.shape[0]):
                capp[k, j] = row[j]
            c[B_CAPTURED] = k + 1
        lastp[0] = meas[0]
        lastp[1] = meas[1]
        c[B_TICKS] += 1
        c[B_IN_BLOCK] += 1
        if c[B_IN_BLOCK] >= c[B_BLOCK] or c[B_TICKS] >= c[B_BUDGET]:  # a block ends
            c[B_IN_BLOCK] = 0
            if c[B_TICKS] >= c[B_BUDGET] or c[B_TICKS] > c[B_HORIZON]:
                return EV_BLOCK_END
            if checking and lock_precheck_into(ring, meta, loops, closure, bounds):
                return EV_BLOCK_END


@njit(cache=False)
def _climb_probe(
    p: int,
    cs: np.ndarray,
    cp: np.ndarray,
    ps: np.ndarray,
    pp: np.ndarray,
    kernel: object,
    sdata: np.ndarray,
    sparams: np.ndarray,
    noise: np.ndarray,
    counters: np.ndarray,
    check: np.ndarray,
    closure_nm: np.ndarray,
    rings: Any,
    metas: Any,
    last: np.ndarray,
    ev: np.ndarray,
    cap: np.ndarray,
) -> None:
    """Advance probe ``p`` of :func:`climb_many` until its next event."""
    if ev[p] == EV_IDLE:
        return
    ev[p] = _climb_ticks(
        cs[p], cp[p], ps[p], pp[p], kernel, sdata, sparams, noise[p], counters[p], check[p],
        closure_nm[p], rings[p], metas[p], last[p], cap[p],
        np.empty(counters[p, B_LOOPS] + 1, dtype=np.int64), np.empty(8), np.empty(3), np.empty(6),
    )  # fmt: skip


# not cached: numba's cache does not track the kernel passed in (stale code, vanished refs)
@njit(cache=False)
def climb_many(
    cs: np.ndarray,
    cp: np.ndarray,
    ps: np.ndarray,
    pp: np.ndarray,
    kernel: object,
    sdata: np.ndarray,
    sparams: np.ndarray,
    noise: np.ndarray,
    counters: np.ndarray,
    check: np.ndarray,
    closure_nm: np.ndarray,
    rings: Any,
    metas: Any,
    last: np.ndarray,
    ev: np.ndarray,
    cap: np.ndarray,
) -> None:
    """Many independent climbs on one surface, each run until its next event.

    Row ``p`` of ``cs, cp, ps, pp`` is probe ``p``'s controller and plant, ``noise[p]`` its
    draws, ``counters[p]`` its ``B_*`` counters; ``rings[p], metas[p]`` its lock detector's
    history (:func:`spm_scan.lock.history_push`), which receives every row.  The per-tick math
    is :func:`controller_tick` and the plant step, exactly as in :func:`climb_direct`; at the
    end of each block (the planner's ``block_ticks``, as :func:`spm_scan.runner.run_scan` cuts
    them) the compiled :func:`spm_scan.lock.lock_precheck` runs when ``check[p]``, and the
    probe is handed back (``ev[p] = EV_BLOCK_END``) only if it passes, the refine horizon is
    passed or the budget is spent.  ``ev[p]`` receives the event; ``last[p]`` the last
    measured ``(x, y)``.  Probes with ``ev[p] == EV_IDLE`` are skipped.  ``cap``, shape
    ``(probes, k, len(ROW))``: with ``k > 0`` (at least the noise rows held) each probe's rows
    are also copied to ``cap[p, c[B_CAPTURED]:]`` (the caller empties it after each call, setting
    ``B_CAPTURED`` to 0); ``k = 0`` captures nothing.
    """
    for p in range(cs.shape[0]):
        _climb_probe(
            p, cs, cp, ps, pp, kernel, sdata, sparams, noise, counters, check, closure_nm,
            rings, metas, last, ev, cap,
        )  # fmt: skip


# not cached: numba's cache does not track the kernel passed in (stale code, vanished refs)
@njit(cache=False, parallel=True)
def climb_many_parallel(
    cs: np.ndarray,
    cp: np.ndarray,
    ps: np.ndarray,
    pp: np.ndarray,
    kernel: object,
    sdata: np.ndarray,
    sparams: np.ndarray,
    noise: np.ndarray,
    counters: np.ndarray,
    check: np.ndarray,
    closure_nm: np.ndarray,
    rings: Any,
    metas: Any,
    last: np.ndarray,
    ev: np.ndarray,
    cap: np.ndarray,
) -> None:
    """:func:`climb_many` with the probes spread over numba's threads (``prange``)."""
    for q in prange(cs.shape[0]):
        p: Any = np.int64(q)  # prange counts in uint64
        _climb_probe(
            p, cs, cp, ps, pp, kernel, sdata, sparams, noise, counters, check, closure_nm,
            rings, metas, last, ev, cap,
        )  # fmt: skip


def climb_stage(
    stage: Stage, cs: np.ndarray, cp: np.ndarray, out: np.ndarray
) -> tuple[int, BaseException | None]:
    """Run ``out.shape[0]`` ticks against any :class:`Stage`, one call per tick.

    Returns ``(ticks done, error)``: an error raised by the stage (or Ctrl-C) ends the block
    and is handed back, not raised, so the rows answered before it can still be recorded.
    """
    n = out.shape[0]
    for k in range(n):
        try:
            r = stage.step(float(cs[C_X]), float(cs[C_Y]))
        except BaseException as exc:
            return k, exc
        if not r.on_sample:
            return k, None
        controller_tick(cs, cp, r.t_s, r.x_nm, r.y_nm, r.z_nm, out[k])
    return n, None


@njit(cache=True, **NO_REFCOUNTS)
def follow_tick(
    cs: np.ndarray,
    cp: np.ndarray,
    t_s: float,
    x_nm: float,
    y_nm: float,
    z_nm: float,
    x_next: float,
    y_next: float,
    row: np.ndarray,
) -> None:
    """Record an open-loop tick: the set-point ``cs[C_X], cs[C_Y]`` was executed; move to the next."""
    if cs[C_HASPREV] > 0.0:
        cs[C_DSDT] = estimate_dsdt(z_nm, cs[C_ZPREV], cs[C_DSDT], cp[K_ALPHA], cp[K_DT])
    cs[C_ZPREV] = z_nm
    cs[C_HASPREV] = 1.0
    dx = x_next - cs[C_X]
    dy = y_next - cs[C_Y]
    if dx != 0.0 or dy != 0.0:
        cs[C_HEADING] = math.atan2(dy, dx)
    row[0] = t_s
    row[1] = cs[C_X]
    row[2] = cs[C_Y]
    row[3] = x_nm
    row[4] = y_nm
    row[5] = z_nm
    row[6] = cs[C_HEADING]
    row[7] = cs[C_DSDT]
    cs[C_X] = x_next
    cs[C_Y] = y_next


# not cached: numba's cache does not track the kernel passed in (stale code, vanished refs)
@njit(cache=False)
def follow_direct(
    cs: np.ndarray,
    cp: np.ndarray,
    ps: np.ndarray,
    pp: np.ndarray,
    kernel: object,
    sdata: np.ndarray,
    sparams: np.ndarray,
    noise: np.ndarray,
    tick0: int,
    xs_next: np.ndarray,
    ys_next: np.ndarray,
    out: np.ndarray,
) -> int:
    """Follow a set-point path against the in-process plant; ``xs_next[k]`` follows tick k."""
    meas = np.empty(3)
    scratch = np.empty(6)
    dt = cp[K_DT]
    n = out.shape[0]
    for k in range(n):
        if not plant_step_into(
            ps, pp, cs[C_X], cs[C_Y], noise[k], kernel, sdata, sparams, meas, scratch
        ):
            return k
        follow_tick(
            cs, cp, (tick0 + k + 1) * dt, meas[0], meas[1], meas[2], xs_next[k], ys_next[k], out[k]
        )
    return n


def follow_stage(
    stage: Stage,
    cs: np.ndarray,
    cp: np.ndarray,
    xs_next: np.ndarray,
    ys_next: np.ndarray,
    out: np.ndarray,
) -> tuple[int, BaseException | None]:
    """Follow a set-point path against any :class:`Stage`; errors handed back as in :func:`climb_stage`."""
    n = out.shape[0]
    for k in range(n):
        try:
            r = stage.step(float(cs[C_X]), float(cs[C_Y]))
        except BaseException as exc:  # re-raised by the runner after recording
            return k, exc
        if not r.on_sample:
            return k, None
        follow_tick(
            cs, cp, r.t_s, r.x_nm, r.y_nm, r.z_nm, float(xs_next[k]), float(ys_next[k]), out[k]
        )
    return n, None


# --------------------------------------------------------------------------------------
# isoline (contour) following -- our law (spm_scan.control.isoline_omega_rad_s)
# --------------------------------------------------------------------------------------
# contour state vector: the controller state (C_X .. C_HASPREV), then
Q_MODE = 6  # 0: approaching the level (eq. 11); 1: probing the slope (one loop); 2: following
Q_INT = 7  # integral of e = z - c since following began, nm s
Q_SWITCH_T = 8  # time of the first following tick, s (-1 before)
Q_ZMIN = 9  # lowest height over the probe loop, nm
Q_SIGN = 10  # approach direction: +1 ascend (started below c), -1 descend; 0 before a height
Q_KP = 11  # gains placed when following begins (isoline_gains)
Q_KD = 12
Q_KI = 13
Q_SLOPE = 14  # slope sigma the gains were placed for, nm/nm
Q_HEAD0 = 15  # heading when the level was passed, rad
Q_ZMAX = 16  # highest height over the probe loop, nm
N_QSTATE = 17

# contour parameter vector: the controller parameters (K_A .. K_ALPHA), then
P_LEVEL = 6  # c, nm
P_SIDE = 7  # +1 higher ground on the left, -1 on the right
P_OMEGA0 = 8  # feed-forward turn, rad/s
P_WMAX = 9  # turn-rate limit, rad/s
P_WN = 10  # bandwidth, rad/s
P_SLOPE = 11  # given slope (0: measured by the probe loop)
P_SLOPE_FRACTION = 12
N_QPARAMS = 13


def contour_params(config: ContourConfig) -> np.ndarray:
    """Parameter vector of the compiled contour controller for a configuration."""
    p = np.zeros(N_QPARAMS)
    p[:N_CPARAMS] = controller_params(config.approach_controller())
    p[P_LEVEL] = config.level_nm
    p[P_SIDE] = float(config.side)
    p[P_OMEGA0] = config.omega0_rad_s
    p[P_WMAX] = config.omega_limit_rad_s
    p[P_WN] = config.bandwidth_rad_s
    p[P_SLOPE] = config.slope
    p[P_SLOPE_FRACTION] = config.slope_fraction
    return p


def contour_state(x0_nm: float, y0_nm: float, heading_rad: float) -> np.ndarray:
    """Initial contour state: set-point at the start, heading, approaching, nothing seen."""
    s = np.zeros(N_QSTATE)
    s[:N_CSTATE] = controller_state(x0_nm, y0_nm, heading_rad)
    s[Q_SWITCH_T] = -1.0
    return s


@njit(cache=True)
def contour_tick(
    cs: np.ndarray,
    cp: np.ndarray,
    t_s: float,
    x_nm: float,
    y_nm: float,
    z_nm: float,
    row: np.ndarray,
) -> None:
    """Record the tick's row (``ROW``) and advance the contour controller to the next set-point.

    Three phases, all from measured heights only: approach (eq. 11, ascending if the first
    height is below the level, else descending) until the height passes the level; one
    probe loop at the constant turn rate K1 (a circle of radius ``r = V / K1`` across the
    level, over which the heights span ``2 r |grad S|`` to first order; the span, not the
    peak of the noisy dS/dt, gives the slope), skipped when the slope is given; then our
    isoline law with the gains placed for ``slope_fraction * (z_max - z_min) / (2 r)``.
    """
    dt = cp[K_DT]
    if cs[C_HASPREV] > 0.0:
        cs[C_DSDT] = estimate_dsdt(z_nm, cs[C_ZPREV], cs[C_DSDT], cp[K_ALPHA], dt)
    cs[C_ZPREV] = z_nm
    cs[C_HASPREV] = 1.0
    e = z_nm - cp[P_LEVEL]
    if cs[Q_SIGN] == 0.0:
        cs[Q_SIGN] = 1.0 if e < 0.0 else -1.0
    if cs[Q_MODE] == 0.0 and e * cs[Q_SIGN] >= 0.0:  # the level is passed
        cs[Q_MODE] = 1.0
        cs[Q_HEAD0] = cs[C_HEADING]
        cs[Q_ZMIN] = z_nm
        cs[Q_ZMAX] = z_nm
    if cs[Q_MODE] == 1.0:
        cs[Q_ZMIN] = min(cs[Q_ZMIN], z_nm)
        cs[Q_ZMAX] = max(cs[Q_ZMAX], z_nm)
        slope = cp[P_SLOPE]
        if slope <= 0.0 and abs(cs[C_HEADING] - cs[Q_HEAD0]) >= 2.0 * math.pi:
            # the probe circle's radius is V / K1
            span = cs[Q_ZMAX] - cs[Q_ZMIN]
            slope = cp[P_SLOPE_FRACTION] * span * cp[K_A] / (2.0 * cp[K_SPEED])
        if slope > 0.0:  # given, or measured over the whole probe loop: follow
            kp, kd, ki = isoline_gains(slope, cp[K_SPEED], cp[P_WN])
            cs[Q_KP] = kp
            cs[Q_KD] = kd
            cs[Q_KI] = ki
            cs[Q_SLOPE] = slope
            cs[Q_MODE] = 2.0
            cs[Q_INT] = 0.0
            cs[Q_SWITCH_T] = t_s
    row[0] = t_s
    row[1] = cs[C_X]
    row[2] = cs[C_Y]
    row[3] = x_nm
    row[4] = y_nm
    row[5] = z_nm
    row[6] = cs[C_HEADING]
    row[7] = cs[C_DSDT]
    if cs[Q_MODE] == 0.0:
        w = omega_rad_s(cp[K_A], cp[K_B], cs[Q_SIGN], cs[C_DSDT])
    elif cs[Q_MODE] == 1.0:
        w = cp[K_A]
    else:
        wmax = cp[P_WMAX]
        acc = cs[Q_INT] + e * dt
        lim = wmax / cs[Q_KI]  # anti-windup: the integral alone never asks more than the limit
        cs[Q_INT] = min(max(acc, -lim), lim)
        w = isoline_omega_rad_s(
            e,
            cs[C_DSDT],
            cs[Q_INT],
            cp[P_SIDE],
            cp[P_OMEGA0],
            cs[Q_KP],
            cs[Q_KD],
            cs[Q_KI],
            wmax,
        )
    h = cs[C_HEADING] + w * dt
    cs[C_HEADING] = h
    step = cp[K_SPEED] * dt
    cs[C_X] += step * math.cos(h)
    cs[C_Y] += step * math.sin(h)


# not cached: numba's cache does not track the kernel passed in (stale code, vanished refs)
@njit(cache=False)
def contour_direct(
    cs: np.ndarray,
    cp: np.ndarray,
    ps: np.ndarray,
    pp: np.ndarray,
    kernel: object,
    sdata: np.ndarray,
    sparams: np.ndarray,
    noise: np.ndarray,
    tick0: int,
    out: np.ndarray,
) -> int:
    """Run ``out.shape[0]`` contour ticks against the in-process plant (as :func:`climb_direct`)."""
    meas = np.empty(3)
    dt = cp[K_DT]
    n = out.shape[0]
    for k in range(n):
        if not plant_step(ps, pp, cs[C_X], cs[C_Y], noise[k], kernel, sdata, sparams, meas):
            return k
        contour_tick(cs, cp, (tick0 + k + 1) * dt, meas[0], meas[1], meas[2], out[k])
    return n


def contour_stage(
    stage: Stage, cs: np.ndarray, cp: np.ndarray, out: np.ndarray
) -> tuple[int, BaseException | None]:
    """Run ``out.shape[0]`` contour ticks against any :class:`Stage` (as :func:`climb_stage`)."""
    n = out.shape[0]
    for k in range(n):
        try:
            r = stage.step(float(cs[C_X]), float(cs[C_Y]))
        except BaseException as exc:  # re-raised by the runner after recording
            return k, exc
        if not r.on_sample:
            return k, None
        contour_tick(cs, cp, r.t_s, r.x_nm, r.y_nm, r.z_nm, out[k])
    return n, None
