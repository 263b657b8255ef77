"""Isoline (contour) following with our law, loop closure, and feature size.

The law -- ours, not the paper's
--------------------------------
The authors' isoline law is in their earlier paper [1], which we do not have.  We derive one
from the framework of the paper we have (eqs. 8-10), using only the measured height and its
causal dS/dt estimate (never the gradient):

* On the contour ``S = c`` the tip must keep ``dS/dt = 0``: its heading is tangent.  Let
  ``psi`` be the heading minus the tangent that keeps the higher ground on the left, and
  ``e = S - c``.  Eq. (10) at speed V gives ``de/dt = V M sin psi`` (``M = |grad S|``) and
  ``dpsi/dt = omega - V kappa_S cos psi - V kappa_Q sin psi``.
* Law (:func:`spm_scan.control.isoline.isoline_omega_rad_s`):
  ``omega = side (omega0 - kp e - kd dS/dt - ki int e dt)``: PD on the level error with the
  measured dS/dt as its derivative, a feed-forward turn ``omega0`` toward the higher side
  (``side = -1`` keeps it on the right), and integral action.
* Linearised about ``e = psi = 0`` (``sin psi = e' / (V M)``) and differentiated once:
  ``e''' + (V M kd + V kappa_Q) e'' + V M kp e' + V M ki e = V M d/dt (omega0 - V kappa_S)``.
  On a contour of constant curvature the right side vanishes: the integral removes the
  steady error ``(omega0 - V kappa_S) / kp`` that PD alone leaves on a curved contour (on a
  circle of radius r the tip must keep turning at ``V / r``).
* Conditions (Routh-Hurwitz for every ``M >= sigma`` and ``|kappa_Q| <= eta``):
  ``|grad S| >= sigma > 0`` along the contour (the level must be sensed: flat regions
  violate it), bounded curvature, ``kp > 0``, ``ki > 0``, ``kd > eta / sigma`` and
  ``ki < kp V (sigma kd - eta)`` (:func:`spm_scan.control.isoline.check_isoline_gains`).
* Gain design (:func:`spm_scan.control.isoline.isoline_gains`): the three poles at ``-wn`` for
  ``M = sigma``: ``kd = 3 wn / (V sigma)``, ``kp = 3 wn^2 / (V sigma)``,
  ``ki = wn^3 / (V sigma)``, with ``wn = 4 V eta`` capped at ``0.05 / dt``
  (:func:`spm_scan.control.isoline.isoline_bandwidth_rad_s`).  Then ``kd > eta / sigma`` and the
  Routh condition hold for any ``wn > 3 V eta / 8``, on every steeper contour too (the
  margin ``a2 a1 / a0`` is ``9 M / sigma``); checked in the tests.
* sigma is measured, not looked up: once the approach (eq. 11) passes the level, one probe
  loop at the constant turn rate K1 (radius ``r = V / K1``) spans the heights ``2 r M`` to
  first order, so ``sigma = 0.5 (z_max - z_min) / (2 r)`` (the half is a margin for a
  steeper crossing than the rest of the contour).

The compiled tick is :func:`spm_scan.engine.contour.contour_tick` (approach, probe loop, follow).

* :class:`ContourPlanner` drives it (the :class:`spm_scan.engine.planners.Planner` protocol) and
  detects loop closure: back within ``close_radius_nm`` of the loop's first point after the
  heading has turned by 2 pi (either way); it then finishes.  A loop is *closed* only so:
  a trace that turned a whole loop and more without coming back within the radius ends
  there too, reported open with the gap it left.  A contour that leaves the sample or
  outlasts the budget is reported open, with its length.
* :class:`FeaturePlanner` climbs to a feature first (the paper's climb,
  :class:`spm_scan.engine.planners.ReactivePlanner`), estimates the feature's base and peak from
  the heights it measured on the way, and traces the contour at
  ``base + fraction (peak - base)``: the feature's size as an SPM user measures it.
* :func:`contour_result` turns the followed rows into the polyline, its length (nm),
  enclosed area (shoelace, nm^2) and level error; :func:`true_contour` and
  :func:`contour_errors` compare it, for evaluation only, with the contour of the
  continuous surface (``skimage.measure.find_contours`` on a fine grid).
* :class:`ContourJob` / :func:`run_contour_job` are the ``spm-scan contour`` pipeline.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from numba import njit

from instruments.stage import Stage
from spm_scan.base.compiled import NO_REFCOUNTS
from spm_scan.base.errors import ConfigError, SpmScanError, check_finite, check_positive
from spm_scan.base.geometry import polygon_area_nm2, polyline_length_nm
from spm_scan.base.rows import (
    COL_HEADING_RAD,
    COL_T_S,
    COL_X_SET_NM,
    COL_Y_SET_NM,
    COL_Z_NM,
)
from spm_scan.control.isoline import (
    ContourConfig,
    isoline_gains,
    isoline_omega_rad_s,
)
from spm_scan.control.laws import omega_rad_s
from spm_scan.engine.contour_result import (
    ContourResult,
    chunk_means,
    contour_result,
    feature_level,
)
from spm_scan.engine.kernel import (
    N_PARAMS,
    N_STATE,
    P_A,
    P_B,
    P_DAC_LSB,
    P_DAC_ZERO,
    P_DT,
    P_SPEED,
    S_DSDT,
    S_HEADING,
    S_PHASE,
    S_X,
    S_Y,
    CompiledPlanner,
    controller_params,
    controller_state,
    end_tick,
    move,
    sense,
    write_row,
)
from spm_scan.engine.lock import LockResult
from spm_scan.engine.planners import ReactivePlanner

__all__ = [
    "ContourPlanner",
    "ContourResult",
    "FeaturePlanner",
    "chunk_means",
    "contour_params",
    "contour_result",
    "contour_state",
    "contour_tick",
    "feature_level",
    "polygon_area_nm2",
    "polyline_length_nm",
]


# --------------------------------------------------------------------------------------
# isoline (contour) following -- our law (spm_scan.control.isoline.isoline_omega_rad_s)
# --------------------------------------------------------------------------------------
# the contour's phases (S_PHASE)
PH_APPROACH = 0  # approaching the level (eq. 11)
PH_LOOP = 1  # probing the slope (one loop at the constant turn K1)
PH_FOLLOW = 2  # following the contour (the isoline law)

# contour state: the kernel's prefix, then
(
    Q_INT,  # integral of e = z - c since following began, nm s
    Q_SWITCH_T,  # time of the first following tick, s (-1 before)
    Q_ZMIN,  # lowest height over the probe loop, nm
    Q_SIGN,  # approach direction: +1 ascend (started below c), -1 descend; 0 before a height
    Q_KP,  # gains placed when following begins (isoline_gains)
    Q_KD,
    Q_KI,
    Q_SLOPE,  # slope sigma the gains were placed for, nm/nm
    Q_HEAD0,  # heading when the level was passed, rad
    Q_ZMAX,  # highest height over the probe loop, nm
    N_QSTATE,
) = range(N_STATE, N_STATE + 11)

# contour parameters: the kernel's prefix, then
(
    Q_LEVEL,  # c, nm
    Q_SIDE,  # +1 higher ground on the left, -1 on the right
    Q_OMEGA0,  # feed-forward turn, rad/s
    Q_WMAX,  # turn-rate limit, rad/s
    Q_WN,  # bandwidth, rad/s
    Q_GIVEN_SLOPE,  # given slope (0: measured by the probe loop)
    Q_SLOPE_FRACTION,
    N_QPARAMS,
) = range(N_PARAMS, N_PARAMS + 8)


def contour_params(
    config: ContourConfig, *, dac_lsb_nm: float = 0.0, dac_zero_nm: float = 0.0
) -> np.ndarray:
    """Parameter vector of the compiled contour controller for a configuration and the
    stage's DAC (step and zero, nm; 0: set-points sent unquantised)."""
    p = controller_params(config.approach_controller(), N_QPARAMS)
    p[P_DAC_LSB] = dac_lsb_nm
    p[P_DAC_ZERO] = dac_zero_nm
    p[Q_LEVEL] = config.level_nm
    p[Q_SIDE] = float(config.side)
    p[Q_OMEGA0] = config.omega0_rad_s
    p[Q_WMAX] = config.omega_limit_rad_s
    p[Q_WN] = config.bandwidth_rad_s
    p[Q_GIVEN_SLOPE] = config.slope
    p[Q_SLOPE_FRACTION] = config.slope_fraction
    return p


