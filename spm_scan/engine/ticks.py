"""The compiled ticks of the climb and of the open-loop paths (:mod:`spm_scan.engine.kernel`'s
signature and primitives; each keeps only its own math).

:func:`climb_tick` is the climb of the paper with its probe before law (11) and the loop
accounting of the lock (:mod:`spm_scan.engine.lock`); :func:`follow_tick` is the open-loop
baselines' (raster, serpentine, spiral: the next set-point comes from a precomputed path, the
heading is the path's direction, the same dS/dt estimator runs).

Rows are :data:`spm_scan.base.rows.ROW`, the columns of ``/entry/samples``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from spm_scan.base.compiled import NO_REFCOUNTS
from spm_scan.control.laws import omega_rad_s
from spm_scan.engine.kernel import (
    B_PATH_LEN,
    B_PATH_OFF,
    N_PARAMS,
    N_STATE,
    P_A,
    P_ALPHA,
    P_B,
    P_DT,
    P_PROBE_W,
    P_SIGN,
    P_SPEED,
    PENDING_CANDIDATE,
    PENDING_ESTIMATED,
    PENDING_NONE,
    PENDING_TESTED,
    PH_PROBE,
    S_DSDT,
    S_HEADING,
    S_PENDING,
    S_PHASE,
    S_X,
    S_Y,
    end_tick,
    move,
    place,
    probe_phase,
    sense,
    write_row,
)

__all__ = [
    "climb_tick",
    "follow_tick",
]

# --------------------------------------------------------------------------------------
# the climb: probe, law (11), loop accounting for the lock (docs/climb.md, ours)
# --------------------------------------------------------------------------------------
# climb state: the kernel's prefix, then
(
    C_LOOP_H0,  # heading at the start of the loop in progress, rad
    C_LOOP_SX,  # sums of the loop's executed set-points and their count
    C_LOOP_SY,
    C_LOOP_N,
    C_LOOPS,  # whole loops completed in this phase
    C_CX0,  # centres of the last three whole loops (0: the latest), nm
    C_CY0,
    C_CX1,
    C_CY1,
    C_CX2,
    C_CY2,
    C_LS0,  # row index where the latest whole loop started
    C_LS1,  # ... and the one before it
    C_LE0,  # row index just past the latest whole loop
    C_EST_SX,  # the estimate's sums over whole small loops
    C_EST_SY,
    C_EST_N,
    C_SHIFT_H0,  # heading where the orbit change began, rad
    C_SHIFT_END,  # row index where the last orbit change ended
    C_MS2,  # the climbing orbit's running mean square of dS/dt, (nm/s)^2 (K2 follows the slope)
    C_EST_FROM,  # estimate loops after which the loops are averaged (-1: the orbit not settled)
    C_ZMIN,  # the lowest and highest heights of the climb so far, nm
    C_ZMAX,
    N_CLIMB_STATE,
) = range(N_STATE, N_STATE + 24)

# climb parameters: the kernel's prefix, then
(
    K_LOCKING,  # 1.0: look for the lock (candidate, test, estimate)
    K_CAND_TOL,  # candidate: loop centres moved < this fraction of the orbit radius
    K_TEST_LOOPS,
    K_SKIP_LOOPS,
    K_EST_LOOPS,
    K_SHIFT_A,  # the orbit being changed to: its A, B, estimator coefficient and phase
    K_SHIFT_B,
    K_SHIFT_ALPHA,
    K_SHIFT_PHASE,
    K_APPROACH,  # > 0: the climbing orbit's K2 follows the slope, K2 = K_APPROACH / sqrt(2 <s^2>)
    K_B_CAP,  # ... at most the designed K2
    K_MS_WEIGHT,  # the mean square's weight per tick (its time constant: a few loops)
    K_SETTLE_MAX,  # the estimate waits for a settled orbit, at most this many more loops
    K_SETTLE_TOL,  # ... settled: its centre moved less than this in each of two loops, nm
    K_MS_NOISE,  # the dS/dt estimate's own noise variance, (nm/s)^2 (not slope: subtracted)
    K_EST_EVERY,  # 1: hand the planner every averaged estimate loop (it may end the estimate)
    K_CLOCKWISE,  # 1: the orbits after the probe turn clockwise (omega = -A (1 - B sign dS/dt))
    K_LEAD_END,  # the lead-in (PH_LEAD) ends at this row: law (11) takes over there
    N_CLIMB_PARAMS,
) = range(N_PARAMS, N_PARAMS + 19)

# the climb's phases after the kernel's PH_DWELL, PH_PROBE
PH_CLIMB = 2
PH_TEST = 3
PH_ESTIMATE = 4
PH_DONE = 5
PH_SHIFT = 6  # half a turn at the mean radius onto the concentric orbit of the next phase
PH_LEAD = 7  # the probe's loop continued around the seed until law (11) takes over


@njit(cache=True, **NO_REFCOUNTS)
def _moves(cs: np.ndarray) -> tuple[float, float, float, float]:
    """The last two moves of the loop centres, ``(dx1, dy1, dx2, dy2)`` (1: the latest), nm."""
    return (
        cs[C_CX0] - cs[C_CX1],
        cs[C_CY0] - cs[C_CY1],
        cs[C_CX1] - cs[C_CX2],
        cs[C_CY1] - cs[C_CY2],
    )


@njit(cache=True, **NO_REFCOUNTS)
def _settled(cs: np.ndarray, tol: float) -> bool:
    """The centres of the last three whole loops moved less than ``tol`` in each step."""
    dx1, dy1, dx2, dy2 = _moves(cs)
    return math.hypot(dx1, dy1) < tol and math.hypot(dx2, dy2) < tol


@njit(cache=True, **NO_REFCOUNTS)
def _steady(cs: np.ndarray, step: float, change: float) -> bool:
    """The centres of the last three whole loops moved by less than ``step`` in each step,
    by the same move to within ``change`` and to within 0.3 of it, the last no shorter than
    0.9 of the one before: an orbit that follows a top the sample carries (a drift), not one
    still converging on it (whose moves shrink)."""
    dx1, dy1, dx2, dy2 = _moves(cs)
    d1, d2 = math.hypot(dx1, dy1), math.hypot(dx2, dy2)
    return (
        d1 < step
        and d2 < step
        and d1 >= 0.9 * d2
        and math.hypot(dx1 - dx2, dy1 - dy2) < min(change, 0.3 * d2)
    )


@njit(cache=True, **NO_REFCOUNTS)
def _loops_afresh(cs: np.ndarray, heading_rad: float) -> None:
    """Count the orbit's loops from here: none yet, the first one starting at this heading."""
    cs[C_LOOPS] = 0.0
    cs[C_LOOP_H0] = heading_rad
    cs[C_LOOP_SX] = 0.0
    cs[C_LOOP_SY] = 0.0
    cs[C_LOOP_N] = 0.0


