"""Atom tracking: the baseline SPM users run today to find (and hold) a local extremum.

As instruments do it (Pohl and Moeller 1988; the lock-in atom trackers of today's SPM
controllers), and as this module runs it (docs/atom_tracking.md):

1. **Dither.**  The tip traverses a circle of radius ``r_d`` around a centre ``c`` at the tip
   speed ``V`` (period ``2 pi r_d / V``, a whole number ``N`` of control periods; the radius is
   set so that each tick's chord is exactly ``V dt``).  Set-points are sent as the DAC's values
   (:func:`~spm_scan.engine.ticks.dac_value`), so the controller knows what the stage executed.
2. **Lock-in.**  The heights of each whole period are demodulated: the least-squares first
   harmonic, i.e. a plane fitted over the period's executed set-points, is the gradient ``g``
   at the period's mean position (a quadratic top adds only a constant and a second harmonic,
   which the fit ignores).
3. **Integral controller.**  The centre moves ``c += s mu g`` (``s = +1`` for a maximum, ``-1``
   for a minimum), limited to ``max_step`` per period, and the move is spread over the next
   period (the centre glides linearly), so the tip keeps about speed V.
4. **Convergence (classic, the default).**  The centre moved less than ``eps`` in each of the
   last ``k`` periods.  Then ``n_avg`` more periods are tracked and the centres reached at
   their ends are averaged: the estimate.  A stable centre is not evidence of an extremum: on
   a level ridge the tracker converges just as well (measured, docs/atom_tracking.md); the
   rule ``"extremum"`` (an option, ours) adds the climb's statistical test (below).

What the instrument engineer adds here (ours), from the instrument's own readings only:

* **The same probe as the climb** (:mod:`spm_scan.control.probe`): a dwell and a test loop at
  the seed measure the height noise ``sigma_z`` and the local slope ``M0``.  The test loop's
  gradient is the first lock-in reading (it moves the centre in the first period).
* **The gain without the feature height.**  ``gain_mode="probe"``: ``mu = gain r_d / M0`` (the
  first move is ``gain r_d`` at the slope measured at the seed; ``M0`` floored at three
  standard errors).  ``gain_mode="scheduled"`` (the default): that start, then
  ``mu = loop_gain / h`` with ``h`` the curvature the tracker measures itself, from the
  change of its own lock-in gradients between periods along its own moves (a forgetting
  least-squares secant, ``h = -s sum(dg . dm) / sum |dm|^2``), adopted only where it is
  significant against the gradient noise predicted from ``sigma_z`` (so the loop gain
  ``mu h`` is ``loop_gain`` whatever the feature's height and width, and the gain freezes once
  the moves are noise).  ``gain_mode="fixed"``: a given ``mu`` (nm per unit slope), as a user
  sets it by hand.
* **Refusals.**  A dither circle of fewer than ``ORBIT_MIN_DAC_STEPS`` DAC steps in radius,
  or faster than ``ORBIT_BANDWIDTH_FRACTION`` of the stage's resonance or z bandwidth, is a
  :class:`ConfigError` (the climb's own limits, :mod:`spm_scan.control.design`).
* **The extremum rule** (``rule="extremum"``, an option): after the classic rule fires the
  centre visits ``c + delta (1, 0), (0, 1), (-1, 0), (0, -1)`` and returns, one period each,
  and the climb's extremum test (:func:`~spm_scan.engine.lock.extremum_test`: a full local
  quadratic over those periods' samples, the measured noise as its floor) must find a
  curvature of the extremum's sign with ``z_crit`` standard errors to spare and its stationary
  point within ``r_d`` of ``c``; otherwise tracking resumes.

The per-tick work is compiled (:func:`atom_track_tick`, the block-tick contract of
:mod:`instruments.stage`), so the planner runs on any stage through
:func:`~spm_scan.engine.ticks.run_block` (compiled by the stage where it can, one call per tick
over CAN; the rows are bit-identical).  Blocks end exactly where the planner must act (the
probe's end, the test's end, the estimate's end), never in between.

Rows are :data:`spm_scan.base.rows.ROW`; ``heading_rad`` is the direction of the set-point's
last move (unwrapped) and ``dsdt_nm_s`` the raw height difference per control period (the
tracker has no dS/dt estimator; recorded for the row schema).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numba import njit

from spm_scan.base.compiled import NO_REFCOUNTS
from spm_scan.base.errors import ConfigError, check_finite, check_positive
from spm_scan.base.rows import (
    COL_DSDT_NM_S,
    COL_HEADING_RAD,
    COL_T_S,
    COL_X_NM,
    COL_X_SET_NM,
    COL_Y_NM,
    COL_Y_SET_NM,
    COL_Z_NM,
)
from spm_scan.control.design import ORBIT_BANDWIDTH_FRACTION, ORBIT_MIN_DAC_STEPS
from spm_scan.control.probe import ProbeConfig, ProbeMeasurement, measure_probe
from spm_scan.engine.kernel import CompiledPlanner, dac_value, end_tick
from spm_scan.engine.lock import H_X, H_Y, H_Z, ExtremumTest, History, LockResult, extremum_test

__all__ = [
    "DEFAULT_AVERAGE_PERIODS",
    "DEFAULT_CONVERGENCE_NOISE",
    "DEFAULT_CONVERGENCE_PERIODS",
    "DEFAULT_CONVERGENCE_PX",
    "DEFAULT_DITHER_PX",
    "DEFAULT_GAIN",
    "DEFAULT_LOOP_GAIN",
    "DEFAULT_MAX_STEP",
    "GAIN_MODES",
    "RULES",
    "AtomTrackConfig",
    "AtomTrackingPlanner",
    "atom_track_params",
    "atom_track_state",
    "atom_track_tick",
]

#: defaults in pixels of the scan's resolution (tuned: docs/atom_tracking.md)
DEFAULT_DITHER_PX = 0.4
DEFAULT_CONVERGENCE_PX = 0.01
DEFAULT_CONVERGENCE_PERIODS = 3
DEFAULT_CONVERGENCE_NOISE = 3.0
DEFAULT_AVERAGE_PERIODS = 24
DEFAULT_GAIN = 2.0
DEFAULT_LOOP_GAIN = 0.5
DEFAULT_MAX_STEP = 0.75
#: the probe's test loop, pixels (the climb's default orbit: the same probe as the climb)
PROBE_LOOP_PX = 1.0

GAIN_MODES = ("scheduled", "probe", "fixed")
RULES = ("classic", "extremum")
#: most control periods in one dither period
MAX_PERIOD_TICKS = 10**6
#: most dither periods in one block (bounds a block's rows)
MAX_BLOCK_PERIODS = 64

# --------------------------------------------------------------------------------------
# the compiled tracker: state and parameter vectors
# --------------------------------------------------------------------------------------
# state (cstate[0:2] is the set-point sent: the contract of instruments.stage)
S_X = 0  # set-point sent (the DAC's value), nm
S_Y = 1
S_UX = 2  # the set-point before the DAC, nm
S_UY = 3
S_HEADING = 4  # direction of the last set-point move, rad (unwrapped)
S_ZPREV = 5
S_HASPREV = 6
S_DSDT = 7  # raw height difference per control period, nm/s (the row's column)
S_PHASE = 8  # PH_*
S_TICKS = 9  # rows since the run started
S_PENDING = 10  # PENDING_*
S_J = 11  # index in the dither period of the set-point executed next (0 .. N-1)
S_PHI0 = 12  # dither angle of index 0 of this period, rad
S_CSX = 13  # centre at the start of this period, nm
S_CSY = 14
S_CTX = 15  # centre at its end (the target), nm
S_CTY = 16
S_SU = 17  # the period's lock-in sums: set-points relative to (S_CSX, S_CSY), heights to S_Z0
S_SV = 18
S_SZ = 19
S_SUU = 20
S_SVV = 21
S_SUV = 22
S_SUZ = 23
S_SVZ = 24
S_SN = 25
S_Z0 = 26
S_GX = 27  # the latest period's gradient (nm/nm) and where it was measured (nm)
S_GY = 28
S_MX = 29
S_MY = 30
S_HAVE_G = 31  # 1 once a gradient has been measured
S_H_S1 = 32  # the curvature secant's sums (forgetting)
S_H_S2 = 33
S_HHAT = 34  # the adopted curvature, 1/nm (0: none yet)
S_MU = 35  # the integral gain in use, nm per unit slope
S_PERIODS = 36  # whole dither periods completed
S_STREAK = 37  # consecutive periods whose move was below eps
S_MOVE = 38  # the latest move of the centre, nm
S_AVG_SX = 39  # the estimate's sums of centres
S_AVG_SY = 40
S_AVG_N = 41
S_AVG_GX = 42  # ... and of the gradients over the same periods
S_AVG_GY = 43
S_CONV_ROWS = 44  # rows when the convergence rule fired (0: not yet)
S_CONV_T = 45  # its time, s
S_TEST_K = 46  # periods of the test pattern done
S_TEST_CX = 47  # the candidate centre under test, nm
S_TEST_CY = 48
S_SATURATED = 49  # periods whose move hit the step limit
S_BAD_FITS = 50  # periods whose set-points could not carry a plane fit
N_STATE = 51

# parameters
P_SPEED = 0  # nm/s
P_DT = 1  # s
P_DAC_LSB = 2  # nm (0: unquantised)
P_DAC_ZERO = 3
P_DWELL = 4  # rows of the probe's dwell
P_PROBE_END = 5  # rows of dwell + test loop (0: no probe)
P_PROBE_W = 6  # the test loop's turn rate, rad/s
P_RADIUS = 7  # the dither radius drawn, nm
P_NPER = 8  # control periods per dither period
P_DPHI = 9  # dither angle per control period, rad
P_SIGN = 10  # +1: maximum, -1: minimum
P_MAX_STEP = 11  # largest move of the centre per period, nm
P_EPS = 12  # convergence: moved less than this, nm
P_KCONV = 13  # ... in each of this many periods
P_NAVG = 14  # periods averaged for the estimate
P_RULE = 15  # 0 classic, 1 extremum
P_SCHEDULED = 16  # 1: gain scheduled on the measured curvature
P_LOOP_GAIN = 17  # mu h aimed at
P_FORGET = 18  # the secant's forgetting factor per period
P_SCHED_Z = 19  # the curvature is adopted when it exceeds this many standard errors
P_SIGMA_G = 20  # predicted lock-in gradient noise per component, nm/nm
P_MU_MAX = 21  # largest integral gain, nm per unit slope
P_DELTA = 22  # the extremum test's offset, nm
P_TEST_PERIODS = 23  # periods of the test pattern
P_EPS_NOISE = 24  # eps is at least this many times mu sigma_g (0: the classic fixed eps)
N_PARAMS = 25

# phases
PH_DWELL = 0
PH_PROBE = 1
PH_TRACK = 2  # tracking, convergence rule armed
PH_TEST = 3  # the extremum rule's test pattern
PH_AVERAGE = 4  # converged: the estimate's periods
PH_DONE = 5  # the estimate is complete; tracking goes on (drift compensation)

# what the planner must do at the end of the block (S_PENDING)
PENDING_NONE = 0
PENDING_DESIGN = 1  # the probe is complete: the gain, the dither's start
PENDING_TESTED = 2  # the test pattern is complete: fit and decide
PENDING_DONE = 3  # the estimate is complete

TEST_PATTERN_PERIODS = 5  # +x, +y, -x, -y, back to the centre


@njit(cache=True, inline="always")
def _wrap(a: float) -> float:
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
            cs[S_PENDING] = PENDING_DONE


@njit(cache=True, **NO_REFCOUNTS)
def _converged(cs: np.ndarray) -> None:
    cs[S_PHASE] = PH_AVERAGE
    cs[S_AVG_SX] = cs[S_AVG_SY] = cs[S_AVG_N] = 0.0
    cs[S_AVG_GX] = cs[S_AVG_GY] = 0.0
    cs[S_CONV_ROWS] = cs[S_TICKS]


@njit(cache=True, **NO_REFCOUNTS)
def atom_track_step(
    cs: np.ndarray,
    cp: np.ndarray,
    t_s: float,
    x_nm: float,
    y_nm: float,
    z_nm: float,
    row: np.ndarray,
) -> None:
    """One tick of the atom tracker: record the row, then the phase's next set-point.

    Dwell: the set-point is held.  Probe: the climb's test loop (constant turn
    ``cp[P_PROBE_W]`` from the seed).  Track, test, average, done: the reading joins the
    period's lock-in sums; at a period's end :func:`_period_end` demodulates and moves the
    centre; the next set-point is on the dither circle around the gliding centre.
    """
    dt = cp[P_DT]
    if cs[S_HASPREV] > 0.0:
        cs[S_DSDT] = (z_nm - cs[S_ZPREV]) / dt
    cs[S_ZPREV] = z_nm
    cs[S_HASPREV] = 1.0
    row[COL_T_S] = t_s
    row[COL_X_SET_NM] = cs[S_X]
    row[COL_Y_SET_NM] = cs[S_Y]
    row[COL_X_NM] = x_nm
    row[COL_Y_NM] = y_nm
    row[COL_Z_NM] = z_nm
    row[COL_HEADING_RAD] = cs[S_HEADING]
    row[COL_DSDT_NM_S] = cs[S_DSDT]
    rows = cs[S_TICKS] + 1.0
    cs[S_TICKS] = rows
    ph = cs[S_PHASE]
    if ph == PH_DWELL:
        if rows >= cp[P_DWELL]:
            if rows >= cp[P_PROBE_END]:
                cs[S_PENDING] = PENDING_DESIGN
            else:
                cs[S_PHASE] = PH_PROBE
        return
    if ph == PH_PROBE:
        if rows >= cp[P_PROBE_END]:
            cs[S_PENDING] = PENDING_DESIGN
        h = cs[S_HEADING] + cp[P_PROBE_W] * dt
        cs[S_HEADING] = h
        step = cp[P_SPEED] * dt
        cs[S_UX] += step * math.cos(h)
        cs[S_UY] += step * math.sin(h)
        cs[S_X] = dac_value(cs[S_UX], cp[P_DAC_LSB], cp[P_DAC_ZERO])
        cs[S_Y] = dac_value(cs[S_UY], cp[P_DAC_LSB], cp[P_DAC_ZERO])
        return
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
        cs[S_PHI0] = _wrap(cs[S_PHI0] + nper * cp[P_DPHI])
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
        cs[S_HEADING] += _wrap(math.atan2(my, mx) - cs[S_HEADING])
    cs[S_UX] = ux
    cs[S_UY] = uy
    cs[S_X] = dac_value(ux, cp[P_DAC_LSB], cp[P_DAC_ZERO])
    cs[S_Y] = dac_value(uy, cp[P_DAC_LSB], cp[P_DAC_ZERO])


@njit(cache=True, **NO_REFCOUNTS)
def atom_track_tick(
    cs: np.ndarray,
    cp: np.ndarray,
    fd: Any,
    p: int,
    t_s: float,
    x_nm: float,
    y_nm: float,
    z_nm: float,
    row: np.ndarray,
) -> int:
    """The atom tracker's tick (:func:`atom_track_step`)."""
    atom_track_step(cs, cp, t_s, x_nm, y_nm, z_nm, row)
    return end_tick(cs, fd, p, row, False)