def contour_state(
    x0_nm: float,
    y0_nm: float,
    heading_rad: float,
    *,
    dac_lsb_nm: float = 0.0,
    dac_zero_nm: float = 0.0,
) -> np.ndarray:
    """Initial contour state: set-point at the start (the DAC's value of it), heading,
    approaching, nothing seen."""
    s = controller_state(
        x0_nm, y0_nm, heading_rad, N_QSTATE, dac_lsb_nm=dac_lsb_nm, dac_zero_nm=dac_zero_nm
    )
    s[Q_SWITCH_T] = -1.0
    return s


@njit(cache=True, **NO_REFCOUNTS)
def contour_tick(
    cs: np.ndarray, cp: np.ndarray, fd: Any, p: int,
    t_s: float, x_nm: float, y_nm: float, z_nm: float, row: np.ndarray,
) -> int:  # fmt: skip
    """Record the tick's row (``ROW``) and advance the contour controller to the next set-point.

    Three phases, all from measured heights only: approach (eq. 11, ascending if the first
    height is below the level, else descending) until the height passes the level; one
    probe loop at the constant turn rate K1 (a circle of radius ``r = V / K1`` across the
    level, over which the heights span ``2 r |grad S|`` to first order; the span, not the
    peak of the noisy dS/dt, gives the slope), skipped when the slope is given; then our
    isoline law with the gains placed for ``slope_fraction * (z_max - z_min) / (2 r)``.
    """
    sense(cs, cp, z_nm)
    e = z_nm - cp[Q_LEVEL]
    if cs[Q_SIGN] == 0.0:
        cs[Q_SIGN] = 1.0 if e < 0.0 else -1.0
    if cs[S_PHASE] == PH_APPROACH and e * cs[Q_SIGN] >= 0.0:  # the level is passed
        cs[S_PHASE] = PH_LOOP
        cs[Q_HEAD0] = cs[S_HEADING]
        cs[Q_ZMIN] = z_nm
        cs[Q_ZMAX] = z_nm
    if cs[S_PHASE] == PH_LOOP:
        cs[Q_ZMIN] = min(cs[Q_ZMIN], z_nm)
        cs[Q_ZMAX] = max(cs[Q_ZMAX], z_nm)
        slope = cp[Q_GIVEN_SLOPE]
        if slope <= 0.0 and abs(cs[S_HEADING] - cs[Q_HEAD0]) >= 2.0 * math.pi:
            # the probe circle's radius is V / K1
            span = cs[Q_ZMAX] - cs[Q_ZMIN]
            slope = cp[Q_SLOPE_FRACTION] * span * cp[P_A] / (2.0 * cp[P_SPEED])
        if slope > 0.0:  # given, or measured over the whole probe loop: follow
            kp, kd, ki = isoline_gains(slope, cp[P_SPEED], cp[Q_WN])
            cs[Q_KP] = kp
            cs[Q_KD] = kd
            cs[Q_KI] = ki
            cs[Q_SLOPE] = slope
            cs[S_PHASE] = PH_FOLLOW
            cs[Q_INT] = 0.0
            cs[Q_SWITCH_T] = t_s
    write_row(cs, t_s, x_nm, y_nm, z_nm, row)
    if cs[S_PHASE] == PH_APPROACH:
        w = omega_rad_s(cp[P_A], cp[P_B], cs[Q_SIGN], cs[S_DSDT])
    elif cs[S_PHASE] == PH_LOOP:
        w = cp[P_A]
    else:
        wmax = cp[Q_WMAX]
        acc = cs[Q_INT] + e * cp[P_DT]
        lim = wmax / cs[Q_KI]  # anti-windup: the integral alone never asks more than the limit
        cs[Q_INT] = min(max(acc, -lim), lim)
        w = isoline_omega_rad_s(
            e,
            cs[S_DSDT],
            cs[Q_INT],
            cp[Q_SIDE],
            cp[Q_OMEGA0],
            cs[Q_KP],
            cs[Q_KD],
            cs[Q_KI],
            wmax,
        )
    move(cs, cp, w, cp[P_SPEED] * cp[P_DT])
    return end_tick(cs, fd, p, row, False)