@njit(cache=True, **NO_REFCOUNTS)
def _loop_end(cs: np.ndarray, cp: np.ndarray, rows: float) -> None:
    """A whole loop of the heading is complete: its centre, and what the lock needs next."""
    cnt = cs[C_LOOP_N]
    cs[C_CX2] = cs[C_CX1]
    cs[C_CY2] = cs[C_CY1]
    cs[C_CX1] = cs[C_CX0]
    cs[C_CY1] = cs[C_CY0]
    cs[C_CX0] = cs[C_LOOP_SX] / cnt
    cs[C_CY0] = cs[C_LOOP_SY] / cnt
    cs[C_LS1] = cs[C_LS0]
    cs[C_LS0] = rows - cnt
    cs[C_LE0] = rows
    loops = cs[C_LOOPS] + 1.0
    cs[C_LOOPS] = loops
    ph = cs[S_PHASE]
    if cp[K_LOCKING] > 0.0 and cs[S_PENDING] == PENDING_NONE:
        if ph == PH_CLIMB and loops >= 3.0:
            # the centre moves in proportion to K2: where K2 follows the slope below the
            # design, the centre must move as much less to count as stopped
            unscaled = cp[K_CAND_TOL] * cp[P_SPEED] / cp[P_A]
            tol = unscaled
            if cp[K_APPROACH] > 0.0:
                tol *= min(1.0, cp[P_B] / cp[K_B_CAP])
            # or it moves steadily, by less than the unscaled tolerance: the sample's drift
            # carries the top, and the orbit with it, however small K2 is
            if _settled(cs, tol) or _steady(cs, unscaled, tol):
                cs[S_PENDING] = PENDING_CANDIDATE
        elif ph == PH_TEST and loops >= cp[K_TEST_LOOPS]:
            cs[S_PENDING] = PENDING_TESTED
        elif ph == PH_ESTIMATE:
            if cs[C_EST_FROM] < 0.0:
                # average a settled orbit: after the skipped loops, once its centre moved less
                # than K_SETTLE_TOL in each of two loops (at most K_SETTLE_MAX loops later,
                # settled or not; K_SETTLE_MAX 0: right after the skipped loops)
                if loops >= cp[K_SKIP_LOOPS] and (
                    loops >= cp[K_SKIP_LOOPS] + cp[K_SETTLE_MAX]
                    or (loops >= 3.0 and _settled(cs, cp[K_SETTLE_TOL]))
                ):
                    cs[C_EST_FROM] = loops
            else:
                cs[C_EST_SX] += cs[C_LOOP_SX]
                cs[C_EST_SY] += cs[C_LOOP_SY]
                cs[C_EST_N] += cnt
                # every averaged loop with K_EST_EVERY (the planner may end the estimate early,
                # where the bias outweighs what more loops would take off the noise), else the last
                if cp[K_EST_EVERY] > 0.0 or loops >= cs[C_EST_FROM] + cp[K_EST_LOOPS]:
                    cs[S_PENDING] = PENDING_ESTIMATED
    cs[C_LOOP_SX] = 0.0
    cs[C_LOOP_SY] = 0.0
    cs[C_LOOP_N] = 0.0
    cs[C_LOOP_H0] += 2.0 * math.pi


