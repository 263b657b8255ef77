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
* Law (:func:`spm_scan.control.isoline_omega_rad_s`):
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
  ``ki < kp V (sigma kd - eta)`` (:func:`spm_scan.control.check_isoline_gains`).
* Gain design (:func:`spm_scan.control.isoline_gains`): the three poles at ``-wn`` for
  ``M = sigma``: ``kd = 3 wn / (V sigma)``, ``kp = 3 wn^2 / (V sigma)``,
  ``ki = wn^3 / (V sigma)``, with ``wn = 4 V eta`` capped at ``0.05 / dt``
  (:func:`spm_scan.control.isoline_bandwidth_rad_s`).  Then ``kd > eta / sigma`` and the
  Routh condition hold for any ``wn > 3 V eta / 8``, on every steeper contour too (the
  margin ``a2 a1 / a0`` is ``9 M / sigma``); checked in the tests.
* sigma is measured, not looked up: once the approach (eq. 11) passes the level, one probe
  loop at the constant turn rate K1 (radius ``r = V / K1``) spans the heights ``2 r M`` to
  first order, so ``sigma = 0.5 (z_max - z_min) / (2 r)`` (the half is a margin for a
  steeper crossing than the rest of the contour).

The compiled loop is :func:`spm_scan.engine.contour_tick` (approach, probe loop, follow).

* :class:`ContourPlanner` drives it (the :class:`spm_scan.planners.Planner` protocol) and
  detects loop closure: back within ``close_radius_nm`` of the loop's first point after the
  heading has turned by 2 pi (either way); it then finishes.  A contour that leaves the
  sample or outlasts the budget is reported open, with its length.
* :class:`FeaturePlanner` climbs to a feature first (the paper's climb,
  :class:`spm_scan.planners.ReactivePlanner`), estimates the feature's base and peak from
  the heights it measured on the way, and traces the contour at
  ``base + fraction (peak - base)``: the feature's size as an SPM user measures it.
* :func:`contour_result` turns the followed rows into the polyline, its length (nm),
  enclosed area (shoelace, nm^2) and level error; :func:`true_contour` and
  :func:`contour_errors` compare it, for evaluation only, with the contour of the
  continuous surface (``skimage.measure.find_contours`` on a fine grid).
* :class:`ContourJob` / :func:`run_contour_job` are the ``spm-scan contour`` pipeline.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from instruments.factory import StageConfig
from instruments.stage import Stage
from spm_scan.control import (
    ContourConfig,
    ControllerConfig,
    check_isoline_gains,
    isoline_bandwidth_rad_s,
)
from spm_scan.engine import (
    C_HEADING,
    C_X,
    C_Y,
    Q_KD,
    Q_KI,
    Q_KP,
    Q_MODE,
    Q_SLOPE,
    Q_SWITCH_T,
    contour_direct,
    contour_params,
    contour_stage,
    contour_state,
)
from spm_scan.errors import ConfigError, SpmScanError, check_finite, check_positive
from spm_scan.lock import LockConfig, LockResult
from spm_scan.planners import ClimbConfig, ReactivePlanner, run_block
from spm_scan.runner import ScanResult, StopRules
from spm_scan.surface import Surface, pixel_to_xy

__all__ = [
    "ContourJob",
    "ContourPlanner",
    "ContourResult",
    "FeaturePlanner",
    "chunk_means",
    "contour_errors",
    "contour_result",
    "feature_level",
    "polygon_area_nm2",
    "polyline_length_nm",
    "run_contour_job",
    "true_contour",
]

log = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi
#: heading turn (rad) that counts as a whole loop (2 pi minus slack for the noisy heading)
LOOP_TURN_RAD = 1.5 * math.pi


# --------------------------------------------------------------------------------------
# polyline geometry (pure)
# --------------------------------------------------------------------------------------
def polyline_length_nm(x_nm: np.ndarray, y_nm: np.ndarray, *, closed: bool) -> float:
    """Length of a polyline, nm (with the closing segment when ``closed``)."""
    x, y = np.asarray(x_nm, float), np.asarray(y_nm, float)
    if x.size < 2:
        return 0.0
    if closed:
        x, y = np.append(x, x[0]), np.append(y, y[0])
    return float(np.hypot(np.diff(x), np.diff(y)).sum())


