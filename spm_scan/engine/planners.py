"""Planners: what set-point to send next.

* :class:`ReactivePlanner` -- the closed-loop climb of the paper (law, estimator, unicycle),
  with lock detection on the way;
* :class:`PathPlanner` -- open-loop baselines along a precomputed path at the same tip speed
  and sampling rate: :func:`raster_path` (trace lines with fly-back), :func:`serpentine_path`
  and :func:`spiral_path` (Archimedean).

Every planner has ``advance(stage, n) -> (rows, on_sample, error)``: it runs up to ``n``
ticks against the stage and returns the recorded rows (:data:`spm_scan.base.rows.ROW`); ``on_sample``
is False when the tip left the sample; ``error`` is what the stage raised, if anything,
after the rows it did answer (the runner records those, then re-raises).  A direct
in-process stage is driven by the compiled tick loop; any other stage one tick at a time,
with the same controller math.
"""

from __future__ import annotations

import math
from dataclasses import asdict, replace
from typing import Any, Protocol

import numpy as np

from instruments.stage import Stage
from spm_scan.base.errors import ConfigError
from spm_scan.control.design import (
    APPROACH_LOOPS,
    ESTIMATOR_TURN,
    ClimbDesign,
    design_climb,
    lowpass_dsdt_noise_nm_s,
    orbit_drawable,
)
from spm_scan.control.laws import ControllerConfig, Gains, estimator_alpha, law_coefficients
from spm_scan.control.probe import ProbeMeasurement
from spm_scan.engine.climb_config import ClimbConfig, climb_params, climb_state, lead_turns_rad
from spm_scan.engine.kernel import (
    P_A,
    P_ALPHA,
    P_B,
    P_DT,
    P_PROBE_W,
    P_SPEED,
    PENDING_CANDIDATE,
    PENDING_DESIGN,
    PENDING_ESTIMATED,
    PENDING_TESTED,
    PH_PROBE,
    S_DSDT,
    S_HEADING,
    S_PHASE,
    S_TICKS,
    CompiledPlanner,
    controller_params,
    controller_state,
    place,
)
from spm_scan.engine.lock import (
    H_T,
    H_X,
    H_Y,
    H_Z,
    ExtremumTest,
    History,
    LockConfig,
    LockResult,
    big_centre_weight,
    estimate_extremum,
    extremum_test,
    flatness_length,
    level_length,
    lock_uncertainty,
    second_opinion,
    small_orbit_bias,
)
from spm_scan.engine.paths import resample_polyline
from spm_scan.engine.ticks import (
    C_CX0,
    C_CX1,
    C_CX2,
    C_CY0,
    C_CY1,
    C_CY2,
    C_EST_FROM,
    C_EST_N,
    C_EST_SX,
    C_EST_SY,
    C_LE0,
    C_LOOP_H0,
    C_LOOP_N,
    C_LOOP_SX,
    C_LOOP_SY,
    C_LOOPS,
    C_LS1,
    C_MS2,
    C_SHIFT_END,
    C_SHIFT_H0,
    C_ZMAX,
    C_ZMIN,
    F_POS,
    K_APPROACH,
    K_B_CAP,
    K_CLOCKWISE,
    K_EST_LOOPS,
    K_LEAD_END,
    K_MS_NOISE,
    K_MS_WEIGHT,
    K_SETTLE_TOL,
    K_SHIFT_A,
    K_SHIFT_ALPHA,
    K_SHIFT_B,
    K_SHIFT_PHASE,
    N_FOLLOW_STATE,
    PH_CLIMB,
    PH_DONE,
    PH_ESTIMATE,
    PH_LEAD,
    PH_SHIFT,
    PH_TEST,
    climb_tick,
    follow_tick,
)

__all__ = [
    "PathPlanner",
    "Planner",
    "ReactivePlanner",
]


#: the estimate ends early once its noise share is this many times below the top's asymmetry ...
BIAS_DOMINANCE = 3.0
#: ... after at least this many averaged loops
ESTIMATE_MIN_LOOPS = 6
#: the climbing orbit grows at most to this multiple of the configured radius
MAX_ORBIT_SCALE = 8.0


class Planner(Protocol):
    """What the runner drives."""

    def advance(self, stage: Stage, n: int) -> tuple[np.ndarray, bool, BaseException | None]: ...

    @property
    def block_ticks(self) -> int: ...

    @property
    def lock(self) -> LockResult | None: ...

    @property
    def locked(self) -> bool:
        """True when the planner's final lock is reached (the runner may stop)."""
        ...

    @property
    def finished(self) -> bool:
        """True when an open-loop path has been executed to its end."""
        ...

    @property
    def refusal(self) -> str | None:
        """Why the run ends without a lock it found (a refused lock), or None."""
        ...

    def describe(self) -> dict[str, Any]: ...

    def events(self) -> list[tuple[str, dict[str, Any]]]:
        """The named events since the last call (``probe``, ``design``, ``test``, ``lock``...)."""
        ...

    def final_events(self) -> list[tuple[str, dict[str, Any]]]:
        """The run's summary events, taken by the runner when the run ends."""
        ...


