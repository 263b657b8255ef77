"""Drift tracking: lock onto a feature of a drifting sample, stay locked, measure the drift.

Paper Section IV-B tracks a moving source with law (28), ``omega = K1 Theta1 (1 - K2 Theta2
dS/dt)``, with Theorem 1's K1, K2 and Proposition 1's factors (39, 40) for a source slower
than ``Vmax < V``.  On a microscope the feature moves because the sample drifts (thermal
drift, creep of the mount), so the tracker is a drift meter:

1. :class:`TrackingPlanner` climbs with law (28) (driving the compiled tick loop through a
   :class:`~spm_scan.engine.planners.ReactivePlanner`, so it runs over any stage, CAN included) and
   never stops at the lock: it keeps orbiting the feature as it moves.
2. Every whole loop (a heading gain of 2 pi) gives one **orbit centre**: the mean of the
   loop's measured positions.  On a circle of constant speed carried by a drift ``v`` that
   mean is the feature position at the loop's mid time, unbiased by the drift (a circle fit
   to the trochoid would not be).  Its radius is the mean distance to it in the sample's
   frame (the positions minus the drift estimated so far).
3. **Acquisition and loss.**  A loop is *good* when its radius is within
   ``radius_tolerance`` of Corollary 1's ``r0 = V / (K1 Theta1)`` and its centre moved from the
   previous one by at most ``centre_tolerance r0 + Vmax T_loop``.  ``acquire_loops`` good loops
   in a row acquire the feature; after that, ``lost_loops`` bad loops in a row, or no loop
   completed within ``lost_loops`` loop periods (the tip ran off straight), is a **loss of
   lock**, reported with its time; the tracker may acquire again.
4. **Drift estimate.**  An ordinary least-squares line through the centres (uniform weights)
   of the last ``window_loops`` good loops gives the current drift velocity and its standard
   error from the residual scatter (:func:`fit_drift`); the same fit over every good loop
   since acquisition gives the constant-drift estimate, whose error falls as ``T^-1.5``.  The
   window's line at the latest loop is the reported feature position (``lock``; it smooths
   the per-loop scatter of the centres).  A line through the unwrapped direction of the
   windowed velocities estimates a turn rate.

The controller sees only what the stage measures; the true drift is used by evaluation only
(:func:`instruments.sim.drift_displacement_nm`).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from instruments.stage import Stage
from spm_scan.base.errors import ConfigError, check_finite, check_positive
from spm_scan.base.rows import COL_T_S, COL_X_NM, COL_Y_NM
from spm_scan.control.design import tracking_thetas
from spm_scan.control.laws import ControllerConfig, Gains
from spm_scan.control.probe import ProbeConfig
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.lock import LockResult
from spm_scan.engine.planners import ReactivePlanner

__all__ = [
    "DriftEstimate",
    "TrackConfig",
    "TrackingPlanner",
    "fit_drift",
    "fit_turn_rate",
]

log = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------------------
# the estimator: pure functions
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class DriftEstimate:
    """A drift line fitted to orbit centres: position ``(x_nm, y_nm)`` at the mean time ``t_s``,
    velocity (nm/s) with standard errors."""

    x_nm: float
    y_nm: float
    vx_nm_s: float
    vy_nm_s: float
    vx_se_nm_s: float
    vy_se_nm_s: float
    t_s: float
    n: int
    stt_s2: float = math.nan

    def position_nm(self, t_s: float) -> tuple[float, float, float]:
        """The line's position at ``t_s`` and its standard error (2-D), nm."""
        d = t_s - self.t_s
        se2 = (self.vx_se_nm_s**2 + self.vy_se_nm_s**2) * (self.stt_s2 / self.n + d * d)
        return self.x_nm + self.vx_nm_s * d, self.y_nm + self.vy_nm_s * d, math.sqrt(se2)