def polygon_area_nm2(x_nm: np.ndarray, y_nm: np.ndarray) -> float:
    """Area enclosed by a closed polyline (shoelace formula, absolute value), nm^2."""
    x, y = np.asarray(x_nm, float), np.asarray(y_nm, float)
    if x.size < 3:
        return 0.0
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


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
        The loop closed (else: open contour, left the sample, or budget spent).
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
        Distance between the loop's last and first points.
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
    slope: float = math.nan,
    gains: tuple[float, float, float] = (math.nan, math.nan, math.nan),
) -> ContourResult:
    """The contour from recorded rows (``engine.ROW``) and the loop's row range.

    The polyline's vertices are the means of the measured positions over each
    ``polyline_step_nm`` of commanded path (:func:`chunk_means`: the sensor noise of every
    tick would otherwise lengthen it); the level error uses every sample of the loop.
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
    step = float(np.median(np.hypot(np.diff(seg[:, 1]), np.diff(seg[:, 2])))) or polyline_step_nm
    stride = max(1, round(polyline_step_nm / step))
    x, y = chunk_means(seg[:, 3], stride), chunk_means(seg[:, 4], stride)
    e = seg[:, 5] - level_nm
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
        closure_gap_nm=float(math.hypot(x[-1] - x[0], y[-1] - y[0])),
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
        first point (at its closest approach) after the heading has turned 2 pi.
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
        self._loop_end: int | None = None  # one past the closing row
        self._scan_from = 0  # next own row to examine for closure
        step = config.speed_nm_s * config.dt_s
        self._settle_ticks = math.ceil(self.settle_nm / step)
        self._min_loop_ticks = max(8, math.ceil(4.0 * close_radius_nm / step))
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
        """True once the loop has closed, or the approach gave up (level not reached)."""
        return self._loop_end is not None or self.gave_up

    def advance(self, stage: Stage, n: int) -> tuple[np.ndarray, bool, BaseException | None]:
        rows, error = run_block(stage, n, contour_direct, contour_stage, self.cstate, self.cparams)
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
            self._follow = int(np.searchsorted(allr[:, 0], t_switch - 0.5 * self.config.dt_s))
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
        d = np.hypot(seg[:, 1] - p0[1], seg[:, 2] - p0[2])
        turn = np.abs(seg[:, 6] - p0[6])
        turned = turn >= LOOP_TURN_RAD
        # closest approach: within the radius, turned, and the next point is not closer
        cand = turned[:-1] & (d[:-1] <= self.close_radius_nm) & (d[1:] >= d[:-1])
        if cand.any():
            k = int(np.argmax(cand))
            self._loop_end = lo + k + 1
        elif turn[-1] >= TWO_PI + (TWO_PI - LOOP_TURN_RAD):
            # a whole loop and more without coming within the radius (a wide lateral
            # oscillation): close at the nearest approach of the first loop; the gap is reported
            lo = self._loop_start + self._min_loop_ticks
            seg = allr[lo:]
            d = np.hypot(seg[:, 1] - p0[1], seg[:, 2] - p0[2])
            turn = np.abs(seg[:, 6] - p0[6])
            window = (turn >= LOOP_TURN_RAD) & (turn <= TWO_PI + (TWO_PI - LOOP_TURN_RAD))
            k = int(np.argmin(np.where(window, d, np.inf)))
            self._loop_end = lo + k + 1
        else:
            self._scan_from = self._n - 1

    def result(self) -> ContourResult:
        """The contour traced so far (closed, or open up to the last row)."""
        allr = self.rows
        closed = self._loop_end is not None
        loop: tuple[int, int] | None = None
        if self._follow is not None:
            first = self._loop_start if self._loop_start is not None else self._follow
            end = self._loop_end if closed else self._n
            assert end is not None
            loop = (first, end)
        r = contour_result(
            allr,
            level_nm=self.config.level_nm,
            loop=loop,
            closed=closed,
            follow_row=self._follow if self._follow is not None else self._n,
            polyline_step_nm=self.polyline_step_nm,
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
        self._z.append(rows[:, 5].copy())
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
# truth (evaluation only): the contour of the continuous surface
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class TrueContour:
    """A contour of the continuous surface (nm), from ``skimage.measure.find_contours``."""

    x_nm: np.ndarray
    y_nm: np.ndarray
    closed: bool
    grid_step_nm: float


def true_contour(
    surface: Surface,
    level_nm: float,
    x_nm: np.ndarray,
    y_nm: np.ndarray,
    *,
    step_nm: float,
    margin_nm: float,
) -> TrueContour | None:
    """The surface's contour at ``level_nm`` nearest to a traced polyline (None: none there).

    The surface is sampled every ``step_nm`` over the polyline's bounding box grown by
    ``margin_nm`` (clipped to the surface); ``find_contours`` runs on those samples and
    grid indices become nm with :func:`spm_scan.surface.pixel_to_xy`; the contour with the
    smallest mean distance to the polyline is returned.
    """
    from scipy.spatial import cKDTree
    from skimage.measure import find_contours

    check_positive("step_nm", step_nm)
    bx0, bx1, by0, by1 = surface.bounds_nm
    x0 = max(bx0, float(np.min(x_nm)) - margin_nm)
    x1 = min(bx1, float(np.max(x_nm)) + margin_nm)
    y0 = max(by0, float(np.min(y_nm)) - margin_nm)
    y1 = min(by1, float(np.max(y_nm)) + margin_nm)
    gx, gy = surface.grid(step_nm, (x0, x1, y0, y1))
    z = surface.height_nm(gx, gy)
    if not np.isfinite(z).all() or z.shape[0] < 2 or z.shape[1] < 2:
        return None
    found = find_contours(z, level_nm)
    if not found:
        return None
    # grid (row, col) -> nm: grid point (0, 0) is at (x0, y0), i.e. pixel centres of a
    # raster of pixel size step_nm whose origin is half a step before it
    origin = (x0 - 0.5 * step_nm, y0 - 0.5 * step_nm)
    tree = cKDTree(np.column_stack([x_nm, y_nm]))
    best, best_d = None, math.inf
    for c in found:
        cx, cy = pixel_to_xy(c[:, 0], c[:, 1], step_nm, origin)
        d = float(tree.query(np.column_stack([cx, cy]))[0].mean())
        if d < best_d:
            best, best_d = (np.asarray(cx), np.asarray(cy), c), d
    assert best is not None
    cx, cy, c = best
    closed = bool(np.allclose(c[0], c[-1]))
    if closed:
        cx, cy = cx[:-1], cy[:-1]
    return TrueContour(x_nm=cx, y_nm=cy, closed=closed, grid_step_nm=step_nm)


def _densify(x: np.ndarray, y: np.ndarray, step: float, closed: bool) -> np.ndarray:
    p = np.column_stack([x, y])
    if closed:
        p = np.vstack([p, p[:1]])
    out = [p[:1]]
    for a, b in itertools.pairwise(p):
        m = max(1, math.ceil(float(np.hypot(*(b - a))) / step))
        t = (np.arange(1, m + 1) / m)[:, None]
        out.append(a + t * (b - a))
    return np.vstack(out)


def contour_errors(
    trace: ContourResult, truth: TrueContour, *, resolution_nm: float
) -> dict[str, float]:
    """Errors of a traced contour against the surface's contour (nm, nm^2, relative).

    Distances are between the polylines densified to ``resolution_nm``: ``mean_distance_nm``
    (trace to truth), ``hausdorff_nm`` (symmetric for closed loops; trace to truth for open
    ones, whose truth extends beyond the traced part).  Closed: ``length_error`` and
    ``area_error`` relative to the true contour's length and shoelace area.
    """
    from scipy.spatial import cKDTree

    a = _densify(trace.x_nm, trace.y_nm, resolution_nm, trace.closed)
    b = _densify(truth.x_nm, truth.y_nm, resolution_nm, truth.closed)
    d_ab = cKDTree(b).query(a)[0]
    out = {
        "mean_distance_nm": float(d_ab.mean()),
        "max_distance_nm": float(d_ab.max()),
        "true_closed": float(truth.closed),
        "true_grid_step_nm": truth.grid_step_nm,
    }
    if trace.closed and truth.closed:
        d_ba = cKDTree(a).query(b)[0]
        true_len = polyline_length_nm(truth.x_nm, truth.y_nm, closed=True)
        true_area = polygon_area_nm2(truth.x_nm, truth.y_nm)
        out.update(
            hausdorff_nm=float(max(d_ab.max(), d_ba.max())),
            true_length_nm=true_len,
            true_area_nm2=true_area,
            length_error=trace.length_nm / true_len - 1.0,
            area_error=trace.area_nm2 / true_area - 1.0,
        )
    else:
        out["hausdorff_nm"] = float(d_ab.max())
    return out


# --------------------------------------------------------------------------------------
# the job
# --------------------------------------------------------------------------------------
class AssumptionViolated(SpmScanError, RuntimeError):
    """The field does not satisfy the law's assumptions where the tip went (flat: no level)."""