# --------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------
def _check_int(name: str, value: Any, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{name}: expected an integer in [{lo}, {hi}], got {value!r}")


def _check_fraction(name: str, value: float, lo: float, hi: float, *, open_lo: bool) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (lo < value if open_lo else lo <= value) and value <= hi
    if not ok:
        lb = "(" if open_lo else "["
        raise ConfigError(f"{name}: expected a number in {lb}{lo:g}, {hi:g}], got {value!r}")


@dataclass(frozen=True, kw_only=True)
class AtomTrackConfig:
    """An atom-tracking run: where it starts, its dither, gain, rule and estimate.

    Build one from the scan's pixel with :meth:`for_pixel` (the tuned defaults,
    docs/atom_tracking.md); every length is in nm.

    Attributes
    ----------
    start_nm : (float, float)
        The seed, nm.
    heading_rad : float
        Initial heading of the probe's test loop, rad (the climb's, for a like-for-like run).
    speed_nm_s, dt_s : float
        Tip speed V along the dither circle and control period (the climb's).
    dither_radius_nm : float
        Radius ``r_d`` of the dither circle asked for; the radius drawn
        (:attr:`radius_drawn_nm`) makes each tick's chord exactly ``V dt``.
    extremum : str
        ``max`` or ``min``.
    probe : ProbeConfig or None
        The dwell and test loop at the seed (noise, slope); None only with ``gain_mode="fixed"``.
    gain_mode : str
        ``scheduled`` (default), ``probe`` or ``fixed`` (see the module docstring).
    gain : float
        ``probe`` and the start of ``scheduled``: ``mu = gain r_d / M0``.
    loop_gain : float
        ``scheduled``: the loop gain ``mu h`` aimed at, in (0, 2).
    fixed_gain_nm : float or None
        ``fixed``: ``mu``, nm of centre move per unit slope.
    max_step : float
        Largest centre move per period, in dither radii.
    convergence_nm : float
        ``eps``: the classic rule's largest move per period, nm.
    convergence_noise : float
        0 (the classic rule): ``eps`` is ``convergence_nm``.  Else (ours) ``eps`` is at least
        this many times ``mu sigma_g``, the centre's move that the lock-in's gradient noise
        alone makes (``sigma_g`` predicted from the probe's noise), and at most half the step
        limit.
    convergence_periods : int
        ``k``: periods in a row below ``eps``.
    average_periods : int
        ``n_avg``: periods averaged for the estimate.
    rule : str
        ``classic`` (the baseline) or ``extremum`` (classic, then the statistical test).
    test_offset : float
        ``extremum``: the test pattern's offset ``delta``, in dither radii.
    z_crit : float
        ``extremum``: standard errors by which the fitted curvature must have the sign.
    forgetting : float
        ``scheduled``: the curvature secant's forgetting factor per period, in (0, 1].
    schedule_z : float
        ``scheduled``: a measured curvature is adopted above this many standard errors.
    dac_lsb_nm, dac_zero_nm : float
        The stage's DAC step and zero (0: unquantised set-points).
    stage_f0_hz, z_bandwidth_hz : float
        The stage's resonance and z feedback bandwidth (the dither's frequency is checked).
    """

    start_nm: tuple[float, float]
    heading_rad: float = 0.0
    speed_nm_s: float
    dt_s: float = 1e-3
    dither_radius_nm: float
    extremum: str = "max"
    probe: ProbeConfig | None = None
    gain_mode: str = "scheduled"
    gain: float = DEFAULT_GAIN
    loop_gain: float = DEFAULT_LOOP_GAIN
    fixed_gain_nm: float | None = None
    max_step: float = DEFAULT_MAX_STEP
    convergence_nm: float
    convergence_noise: float = DEFAULT_CONVERGENCE_NOISE
    convergence_periods: int = DEFAULT_CONVERGENCE_PERIODS
    average_periods: int = DEFAULT_AVERAGE_PERIODS
    rule: str = "classic"
    test_offset: float = 1.0
    z_crit: float = 5.0
    forgetting: float = 0.7
    schedule_z: float = 3.0
    dac_lsb_nm: float = 0.0
    dac_zero_nm: float = 0.0
    stage_f0_hz: float = math.inf
    z_bandwidth_hz: float = math.inf

    def __post_init__(self) -> None:
        if not isinstance(self.start_nm, tuple | list) or len(self.start_nm) != 2:
            raise ConfigError(f"start_nm: expected (x, y), got {self.start_nm!r}")
        check_finite("start x_nm", self.start_nm[0])
        check_finite("start y_nm", self.start_nm[1])
        check_finite("heading_rad", self.heading_rad)
        check_positive("speed_nm_s", self.speed_nm_s)
        check_positive("dt_s", self.dt_s)
        check_positive("dither_radius_nm", self.dither_radius_nm)
        if self.extremum not in ("max", "min"):
            raise ConfigError(f"extremum: expected 'max' or 'min', got {self.extremum!r}")
        if self.gain_mode not in GAIN_MODES:
            raise ConfigError(f"gain_mode: expected one of {GAIN_MODES}, got {self.gain_mode!r}")
        if self.rule not in RULES:
            raise ConfigError(f"rule: expected one of {RULES}, got {self.rule!r}")
        if self.probe is not None and not isinstance(self.probe, ProbeConfig):
            raise ConfigError(f"probe: expected a ProbeConfig or None, got {self.probe!r}")
        if self.gain_mode == "fixed":
            if self.fixed_gain_nm is None:
                raise ConfigError("fixed_gain_nm: gain_mode 'fixed' needs the integral gain (nm)")
            check_positive("fixed_gain_nm", self.fixed_gain_nm)
        elif self.probe is None:
            raise ConfigError(
                f"probe: gain_mode {self.gain_mode!r} sets the gain from the probe; give probe="
            )
        check_positive("gain", self.gain)
        _check_fraction("loop_gain", self.loop_gain, 0.0, 1.9, open_lo=True)
        _check_fraction("max_step", self.max_step, 0.0, 2.0, open_lo=True)
        check_positive("convergence_nm", self.convergence_nm)
        check_positive("convergence_noise", self.convergence_noise, allow_zero=True)
        _check_int("convergence_periods", self.convergence_periods, 1, 1000)
        _check_int("average_periods", self.average_periods, 1, 100_000)
        _check_fraction("test_offset", self.test_offset, 0.0, 2.0, open_lo=True)
        check_positive("z_crit", self.z_crit)
        _check_fraction("forgetting", self.forgetting, 0.0, 1.0, open_lo=True)
        check_positive("schedule_z", self.schedule_z)
        check_positive("dac_lsb_nm", self.dac_lsb_nm, allow_zero=True)
        check_finite("dac_zero_nm", self.dac_zero_nm)
        for name in ("stage_f0_hz", "z_bandwidth_hz"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and v > 0):
                raise ConfigError(f"{name}: expected a number > 0 (inf: none), got {v!r}")
        n = self.period_ticks
        if not 16 <= n <= MAX_PERIOD_TICKS:
            raise ConfigError(
                f"dither_radius_nm: a circle of {self.dither_radius_nm:.4g} nm at "
                f"{self.speed_nm_s:.4g} nm/s takes {n} control periods of {self.dt_s:g} s "
                f"(expected 16 .. {MAX_PERIOD_TICKS}); change the radius, the speed or dt_s"
            )
        lsb = self.dac_lsb_nm
        if lsb > 0 and self.dither_radius_nm < ORBIT_MIN_DAC_STEPS * lsb:
            raise ConfigError(
                f"dither_radius_nm: the stage's DAC step {lsb:.3g} nm is too coarse for a "
                f"{self.dither_radius_nm:.3g} nm dither circle (needs >= {ORBIT_MIN_DAC_STEPS:g} "
                "steps): use a scanner matched to the sample or a larger radius"
            )
        bw = min(self.stage_f0_hz, self.z_bandwidth_hz)
        f = self.speed_nm_s / (2.0 * math.pi * self.dither_radius_nm)
        if f > ORBIT_BANDWIDTH_FRACTION * bw:
            raise ConfigError(
                f"speed_nm_s: the dither circle at {self.speed_nm_s:.4g} nm/s turns at {f:.4g} Hz, "
                f"above {100 * ORBIT_BANDWIDTH_FRACTION:g} % of the stage's {bw:.4g} Hz; "
                "lower the speed or enlarge the circle"
            )

    @classmethod
    def for_pixel(
        cls,
        pixel_size_nm: float,
        *,
        start_nm: tuple[float, float],
        speed_nm_s: float,
        heading_rad: float = 0.0,
        dt_s: float = 1e-3,
        probe: ProbeConfig | None = None,
        **overrides: Any,
    ) -> AtomTrackConfig:
        """The tuned defaults at a scan resolution: ``eps = DEFAULT_CONVERGENCE_PX`` pixels, the
        climb's probe (64-tick dwell, a test loop of ``PROBE_LOOP_PX`` pixel; or ``probe`` as
        given, e.g. the climb's own ``config.probe``), and a dither of ``DEFAULT_DITHER_PX``
        pixels -- enlarged, as a user would, to the smallest circle the stage draws where that
        is larger: ``ORBIT_MIN_DAC_STEPS`` DAC steps, and a turn rate within
        ``ORBIT_BANDWIDTH_FRACTION`` of the stage's bandwidth (unless ``dither_radius_nm`` is
        given).  ``overrides`` are any other fields (``dac_lsb_nm``, ``rule``, ...)."""
        px = check_positive("pixel_size_nm", pixel_size_nm)
        r = DEFAULT_DITHER_PX * px
        lsb = overrides.get("dac_lsb_nm", 0.0)
        bw = min(overrides.get("stage_f0_hz", math.inf), overrides.get("z_bandwidth_hz", math.inf))
        if isinstance(lsb, int | float) and lsb > 0:
            r = max(r, ORBIT_MIN_DAC_STEPS * lsb)
        v = speed_nm_s
        if (
            isinstance(bw, int | float)
            and 0 < bw < math.inf
            and isinstance(v, int | float)
            and v > 0
        ):
            r = max(r, v / (2.0 * math.pi * ORBIT_BANDWIDTH_FRACTION * bw) * (1 + 1e-9))
        kw: dict[str, Any] = {
            "dither_radius_nm": r,
            "convergence_nm": DEFAULT_CONVERGENCE_PX * px,
            "probe": probe
            if probe is not None
            else ProbeConfig(dwell_ticks=64, loop_radius_nm=PROBE_LOOP_PX * px),
        }
        kw.update(overrides)
        return cls(
            start_nm=(float(start_nm[0]), float(start_nm[1])),
            heading_rad=float(heading_rad),
            speed_nm_s=speed_nm_s,
            dt_s=dt_s,
            **kw,
        )

    @property
    def period_ticks(self) -> int:
        """Control periods per dither period ``N = round(2 pi r_d / (V dt))``."""
        n = 2.0 * math.pi * self.dither_radius_nm / (self.speed_nm_s * self.dt_s)
        return round(n) if math.isfinite(n) and n < 2 * MAX_PERIOD_TICKS else 2 * MAX_PERIOD_TICKS

    @property
    def radius_drawn_nm(self) -> float:
        """The dither radius drawn: a regular N-gon whose sides are ``V dt``."""
        return self.speed_nm_s * self.dt_s / (2.0 * math.sin(math.pi / self.period_ticks))

    @property
    def period_s(self) -> float:
        return self.period_ticks * self.dt_s

    def probe_ticks(self) -> tuple[int, int]:
        """Rows of the dwell and of dwell + test loop (0, 0 without a probe)."""
        if self.probe is None:
            return 0, 0
        d = self.probe.dwell_ticks
        return d, d + self.probe.loop_ticks(self.speed_nm_s, self.dt_s)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["start_nm"] = list(self.start_nm)
        d["radius_drawn_nm"] = self.radius_drawn_nm
        d["period_ticks"] = self.period_ticks
        return d


def atom_track_params(config: AtomTrackConfig) -> np.ndarray:
    """Parameter vector of the compiled tracker (:func:`atom_track_step`)."""
    c = config
    p = np.zeros(N_PARAMS)
    p[P_SPEED] = c.speed_nm_s
    p[P_DT] = c.dt_s
    p[P_DAC_LSB] = c.dac_lsb_nm
    p[P_DAC_ZERO] = c.dac_zero_nm
    dwell, end = c.probe_ticks()
    p[P_DWELL] = dwell
    p[P_PROBE_END] = end
    if c.probe is not None:
        p[P_PROBE_W] = c.probe.turn_rate_rad_s(c.speed_nm_s)
    n = c.period_ticks
    r = c.radius_drawn_nm
    p[P_RADIUS] = r
    p[P_NPER] = n
    p[P_DPHI] = 2.0 * math.pi / n
    p[P_SIGN] = 1.0 if c.extremum == "max" else -1.0
    p[P_MAX_STEP] = c.max_step * r
    p[P_EPS] = c.convergence_nm
    p[P_KCONV] = c.convergence_periods
    p[P_NAVG] = c.average_periods
    p[P_RULE] = 1.0 if c.rule == "extremum" else 0.0
    p[P_SCHEDULED] = 1.0 if c.gain_mode == "scheduled" else 0.0
    p[P_LOOP_GAIN] = c.loop_gain
    p[P_FORGET] = c.forgetting
    p[P_SCHED_Z] = c.schedule_z
    p[P_MU_MAX] = math.inf
    p[P_DELTA] = c.test_offset * r
    p[P_TEST_PERIODS] = TEST_PATTERN_PERIODS
    p[P_EPS_NOISE] = c.convergence_noise
    return p


def atom_track_state(config: AtomTrackConfig) -> np.ndarray:
    """Initial state: at the seed, dwelling (or dithering at once without a probe)."""
    c = config
    s = np.zeros(N_STATE)
    x0, y0 = c.start_nm
    s[S_UX], s[S_UY] = x0, y0
    s[S_X] = dac_value(x0, c.dac_lsb_nm, c.dac_zero_nm)
    s[S_Y] = dac_value(y0, c.dac_lsb_nm, c.dac_zero_nm)
    s[S_HEADING] = c.heading_rad
    if c.probe is not None:
        s[S_PHASE] = PH_DWELL
    else:
        s[S_MU] = float(c.fixed_gain_nm or 0.0)
        _start_dither(s, c.radius_drawn_nm, (0.0, 0.0))
    return s


def _start_dither(s: np.ndarray, r: float, first_move: tuple[float, float]) -> None:
    """The dither circle through the current set-point, tangent to the heading (CCW), its
    first period gliding the centre by ``first_move``."""
    h = float(s[S_HEADING])
    cx = float(s[S_UX]) - r * math.sin(h)
    cy = float(s[S_UY]) + r * math.cos(h)
    s[S_PHI0] = _wrap(h - 0.5 * math.pi)
    s[S_J] = 0.0
    s[S_CSX], s[S_CSY] = cx, cy
    s[S_CTX], s[S_CTY] = cx + first_move[0], cy + first_move[1]
    s[S_MOVE] = math.hypot(*first_move)
    s[S_PHASE] = PH_TRACK
    s[S_PENDING] = PENDING_NONE


# --------------------------------------------------------------------------------------
# the planner
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class GainDesign:
    """The tracker's gain as set after the probe (recorded under ``/entry/atom_tracking``)."""

    mode: str
    mu_nm: float  # integral gain at the start, nm of move per unit slope
    mu_max_nm: float
    slope_used: float  # the seed's slope the gain was normalised by (floored)
    sigma_gradient: float  # predicted lock-in gradient noise per component and period
    first_move_nm: float
    notes: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["notes"] = "; ".join(self.notes)
        return d


class AtomTrackingPlanner(CompiledPlanner):
    """Atom tracking (docs/atom_tracking.md) behind the :class:`~spm_scan.engine.planners.Planner`
    protocol: probe, dither + lock-in + integral controller, convergence rule, estimate.

    ``locked`` turns True when the estimate's periods are complete (``run_scan`` then stops
    with ``stop="lock"``); ``lock`` is the running estimate from the convergence on.
    """

    tick = staticmethod(atom_track_tick)

    def __init__(self, config: AtomTrackConfig) -> None:
        super().__init__(atom_track_state(config), atom_track_params(config))
        self.config = config
        self.probe_result: ProbeMeasurement | None = None
        self.gain_design: GainDesign | None = None
        self.tests: list[tuple[float, ExtremumTest]] = []
        self._probe_rows: list[np.ndarray] = []
        self._t_last = 0.0
        self._test_curvature = math.nan
        self._test_z = math.nan
        n = config.period_ticks
        self._hist = History(TEST_PATTERN_PERIODS * n + 16) if config.rule == "extremum" else None
        if config.gain_mode == "fixed":
            self.gain_design = GainDesign(
                mode="fixed",
                mu_nm=float(config.fixed_gain_nm or 0.0),
                mu_max_nm=math.inf,
                slope_used=math.nan,
                sigma_gradient=math.nan,
                first_move_nm=0.0,
            )

    # Planner protocol ------------------------------------------------------------------
    @property
    def block_ticks(self) -> int:
        """Ticks to the next place the planner may have to act (the probe's end, the test's
        end, the estimate's end), at most ``MAX_BLOCK_PERIODS`` dither periods."""
        cs, cp = self.cstate, self.cparams
        ph = int(cs[S_PHASE])
        if ph <= PH_PROBE:
            return max(1, int(cp[P_PROBE_END] - cs[S_TICKS]))
        n = int(cp[P_NPER])
        in_period = n - int(cs[S_J])
        k = self.config.convergence_periods
        if ph == PH_TRACK:
            rest = k - int(cs[S_STREAK])
            periods = rest + (TEST_PATTERN_PERIODS if self.config.rule == "extremum" else 0)
            periods += 0 if self.config.rule == "extremum" else self.config.average_periods
        elif ph == PH_TEST:
            periods = TEST_PATTERN_PERIODS - int(cs[S_TEST_K])
        elif ph == PH_AVERAGE:
            periods = self.config.average_periods - int(cs[S_AVG_N])
        else:
            periods = MAX_BLOCK_PERIODS
        periods = min(max(periods, 1), MAX_BLOCK_PERIODS)
        return in_period + (periods - 1) * n

    @property
    def lock(self) -> LockResult | None:
        """The final estimate, or the running one since the convergence rule fired, or None."""
        if self.final_lock is not None:
            return self.final_lock
        if self.cstate[S_CONV_ROWS] <= 0:
            return None
        return self._estimate(final=False)

    @property
    def locked(self) -> bool:
        return self._final

    @property
    def finished(self) -> bool:
        return False

    @property
    def mu_nm(self) -> float:
        """The integral gain in use, nm of centre move per unit slope."""
        return float(self.cstate[S_MU])

    @property
    def periods(self) -> int:
        """Whole dither periods completed."""
        return int(self.cstate[S_PERIODS])

    def after_block(self, rows: np.ndarray) -> None:
        """Book-keeping after a block: the probe's rows, the test's history, the events."""
        if rows.shape[0]:
            self._t_last = float(rows[-1, COL_T_S])
        if self.cparams[P_PROBE_END] > 0 and self.probe_result is None:
            self._probe_rows.append(rows.copy())
        if self._hist is not None:
            self._hist.push(rows)
        code = int(self.cstate[S_PENDING])
        if code == PENDING_NONE:
            return
        self.cstate[S_PENDING] = PENDING_NONE
        if code == PENDING_DESIGN:
            self._after_probe()
        elif code == PENDING_TESTED:
            self._decide()
        elif code == PENDING_DONE:
            self.final_lock = self._estimate(final=True)
            self._final = True

    # the steps -------------------------------------------------------------------------
    def _after_probe(self) -> None:
        cfg = self.config
        cs, cp = self.cstate, self.cparams
        dwell, end = cfg.probe_ticks()
        h = np.concatenate(self._probe_rows)[:end]
        self._probe_rows = []
        pm = measure_probe(
            h[:dwell, COL_T_S],
            h[:dwell, COL_Z_NM],
            h[dwell:end, COL_X_SET_NM],
            h[dwell:end, COL_Y_SET_NM],
            h[dwell:end, COL_Z_NM],
        )
        self.probe_result = pm
        r = float(cp[P_RADIUS])
        n = int(cp[P_NPER])
        # the lock-in's gradient noise per component: sigma / sqrt(sum (u - mean u)^2)
        sigma_g = pm.noise_nm * math.sqrt(2.0 / n) / r
        cp[P_SIGMA_G] = sigma_g
        notes: list[str] = []
        floor = 3.0 * pm.slope_se
        slope = max(pm.slope, floor)
        if not pm.slope_significant:
            notes.append(
                f"the seed's slope {pm.slope:.3g} is within 3 standard errors of zero: the gain "
                f"is normalised by the floor {floor:.3g}"
            )
        if cfg.gain_mode == "fixed":
            mu = float(cfg.fixed_gain_nm or 0.0)
            mu_max = math.inf
        elif slope > 0:
            mu = cfg.gain * r / slope
            mu_max = cfg.gain * r / floor if floor > 0 else math.inf
        else:  # a noiseless flat seed: nothing to normalise by
            mu, mu_max = 0.0, 0.0
            notes.append("no slope and no noise measured at the seed: the gain is zero")
        cp[P_MU_MAX] = max(mu_max, mu)
        cs[S_MU] = mu
        s = float(cp[P_SIGN])
        d = pm.slope_direction_rad
        mx, my = s * mu * pm.slope * math.cos(d), s * mu * pm.slope * math.sin(d)
        dl = math.hypot(mx, my)
        lim = float(cp[P_MAX_STEP])
        if dl > lim:
            mx, my = mx * lim / dl, my * lim / dl
        self.gain_design = GainDesign(
            mode=cfg.gain_mode,
            mu_nm=mu,
            mu_max_nm=float(cp[P_MU_MAX]),
            slope_used=slope,
            sigma_gradient=sigma_g,
            first_move_nm=math.hypot(mx, my),
            notes=tuple(notes),
        )
        _start_dither(cs, r, (mx, my))

    def _decide(self) -> None:
        cfg = self.config
        cs, cp = self.cstate, self.cparams
        assert self._hist is not None
        n = int(cp[P_NPER]) * TEST_PATTERN_PERIODS
        rows = self._hist.last(n)
        centre = (float(cs[S_TEST_CX]), float(cs[S_TEST_CY]))
        test = extremum_test(
            rows[:, H_X],
            rows[:, H_Y],
            rows[:, H_Z],
            centre_nm=centre,
            noise_nm=self._noise(),
            extremum=cfg.extremum,
            z_crit=cfg.z_crit,
            within_nm=float(cp[P_RADIUS]),
        )
        self.tests.append((self._t_last, test))
        # the centre is back at the candidate; the controller resumes from there
        cs[S_CSX], cs[S_CSY] = centre
        cs[S_CTX], cs[S_CTY] = centre
        cs[S_HAVE_G] = 0.0  # the pattern's gradients are not the controller's
        if test.passed:
            self._test_curvature = test.mean_curvature_per_nm
            self._test_z = test.z_score
            cs[S_PHASE] = PH_AVERAGE
            cs[S_AVG_SX] = cs[S_AVG_SY] = cs[S_AVG_N] = 0.0
            cs[S_AVG_GX] = cs[S_AVG_GY] = 0.0
            cs[S_CONV_ROWS] = cs[S_TICKS]
        else:
            cs[S_PHASE] = PH_TRACK
            cs[S_STREAK] = 0.0

    def _noise(self) -> float:
        return self.probe_result.noise_nm if self.probe_result is not None else 0.0

    def _curvature(self) -> float:
        """The curvature the tracker measured: the extremum test's, else the scheduled one."""
        if math.isfinite(self._test_curvature) and self._test_curvature > 0:
            return self._test_curvature
        h = float(self.cstate[S_HHAT])
        return h if h > 0 else math.nan

    def _estimate(self, *, final: bool) -> LockResult:
        cs, cp = self.cstate, self.cparams
        cfg = self.config
        n = int(cs[S_AVG_N])
        if n > 0:
            x, y = float(cs[S_AVG_SX]) / n, float(cs[S_AVG_SY]) / n
        else:  # converged, no averaged period yet: the centre now
            x, y = float(cs[S_CSX]), float(cs[S_CSY])
        h = self._curvature()
        sg = float(cp[P_SIGMA_G])
        se = sg / (h * math.sqrt(n)) if n > 0 and h > 0 and sg > 0 else math.nan
        rows = float(cs[S_CONV_ROWS])
        return LockResult(
            x_nm=x,
            y_nm=y,
            uncertainty_nm=se,
            estimator="atom-tracking",
            orbit_radius_nm=float(cp[P_RADIUS]),
            t_lock_s=rows * cfg.dt_s,
            path_to_lock_nm=rows * cfg.speed_nm_s * cfg.dt_s,
            loops=n,
            orbit_x_nm=x,
            orbit_y_nm=y,
            curvature_per_nm=h,
            curvature_z=self._test_z,
            noise_nm=self._noise() if self.probe_result is not None else math.nan,
        )

    def final_events(self) -> list[tuple[str, dict[str, Any]]]:
        r = self.records()
        r.pop("lock_tests", None)
        return list(r.items()) + [("test", x.document(t)) for t, x in self.tests]

    def records(self) -> dict[str, dict[str, Any]]:
        """``/entry/probe``, ``/entry/atom_tracking`` (gain, counters) and, with the extremum
        rule, ``/entry/lock_tests`` (the climb's schema)."""
        cs = self.cstate
        out: dict[str, dict[str, Any]] = {}
        if self.probe_result is not None:
            out["probe"] = self.probe_result.to_dict()
        at: dict[str, Any] = {
            "periods": int(cs[S_PERIODS]),
            "mu_nm": float(cs[S_MU]),
            "curvature_measured_per_nm": float(cs[S_HHAT]),
            "saturated_periods": int(cs[S_SATURATED]),
            "bad_fit_periods": int(cs[S_BAD_FITS]),
            "converged_after_rows": int(cs[S_CONV_ROWS]),
            "averaged_periods": int(cs[S_AVG_N]),
        }
        n = int(cs[S_AVG_N])
        if n > 0:  # the lock-in gradient averaged over the estimate's periods (0 at the top)
            at["averaged_gradient_x"] = float(cs[S_AVG_GX]) / n
            at["averaged_gradient_y"] = float(cs[S_AVG_GY]) / n
        if self.gain_design is not None:
            at |= {f"design_{k}": v for k, v in self.gain_design.to_dict().items()}
        out["atom_tracking"] = at
        if self.tests:
            ts = self.tests
            out["lock_tests"] = {
                "t_s": np.array([t for t, _ in ts]),
                "passed": np.array([x.passed for _, x in ts], dtype=np.uint8),
                "curvature_per_nm": np.array([x.curvature_per_nm for _, x in ts]),
                "curvature_se_per_nm": np.array([x.curvature_se_per_nm for _, x in ts]),
                "z_score": np.array([x.z_score for _, x in ts]),
                "stationary_offset_nm": np.array([x.stationary_offset_nm for _, x in ts]),
                "samples": np.array([x.samples for _, x in ts]),
            }
        return out

    def describe(self) -> dict[str, Any]:
        """The configuration (JSON-safe: an infinite bandwidth is None)."""
        return _json_safe({"planner": "atom-tracking", **self.config.to_dict()})


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