class ReactivePlanner(CompiledPlanner):
    """The climb: probe, design, law (11) (or (25), (28)), the statistical lock, the estimate.

    The per-tick work is compiled (:func:`spm_scan.engine.ticks.climb_tick`); the planner acts
    at the ends of blocks where the tick asks it to (``S_PENDING``): design the gains once the
    probe is done; shrink the orbit for the extremum test when the orbit stopped moving; fit
    and decide after the test loops; estimate after the estimate loops.  Its events:
    ``probe`` and ``design`` (after the probe), ``test`` (each extremum test), ``lock`` (the
    estimate complete).
    """

    tick = staticmethod(climb_tick)
    history: History

    def __init__(self, config: ClimbConfig) -> None:
        super().__init__(climb_state(config), climb_params(config))
        self.config = config
        c = config.controller
        self._r0_base = c.orbit_radius_nm
        # the orbit's radius over r0: set after the probe (_local_scale), x2 when a test finds
        # too little curvature
        self._scale = 1.0
        self.probe_result: ProbeMeasurement | None = None
        self.design: ClimbDesign | None = None
        self._big_start = 0
        self._big_centre = (math.nan, math.nan)
        self._big_samples = 0
        self._big_residual = math.inf
        self._earlier = np.empty((0, 3))  # (x, y, z) near the candidate from before its two loops
        self._test_start = 0
        self._passed: ExtremumTest | None = None
        self._t_lock = math.nan
        self._rows_at_lock = 0
        # the estimate's cumulative sums (x, y, samples) after each averaged loop
        self._est_sums: list[tuple[float, float, float]] = []
        lk = config.lock or LockConfig()
        self._shrink = lk.shrink  # the estimate orbit's: r0 / shrink (finer: _fine_shrink)
        big = 2.0 * math.pi * self._r0_base / (c.speed_nm_s * c.dt_s)
        small = big / lk.shrink
        loops = lk.test_loops + lk.skip_loops + self._estimate_loops_cap(lk) + 2
        # the probe, and from the candidate's two big loops to the end of the estimate (twice)
        self.history = History(
            int(
                max(
                    config.probe_ticks()[1] + 4 * self._quarter(big),
                    2 * (3 * big + loops * small) + 4 * self._quarter(big),
                )
            )
        )

    def _estimate_loops_cap(self, lk: LockConfig) -> int:
        """Most estimate loops a precision request may ask for (bounded memory)."""
        most = max(lk.estimate_loops, lk.fine_loops)
        return most if self.config.precision_nm is None else max(most, 200)

    @staticmethod
    def _quarter(loop_ticks: float) -> int:
        return int(min(8192, max(64, round(loop_ticks) // 4)))

    # Planner protocol ------------------------------------------------------------------
    @property
    def block_ticks(self) -> int:
        """Ticks per block: the probe as one block, then a quarter loop of the orbit (during a
        change of orbit: of the orbit being changed to, which the step takes without the
        planner, so that every engine cuts the same blocks)."""
        if self.cstate[S_PHASE] <= PH_PROBE:
            return self.probe_block()
        c = self.config.controller
        a = self.cparams[K_SHIFT_A] if self.cstate[S_PHASE] == PH_SHIFT else self.cparams[P_A]
        return self._quarter(2.0 * math.pi / a / c.dt_s)

    @property
    def lock(self) -> LockResult | None:
        """The final lock, or the estimate so far once the extremum test has passed, or None."""
        if self.final_lock is not None:
            return self.final_lock
        if self._passed is None:
            return None
        return self._estimate(final=False)

    @property
    def gains_used(self) -> Gains | None:
        """The gains of the climbing orbit (designed after the probe, or given); None before a
        designed climb's probe is done."""
        if self.config.design and self.design is None:
            return None
        k1, k2 = self._gains()
        return Gains(k1_rad_s=k1, k2_s_nm=k2)

    @property
    def estimator_tau_used_s(self) -> float:
        """The dS/dt low-pass time constant on the climbing orbit, s."""
        if self.config.tau_follows_orbit:
            return ESTIMATOR_TURN / self._gains()[0]
        return self.config.controller.estimator_tau_s

    @property
    def loop_ticks(self) -> int:
        """Ticks of one loop of the current orbit."""
        return max(1, round(2.0 * math.pi / self.cparams[P_A] / self.config.controller.dt_s))

    def on_pending(self, code: int) -> None:
        """What the tick asked for at the end of this block."""
        if code == PENDING_DESIGN:
            self._after_probe()
        elif code == PENDING_CANDIDATE:
            self._start_test()
        elif code == PENDING_TESTED:
            self._decide()
        elif code == PENDING_ESTIMATED:
            cs = self.cstate
            k = int(cs[C_LOOPS] - cs[C_EST_FROM])
            self._est_sums.append((float(cs[C_EST_SX]), float(cs[C_EST_SY]), float(cs[C_EST_N])))
            if k < self.cparams[K_EST_LOOPS] and not self._bias_dominates(k):
                return  # the next loop
            lock = self._estimate(final=True)
            self.cstate[S_PHASE] = PH_DONE
            floor = self.config.min_prominence_nm
            if floor is not None and not lock.prominence_nm >= floor:
                self.refusal = (
                    f"the extremum at ({lock.x_nm:.6g}, {lock.y_nm:.6g}) nm rose only "
                    f"{lock.prominence_nm:.3g} nm above the climb's lowest height (at least "
                    f"{floor:.3g} nm asked: --min-prominence-nm)"
                )
                self._passed = None
                self.emit("refused_lock", {**lock.to_dict(), "min_prominence_nm": floor})
                return
            self.final_lock = lock
            self._final = True

    # the steps -------------------------------------------------------------------------
    def _rows(self) -> int:
        return int(self.cstate[S_TICKS])

    def _since(self, start_row: int) -> tuple[np.ndarray, int]:
        """History rows from row index ``start_row`` to now, and the index of the first row
        returned (later than ``start_row`` when the history no longer holds the oldest)."""
        n = self._rows() - int(start_row)
        rows = self.history.last(n)
        return rows, self._rows() - rows.shape[0]

    def _new_phase(self, phase: int) -> None:
        cs = self.cstate
        cs[S_PHASE] = phase
        cs[C_LOOPS] = 0.0
        cs[C_LOOP_H0] = cs[S_HEADING]
        cs[C_LOOP_SX] = cs[C_LOOP_SY] = cs[C_LOOP_N] = 0.0

    def _orbit(self, k1_rad_s: float, k2_s_nm: float) -> tuple[float, float, float]:
        """``(A, B, alpha)`` of the compiled law for these gains."""
        c = self.config.controller
        a, b, _ = law_coefficients(
            c.law, replace(c.gains, k1_rad_s=k1_rad_s, k2_s_nm=k2_s_nm), c.speed_nm_s
        )
        tau = ESTIMATOR_TURN / a if self.config.tau_follows_orbit else c.estimator_tau_s
        return a, b, estimator_alpha(tau, c.dt_s)

    def _set_orbit(self, k1_rad_s: float, k2_s_nm: float) -> None:
        self.cparams[P_A], self.cparams[P_B], self.cparams[P_ALPHA] = self._orbit(k1_rad_s, k2_s_nm)

    def _shift_orbit(self, k1_rad_s: float, k2_s_nm: float, phase: int) -> None:
        """Change to the concentric orbit of these gains, then enter ``phase``: half a turn at
        the mean radius first (compiled, :func:`~spm_scan.engine.ticks.climb_tick`)."""
        cs, cp = self.cstate, self.cparams
        a_new, b_new, alpha_new = self._orbit(k1_rad_s, k2_s_nm)
        a_old = cp[P_A]
        cp[K_SHIFT_A], cp[K_SHIFT_B], cp[K_SHIFT_ALPHA] = a_new, b_new, alpha_new
        cp[K_SHIFT_PHASE] = float(phase)
        cp[P_A] = 2.0 * a_old * a_new / (a_old + a_new)  # V over the mean radius
        cs[C_SHIFT_H0] = cs[S_HEADING]
        cs[S_PHASE] = PH_SHIFT

    def _after_probe(self) -> None:
        cfg = self.config
        c = cfg.controller
        self.probe_result = self.measure_probe()
        self.design = design_climb(
            self.probe_result,
            speed_nm_s=c.speed_nm_s,
            orbit_radius_nm=c.speed_nm_s / c.gains.k1_rad_s,  # K1's orbit (before any Theta1)
            dt_s=c.dt_s,
            shrink=(cfg.lock or LockConfig()).shrink,
            stage_f0_hz=cfg.stage_f0_hz,
            z_bandwidth_hz=cfg.z_bandwidth_hz,
            dac_lsb_nm=cfg.dac_lsb_nm,
            given=None if cfg.design else c.gains,
            approach_kappa=cfg.approach_kappa,
        )
        if self.design.speed_nm_s != c.speed_nm_s:
            raise ConfigError(
                f"speed_nm_s: {c.speed_nm_s:.4g} nm/s is too fast for the stage ("
                f"{'; '.join(self.design.notes)}); choose the speed with plan_speed first"
            )
        self._k1, self._k2 = self.design.k1_rad_s, self.design.k2_s_nm * cfg.k2_scale
        if cfg.design:
            self._scale = self._local_scale()
            k1, k2 = self._gains()
            self._set_orbit(k1, k2)
            self._approach(k2)
        turn = self._choose_turn()
        local = {
            "orbit_scale": self._scale,
            "climb_orbit_radius_nm": self.r0_nm,
            "curving_orbit_scale": cfg.curving_orbit_scale,
        }
        self.emit("design", {**self.design.to_dict(), **turn, **local, **self._lead_in()})

    def _local_scale(self) -> float:
        """The climbing orbit's radius over ``r0`` from what the probe measured
        (``ClimbConfig.curving_orbit_scale`` where the ascent path through the seed curves
        significantly, else 1), if the instrument can still draw the orbits of the lock on it
        (:func:`~spm_scan.control.design.orbit_drawable`)."""
        cfg = self.config
        pm = self.probe_result
        assert pm is not None
        f = cfg.curving_orbit_scale
        if f >= 1.0 or pm.path_turn_side == 0:
            return 1.0
        lk = cfg.lock or LockConfig()
        return f if self._drawable(self._r0_base * f / lk.shrink) else 1.0

    def _drawable(self, radius_nm: float) -> bool:
        """Whether this instrument draws an orbit of this radius at the climb's speed."""
        cfg = self.config
        c = cfg.controller
        return orbit_drawable(
            radius_nm,
            speed_nm_s=c.speed_nm_s,
            dt_s=c.dt_s,
            dac_lsb_nm=cfg.dac_lsb_nm,
            stage_f0_hz=cfg.stage_f0_hz,
            z_bandwidth_hz=cfg.z_bandwidth_hz,
        )

    def _choose_turn(self) -> dict[str, Any]:
        """The orbits' turn after the probe (``ClimbConfig.turn``; docs/climb.md, section 4).

        ``short``: the way whose lead-in (:meth:`_lead_in`) turns less, from the heading where
        the test loop ends and the gradient the probe measured (counter-clockwise where there
        is no lead-in).  ``auto``: clockwise where the ascent path through the seed curves
        significantly to the left.  Near a watershed that path curves away from it, and an orbit's centre ascends
        off the gradient to the side its turn sets: on tops narrower than about three orbit
        radii a counter-clockwise centre drifts to the right of the gradient, toward the
        watershed when the path curves left (measured on the development set).  A clockwise
        climb reverses the heading at the end of the test loop (and the dS/dt estimate with
        it), so its orbit stays centred on the seed: the tip retraces the loop.  Returns what
        ``/entry/design`` records of it."""
        cfg, pm = self.config, self.probe_result
        assert pm is not None
        side = pm.path_turn_side
        cw = cfg.turn == "cw" or (cfg.turn == "auto" and side > 0)
        lead = cfg.lead_phase_rad
        if cfg.turn == "short" and lead is not None and self._leads_in():
            ccw_turn, cw_turn = lead_turns_rad(self.cstate[S_HEADING], pm.slope_direction_rad, lead)
            cw = cw_turn < ccw_turn
        if cw:
            cs = self.cstate
            self.cparams[K_CLOCKWISE] = 1.0
            cs[S_HEADING] += math.pi
            cs[S_DSDT] = -cs[S_DSDT]
        se = pm.path_turn_se_per_nm
        return {
            "turn": "cw" if cw else "ccw",
            "turn_asked": cfg.turn,
            "path_turn_z": pm.path_turn_per_nm / se if se > 0 else math.nan,
            "path_turn_significant": side != 0,
        }

    def _leads_in(self) -> bool:
        """Whether the climb has a lead-in: asked for, with designed gains (its phase is
        measured for the designed law) and where the probe's slope is significant."""
        pm = self.probe_result
        assert pm is not None
        return (
            self.config.lead_phase_rad is not None and self.config.design and pm.slope_significant
        )

    def _lead_in(self) -> dict[str, Any]:
        """The lead-in (``ClimbConfig.lead_phase_rad``): the test loop's turn goes on around the
        seed until the heading leads the measured gradient by that angle in the orbit's sense
        of turn, then law (11) takes over (compiled: ``PH_LEAD``).  Returns what
        ``/entry/design`` records of it."""
        cfg, pm, cs, cp = self.config, self.probe_result, self.cstate, self.cparams
        assert pm is not None
        target = cfg.lead_phase_rad
        if target is None or not self._leads_in():
            self._new_phase(PH_CLIMB)
            return {"lead_phase_rad": math.nan, "lead_turn_rad": 0.0}
        cw = cp[K_CLOCKWISE] > 0
        # the heading where the test loop ended (a clockwise climb has reversed it since)
        ended = cs[S_HEADING] - math.pi if cw else cs[S_HEADING]
        turn = lead_turns_rad(ended, pm.slope_direction_rad, target)[1 if cw else 0]
        n = round(turn / (cp[P_PROBE_W] * cp[P_DT]))
        if n < 1:
            self._new_phase(PH_CLIMB)
        else:
            self._new_phase(PH_LEAD)
            cp[K_LEAD_END] = cs[S_TICKS] + n
        return {"lead_phase_rad": target, "lead_turn_rad": n * cp[P_PROBE_W] * cp[P_DT]}

    def _approach(self, k2_cap: float) -> None:
        """The climbing orbit's K2 follows the slope it meets (compiled, docs/climb.md): from
        the seed's measured slope, ``K2 = kappa / (V M)``, at most ``k2_cap``."""
        cs, cp, d = self.cstate, self.cparams, self.design
        assert d is not None and self.probe_result is not None
        pm = self.probe_result
        m = max(pm.slope, 3.0 * pm.slope_se)
        v = self.config.controller.speed_nm_s
        cp[K_APPROACH] = d.approach_kappa
        cp[K_B_CAP] = k2_cap
        cp[K_MS_WEIGHT] = min(1.0, cp[P_DT] * cp[P_A] / (2.0 * math.pi * APPROACH_LOOPS))
        noise = (
            lowpass_dsdt_noise_nm_s(pm.noise_nm, cp[P_ALPHA], cp[P_DT])
            if cp[P_ALPHA] > 0
            else (math.sqrt(2.0) * pm.noise_nm / cp[P_DT])
        )
        cp[K_MS_NOISE] = noise**2
        cs[C_MS2] = 0.5 * (v * m) ** 2 + noise**2
        if d.approach_kappa > 0 and m > 0:
            cp[P_B] = min(k2_cap, d.approach_kappa / (v * m))

    @property
    def r0_nm(self) -> float:
        """The climbing orbit's radius now (the configured one, grown where tests lacked signal)."""
        return self._r0_base * self._scale

    def _gains(self) -> tuple[float, float]:
        """K1, K2 of the climbing orbit now: K1 / scale and K2 * scale keep the heading jitter
        ``K1 K2 sigma_z`` of the design on a grown orbit."""
        g = self.config.controller.gains
        k1, k2 = (
            (self._k1, self._k2)
            if self.design is not None and self.config.design
            else (g.k1_rad_s, g.k2_s_nm)
        )
        return k1 / self._scale, k2 * self._scale

    def _start_test(self) -> None:
        cs = self.cstate
        lk = self.config.lock or LockConfig()
        self._big_start = int(cs[C_LS1])
        rows, first = self._since(self._big_start)
        big = rows[: int(cs[C_LE0]) - first]
        self._big_centre = (float(big[:, H_X].mean()), float(big[:, H_Y].mean()))
        self._big_samples = int(big.shape[0])
        self._earlier = self._earlier_near(lk)
        k1, k2 = self._gains()
        d1 = math.hypot(cs[C_CX0] - cs[C_CX1], cs[C_CY0] - cs[C_CY1])
        d2 = math.hypot(cs[C_CX1] - cs[C_CX2], cs[C_CY1] - cs[C_CY2])
        # how far the big orbit's centre may still have to move: the tail of a geometric
        # convergence at the last two loops' ratio (at most the last move: beyond a ratio of 1/2
        # the moves are the noise's wander, which the standard errors already count)
        q = min(d1 / d2, 0.5) if d2 > 0 else 0.5
        self._big_residual = d1 * q / (1.0 - q)
        self._shift_orbit(k1 * lk.shrink, k2 / lk.shrink, PH_TEST)

    def _earlier_near(self, lk: LockConfig) -> np.ndarray:
        """``(x, y, z)`` of the climb's earlier samples (after the probe, before the candidate's
        two loops, as far back as the history holds) within ``fit_radius_factor * r0`` of the
        candidate's centre: heights already measured where the test's quadratic is fitted.  A
        sample at distance ``r`` from the top carries curvature information ``~ r^4``, so the
        big orbit's loops before the candidate's two hold most of what the test can know on a
        broad top (docs/climb.md, section 3)."""
        held, first = self._since(self.config.probe_ticks()[1])
        rows = held[: max(self._big_start - first, 0)]
        cx, cy = self._big_centre
        near = np.hypot(rows[:, H_X] - cx, rows[:, H_Y] - cy) <= lk.fit_radius_factor * self.r0_nm
        return np.ascontiguousarray(rows[near][:, [H_X, H_Y, H_Z]])

    def _noise(self) -> float:
        return self.probe_result.noise_nm if self.probe_result is not None else 0.0

    def _decide(self) -> None:
        lk = self.config.lock or LockConfig()
        self._test_start = int(self.cstate[C_SHIFT_END])
        rows, first = self._since(self._big_start)
        small = rows[max(self._test_start - first, 0) :]
        centre = (float(small[:, H_X].mean()), float(small[:, H_Y].mean()))
        e = self._earlier
        test = extremum_test(
            np.concatenate([e[:, 0], rows[:, H_X]]),
            np.concatenate([e[:, 1], rows[:, H_Y]]),
            np.concatenate([e[:, 2], rows[:, H_Z]]),
            centre_nm=centre,
            noise_nm=self._noise(),
            extremum=self.config.extremum,
            z_crit=lk.z_crit,
            within_nm=lk.within * self.r0_nm,
        )
        t = float(rows[-1, H_T])
        self.record_test(t, test)
        if not test.passed:
            inconclusive = not math.isfinite(test.z_score) or abs(test.z_score) <= lk.z_crit
            # a ridge (the other curvature significant, this one not) is not a broad top: a
            # larger orbit only samples more of its cross-section, whose departure from a
            # quadratic the fit then reads as curvature along it (false locks on a level ridge)
            ridge = math.isfinite(test.cross_z_score) and test.cross_z_score > lk.z_crit
            if inconclusive and not ridge and self._scale < MAX_ORBIT_SCALE:
                # too little curvature for the noise at this radius (a broad top): the
                # information per sample grows as (h r)^2, so draw a twice larger orbit
                self._scale *= 2.0
                self._grow_history()
            k1, k2 = self._gains()
            self.cparams[K_B_CAP] = k2
            self._shift_orbit(k1, k2, PH_CLIMB)
            return
        self._passed = test
        self._t_lock = t
        self._rows_at_lock = self._rows()
        fine = self._fine_shrink(test)
        if fine != lk.shrink:
            self._shrink = fine
            self.cparams[K_EST_LOOPS] = float(lk.fine_loops)
        if self.config.precision_nm is not None:
            need = self._loops_for(self.config.precision_nm, test.mean_curvature_per_nm)
            self.cparams[K_EST_LOOPS] = float(min(max(need, 1), self._estimate_loops_cap(lk)))
        cs = self.cstate
        cs[C_EST_SX] = cs[C_EST_SY] = cs[C_EST_N] = 0.0
        cs[C_EST_FROM] = -1.0
        self._est_sums = []
        self.cparams[K_SETTLE_TOL] = self._settle_tolerance()
        if fine != lk.shrink:  # onto the finer concentric orbit (half a turn), then estimate
            k1, k2 = self._gains()
            self._shift_orbit(k1 * fine, k2 / fine, PH_ESTIMATE)
        else:
            self._new_phase(PH_ESTIMATE)

    def _fine_shrink(self, test: ExtremumTest) -> float:
        """The estimate orbit's factor: ``shrink * fine_shrink`` where the test resolved the
        top's curvature by at least ``fine_z`` standard errors, its quadratic left a residual of
        at least ``fine_residual`` times the measured noise (the top departs from a quadratic at
        the orbit's scale: its asymmetry biases an orbit's centre, as ``r^2``) and the instrument
        draws that orbit (:func:`~spm_scan.control.design.orbit_drawable`), else ``shrink``
        (:class:`~spm_scan.engine.lock.LockConfig`; docs/climb.md, section 6)."""
        cfg = self.config
        lk = cfg.lock or LockConfig()
        fine = lk.shrink * lk.fine_shrink
        if lk.fine_shrink <= 1.0 or not abs(test.z_score) >= lk.fine_z:
            return lk.shrink
        if not test.residual_nm >= lk.fine_residual * self._noise():
            return lk.shrink
        return fine if self._drawable(self.r0_nm / fine) else lk.shrink

    def _bias_dominates(self, loops: int) -> bool:
        """End the estimate after ``loops`` averaged loops: at least ``ESTIMATE_MIN_LOOPS``, and
        the noise's share of the uncertainty already below ``1 / BIAS_DOMINANCE`` of the top's
        asymmetry at the orbit's scale (more loops would shrink only the noise's share:
        docs/climb.md, "Precision per path").  Never with ``precision_nm`` (its loops are the
        user's)."""
        if self.config.precision_nm is not None or loops < ESTIMATE_MIN_LOOPS:
            return False
        # the bias measured beyond the noise: the asymmetry correction, where it was significant
        # (the two-radius centre reported: the top's asymmetry moved the small orbit's centre
        # by more than the noise explains); the drift and the big orbit's residual, themselves
        # noisy, only widen the uncertainty
        x, y, se, which, e1, _ = self._orbit_estimate(*self._since(self._big_start))
        if which != "two-radius":
            return False
        return bool(se * BIAS_DOMINANCE <= math.hypot(x - e1[0], y - e1[1]))

    def _settle_tolerance(self) -> float:
        """How little the estimate orbit's centre must move per loop before its loops are
        averaged: three times what the noise moves it anyway (the centre's random walk over one
        loop, docs/climb.md: diffusion ``(V K1 K2 sigma_z)^2 dt / 2`` per axis), at least 1 %
        of the orbit's radius (a settling orbit moving more would bias the average)."""
        c = self.config.controller
        k1, k2 = self._gains()  # K1 K2 (the jitter) is the same on every orbit
        r1 = self.r0_nm / self._shrink
        loop_s = 2.0 * math.pi * r1 / c.speed_nm_s
        diffusion = (c.speed_nm_s * k1 * k2 * self._noise()) ** 2 * c.dt_s / 2.0
        wander = math.sqrt(2.0 * 2.0 * diffusion * loop_s)  # 2-D, between two loops
        return max(0.01 * r1, 3.0 * wander)

    def _grow_history(self) -> None:
        """A history for the grown orbit (the batch engine picks up the new arrays)."""
        lk = self.config.lock or LockConfig()
        c = self.config.controller
        big = 2.0 * math.pi * self.r0_nm / (c.speed_nm_s * c.dt_s)
        small = big / lk.shrink
        loops = lk.test_loops + lk.skip_loops + self._estimate_loops_cap(lk) + 2
        need = int(2 * (3 * big + loops * small) + 4 * self._quarter(big))
        if need > self.history.capacity:
            self.history = History(need)

    def _loops_for(self, precision_nm: float, curvature: float) -> int:
        """Estimate loops for a per-axis precision on a top of this curvature (ours)."""
        c = self.config.controller
        r1 = self.r0_nm / self._shrink
        if not curvature > 0:
            return 10**9
        ratio = self._noise() / (curvature * r1 * precision_nm)
        if not ratio < 1e100:  # a precision no budget reaches (e.g. 1e-300 nm): as many as allowed
            return 10**9
        per_loop = 2.0 * math.pi * r1 / (c.speed_nm_s * c.dt_s)
        return min(math.ceil(2.0 * ratio**2 / per_loop), 10**9)

    def _orbit_estimate(
        self, rows: np.ndarray, first: int
    ) -> tuple[float, float, float, str, tuple[float, float], tuple[float, float]]:
        """E1 (the averaged small orbit) and E2 (two-radius), the reported one with its noise
        share (:func:`~spm_scan.engine.lock.estimate_extremum`), from the rows since the big
        orbit's candidate loops (``first``: the index of ``rows[0]``)."""
        cs = self.cstate
        lk = self.config.lock or LockConfig()
        test = self._passed
        assert test is not None
        if cs[C_EST_N] > 0:
            n = int(cs[C_EST_N])
            e1 = (cs[C_EST_SX] / n, cs[C_EST_SY] / n)
        else:  # no whole estimate loop yet: the orbit since the test passed
            after = rows[max(self._rows_at_lock - first, 0) :]
            if after.shape[0] == 0:
                after = rows[max(self._test_start - first, 0) :]
            n = int(after.shape[0])
            e1 = (float(after[:, H_X].mean()), float(after[:, H_Y].mean()))
        return estimate_extremum(
            e1,
            n,
            self._big_centre,
            noise_nm=self._noise(),
            curvature_per_nm=test.mean_curvature_per_nm,
            r0_nm=self.r0_nm,
            shrink=self._shrink,
            big_samples=self._big_samples,
            richardson_sigmas=lk.richardson_sigmas,
            big_residual_nm=self._big_residual,
        )

    def _estimate(self, *, final: bool) -> LockResult:
        cs = self.cstate
        lk = self.config.lock or LockConfig()
        test = self._passed
        assert test is not None
        rows, first = self._since(self._big_start)
        x, y, se, which, e1, e2 = self._orbit_estimate(rows, first)
        drift = math.nan
        sums = self._est_sums
        if len(sums) >= 2:
            # the averaged orbit's centre, its first whole loops against the rest, beyond what
            # the noise alone moves it (each half's centre has twice the whole's variance)
            sx1, sy1, n1 = sums[len(sums) // 2 - 1]
            sx, sy, n = sums[-1]
            d = math.hypot((sx - sx1) / (n - n1) - sx1 / n1, (sy - sy1) / (n - n1) - sy1 / n1)
            noise_d = 2.0 * math.sqrt(2.0) * se if math.isfinite(se) else 0.0  # 2-D, two halves
            drift = math.sqrt(max(d * d - noise_d * noise_d, 0.0))
        # the second opinion's reach shrinks with the estimate's orbit (a finer orbit: r0 instead
        # of 1.5 r0), so that it sees the top at the scale the estimate does
        reach = lk.fit_radius_factor * self.r0_nm * lk.shrink / self._shrink
        near = np.hypot(rows[:, H_X] - e1[0], rows[:, H_Y] - e1[1]) <= reach
        quad = second_opinion(
            rows[near, H_X], rows[near, H_Y], rows[near, H_Z], noise_nm=self._noise()
        )
        flat = flatness_length(
            quad, noise_nm=self._noise(), extremum=self.config.extremum, cap_nm=self.r0_nm
        )
        level = level_length(quad, extremum=self.config.extremum, cap_nm=self.r0_nm)
        big_weight = big_centre_weight(self._shrink)
        sigma, bias = lock_uncertainty(
            se,
            (x, y),
            (e1, e2),
            settle_drift_nm=drift,
            big_residual_nm=self._big_residual,
            big_weight=big_weight,
            small_bias_nm=small_orbit_bias(e1, self._big_centre, self._shrink)
            if which == "orbit"
            else math.nan,
            flatness_nm=flat,
            level_nm=level,
            second_opinion_nm=(quad.x_nm, quad.y_nm),
            second_opinion_se_nm=quad.stderr_nm,
        )
        # the extremum's height, and how far the climb's own samples rose (fell) to it: the
        # prominence seen by this climb, a lower bound of the feature's (its lowest (highest)
        # height since the seed, which may already lie on the feature)
        top = quad.z_nm if quad.ok else float(rows[near, H_Z].max() if near.any() else math.nan)
        s_ = 1.0 if self.config.extremum == "max" else -1.0
        low = cs[C_ZMIN] if s_ > 0 else cs[C_ZMAX]
        seed_z = self.probe_result.z_seed_nm if self.probe_result is not None else math.nan
        c = self.config.controller
        return LockResult(
            x_nm=float(x),
            y_nm=float(y),
            uncertainty_nm=float(sigma) if math.isfinite(sigma) else math.nan,
            noise_uncertainty_nm=float(se) if math.isfinite(se) else math.nan,
            bias_nm=float(bias),
            settle_drift_nm=float(drift),
            big_x_nm=float(self._big_centre[0]),
            big_y_nm=float(self._big_centre[1]),
            big_residual_nm=float(self._big_residual),
            big_centre_weight=big_weight,
            quadratic_se_nm=float(quad.stderr_nm),
            flatness_nm=flat,
            level_nm=level,
            height_nm=float(top),
            prominence_nm=float(s_ * (top - low)),
            rise_nm=float(s_ * (top - seed_z)),
            estimator=which,
            orbit_radius_nm=self.r0_nm / self._shrink,
            t_lock_s=self._t_lock,
            path_to_lock_nm=self._rows_at_lock * c.speed_nm_s * c.dt_s,
            loops=int(max(cs[C_LOOPS] - max(cs[C_EST_FROM], lk.skip_loops), 0))
            if final or cs[S_PHASE] >= PH_ESTIMATE
            else 0,
            orbit_x_nm=float(e1[0]),
            orbit_y_nm=float(e1[1]),
            two_radius_x_nm=float(e2[0]),
            two_radius_y_nm=float(e2[1]),
            quadratic_x_nm=quad.x_nm,
            quadratic_y_nm=quad.y_nm,
            curvature_per_nm=test.curvature_per_nm,
            curvature_z=test.z_score,
            noise_nm=self._noise(),
        )

    def describe(self) -> dict[str, Any]:
        cfg = self.config
        c = cfg.controller
        return {
            "planner": "reactive",
            "start_nm": list(cfg.start_nm),
            "heading_rad": cfg.heading_rad,
            "controller": c.to_dict(),
            "loop_period_s": c.loop_period_s,
            "probe": asdict(cfg.probe) if cfg.probe is not None else None,
            "design": "from the probe (docs/climb.md)" if cfg.design else "given gains",
            "lock": cfg.lock.to_dict() if cfg.lock is not None else None,
            "precision_nm": cfg.precision_nm,
            "min_prominence_nm": cfg.min_prominence_nm,
            "dac_lsb_nm": cfg.dac_lsb_nm,
            "turn": cfg.turn,
            "lead_phase_rad": cfg.lead_phase_rad,
        }


class PathPlanner(CompiledPlanner):
    """Follows a set-point path at tip speed V, one set-point per control period (open loop).

    Parameters
    ----------
    vertices_nm : ndarray, shape (m, 2)
        The path as polyline vertices; resampled every ``V dt``.
    speed_nm_s, dt_s : float
        Tip speed and control period (the same as the reactive scan it is compared with).
    estimator_tau_s : float
        dS/dt estimator time constant (recorded column, as for the climb).
    kind : str
        Name recorded with the scan (``raster``, ``serpentine``, ``spiral``).
    """

    tick = staticmethod(follow_tick)

    def __init__(
        self,
        vertices_nm: np.ndarray,
        *,
        speed_nm_s: float,
        dt_s: float,
        estimator_tau_s: float = 0.0,
        kind: str = "path",
    ) -> None:
        cc = ControllerConfig(speed_nm_s=speed_nm_s, dt_s=dt_s, estimator_tau_s=estimator_tau_s)
        points = np.ascontiguousarray(resample_polyline(vertices_nm, speed_nm_s * dt_s), float)
        p0 = points[0]
        super().__init__(
            controller_state(float(p0[0]), float(p0[1]), 0.0, N_FOLLOW_STATE),
            controller_params(cc),
        )
        self.kind = kind
        self.path = points
        self.vertices = np.asarray(vertices_nm, float)

    @property
    def points(self) -> np.ndarray:
        """The set-points, one per control period, shape ``(n_ticks, 2)``, nm."""
        return self.path

    @property
    def pos(self) -> int:
        """Index of the set-point executed next."""
        return int(self.cstate[F_POS])

    @property
    def n_ticks(self) -> int:
        """Ticks the whole path takes."""
        return int(self.path.shape[0])

    @property
    def path_nm(self) -> float:
        """Path as time x tip speed (``ticks * V * dt``), nm -- the runner's measure; corners
        make the set-point chords slightly shorter."""
        return float(self.n_ticks * self.cparams[P_SPEED] * self.cparams[P_DT])

    @property
    def block_ticks(self) -> int:
        return 4096

    @property
    def finished(self) -> bool:
        return self.pos >= self.n_ticks

    def advance(self, stage: Stage, n: int) -> tuple[np.ndarray, bool, BaseException | None]:
        return super().advance(stage, min(n, self.n_ticks - self.pos))

    def skip(self) -> None:
        """Go past the set-point being executed without its reading (the stage found it off
        the sample): the next one is sent (the last one ends the path)."""
        k = self.pos + 1
        self.cstate[F_POS] = k
        if k < self.n_ticks:
            x, y = self.path[k]
            place(self.cstate, self.cparams, float(x), float(y))

    def describe(self) -> dict[str, Any]:
        return {
            "planner": self.kind,
            "vertices_nm": self.vertices.tolist()
            if self.vertices.shape[0] <= 4096
            else "omitted (> 4096 vertices)",
            "path_nm": self.path_nm,
            "ticks": self.n_ticks,
            "speed_nm_s": float(self.cparams[P_SPEED]),
            "dt_s": float(self.cparams[P_DT]),
        }