def fit_drift(
    t_s: np.ndarray, x_nm: np.ndarray, y_nm: np.ndarray, weights: np.ndarray | None = None
) -> DriftEstimate:
    """Weighted least-squares line ``p(t) = p0 + v t`` through centres; velocity and its error.

    Parameters
    ----------
    t_s, x_nm, y_nm : ndarray, shape (n,)
        Centre times (s) and positions (nm).
    weights : ndarray, shape (n,), optional
        Relative weights (default uniform).

    Returns
    -------
    DriftEstimate
        ``v`` (nm/s), its standard errors from the residual scatter (``n - 2`` degrees of
        freedom; NaN for fewer than 3 centres), at the weighted mean time.
    """
    t = np.asarray(t_s, float)
    x = np.asarray(x_nm, float)
    y = np.asarray(y_nm, float)
    n = t.size
    if n < 2:
        return DriftEstimate(
            x_nm=float(x.mean()) if n else math.nan,
            y_nm=float(y.mean()) if n else math.nan,
            vx_nm_s=math.nan,
            vy_nm_s=math.nan,
            vx_se_nm_s=math.nan,
            vy_se_nm_s=math.nan,
            t_s=float(t.mean()) if n else math.nan,
            n=n,
        )
    w = np.ones(n) if weights is None else np.asarray(weights, float) / np.mean(weights)
    tm = float(np.sum(w * t) / np.sum(w))
    dt = t - tm
    stt = float(np.sum(w * dt * dt))
    out = []
    for p in (x, y):
        pm = float(np.sum(w * p) / np.sum(w))
        v = float(np.sum(w * dt * (p - pm)) / stt) if stt > 0 else math.nan
        if n > 2 and stt > 0:
            res = p - pm - v * dt
            se = math.sqrt(float(np.sum(w * res * res)) / (n - 2) / stt)
        else:
            se = math.nan
        out.append((v, se, pm))
    return DriftEstimate(
        x_nm=out[0][2],
        y_nm=out[1][2],
        vx_nm_s=out[0][0],
        vy_nm_s=out[1][0],
        vx_se_nm_s=out[0][1],
        vy_se_nm_s=out[1][1],
        t_s=tm,
        n=n,
        stt_s2=stt,
    )


def fit_turn_rate(
    t_s: np.ndarray,
    vx_nm_s: np.ndarray,
    vy_nm_s: np.ndarray,
    vx_se_nm_s: np.ndarray | None = None,
    vy_se_nm_s: np.ndarray | None = None,
) -> tuple[float, float]:
    """Turn rate of the drift velocity (rad/s) and its standard error: a line through the
    unwrapped direction of the velocity estimates.

    With standard errors given, only estimates whose speed exceeds three of them count (a
    direction lost in the noise has no meaning); NaN with fewer than 3 such estimates.
    """
    t = np.asarray(t_s, float)
    vx = np.asarray(vx_nm_s, float)
    vy = np.asarray(vy_nm_s, float)
    ok = np.isfinite(t) & np.isfinite(vx) & np.isfinite(vy)
    if vx_se_nm_s is not None and vy_se_nm_s is not None:
        se = np.hypot(vx_se_nm_s, vy_se_nm_s)
        ok &= np.isfinite(se) & (np.hypot(vx, vy) > 3.0 * se)
    if ok.sum() < 3:
        return math.nan, math.nan
    ang = np.unwrap(np.arctan2(vy[ok], vx[ok]))
    est = fit_drift(t[ok], ang, np.zeros_like(ang))
    return est.vx_nm_s, est.vx_se_nm_s