TWO_PI = 2.0 * math.pi
#: heading turn (rad) that counts as a whole loop: a full winding, less 5 % for the noisy heading
LOOP_TURN_RAD = 1.9 * math.pi
#: heading turn (rad) after which a loop that has not come back within the close radius ends
#: open: a winding and a quarter.  The tip's heading swings about the contour's tangent by a few
#: tenths of a radian, so at its start again it can have turned 2 pi + 0.4 (a pto-particles
#: particle, issue 22's climb: ended open 99 nm short at 2.1 pi, closes at this one)
OPEN_TURN_RAD = 2.5 * math.pi


# --------------------------------------------------------------------------------------
# the planners
# --------------------------------------------------------------------------------------
class ContourPlanner(CompiledPlanner):
    """Follow the contour ``S = level`` with our law; finish when the loop closes.

    Parameters
    ----------
    config : ContourConfig
        Law, level, speeds, approach gains.
    start_nm : (float, float)
        Initial set-point (the tip's position), nm.
    heading_rad : float
        Initial heading, rad.
    close_radius_nm : float
        The loop closes when the set-point comes back within this distance of the loop's
        first point (at its closest approach) after a full winding of the heading
        (``LOOP_TURN_RAD``) and at least ``min_loop_nm`` of path.
    min_loop_nm : float
        The shortest loop that counts (a closed contour whose curvature stays below eta is at
        least ``2 pi / eta`` long; the job asks for half of that, and 4 closure radii).
    approach_max_nm : float or None
        Path after which an approach that has not reached the level gives up (the planner
        then finishes; default: 100 orbits of the approach law, ``100 * 2 pi V / K1``).
    settle_nm : float or None
        Path followed before the loop's first point is taken (the transient after the
        switch; default ``6 V / wn``: six time constants of the error dynamics).
    polyline_step_nm : float
        Spacing of the reported polyline.
    row_offset : int
        Rows recorded before this planner's first (a climb before it), for row indices.
    dac_lsb_nm, dac_zero_nm : float
        The stage's DAC step and zero (0: set-points sent unquantised): the controller sends
        the DAC's value of its set-point, as the climb does.
    """

    def __init__(
        self,
        config: ContourConfig,
        *,
        start_nm: tuple[float, float],
        heading_rad: float = 0.0,
        close_radius_nm: float,
        settle_nm: float | None = None,
        polyline_step_nm: float,
        row_offset: int = 0,
        approach_max_nm: float | None = None,
        min_loop_nm: float = 0.0,
        dac_lsb_nm: float = 0.0,
        dac_zero_nm: float = 0.0,
    ) -> None:
        self.config = config
        check_finite("start x_nm", start_nm[0])
        check_finite("start y_nm", start_nm[1])
        self.close_radius_nm = check_positive("close_radius_nm", close_radius_nm)
        self.polyline_step_nm = check_positive("polyline_step_nm", polyline_step_nm)
        self.settle_nm = (
            6.0 * config.speed_nm_s / config.bandwidth_rad_s if settle_nm is None else settle_nm
        )
        check_positive("settle_nm", self.settle_nm, allow_zero=True)
        self.start_nm = (float(start_nm[0]), float(start_nm[1]))
        self.heading_rad = float(heading_rad)
        dac = {
            "dac_lsb_nm": check_positive("dac_lsb_nm", dac_lsb_nm, allow_zero=True),
            "dac_zero_nm": check_finite("dac_zero_nm", dac_zero_nm),
        }
        super().__init__(
            contour_state(start_nm[0], start_nm[1], heading_rad, **dac),
            contour_params(config, **dac),
        )
        self.row_offset = row_offset
        self._buf = np.empty((4096, 8))  # every row so far in [: self._n], grown by doubling
        self._n = 0  # rows seen by this planner
        self._follow: int | None = None  # index (own rows) of the first following row
        self._loop_start: int | None = None
        self._loop_end: int | None = None  # one past the loop's last row
        self._closed = False  # the loop came back within the close radius
        self._scan_from = 0  # next own row to examine for closure
        step = config.speed_nm_s * config.dt_s
        self._settle_ticks = math.ceil(self.settle_nm / step)
        check_positive("min_loop_nm", min_loop_nm, allow_zero=True)
        self._min_loop_ticks = max(8, math.ceil(max(4.0 * close_radius_nm, min_loop_nm) / step))
        if approach_max_nm is None:  # 100 approach orbits
            approach_max_nm = 100.0 * TWO_PI * config.speed_nm_s / config.approach_k1_rad_s
        self.approach_max_nm = check_positive("approach_max_nm", approach_max_nm)
        self._approach_ticks = math.ceil(approach_max_nm / step)
        self.gave_up = False

    # the Planner protocol ---------------------------------------------------------------
    @property
    def block_ticks(self) -> int:
        """Ticks per block: a few hundred, so closure stops the scan promptly."""
        return 256

    @property
    def lock(self) -> LockResult | None:
        return None

    @property
    def locked(self) -> bool:
        return False

    @property
    def finished(self) -> bool:
        """True once the loop has ended (closed, or a turn and more of the heading without
        coming back), or the approach gave up (level not reached)."""
        return self._loop_end is not None or self.gave_up

    @property
    def closed(self) -> bool:
        """The loop came back within ``close_radius_nm`` of its first point."""
        return self._closed

    tick = staticmethod(contour_tick)
    reads_rows = True  # closure is judged on every block

    def describe(self) -> dict[str, Any]:
        return {
            "planner": "contour (ours: isoline law)",
            "start_nm": list(self.start_nm),
            "heading_rad": self.heading_rad,
            "controller": self.config.to_dict(),
            "close_radius_nm": self.close_radius_nm,
            "settle_nm": self.settle_nm,
            "polyline_step_nm": self.polyline_step_nm,
            "dac_lsb_nm": float(self.cparams[P_DAC_LSB]),
        }

    # loop closure -----------------------------------------------------------------------
    @property
    def rows(self) -> np.ndarray:
        """Every row this planner produced, shape ``(n, 8)``."""
        return self._buf[: self._n]

    def observe(self, rows: np.ndarray) -> None:
        """Book-keeping after a block: find the following phase, the loop start, closure."""
        if rows.shape[0] == 0 or self._loop_end is not None:
            return
        need = self._n + rows.shape[0]
        if need > self._buf.shape[0]:
            grown = np.empty((max(need, 2 * self._buf.shape[0]), 8))
            grown[: self._n] = self._buf[: self._n]
            self._buf = grown
        self._buf[self._n : need] = rows
        self._n = need
        if self._follow is None:
            t_switch = self.cstate[Q_SWITCH_T]
            if t_switch < 0:
                self.gave_up = self._n >= self._approach_ticks
                return
            allr = self.rows
            self._follow = int(np.searchsorted(allr[:, COL_T_S], t_switch - 0.5 * self.config.dt_s))
        if self._loop_start is None:
            if self._n - self._follow <= self._settle_ticks:
                return
            self._loop_start = self._follow + self._settle_ticks
            self._scan_from = self._loop_start + self._min_loop_ticks
        allr = self.rows
        lo = self._scan_from
        if lo >= self._n - 1:
            return
        p0 = allr[self._loop_start]
        seg = allr[lo:]
        d = np.hypot(
            seg[:, COL_X_SET_NM] - p0[COL_X_SET_NM], seg[:, COL_Y_SET_NM] - p0[COL_Y_SET_NM]
        )
        turn = np.abs(seg[:, COL_HEADING_RAD] - p0[COL_HEADING_RAD])
        turned = turn >= LOOP_TURN_RAD
        # closest approach: within the radius, turned, and the next point is not closer
        cand = turned[:-1] & (d[:-1] <= self.close_radius_nm) & (d[1:] >= d[:-1])
        if cand.any():
            k = int(np.argmax(cand))
            self._loop_end = lo + k + 1
            self._closed = True
        elif turn[-1] >= OPEN_TURN_RAD:
            # a whole loop of the heading and more without coming within the radius (a wide
            # lateral oscillation): the loop ends at the nearest approach of the first turn,
            # open, and its gap is reported
            lo = self._loop_start + self._min_loop_ticks
            seg = allr[lo:]
            d = np.hypot(
                seg[:, COL_X_SET_NM] - p0[COL_X_SET_NM], seg[:, COL_Y_SET_NM] - p0[COL_Y_SET_NM]
            )
            turn = np.abs(seg[:, COL_HEADING_RAD] - p0[COL_HEADING_RAD])
            window = (turn >= LOOP_TURN_RAD) & (turn <= OPEN_TURN_RAD)
            k = int(np.argmin(np.where(window, d, np.inf)))
            self._loop_end = lo + k + 1
        else:
            self._scan_from = self._n - 1

    def result(self) -> ContourResult:
        """The contour traced so far (closed, or open up to the last row)."""
        allr = self.rows
        loop: tuple[int, int] | None = None
        if self._follow is not None:
            first = self._loop_start if self._loop_start is not None else self._follow
            end = self._loop_end if self._loop_end is not None else self._n
            loop = (first, end)
        r = contour_result(
            allr,
            level_nm=self.config.level_nm,
            loop=loop,
            closed=self._closed,
            follow_row=self._follow if self._follow is not None else self._n,
            polyline_step_nm=self.polyline_step_nm,
            close_radius_nm=self.close_radius_nm,
            slope=float(self.cstate[Q_SLOPE]) if self.cstate[S_PHASE] == PH_FOLLOW else math.nan,
            gains=(float(self.cstate[Q_KP]), float(self.cstate[Q_KD]), float(self.cstate[Q_KI])),
        )
        o = self.row_offset
        return replace(
            r, loop_rows=(r.loop_rows[0] + o, r.loop_rows[1] + o), follow_row=r.follow_row + o
        )