@dataclass(frozen=True, kw_only=True)
class ContourJob:
    """One ``spm-scan contour`` run.

    Attributes
    ----------
    sample : SampleSpec
        The image the simulated stage carries.
    start_nm : (float, float)
        Seed position, nm.
    level_nm : float or None
        Contour height c, nm; None with ``fraction``.
    fraction : float or None
        Climb to the feature first, then trace at ``base + fraction (peak - base)``, base and
        peak from the heights measured on the climb; in (0, 1).
    heading_rad, side : float, int
        Initial heading; +1: higher ground on the left (counter-clockwise around a peak).
    speed_nm_s, dt_s, estimator_tau_s : float
        As for :class:`spm_scan.jobs.ScanJob` (speed default: 25 pixels/s).
    eta_per_nm : float or None
        Contour curvature bound for the bandwidth (default: 1 / (5 pixels)).
    bandwidth_rad_s : float or None
        Override the designed bandwidth wn.
    slope : float or None
        Gradient magnitude on the contour for the gains (default: measured by the probe loop).
    close_radius_nm : float or None
        Loop closure radius (default: one pixel).
    max_path_nm : float or None
        Path budget (default: twice the sample's perimeter plus the climb's budget).
    noise_nm, seed, stage, out, overwrite
        As for :class:`spm_scan.jobs.ScanJob`.
    figures : str or None
        Folder for the figures (traced contour over the sample, level error).
    """

    sample: Any
    start_nm: tuple[float, float]
    level_nm: float | None = None
    fraction: float | None = None
    heading_rad: float = 0.0
    side: int = 1
    speed_nm_s: float | None = None
    dt_s: float = 1e-3
    estimator_tau_s: float = 0.0
    eta_per_nm: float | None = None
    bandwidth_rad_s: float | None = None
    slope: float | None = None
    close_radius_nm: float | None = None
    max_path_nm: float | None = None
    noise_nm: float = 0.0
    seed: int = 0
    stage: StageConfig = field(default_factory=StageConfig)
    out: str = "contour.h5"
    overwrite: bool = False
    figures: str | None = None

    def __post_init__(self) -> None:
        if (self.level_nm is None) == (self.fraction is None):
            raise ConfigError("level: give exactly one of --level-nm C or --fraction F")
        if self.level_nm is not None:
            check_finite("level_nm", self.level_nm)
        if self.fraction is not None and not (0.0 < self.fraction < 1.0):
            raise ConfigError(f"--fraction: expected a number in (0, 1), got {self.fraction!r}")
        if self.side not in (1, -1):
            raise ConfigError(f"--side: expected +1 or -1, got {self.side!r}")
        for name in ("speed_nm_s", "eta_per_nm", "bandwidth_rad_s", "slope", "close_radius_nm"):
            v = getattr(self, name)
            if v is not None:
                check_positive(name, v)
        if self.max_path_nm is not None:
            check_positive("max_path_nm", self.max_path_nm)
        check_positive("dt_s", self.dt_s)
        check_positive("noise_nm", self.noise_nm, allow_zero=True)