# --------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class TrackConfig:
    """A tracking run: where it starts, the law's gains, Proposition 1's Vmax, the estimator.

    Attributes
    ----------
    start_nm : (float, float)
        Initial tip position, nm.
    heading_rad : float
        Initial heading, rad.
    gains : Gains
        Theorem 1's K1 (rad/s), K2 (s/nm); Theta1, Theta2 are set here from ``vmax_nm_s``.
    speed_nm_s, dt_s, estimator_tau_s : float
        Tip speed V (nm/s), control period (s), dS/dt low-pass time constant (s).
    vmax_nm_s : float
        Proposition 1's bound on the source (drift) speed, ``0 <= Vmax < V``, nm/s.
    theta : float
        Margin ``Theta > 1`` in (39, 40).
    acquire_loops, lost_loops : int
        Good loops in a row that acquire the feature; bad loops in a row that lose it.
    radius_tolerance, centre_tolerance : float
        Fractions of ``r0`` for a good loop (module docstring).
    window_loops : int
        Loops in the sliding window of the drift fit.
    probe : ProbeConfig or None
        Measure the noise and the slope at the seed first (the climb's probe); its rows are
        recorded but not judged as loops.
    design : bool
        Design K2 and the estimator from the probe (the climb's design, docs/climb.md; K1 from
        ``gains`` sets the orbit before Theta1); else ``gains`` as given.
    dac_lsb_nm, dac_zero_nm : float
        The stage's DAC step and zero (0: set-points sent unquantised).
    """

    start_nm: tuple[float, float]
    heading_rad: float = 0.0
    gains: Gains
    speed_nm_s: float
    dt_s: float = 1e-3
    estimator_tau_s: float = 0.0
    vmax_nm_s: float
    theta: float = 1.05
    acquire_loops: int = 3
    lost_loops: int = 3
    radius_tolerance: float = 0.5
    centre_tolerance: float = 0.5
    window_loops: int = 16
    probe: ProbeConfig | None = None
    design: bool = False
    dac_lsb_nm: float = 0.0
    dac_zero_nm: float = 0.0

    def __post_init__(self) -> None:
        if len(self.start_nm) != 2:
            raise ConfigError(f"start_nm: expected (x, y), got {self.start_nm!r}")
        check_finite("start x_nm", self.start_nm[0])
        check_finite("start y_nm", self.start_nm[1])
        check_finite("heading_rad", self.heading_rad)
        v = check_positive("speed_nm_s", self.speed_nm_s)
        vmax = check_positive("vmax_nm_s", self.vmax_nm_s, allow_zero=True)
        if not vmax < v:
            raise ConfigError(
                f"vmax_nm_s: Proposition 1 needs Vmax below the tip speed V = {v:.4g} nm/s, "
                f"got {vmax:.4g} nm/s"
            )
        if not self.theta > 1:
            raise ConfigError(f"theta: expected Theta > 1, got {self.theta!r}")
        for name, lo in (("acquire_loops", 2), ("lost_loops", 1), ("window_loops", 3)):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, int) or val < lo:
                raise ConfigError(f"{name}: expected an integer >= {lo}, got {val!r}")
        check_positive("radius_tolerance", self.radius_tolerance)
        check_positive("centre_tolerance", self.centre_tolerance)
        self.controller  # validates K1 Theta1 dt  # noqa: B018

    @property
    def thetas(self) -> tuple[float, float]:
        """Proposition 1's ``(Theta1, Theta2)`` (39, 40) for ``Vmax / V``."""
        return tracking_thetas(self.vmax_nm_s / self.speed_nm_s, self.theta)

    @property
    def controller(self) -> ControllerConfig:
        """Law (28) with Theorem 1's gains and Proposition 1's factors."""
        th1, th2 = self.thetas
        return ControllerConfig(
            law="track",
            gains=replace(self.gains, theta1=th1, theta2=th2),
            speed_nm_s=self.speed_nm_s,
            dt_s=self.dt_s,
            estimator_tau_s=self.estimator_tau_s,
        )


# --------------------------------------------------------------------------------------
# the planner
# --------------------------------------------------------------------------------------
#: per-loop columns of the track record
LOOP_COLUMNS = ("t_s", "x_nm", "y_nm", "radius_nm", "good", "locked")
#: per-loop columns of the sliding-window drift estimate: its velocity (at the window's mean
#: time est_t_s) and the fitted position at the latest loop (pos_t_s), with standard errors
ESTIMATE_COLUMNS = (
    "est_t_s",
    "vx_nm_s",
    "vy_nm_s",
    "vx_se_nm_s",
    "vy_se_nm_s",
    "pos_t_s",
    "pos_x_nm",
    "pos_y_nm",
    "pos_se_nm",
)