class FeaturePlanner:
    """Climb to a feature (eq. 11 with lock), then trace its contour at a fraction of its height.

    Parameters
    ----------
    climb : ReactivePlanner
        The climb (its lock ends the first phase).
    contour : Callable[[float, tuple[float, float], float, int], ContourPlanner]
        Builds the contour planner for ``(level_nm, start_nm, heading_rad, row_offset)``.
    fraction : float
        Level as a fraction of the measured base-to-peak height, in (0, 1).
    """

    #: a composed planner never refuses a lock (the Planner protocol)
    refusal: str | None = None

    def __init__(
        self,
        climb: ReactivePlanner,
        contour: Callable[[float, tuple[float, float], float, int], ContourPlanner],
        fraction: float,
    ) -> None:
        if not (math.isfinite(fraction) and 0.0 < fraction < 1.0):
            raise ConfigError(f"fraction: expected a number in (0, 1), got {fraction!r}")
        self.climb = climb
        self._make = contour
        self.fraction = fraction
        self.trace: ContourPlanner | None = None
        self._z: list[np.ndarray] = []
        self._climb_rows = 0
        self.base_nm = math.nan
        self.peak_nm = math.nan

    @property
    def block_ticks(self) -> int:
        return self.trace.block_ticks if self.trace is not None else self.climb.block_ticks

    @property
    def lock(self) -> LockResult | None:
        return self.climb.lock

    @property
    def locked(self) -> bool:
        return False  # the runner must not stop at the climb's lock

    @property
    def finished(self) -> bool:
        return self.trace is not None and self.trace.finished

    @property
    def climb_rows(self) -> int:
        """Rows of the climb phase."""
        return self._climb_rows

    def advance(self, stage: Stage, n: int) -> tuple[np.ndarray, bool, BaseException | None]:
        if self.trace is not None:
            return self.trace.advance(stage, n)
        rows, on, err = self.climb.advance(stage, n)
        self._z.append(rows[:, COL_Z_NM].copy())
        self._climb_rows += rows.shape[0]
        if self.climb.locked and err is None and on:
            self.base_nm, self.peak_nm, level = feature_level(
                np.concatenate(self._z), self.fraction
            )
            cs = self.climb.cstate
            self.trace = self._make(
                level, (float(cs[S_X]), float(cs[S_Y])), float(cs[S_HEADING]), self._climb_rows
            )
        return rows, on, err

    def events(self) -> list[tuple[str, dict[str, Any]]]:
        """The climb's events (probe, design, tests), then the trace's."""
        return self.climb.events() + (self.trace.events() if self.trace is not None else [])

    def final_events(self) -> list[tuple[str, dict[str, Any]]]:
        return []

    def describe(self) -> dict[str, Any]:
        return {
            "planner": "feature: climb, then contour at a fraction of the measured height",
            "fraction": self.fraction,
            "climb": self.climb.describe(),
            "contour": self.trace.describe() if self.trace is not None else None,
        }


# --------------------------------------------------------------------------------------
# the job
# --------------------------------------------------------------------------------------
class AssumptionViolated(SpmScanError, RuntimeError):
    """The field does not satisfy the law's assumptions where the tip went (flat: no level)."""
