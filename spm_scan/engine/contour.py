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

The compiled step is :func:`spm_scan.engine.contour.contour_step` (approach, probe loop, follow).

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
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numba import njit

from instruments.stage import Stage
from spm_scan.base.errors import ConfigError, SpmScanError, check_finite, check_positive
from spm_scan.base.geometry import polygon_area_nm2, polyline_length_nm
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
from spm_scan.control.isoline import (
    ContourConfig,
    isoline_gains,
    isoline_omega_rad_s,
)
from spm_scan.control.laws import estimate_dsdt, omega_rad_s
from spm_scan.engine.lock import LockResult
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.ticks import (
    C_DSDT,
    C_HASPREV,
    C_HEADING,
    C_X,
    C_Y,
    C_ZPREV,
    K_A,
    K_ALPHA,
    K_B,
    K_DT,
    K_SPEED,
    N_CPARAMS,
    N_CSTATE,
    controller_params,
    controller_state,
    run_block,
)

__all__ = [
    "ContourPlanner",
    "ContourResult",
    "FeaturePlanner",
    "chunk_means",
    "contour_params",
    "contour_result",
    "contour_state",
    "contour_step",
    "contour_tick",
    "feature_level",
    "polygon_area_nm2",
    "polyline_length_nm",
]


# --------------------------------------------------------------------------------------
# isoline (contour) following -- our law (spm_scan.control.isoline.isoline_omega_rad_s)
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
def contour_step(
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
    row[COL_T_S] = t_s
    row[COL_X_SET_NM] = cs[C_X]
    row[COL_Y_SET_NM] = cs[C_Y]
    row[COL_X_NM] = x_nm
    row[COL_Y_NM] = y_nm
    row[COL_Z_NM] = z_nm
    row[COL_HEADING_RAD] = cs[C_HEADING]
    row[COL_DSDT_NM_S] = cs[C_DSDT]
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


@njit(cache=True)
def contour_tick(
    cs: np.ndarray,
    cp: np.ndarray,
    aux: np.ndarray,
    k: int,
    t_s: float,
    x_nm: float,
    y_nm: float,
    z_nm: float,
    row: np.ndarray,
) -> None:
    """The contour's block tick (:func:`contour_step`; ``aux`` and ``k`` unused), for
    :func:`spm_scan.engine.ticks.run_block`."""
    contour_step(cs, cp, t_s, x_nm, y_nm, z_nm, row)


TWO_PI = 2.0 * math.pi
#: heading turn (rad) that counts as a whole loop: a full winding, less 5 % for the noisy heading
LOOP_TURN_RAD = 1.9 * math.pi


def chunk_means(values: np.ndarray, stride: int) -> np.ndarray:
    """Means of consecutive chunks of ``stride`` values (the last chunk may be shorter).

    A polyline vertex is the mean of the measured positions of ``stride`` consecutive
    samples: sensor noise (sigma per sample) then lengthens a segment ``s`` by only about
    ``sigma^2 / (stride s)`` relative, instead of ``sigma^2 / s^2`` for single samples.
    """
    v = np.asarray(values, float)
    starts = np.arange(0, v.size, max(1, stride))
    counts = np.diff(np.append(starts, v.size))
    return np.add.reduceat(v, starts) / counts


@dataclass(frozen=True, kw_only=True)
class ContourResult:
    """A traced contour (measured positions; nm, nm^2).

    Attributes
    ----------
    closed : bool
        The loop closed: its last point is within the close radius of its first (else: an
        open contour, the sample left, the budget spent, or a turn and more of the heading
        without coming back; ``closure_gap_nm`` says how far).
    reached : bool
        The tip reached the level at all.
    x_nm, y_nm : ndarray
        The polyline: means of the measured positions over each ``polyline_step_nm`` of the loop.
    length_nm : float
        Polyline length (closing segment included when closed).
    area_nm2 : float
        Enclosed area (NaN when open).
    level_nm : float
        The contour's height c.
    level_error_mean_nm, level_error_rms_nm, level_error_max_nm : float
        Statistics of ``z - c`` (measured heights) over the loop's samples (max: of ``|z - c|``).
    loop_rows : (int, int)
        First and one-past-last row of the loop in ``/entry/samples``.
    follow_row : int
        First row of the following phase (approach and probe loop before it).
    slope : float
        Slope sigma the gains were placed for.
    gains : (float, float, float)
        ``(kp, kd, ki)`` used.
    closure_gap_nm : float
        Distance between the loop's last and first set-points, nm: what the close radius is
        compared with.
    """

    closed: bool
    reached: bool
    x_nm: np.ndarray
    y_nm: np.ndarray
    length_nm: float
    area_nm2: float
    level_nm: float
    level_error_mean_nm: float
    level_error_rms_nm: float
    level_error_max_nm: float
    loop_rows: tuple[int, int]
    follow_row: int
    slope: float
    gains: tuple[float, float, float]
    closure_gap_nm: float

    @property
    def equivalent_diameter_nm(self) -> float:
        """Diameter of the disc of the same area, ``2 sqrt(A / pi)``, nm (NaN when open)."""
        return 2.0 * math.sqrt(self.area_nm2 / math.pi) if self.closed else math.nan

    def to_record(self) -> dict[str, Any]:
        """Items for ``/entry/contour`` (arrays and scalars; names carry the units, except
        the gains ``gain_kp`` (rad/s/nm), ``gain_kd`` (rad/nm), ``gain_ki`` (rad/s^2/nm))."""
        return {
            "x_nm": self.x_nm,
            "y_nm": self.y_nm,
            "length_nm": self.length_nm,
            "area_nm2": self.area_nm2,
            "closed": int(self.closed),
            "reached": int(self.reached),
            "level_nm": self.level_nm,
            "level_error_mean_nm": self.level_error_mean_nm,
            "level_error_rms_nm": self.level_error_rms_nm,
            "level_error_max_nm": self.level_error_max_nm,
            "equivalent_diameter_nm": self.equivalent_diameter_nm,
            "loop_first_row": self.loop_rows[0],
            "loop_end_row": self.loop_rows[1],
            "follow_first_row": self.follow_row,
            "slope_designed": self.slope,
            # units (rad/s/nm, rad/nm, rad/s^2/nm) in the docstring: the record's suffix rule
            # would read "_s_nm" as s/nm
            "gain_kp": self.gains[0],
            "gain_kd": self.gains[1],
            "gain_ki": self.gains[2],
            "closure_gap_nm": self.closure_gap_nm,
        }

    def summary(self) -> dict[str, Any]:
        """JSON-friendly scalars (no polyline)."""
        d = self.to_record()
        for k in ("x_nm", "y_nm"):
            d.pop(k)
        d["closed"] = self.closed
        d["reached"] = self.reached
        d["vertices"] = int(self.x_nm.size)
        return d


def contour_result(
    rows: np.ndarray,
    *,
    level_nm: float,
    loop: tuple[int, int] | None,
    closed: bool,
    follow_row: int,
    polyline_step_nm: float,
    close_radius_nm: float = math.inf,
    slope: float = math.nan,
    gains: tuple[float, float, float] = (math.nan, math.nan, math.nan),
) -> ContourResult:
    """The contour from recorded rows (``engine.ROW``) and the loop's row range.

    The polyline's vertices are the means of the measured positions over each
    ``polyline_step_nm`` of commanded path (:func:`chunk_means`: the sensor noise of every
    tick would otherwise lengthen it); the level error uses every sample of the loop.  The
    loop counts as closed (``closed`` asks for it) only when its last set-point is within
    ``close_radius_nm`` of its first: the one rule, whoever asks.
    """
    check_positive("polyline_step_nm", polyline_step_nm)
    if loop is None or loop[1] - loop[0] < 2:
        nan = math.nan
        return ContourResult(
            closed=False,
            reached=follow_row < rows.shape[0],
            x_nm=np.empty(0),
            y_nm=np.empty(0),
            length_nm=0.0,
            area_nm2=nan,
            level_nm=level_nm,
            level_error_mean_nm=nan,
            level_error_rms_nm=nan,
            level_error_max_nm=nan,
            loop_rows=loop or (follow_row, follow_row),
            follow_row=follow_row,
            slope=slope,
            gains=gains,
            closure_gap_nm=nan,
        )
    seg = rows[loop[0] : loop[1]]
    step = (
        float(np.median(np.hypot(np.diff(seg[:, COL_X_SET_NM]), np.diff(seg[:, COL_Y_SET_NM]))))
        or polyline_step_nm
    )
    stride = max(1, round(polyline_step_nm / step))
    x, y = chunk_means(seg[:, COL_X_NM], stride), chunk_means(seg[:, COL_Y_NM], stride)
    e = seg[:, COL_Z_NM] - level_nm
    gap = float(
        math.hypot(
            seg[-1, COL_X_SET_NM] - seg[0, COL_X_SET_NM],
            seg[-1, COL_Y_SET_NM] - seg[0, COL_Y_SET_NM],
        )
    )
    closed = closed and gap <= close_radius_nm
    return ContourResult(
        closed=closed,
        reached=True,
        x_nm=x,
        y_nm=y,
        length_nm=polyline_length_nm(x, y, closed=closed),
        area_nm2=polygon_area_nm2(x, y) if closed else math.nan,
        level_nm=level_nm,
        level_error_mean_nm=float(e.mean()),
        level_error_rms_nm=float(np.sqrt(np.mean(e**2))),
        level_error_max_nm=float(np.abs(e).max()),
        loop_rows=loop,
        follow_row=follow_row,
        slope=slope,
        gains=gains,
        closure_gap_nm=gap,
    )


# --------------------------------------------------------------------------------------
# the planners
# --------------------------------------------------------------------------------------
class ContourPlanner:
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
        self.cparams = contour_params(config)
        self.cstate = contour_state(start_nm[0], start_nm[1], heading_rad)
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

    def advance(self, stage: Stage, n: int) -> tuple[np.ndarray, bool, BaseException | None]:
        rows, error = run_block(stage, contour_tick, self.cstate, self.cparams, n)
        self.after_block(rows)
        return rows, rows.shape[0] == n or error is not None, error

    def describe(self) -> dict[str, Any]:
        return {
            "planner": "contour (ours: isoline law)",
            "start_nm": list(self.start_nm),
            "heading_rad": self.heading_rad,
            "controller": self.config.to_dict(),
            "close_radius_nm": self.close_radius_nm,
            "settle_nm": self.settle_nm,
            "polyline_step_nm": self.polyline_step_nm,
        }

    # loop closure -----------------------------------------------------------------------
    @property
    def rows(self) -> np.ndarray:
        """Every row this planner produced, shape ``(n, 8)``."""
        return self._buf[: self._n]

    def after_block(self, rows: np.ndarray) -> None:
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
        elif turn[-1] >= TWO_PI + (TWO_PI - LOOP_TURN_RAD):
            # a whole loop of the heading and more without coming within the radius (a wide
            # lateral oscillation): the loop ends at the nearest approach of the first turn,
            # open, and its gap is reported
            lo = self._loop_start + self._min_loop_ticks
            seg = allr[lo:]
            d = np.hypot(
                seg[:, COL_X_SET_NM] - p0[COL_X_SET_NM], seg[:, COL_Y_SET_NM] - p0[COL_Y_SET_NM]
            )
            turn = np.abs(seg[:, COL_HEADING_RAD] - p0[COL_HEADING_RAD])
            window = (turn >= LOOP_TURN_RAD) & (turn <= TWO_PI + (TWO_PI - LOOP_TURN_RAD))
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
            slope=float(self.cstate[Q_SLOPE]) if self.cstate[Q_MODE] == 2.0 else math.nan,
            gains=(float(self.cstate[Q_KP]), float(self.cstate[Q_KD]), float(self.cstate[Q_KI])),
        )
        o = self.row_offset
        return replace(
            r, loop_rows=(r.loop_rows[0] + o, r.loop_rows[1] + o), follow_row=r.follow_row + o
        )


def feature_level(
    z_nm: np.ndarray, fraction: float, *, window: int = 11
) -> tuple[float, float, float]:
    """``(base, peak, level)`` from the heights measured on a climb, nm.

    ``base`` and ``peak`` are the lowest and highest values of the ``window``-sample running
    mean of the measured heights (the mean keeps single noisy samples from setting them);
    ``level = base + fraction (peak - base)``.  The climb should start on the substrate
    next to the feature, so that the base is the substrate's height.
    """
    if not (math.isfinite(fraction) and 0.0 < fraction < 1.0):
        raise ConfigError(f"fraction: expected a number in (0, 1), got {fraction!r}")
    z = np.asarray(z_nm, float)
    if z.size < window:
        raise ConfigError(f"fraction: the climb measured {z.size} heights, fewer than {window}")
    m = np.convolve(z, np.ones(window) / window, mode="valid")
    base, peak = float(m.min()), float(m.max())
    return base, peak, base + fraction * (peak - base)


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
                level, (float(cs[C_X]), float(cs[C_Y])), float(cs[C_HEADING]), self._climb_rows
            )
        return rows, on, err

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