@njit(cache=True, **NO_REFCOUNTS)
def climb_tick(
    cs: np.ndarray, cp: np.ndarray, fd: Any, p: int,
    t_s: float, x_nm: float, y_nm: float, z_nm: float, row: np.ndarray,
) -> int:  # fmt: skip
    """One tick of the climb: record the row, then the phase's move to the next set-point.

    Dwell and probe: :func:`~spm_scan.engine.kernel.probe_phase`; the lead-in: the probe's
    loop continued (at its turn rate, in the climb's direction) up to ``K_LEAD_END``.  Climb,
    test, estimate, done: law (11) (:func:`~spm_scan.control.laws.omega_rad_s`), and every
    whole loop of the heading is accounted for the lock (:mod:`spm_scan.engine.lock`); with
    ``K_CLOCKWISE`` the law's turn is mirrored (a clockwise orbit; the probe's test loop is
    unchanged).  Shift (between orbits of radii ``r`` and ``r'``): law (11) at the mean radius
    ``(r + r') / 2`` for half a turn, which lands the tip tangentially on the orbit of radius
    ``r'`` concentric with the old one; then that orbit's gains and phase are taken.
    """
    sense(cs, cp, z_nm)
    rows = write_row(cs, t_s, x_nm, y_nm, z_nm, row)
    if rows == 1.0 or z_nm < cs[C_ZMIN]:
        cs[C_ZMIN] = z_nm
    if rows == 1.0 or z_nm > cs[C_ZMAX]:
        cs[C_ZMAX] = z_nm
    ph = cs[S_PHASE]
    if ph <= PH_PROBE:
        probe_phase(cs, cp, rows)
        return end_tick(cs, fd, p, row, False)
    if ph == PH_LEAD:
        # the test loop's constant turn around the seed (either way), until the heading makes
        # the chosen angle with the measured gradient; then law (11), its loops counted afresh
        w = -cp[P_PROBE_W] if cp[K_CLOCKWISE] > 0.0 else cp[P_PROBE_W]
        h = move(cs, cp, w, cp[P_SPEED] * cp[P_DT])
        if rows >= cp[K_LEAD_END]:
            cs[S_PHASE] = PH_CLIMB
            _loops_afresh(cs, h)
        return end_tick(cs, fd, p, row, False)
    if ph == PH_CLIMB and cp[K_APPROACH] > 0.0:
        # K2 follows the slope the orbit meets (sqrt(2 <s^2>) = V |grad S| on a circle), so that
        # K2 V |grad S| stays at K_APPROACH < 1: the orbit keeps circling while its centre
        # ascends the gradient, instead of the trapping region's straight run across the
        # contour lines (docs/climb.md, "Staying in the basin")
        d = cs[S_DSDT]
        cs[C_MS2] += cp[K_MS_WEIGHT] * (d * d - cs[C_MS2])
        slope2 = cs[C_MS2] - cp[K_MS_NOISE]  # what the slope makes of it, not the noise
        if slope2 > 0.0:
            cp[P_B] = min(cp[K_B_CAP], cp[K_APPROACH] / math.sqrt(2.0 * slope2))
        else:
            cp[P_B] = cp[K_B_CAP]
    w = omega_rad_s(cp[P_A], cp[P_B], cp[P_SIGN], cs[S_DSDT])
    if cp[K_CLOCKWISE] > 0.0:
        w = -w  # the mirror image of the law: the same orbit, turning the other way
    if ph != PH_SHIFT:
        cs[C_LOOP_SX] += cs[S_X]
        cs[C_LOOP_SY] += cs[S_Y]
        cs[C_LOOP_N] += 1.0
    h = move(cs, cp, w, cp[P_SPEED] * cp[P_DT])
    if ph == PH_SHIFT:
        turned = cs[C_SHIFT_H0] - h if cp[K_CLOCKWISE] > 0.0 else h - cs[C_SHIFT_H0]
        if turned >= math.pi:  # on the new orbit: take its gains
            cp[P_A] = cp[K_SHIFT_A]
            cp[P_B] = cp[K_SHIFT_B]
            cp[P_ALPHA] = cp[K_SHIFT_ALPHA]
            cs[S_PHASE] = cp[K_SHIFT_PHASE]
            cs[C_SHIFT_END] = rows
            _loops_afresh(cs, h)
    elif abs(h - cs[C_LOOP_H0]) >= 2.0 * math.pi:
        if h < cs[C_LOOP_H0]:  # a clockwise loop (K_CLOCKWISE): the same accounting
            cs[C_LOOP_H0] -= 4.0 * math.pi
        _loop_end(cs, cp, rows)
    return end_tick(cs, fd, p, row, False)