class TrackingPlanner:
    """Law (28) climb that never stops at the lock: per-loop orbit centres and the drift.

    Follows the :class:`~spm_scan.engine.planners.Planner` protocol; ``locked`` stays False (a track
    runs to its time budget), ``lock`` is the latest orbit centre once acquired.
    """

    #: a composed planner never refuses a lock (the Planner protocol)
    refusal: str | None = None

    def __init__(self, config: TrackConfig) -> None:
        self.config = config
        cc = config.controller
        # the climb engine: no refinement, the static lock detector's tolerances are not used
        self.inner = ReactivePlanner(
            ClimbConfig(
                start_nm=config.start_nm,
                heading_rad=config.heading_rad,
                controller=cc,
                probe=config.probe,
                design=config.design,
                tau_follows_orbit=config.design,
                lock=None,
                # law (28) with Theorem 1's K2 throughout: the climb's approach K2 (lowered
                # with the slope so the orbit keeps circling up the basin) would stay lowered
                # on a moving feature's flank and let the orbit lag it (measured: 0.29 of a
                # 0.5 nm/s drift, 3 sigma off, instead of 0.505 +- 0.003)
                approach_kappa=0.0,
                dac_lsb_nm=config.dac_lsb_nm,
                dac_zero_nm=config.dac_zero_nm,
            )
        )
        self.r0_nm = cc.orbit_radius_nm
        self.loop_period_s = cc.loop_period_s
        self.loops: list[tuple[float, float, float, float, bool, bool]] = []
        self.estimates: list[tuple[float, ...]] = []
        self.track_events: list[tuple[float, str]] = []  # (t_s, "acquired" | "lost")
        self.jumps_nm: list[float] = []  # per re-acquisition: distance from the lost track
        self._acquired = False
        self._run = 0  # good (or, once acquired, bad) loops in a row
        self._good_idx: list[int] = []  # good loops since the last acquisition
        self._frozen_idx: list[int] = []  # the good loops of the lock that was lost
        self._buf: list[np.ndarray] = []  # rows of the loop in progress
        self._h0: float | None = None
        self._t_last_loop = 0.0
        self._t_acquired: float | None = None
        self._path_at_acquired = math.nan
        self._ticks = 0

    # Planner protocol --------------------------------------------------------------
    @property
    def block_ticks(self) -> int:
        return self.inner.block_ticks

    @property
    def locked(self) -> bool:
        return False

    @property
    def finished(self) -> bool:
        return False

    @property
    def acquired(self) -> bool:
        """Currently locked on the feature (acquired and not lost since)."""
        return self._acquired

    @property
    def lock(self) -> LockResult | None:
        """Where the feature is now: the window's drift line at the latest good loop (the raw
        centre of that loop in ``circle_*``), while acquired or after a loss; else None."""
        if self._t_acquired is None or not self._est_idx:
            return None
        t, cx, cy, r, _, _ = self.loops[self._est_idx[-1]]
        # the window's drift line at the latest loop: smooths the per-loop scatter
        e = self.current_estimate()
        x, y, se = e.position_nm(t) if e.n > 2 else (cx, cy, math.nan)
        return LockResult(
            x_nm=x,
            y_nm=y,
            uncertainty_nm=se if math.isfinite(se) else math.nan,
            estimator="track",
            orbit_radius_nm=r,
            t_lock_s=self._t_acquired,
            path_to_lock_nm=self._path_at_acquired,
            loops=len(self._est_idx),
            orbit_x_nm=cx,
            orbit_y_nm=cy,
        )

    def advance(self, stage: Stage, n: int) -> tuple[np.ndarray, bool, BaseException | None]:
        probing = self.inner.probing
        rows, on_sample, error = self.inner.advance(stage, n)
        if probing:  # the dwell and the test loop: recorded, not loops of the track
            self._ticks += rows.shape[0]
        else:
            self.observe(rows)
        return rows, on_sample, error

    def events(self) -> list[tuple[str, dict[str, Any]]]:
        """The climb's events: the probe and the design, when there was one."""
        return self.inner.events()

    def final_events(self) -> list[tuple[str, dict[str, Any]]]:
        return []

    def describe(self) -> dict[str, Any]:
        c = self.config
        th1, th2 = c.thetas
        return {
            "planner": "track",
            "law": "track (28)",
            "start_nm": list(c.start_nm),
            "heading_rad": c.heading_rad,
            "controller": c.controller.to_dict(),
            "vmax_nm_s": c.vmax_nm_s,
            "theta1": th1,
            "theta2": th2,
            "orbit_radius_nm": self.r0_nm,
            "loop_period_s": self.loop_period_s,
            "acquire_loops": c.acquire_loops,
            "lost_loops": c.lost_loops,
            "radius_tolerance": c.radius_tolerance,
            "centre_tolerance": c.centre_tolerance,
            "window_loops": c.window_loops,
            "centre": "mean of each whole loop's measured positions",
            "estimator": "least-squares line through the centres (uniform weights)",
        }

    # the loop book-keeping ---------------------------------------------------------
    def observe(self, rows: np.ndarray) -> None:
        """Cut a block of rows (``engine.ROW``) into whole loops and judge each one."""
        if rows.shape[0] == 0:
            return
        self._ticks += rows.shape[0]
        start = 0
        if self._h0 is None:
            self._h0 = float(rows[0, 6])
            self._t_last_loop = float(rows[0, 0])
        while True:
            h = rows[start:, 6]
            hit = np.flatnonzero(h >= self._h0 + TWO_PI)
            if hit.size == 0:
                self._buf.append(rows[start:])
                break
            end = start + int(hit[0])
            self._buf.append(rows[start : end + 1])
            self._close_loop(np.concatenate(self._buf))
            self._buf = [rows[end : end + 1]]  # the closing sample starts the next loop
            self._h0 = float(rows[end, 6])
            start = end + 1
            if start >= rows.shape[0]:
                break
        self._buf = [np.concatenate(self._buf)] if len(self._buf) > 1 else self._buf
        # a loop that never closes: the tip runs straight away from the feature
        t_now = float(rows[-1, 0])
        if (
            self._acquired
            and t_now - self._t_last_loop > self.config.lost_loops * self.loop_period_s
        ):
            self._lose(t_now, f"no loop closed within {self.config.lost_loops} loop periods")

    def _close_loop(self, seg: np.ndarray) -> None:
        c = self.config
        t = float(seg[:, COL_T_S].mean())
        x = float(seg[:, COL_X_NM].mean())
        y = float(seg[:, COL_Y_NM].mean())
        # radius in the sample's frame: take out the drift estimated so far (a drifting orbit
        # is a trochoid in the stage's frame; its centroid is unbiased, its spread is not)
        vx, vy = self._last_velocity()
        dt = seg[:, COL_T_S] - t
        r = float(np.hypot(seg[:, COL_X_NM] - x - vx * dt, seg[:, COL_Y_NM] - y - vy * dt).mean())
        self._t_last_loop = float(seg[-1, 0])
        good = abs(r - self.r0_nm) <= c.radius_tolerance * self.r0_nm
        if good and self.loops:
            tp, xp, yp = self.loops[-1][:3]
            step = math.hypot(x - xp, y - yp)
            good = step <= c.centre_tolerance * self.r0_nm + c.vmax_nm_s * (t - tp)
        self.loops.append((t, x, y, r, good, self._acquired))
        idx = len(self.loops) - 1
        if not self._acquired:
            self._run = self._run + 1 if good else 0
            if good:
                self._good_idx.append(idx)
            else:
                self._good_idx = []
            if self._run >= c.acquire_loops:
                self._acquired = True
                self._run = 0
                self._good_idx = self._good_idx[-c.acquire_loops :]
                if self._t_acquired is None:
                    self._t_acquired = t
                    self._path_at_acquired = self._ticks * c.speed_nm_s * c.dt_s
                elif self._frozen_idx:
                    self._note_reacquisition(t, x, y)
                self.track_events.append((t, "acquired"))
                log.info("track: acquired at t = %.4g s, (%.6g, %.6g) nm", t, x, y)
                self.loops[-1] = (t, x, y, r, good, True)
        else:
            if good:
                self._run = 0
                self._good_idx.append(idx)
            else:
                self._run += 1
                if self._run >= c.lost_loops:
                    self._lose(t, f"{c.lost_loops} loops in a row off the orbit")
                    return
        if self._acquired and good:
            self.estimates.append(self._window_estimate())

    def _note_reacquisition(self, t_s: float, x_nm: float, y_nm: float) -> None:
        """After a loss: how far the new lock is from where the lost track said the feature
        would be.  The tracker cannot tell features apart; a jump of many orbit radii means
        it has most likely locked onto another one."""
        f = np.asarray([self.loops[i][:3] for i in self._frozen_idx[-self.config.window_loops :]])
        e = fit_drift(f[:, 0], f[:, 1], f[:, 2])
        px, py = (e.position_nm(t_s)[:2]) if e.n > 2 else (float(f[-1, 1]), float(f[-1, 2]))
        jump = math.hypot(x_nm - px, y_nm - py)
        self.jumps_nm.append(jump)
        if jump > 2.0 * self.r0_nm:
            log.warning(
                "track: re-acquired %.4g nm (%.3g orbit radii) from the lost track's prediction: "
                "probably another feature",
                jump,
                jump / self.r0_nm,
            )

    def _last_velocity(self) -> tuple[float, float]:
        """The latest windowed drift velocity (nm/s), 0 before any estimate."""
        if self.estimates:
            vx, vy = self.estimates[-1][1], self.estimates[-1][2]
            if math.isfinite(vx) and math.isfinite(vy):
                return vx, vy
        return 0.0, 0.0

    def _lose(self, t_s: float, why: str) -> None:
        self._acquired = False
        self._run = 0
        self.track_events.append((t_s, "lost"))
        log.warning("track: lock lost at t = %.4g s: %s", t_s, why)
        self._frozen_idx = self._good_idx  # the estimates keep the loops before the loss
        self._good_idx = []

    @property
    def _est_idx(self) -> list[int]:
        """Good loops the estimates use: the current lock's, else the lost lock's."""
        return self._good_idx if self._acquired else self._frozen_idx

    def _good_centres(self, last: int | None = None) -> np.ndarray:
        idx = self._est_idx if last is None else self._est_idx[-last:]
        return np.asarray([self.loops[i][:3] for i in idx]).reshape(-1, 3)

    def _window_estimate(self) -> tuple[float, ...]:
        c = self._good_centres(self.config.window_loops)
        e = fit_drift(c[:, 0], c[:, 1], c[:, 2])
        t = float(c[-1, 0])
        x, y, se = e.position_nm(t) if c.shape[0] > 2 else (c[-1, 1], c[-1, 2], math.nan)
        return (e.t_s, e.vx_nm_s, e.vy_nm_s, e.vx_se_nm_s, e.vy_se_nm_s, t, x, y, se)

    # results -------------------------------------------------------------------------
    def current_estimate(self) -> DriftEstimate:
        """The sliding-window drift estimate at the latest good loop."""
        c = self._good_centres(self.config.window_loops)
        return fit_drift(c[:, 0], c[:, 1], c[:, 2])

    def overall_estimate(self) -> DriftEstimate:
        """Constant-drift fit over every good loop since the (last) acquisition."""
        c = self._good_centres()
        return fit_drift(c[:, 0], c[:, 1], c[:, 2])

    @property
    def lost(self) -> bool:
        """True if the lock was lost at least once after an acquisition."""
        return any(kind == "lost" for _, kind in self.track_events)

    def summary(self) -> dict[str, Any]:
        """Scalars of the track: acquisition, loss, drift estimates with standard errors."""
        cur = self.current_estimate()
        tot = self.overall_estimate()
        est = np.asarray(self.estimates).reshape(-1, len(ESTIMATE_COLUMNS))
        w, w_se = fit_turn_rate(est[:, 0], est[:, 1], est[:, 2], est[:, 3], est[:, 4])
        t_lost = [t for t, k in self.track_events if k == "lost"]
        return {
            "acquired": self._t_acquired is not None,
            "locked_at_end": self._acquired,
            "t_acquired_s": self._t_acquired if self._t_acquired is not None else math.nan,
            "lost": bool(t_lost),
            "t_lost_s": t_lost[0] if t_lost else math.nan,
            "losses": len(t_lost),
            "reacquisitions": len(self.jumps_nm),
            "reacquire_jump_nm": max(self.jumps_nm) if self.jumps_nm else math.nan,
            "loops": len(self.loops),
            "good_loops": len(self._est_idx),
            "orbit_radius_nm": self.r0_nm,
            "loop_period_s": self.loop_period_s,
            "drift_vx_nm_s": tot.vx_nm_s,
            "drift_vy_nm_s": tot.vy_nm_s,
            "drift_vx_se_nm_s": tot.vx_se_nm_s,
            "drift_vy_se_nm_s": tot.vy_se_nm_s,
            "window_vx_nm_s": cur.vx_nm_s,
            "window_vy_nm_s": cur.vy_nm_s,
            "window_vx_se_nm_s": cur.vx_se_nm_s,
            "window_vy_se_nm_s": cur.vy_se_nm_s,
            "window_t_s": cur.t_s,
            "drift_turn_rad_s": w,
            "drift_turn_se_rad_s": w_se,
        }

    def record(self) -> dict[str, Any]:
        """What ``/entry/track`` holds: per-loop columns, windowed estimates, the summary."""
        loops = np.asarray(self.loops, dtype=float).reshape(-1, len(LOOP_COLUMNS))
        est = np.asarray(self.estimates, dtype=float).reshape(-1, len(ESTIMATE_COLUMNS))
        out: dict[str, Any] = {k: loops[:, i] for i, k in enumerate(LOOP_COLUMNS)}
        out |= {k: est[:, i] for i, k in enumerate(ESTIMATE_COLUMNS)}
        ev = self.track_events
        out["event_t_s"] = np.asarray([t for t, _ in ev], dtype=float)
        out["event"] = json.dumps([k for _, k in ev])
        out |= {
            k: float(v) if isinstance(v, bool | int | float) else v
            for k, v in self.summary().items()
        }
        return out