@dataclass(frozen=True, kw_only=True)
class ContourReport:
    """What a contour job gives back: the scan's end, the contour, its errors, the feature."""

    scan: ScanResult
    contour: ContourResult
    errors: dict[str, float]
    feature: dict[str, float]
    files: list[str]
    stop: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "stop": self.stop,
            "scan": self.scan.to_dict(),
            "contour": self.contour.summary(),
            "errors_vs_surface": self.errors,
            "feature": self.feature,
            "files": self.files,
        }


def stop_reason(planner: ContourPlanner, runner_reason: str) -> str:
    """Why the trace ended, in the contour's own words (the runner only sees a finished path)."""
    if planner.finished and not planner.gave_up:
        return "loop closed"
    if planner.gave_up:
        return f"level not reached within {planner.approach_max_nm:.6g} nm of approach"
    return f"open: {runner_reason}"


def run_contour_job(job: ContourJob) -> ContourReport:
    """The ``spm-scan contour`` job: load, design, (climb,) trace, record, evaluate.

    Raises
    ------
    ConfigError
        Level outside the sample's height range, start off the sample, flat region.
    AssumptionViolated
        The tip never reached the level (written to the record first).
    """
    from spm_scan.jobs import (
        ScanJob,
        _jsonable,
        check_start,
        default_speed_nm_s,
        load_sample,
        record_run,
        resolve_gains,
        with_height_noise,
    )

    topo, surface = load_sample(job.sample)
    check_start(surface, job.start_nm)
    zmin, zmax = float(np.nanmin(topo.height_nm)), float(np.nanmax(topo.height_nm))
    if job.level_nm is not None and not zmin < job.level_nm < zmax:
        raise ConfigError(
            f"--level-nm: {job.level_nm:g} nm is outside the sample's height range "
            f"{zmin:g}..{zmax:g} nm: there is no such contour"
        )
    px = float(topo.pixel_size_nm)
    speed = default_speed_nm_s(job.speed_nm_s, topo)
    z0 = float(surface.height_nm(*job.start_nm))
    law = "ascend" if job.level_nm is None or z0 < job.level_nm else "descend"
    scan_job = ScanJob(
        sample=job.sample, start_nm=job.start_nm, law=law, speed_nm_s=speed, dt_s=job.dt_s
    )
    try:
        gains, gains_info = resolve_gains(scan_job, topo, surface)
    except ConfigError as exc:
        raise ConfigError(
            f"--start: Assumption violated around ({job.start_nm[0]:g}, {job.start_nm[1]:g}) nm: "
            f"{str(exc).removeprefix('gains: ')}"
        ) from None
    eta = job.eta_per_nm if job.eta_per_nm is not None else 1.0 / (5.0 * px)
    wn = (
        job.bandwidth_rad_s
        if job.bandwidth_rad_s is not None
        else isoline_bandwidth_rad_s(speed, eta, job.dt_s, job.estimator_tau_s)
    )
    template = ContourConfig(
        level_nm=job.level_nm if job.level_nm is not None else 0.5 * (zmin + zmax),
        side=job.side,
        bandwidth_rad_s=wn,
        slope=job.slope or 0.0,
        approach_k1_rad_s=gains.k1_rad_s,
        approach_k2_s_nm=gains.k2_s_nm,
        speed_nm_s=speed,
        dt_s=job.dt_s,
        estimator_tau_s=job.estimator_tau_s,
    )
    close_r = job.close_radius_nm if job.close_radius_nm is not None else px
    poly_step = 0.25 * px

    def make(
        level: float, start: tuple[float, float], heading: float, offset: int
    ) -> ContourPlanner:
        return ContourPlanner(
            replace(template, level_nm=level),
            start_nm=start,
            heading_rad=heading,
            close_radius_nm=close_r,
            polyline_step_nm=poly_step,
            row_offset=offset,
        )

    planner: ContourPlanner | FeaturePlanner
    if job.fraction is None:
        assert job.level_nm is not None
        planner = make(job.level_nm, job.start_nm, job.heading_rad, 0)
        climb_budget = 0.0
    else:
        climb = ReactivePlanner(
            ClimbConfig(
                start_nm=job.start_nm,
                heading_rad=job.heading_rad,
                controller=ControllerConfig(
                    law="ascend",
                    gains=gains,
                    speed_nm_s=speed,
                    dt_s=job.dt_s,
                    estimator_tau_s=job.estimator_tau_s,
                ),
                lock=LockConfig(),
            )
        )
        planner = FeaturePlanner(climb, make, job.fraction)
        climb_budget = 400.0 * TWO_PI * speed / gains.k1_rad_s + 2.0 * max(topo.size_nm)
    max_path = job.max_path_nm
    if max_path is None:
        max_path = 4.0 * sum(topo.size_nm) + climb_budget
    rules = StopRules(max_path_nm=max_path, stop_on_lock=False)
    stage_cfg = with_height_noise(job.stage, job.noise_nm)

    def trace() -> ContourPlanner | None:
        return planner if isinstance(planner, ContourPlanner) else planner.trace

    def feature() -> dict[str, float]:
        tp = trace()
        if tp is None:
            return {}
        r = tp.result()
        d = {
            "level_nm": r.level_nm,
            "perimeter_nm": r.length_nm,
            "area_nm2": r.area_nm2,
            "equivalent_diameter_nm": r.equivalent_diameter_nm,
        }
        if isinstance(planner, FeaturePlanner):
            d.update(
                fraction=planner.fraction,
                base_nm=planner.base_nm,
                peak_nm=planner.peak_nm,
                climb_rows=planner.climb_rows,
            )
        return d

    def finish(reason: str) -> dict[str, Any]:
        tp = trace()
        if tp is None:
            return {"reached": 0, "closed": 0, "stop": f"the climb did not lock ({reason})"}
        return {
            **tp.result().to_record(),
            "stop": stop_reason(tp, reason),
            **{f"feature_{k}": v for k, v in feature().items()},
        }

    config = {
        "job": _jsonable(asdict(job)),
        "rules": asdict(rules),
        "approach_gains": gains_info,
        "contour": template.to_dict(),
    }
    result, memory = record_run(
        planner,
        stage_cfg,
        rules,
        out=job.out,
        overwrite=job.overwrite,
        surface=surface,
        topo=topo,
        dt_s=job.dt_s,
        seed=job.seed,
        start_nm=job.start_nm,
        step_nm=speed * job.dt_s,
        config=config,
        controller={
            "law": "isoline (ours)" if job.fraction is None else "ascend (11), then isoline (ours)",
            "planner": json.dumps(planner.describe(), default=str),
        },
        final_group=("contour", finish),
        keep_rows=bool(job.figures),
    )
    tp = trace()
    if tp is None:
        raise AssumptionViolated(
            f"the climb from ({job.start_nm[0]:g}, {job.start_nm[1]:g}) nm did not lock on a feature "
            f"({result.reason}); record kept in {job.out}"
        )
    contour = tp.result()
    if not contour.reached:
        raise AssumptionViolated(
            f"Assumption violated: the tip never reached the level {contour.level_nm:g} nm "
            f"({stop_reason(tp, result.reason)}): flat region (|grad S| = 0) or no such contour near the start; "
            f"record kept in {job.out}"
        )
    errors: dict[str, float] = {}
    truth = None
    if contour.x_nm.size >= 2:
        truth = true_contour(
            surface,
            contour.level_nm,
            contour.x_nm,
            contour.y_nm,
            step_nm=0.1 * px,
            margin_nm=5.0 * px,
        )
        if truth is not None:
            errors = contour_errors(contour, truth, resolution_nm=0.05 * px)
    violations = check_isoline_gains(*contour.gains, sigma=contour.slope, eta=eta, speed_nm_s=speed)
    for v in violations:
        log.warning("isoline gains: %s", v)
    files = [job.out]
    if job.figures and memory is not None:
        files += contour_figures(
            Path(job.figures),
            surface,
            memory.rows,
            contour,
            truth,
            px=px,
            title=str(job.sample.path),
        )
    return ContourReport(
        scan=result,
        contour=contour,
        errors=errors,
        feature=feature(),
        files=files,
        stop=stop_reason(tp, result.reason),
    )