# --------------------------------------------------------------------------------------
# the open-loop paths
# --------------------------------------------------------------------------------------
# follow state: the kernel's prefix, then
F_POS = N_STATE  # index in the path of the set-point being executed
N_FOLLOW_STATE = N_STATE + 1


@njit(cache=True, **NO_REFCOUNTS)
def follow_tick(
    cs: np.ndarray, cp: np.ndarray, fd: Any, p: int,
    t_s: float, x_nm: float, y_nm: float, z_nm: float, row: np.ndarray,
) -> int:  # fmt: skip
    """The open-loop tick: the path's set-point ``F_POS`` was executed; record, then go to the
    next one (the last is held); the run ends once the path's last set-point is executed."""
    c, _, _, path = fd
    sense(cs, cp, z_nm)
    n = c[p, B_PATH_LEN]
    k = int(cs[F_POS]) + 1
    if k > n - 1:
        k = n - 1
    j = c[p, B_PATH_OFF] + k
    x_next = path[j, 0]
    y_next = path[j, 1]
    dx = x_next - cs[S_X]
    dy = y_next - cs[S_Y]
    if dx != 0.0 or dy != 0.0:
        cs[S_HEADING] = math.atan2(dy, dx)
    write_row(cs, t_s, x_nm, y_nm, z_nm, row)
    place(cs, cp, x_next, y_next)
    pos = cs[F_POS] + 1.0
    cs[F_POS] = pos
    return end_tick(cs, fd, p, row, pos >= n)
