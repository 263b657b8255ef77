"""The compiled atom tracker (:mod:`spm_scan.engine.atom_tracking`): its state, its parameters
and its tick (:mod:`spm_scan.engine.kernel`'s signature and primitives; the dither, the lock-in
and the integral controller are its own math).

Per tick: the reading joins the dither period's lock-in sums (the executed set-points and the
heights); at a period's end :func:`_period_end` demodulates (a plane over the period: the
gradient), moves the centre (step limited, spread over the next period) and applies the
convergence rule; the next set-point is on the dither circle around the gliding centre.  The
tick ends the block where the planner must act (the probe's end, the test pattern's end, the
estimate's end: ``S_PENDING``), so every runner cuts the same blocks.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from spm_scan.base.compiled import NO_REFCOUNTS
from spm_scan.engine.kernel import (
    N_PARAMS,
    N_STATE,
    P_SIGN,
    PENDING_ESTIMATED,
    PENDING_NONE,
    PENDING_TESTED,
    PH_PROBE,
    S_HEADING,
    S_PENDING,
    S_PHASE,
    S_TICKS,
    S_UX,
    S_UY,
    S_X,
    S_Y,
    end_tick,
    place,
    probe_phase,
    sense,
    write_row,
)

__all__ = [
    "N_ATOM_PARAMS",
    "N_ATOM_STATE",
    "PH_AVERAGE",
    "PH_DONE",
    "PH_TEST",
    "PH_TRACK",
    "TEST_PATTERN_PERIODS",
    "atom_track_tick",
    "start_dither",
    "wrap_angle",
]

# the tracker's state: the kernel's prefix (S_HEADING: the direction of the last set-point
# move, unwrapped; S_DSDT: the raw height difference per period), then
(
    S_J,  # index in the dither period of the set-point executed next (0 .. N-1)
    S_PHI0,  # dither angle of index 0 of this period, rad
    S_CSX,  # centre at the start of this period, nm
    S_CSY,
    S_CTX,  # centre at its end (the target), nm
    S_CTY,
    S_SU,  # the period's lock-in sums: set-points relative to (S_CSX, S_CSY), heights to S_Z0
    S_SV,
    S_SZ,
    S_SUU,
    S_SVV,
    S_SUV,
    S_SUZ,
    S_SVZ,
    S_SN,
    S_Z0,
    S_GX,  # the latest period's gradient (nm/nm) and where it was measured (nm)
    S_GY,
    S_MX,
    S_MY,
    S_HAVE_G,  # 1 once a gradient has been measured
    S_H_S1,  # the curvature secant's sums (forgetting)
    S_H_S2,
    S_HHAT,  # the adopted curvature, 1/nm (0: none yet)
    S_MU,  # the integral gain in use, nm per unit slope
    S_PERIODS,  # whole dither periods completed
    S_STREAK,  # consecutive periods whose move was below eps
    S_MOVE,  # the latest move of the centre, nm
    S_AVG_SX,  # the estimate's sums of centres
    S_AVG_SY,
    S_AVG_N,
    S_AVG_GX,  # ... and of the gradients over the same periods
    S_AVG_GY,
    S_CONV_ROWS,  # rows when the convergence rule fired (0: not yet)
    S_CONV_T,  # its time, s
    S_TEST_K,  # periods of the test pattern done
    S_TEST_CX,  # the candidate centre under test, nm
    S_TEST_CY,
    S_SATURATED,  # periods whose move hit the step limit
    S_BAD_FITS,  # periods whose set-points could not carry a plane fit
    N_ATOM_STATE,
) = range(N_STATE, N_STATE + 41)

# the tracker's parameters: the kernel's prefix (P_SIGN: +1 maximum, -1 minimum; P_ALPHA -1:
# the raw difference), then
(
    P_RADIUS,  # the dither radius drawn, nm
    P_NPER,  # control periods per dither period
    P_DPHI,  # dither angle per control period, rad
    P_MAX_STEP,  # largest move of the centre per period, nm
    P_EPS,  # convergence: moved less than this, nm
    P_KCONV,  # ... in each of this many periods
    P_NAVG,  # periods averaged for the estimate
    P_RULE,  # 0 classic, 1 extremum
    P_SCHEDULED,  # 1: gain scheduled on the measured curvature
    P_LOOP_GAIN,  # mu h aimed at
    P_FORGET,  # the secant's forgetting factor per period
    P_SCHED_Z,  # the curvature is adopted when it exceeds this many standard errors
    P_SIGMA_G,  # predicted lock-in gradient noise per component, nm/nm
    P_MU_MAX,  # largest integral gain, nm per unit slope
    P_DELTA,  # the extremum test's offset, nm
    P_TEST_PERIODS,  # periods of the test pattern
    P_EPS_NOISE,  # eps is at least this many times mu sigma_g (0: the classic fixed eps)
    N_ATOM_PARAMS,
) = range(N_PARAMS, N_PARAMS + 18)

# the tracker's phases after the kernel's PH_DWELL, PH_PROBE
PH_TRACK = 2  # tracking, convergence rule armed
PH_TEST = 3  # the extremum rule's test pattern
PH_AVERAGE = 4  # converged: the estimate's periods
PH_DONE = 5  # the estimate is complete; tracking goes on (drift compensation)

TEST_PATTERN_PERIODS = 5  # +x, +y, -x, -y, back to the centre


@njit(cache=True, inline="always")
def wrap_angle(a: float) -> float:
    """An angle into [-pi, pi)."""
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


@njit(cache=True, **NO_REFCOUNTS)
def _period_end(cs: np.ndarray, cp: np.ndarray) -> None:
    """A whole dither period is complete: demodulate, move the centre, apply the rule."""
    n = cs[S_SN]
    mu_ = cs[S_SU] / n
    mv = cs[S_SV] / n
    mz = cs[S_SZ] / n
    cuu = cs[S_SUU] / n - mu_ * mu_
    cvv = cs[S_SVV] / n - mv * mv
    cuv = cs[S_SUV] / n - mu_ * mv
    cuz = cs[S_SUZ] / n - mu_ * mz
    cvz = cs[S_SVZ] / n - mv * mz
    det = cuu * cvv - cuv * cuv
    r = cp[P_RADIUS]
    if det > 1e-6 * r**4:
        gx = (cvv * cuz - cuv * cvz) / det
        gy = (cuu * cvz - cuv * cuz) / det
    else:  # the DAC could not draw the circle: no gradient this period
        gx = 0.0
        gy = 0.0
        cs[S_BAD_FITS] += 1.0
    mx = cs[S_CSX] + mu_
    my = cs[S_CSY] + mv
    sign = cp[P_SIGN]
    # the gain: the curvature secant between this period's gradient and the previous one's
    if cp[P_SCHEDULED] > 0.0 and cs[S_HAVE_G] > 0.0:
        dmx = mx - cs[S_MX]
        dmy = my - cs[S_MY]
        dm2 = dmx * dmx + dmy * dmy
        sg = cp[P_SIGMA_G]
        zs = cp[P_SCHED_Z]
        # only moves the gradient drove, not its noise (those are ~ mu sigma_g): a secant over
        # noise-driven moves reads the noise's correlation, not the field
        if dm2 > (zs * cs[S_MU] * sg) ** 2:
            lam = cp[P_FORGET]
            # less the noise's own share: the move into this period carries the previous
            # gradient's noise, which the gradient change carries with the other sign
            # (expected mu sigma_g^2 over the two components; docs/atom_tracking.md)
            s1 = (
                lam * cs[S_H_S1]
                - sign * ((gx - cs[S_GX]) * dmx + (gy - cs[S_GY]) * dmy)
                - cs[S_MU] * sg * sg
            )
            s2 = lam * cs[S_H_S2] + dm2
            cs[S_H_S1] = s1
            cs[S_H_S2] = s2
            h = s1 / s2
            if h > zs * math.sqrt(2.0) * sg / math.sqrt(s2):
                cs[S_HHAT] = h
                cs[S_MU] = min(cp[P_LOOP_GAIN] / h, cp[P_MU_MAX])
    cs[S_GX] = gx
    cs[S_GY] = gy
    cs[S_MX] = mx
    cs[S_MY] = my
    cs[S_HAVE_G] = 1.0
    cs[S_PERIODS] += 1.0
    # the centre reached at the end of this period
    cx = cs[S_CTX]
    cy = cs[S_CTY]
    cs[S_CSX] = cx
    cs[S_CSY] = cy
    ph = cs[S_PHASE]
    if ph == PH_TEST:
        k = cs[S_TEST_K] + 1.0
        cs[S_TEST_K] = k
        d = cp[P_DELTA]
        ox = 0.0
        oy = 0.0
        if k == 1.0:
            oy = d
        elif k == 2.0:
            ox = -d
        elif k == 3.0:
            oy = -d
        cs[S_CTX] = cs[S_TEST_CX] + ox
        cs[S_CTY] = cs[S_TEST_CY] + oy
        if k >= cp[P_TEST_PERIODS]:
            cs[S_CTX] = cs[S_TEST_CX]
            cs[S_CTY] = cs[S_TEST_CY]
            cs[S_PENDING] = PENDING_TESTED
        cs[S_MOVE] = math.hypot(cs[S_CTX] - cx, cs[S_CTY] - cy)
        return
    # integral controller, step limited
    dx = sign * cs[S_MU] * gx
    dy = sign * cs[S_MU] * gy
    dl = math.hypot(dx, dy)
    lim = cp[P_MAX_STEP]
    if dl > lim:
        dx *= lim / dl
        dy *= lim / dl
        dl = lim
        cs[S_SATURATED] += 1.0
    cs[S_CTX] = cx + dx
    cs[S_CTY] = cy + dy
    cs[S_MOVE] = dl
    if ph == PH_TRACK:
        # eps, or (option) a multiple of the move the gradient noise alone makes, which stays
        # below half the step limit (a saturated move is never "converged")
        eps = max(cp[P_EPS], min(cp[P_EPS_NOISE] * cs[S_MU] * cp[P_SIGMA_G], 0.5 * lim))
        if dl < eps:
            cs[S_STREAK] += 1.0
        else:
            cs[S_STREAK] = 0.0
        if cs[S_STREAK] >= cp[P_KCONV]:
            cs[S_STREAK] = 0.0
            if cp[P_RULE] > 0.0:  # the extremum rule: visit the test pattern first
                cs[S_PHASE] = PH_TEST
                cs[S_TEST_K] = 0.0
                cs[S_TEST_CX] = cx
                cs[S_TEST_CY] = cy
                cs[S_CTX] = cx + cp[P_DELTA]
                cs[S_CTY] = cy
                cs[S_MOVE] = cp[P_DELTA]
            else:
                _converged(cs)
    elif ph == PH_AVERAGE:
        cs[S_AVG_SX] += cx
        cs[S_AVG_SY] += cy
        cs[S_AVG_GX] += gx
        cs[S_AVG_GY] += gy
        cs[S_AVG_N] += 1.0
        if cs[S_AVG_N] >= cp[P_NAVG]:
            cs[S_PHASE] = PH_DONE
            cs[S_PENDING] = PENDING_ESTIMATED


@njit(cache=True, **NO_REFCOUNTS)
def _converged(cs: np.ndarray) -> None:
    cs[S_PHASE] = PH_AVERAGE
    cs[S_AVG_SX] = cs[S_AVG_SY] = cs[S_AVG_N] = 0.0
    cs[S_AVG_GX] = cs[S_AVG_GY] = 0.0
    cs[S_CONV_ROWS] = cs[S_TICKS]


@njit(cache=True, **NO_REFCOUNTS)
def atom_track_tick(
    cs: np.ndarray, cp: np.ndarray, fd: Any, p: int,
    t_s: float, x_nm: float, y_nm: float, z_nm: float, row: np.ndarray,
) -> int:  # fmt: skip
    """One tick of the atom tracker: record the row, then the phase's next set-point.

    Dwell and probe: :func:`~spm_scan.engine.kernel.probe_phase` (the climb's test loop from
    the seed).  Track, test, average, done: the reading joins the period's lock-in sums; at a
    period's end :func:`_period_end` demodulates and moves the centre; the next set-point is on
    the dither circle around the gliding centre.  The block ends where the planner must act.
    """
    sense(cs, cp, z_nm)
    rows = write_row(cs, t_s, x_nm, y_nm, z_nm, row)
    if cs[S_PHASE] <= PH_PROBE:
        probe_phase(cs, cp, rows)
        return end_tick(cs, fd, p, row, cs[S_PENDING] != 0.0)
    # the dither: this reading belongs to index S_J of the period
    if cs[S_SN] == 0.0:
        cs[S_Z0] = z_nm
    u = cs[S_X] - cs[S_CSX]
    v = cs[S_Y] - cs[S_CSY]
    w = z_nm - cs[S_Z0]
    cs[S_SU] += u
    cs[S_SV] += v
    cs[S_SZ] += w
    cs[S_SUU] += u * u
    cs[S_SVV] += v * v
    cs[S_SUV] += u * v
    cs[S_SUZ] += u * w
    cs[S_SVZ] += v * w
    cs[S_SN] += 1.0
    nper = cp[P_NPER]
    j = cs[S_J] + 1.0
    if j >= nper:
        _period_end(cs, cp)
        cs[S_SU] = cs[S_SV] = cs[S_SZ] = 0.0
        cs[S_SUU] = cs[S_SVV] = cs[S_SUV] = cs[S_SUZ] = cs[S_SVZ] = cs[S_SN] = 0.0
        cs[S_PHI0] = wrap_angle(cs[S_PHI0] + nper * cp[P_DPHI])
        j = 0.0
    cs[S_J] = j
    f = j / nper
    phi = cs[S_PHI0] + j * cp[P_DPHI]
    r = cp[P_RADIUS]
    ux = cs[S_CSX] + (cs[S_CTX] - cs[S_CSX]) * f + r * math.cos(phi)
    uy = cs[S_CSY] + (cs[S_CTY] - cs[S_CSY]) * f + r * math.sin(phi)
    mx = ux - cs[S_UX]
    my = uy - cs[S_UY]
    if mx != 0.0 or my != 0.0:
        cs[S_HEADING] += wrap_angle(math.atan2(my, mx) - cs[S_HEADING])
    place(cs, cp, ux, uy)
    return end_tick(cs, fd, p, row, cs[S_PENDING] != 0.0)


def start_dither(s: np.ndarray, r: float, first_move: tuple[float, float]) -> None:
    """The dither circle through the current set-point, tangent to the heading (CCW), its
    first period gliding the centre by ``first_move``."""
    h = float(s[S_HEADING])
    cx = float(s[S_UX]) - r * math.sin(h)
    cy = float(s[S_UY]) + r * math.cos(h)
    s[S_PHI0] = wrap_angle(h - 0.5 * math.pi)
    s[S_J] = 0.0
    s[S_CSX], s[S_CSY] = cx, cy
    s[S_CTX], s[S_CTY] = cx + first_move[0], cy + first_move[1]
    s[S_MOVE] = math.hypot(*first_move)
    s[S_PHASE] = PH_TRACK
    s[S_PENDING] = PENDING_NONE