def contour_figures(
    folder: Path,
    surface: Surface,
    rows: np.ndarray,
    contour: ContourResult,
    truth: TrueContour | None,
    *,
    px: float,
    title: str,
) -> list[str]:
    """Two PNGs: the traced contour over the surface (with the truth), and the level error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    x, y = rows[:, 3], rows[:, 4]
    span = max(float(np.ptp(x)), float(np.ptp(y)))
    mx = max(10.0 * px, 0.5 * (0.4 * span - float(np.ptp(x))))  # never thinner than 40 %
    my = max(10.0 * px, 0.5 * (0.4 * span - float(np.ptp(y))))
    bx0, bx1, by0, by1 = surface.bounds_nm
    reg = (
        max(bx0, x.min() - mx),
        min(bx1, x.max() + mx),
        max(by0, y.min() - my),
        min(by1, y.max() + my),
    )
    gx, gy = surface.grid(0.25 * px, reg)
    z = surface.height_nm(gx, gy)
    fig, ax = plt.subplots(figsize=(7, 6))
    im = ax.imshow(z, origin="lower", extent=reg, cmap="afmhot", interpolation="nearest")
    fig.colorbar(im, ax=ax, label="height / nm")
    f = contour.follow_row
    ax.plot(x[: f + 1], y[: f + 1], color="c", lw=0.6, label="climb / approach / probe")
    ax.plot(x[f:], y[f:], color="b", lw=0.6, label="following")
    if truth is not None:
        xs, ys = truth.x_nm, truth.y_nm
        if truth.closed:
            xs, ys = np.append(xs, xs[0]), np.append(ys, ys[0])
        ax.plot(xs, ys, "--", color="lime", lw=1.0, label="surface contour (find_contours)")
    if contour.x_nm.size:
        xs, ys = contour.x_nm, contour.y_nm
        if contour.closed:
            xs, ys = np.append(xs, xs[0]), np.append(ys, ys[0])
        ax.plot(xs, ys, color="m", lw=1.2, label="reported contour")
    ax.plot(x[0], y[0], "wo", ms=4)
    state = "closed" if contour.closed else "open"
    ax.set_title(
        f"{title}: level {contour.level_nm:.4g} nm, {state}, L = {contour.length_nm:.4g} nm"
        + (f", A = {contour.area_nm2:.4g} nm$^2$" if contour.closed else ""),
        fontsize=9,
    )
    ax.set_xlabel("x / nm")
    ax.set_ylabel("y / nm")
    ax.legend(fontsize=7, loc="best")
    p1 = folder / "contour.png"
    fig.savefig(p1, dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 3))
    a, b = contour.loop_rows
    s = (np.arange(rows.shape[0]) - f) * float(np.hypot(*np.diff(rows[:2, 1:3], axis=0)[0]))
    ax.plot(s[f:], rows[f:, 5] - contour.level_nm, lw=0.5)
    ax.axvspan(s[a] if a < len(s) else 0, s[b - 1] if b else 0, color="0.9", label="loop")
    ax.set_xlabel("path since following began / nm")
    ax.set_ylabel("z - c / nm")
    ax.set_title(f"level error: rms {contour.level_error_rms_nm:.3g} nm over the loop", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    p2 = folder / "level_error.png"
    fig.savefig(p2, dpi=120)
    plt.close(fig)
    return [str(p1), str(p2)]
