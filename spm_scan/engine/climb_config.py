"""A reactive climb's configuration (:class:`ClimbConfig`) and what the compiled climb
starts from: its parameter and state vectors (:func:`climb_params`, :func:`climb_state`) for
:class:`~spm_scan.engine.planners.ReactivePlanner` and the batch engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from spm_scan.base.errors import ConfigError, check_finite, check_positive
from spm_scan.control.design import APPROACH_KAPPA, CURVING_ORBIT_SCALE
from spm_scan.control.laws import ControllerConfig
from spm_scan.control.probe import ProbeConfig
from spm_scan.engine.kernel import (
    PH_DWELL,
    S_PHASE,
    controller_params,
    controller_state,
)
from spm_scan.engine.lock import LockConfig
from spm_scan.engine.ticks import (
    C_LOOP_H0,
    K_CAND_TOL,
    K_CLOCKWISE,
    K_EST_EVERY,
    K_EST_LOOPS,
    K_LOCKING,
    K_SETTLE_MAX,
    K_SKIP_LOOPS,
    K_TEST_LOOPS,
    N_CLIMB_PARAMS,
    N_CLIMB_STATE,
    PH_CLIMB,
)

__all__ = [
    "LEAD_PHASE_RAD",
    "MAX_LOOP_TICKS",
    "TURNS",
    "ClimbConfig",
    "check_curving_orbit_scale",
    "check_turn",
    "climb_params",
    "climb_state",
    "heading_grid",
    "lead_turns_rad",
]

#: the most ticks one orbit loop may take (the lock detector keeps a loop's samples)
MAX_LOOP_TICKS = 10**7

#: which way the climb's orbits turn: the shorter lead-in, from the probe's measured ascent-path
#: curvature, or forced
TURNS = ("auto", "ccw", "cw", "short")
#: law (11) takes over when the heading is this far ahead of the measured gradient, in the orbit's
#: own sense of turn (docs/climb.md, section 4): there its first loop moves the orbit's centre
#: straight up the gradient, not to one side
LEAD_PHASE_RAD = 3.0 * math.pi / 8.0


def lead_turns_rad(heading_rad: float, gradient_rad: float, lead_rad: float) -> tuple[float, float]:
    """How far the lead-in turns around the seed, counter-clockwise and clockwise.

    Where the probe's (counter-clockwise) test loop ends the tip heads ``heading_rad``,
    tangent to the loop; a counter-clockwise lead-in turns on until the heading leads the
    measured gradient ``gradient_rad`` by ``lead_rad``; a clockwise one first reverses the
    heading (it retraces the loop) and turns the other way until the heading trails the
    gradient by ``lead_rad`` (its own sense of turn: the mirror image).

    Parameters
    ----------
    heading_rad, gradient_rad : float
        The heading at the end of the test loop and the gradient's direction the probe
        measured, rad.
    lead_rad : float
        The phase law (11) takes over at (:data:`LEAD_PHASE_RAD`), rad.

    Returns
    -------
    (float, float)
        The turns, each in [0, 2 pi), rad; their sum is ``2 lead + pi`` modulo 2 pi.
    """
    ahead = heading_rad - gradient_rad
    two_pi = 2.0 * math.pi
    return (lead_rad - ahead) % two_pi, (lead_rad + ahead + math.pi) % two_pi


def check_curving_orbit_scale(scale: float) -> float:
    """``scale`` if it is a fraction of r0 in (0, 1], else a :class:`ConfigError` naming it."""
    if not (math.isfinite(scale) and 0.0 < scale <= 1.0):
        raise ConfigError(
            f"curving_orbit_scale: expected a fraction of r0 in (0, 1], got {scale!r}"
        )
    return scale


def check_turn(turn: str) -> str:
    """``turn`` if it is one of :data:`TURNS`, else a :class:`ConfigError` naming it."""
    if turn not in TURNS:
        raise ConfigError(f"turn: expected one of {', '.join(TURNS)}, got {turn!r}")
    return turn


@dataclass(frozen=True, kw_only=True)
class ClimbConfig:
    """A reactive climb: where it starts, how it measures, steers and locks (docs/climb.md).

    Attributes
    ----------
    start_nm : (float, float)
        Initial tip position, nm.
    heading_rad : float
        Initial heading, rad (0 = +x).
    controller : ControllerConfig
        Law, gains, speed, control period, estimator.  With ``design``, K1 sets the orbit
        ``r0 = V / K1`` and K2 and the estimator are replaced by the design from the probe.
    probe : ProbeConfig or None
        Measure the noise and the slope at the seed first (dwell, test loop); None: climb at
        once (the paper's vehicle).
    design : bool
        Design K2 and the estimator from the probe (:func:`spm_scan.control.design.design_climb`).
    lock : LockConfig or None
        The statistical lock (:mod:`spm_scan.engine.lock`); None: the plain law, no lock.
    precision_nm : float or None
        Per-axis precision asked of the estimate: the estimate's loops are chosen after the
        extremum test (its measured curvature) to reach it, within the budget.
    min_prominence_nm : float or None
        A lock whose prominence as the climb saw it (:attr:`LockResult.prominence_nm`) is below
        this is refused: the run ends without a lock (:attr:`ReactivePlanner.refusal`), and the
        refused estimate is the ``refused_lock`` event.
    dac_lsb_nm, dac_zero_nm : float
        The stage's DAC step and zero (0: set-points sent unquantised): the controller sends
        the DAC's value of its set-point, and so knows exactly what the stage was told.
    stage_f0_hz, z_bandwidth_hz : float
        The stage's resonance and the z feedback bandwidth (checked by the design).
    k2_scale : float
        Multiplies the designed K2 (gain studies).
    tau_follows_orbit : bool
        The dS/dt low-pass time constant is ``ESTIMATOR_TURN / K1`` of whatever orbit the
        climb draws (False: the controller's ``estimator_tau_s`` throughout).
    approach_kappa : float
        With ``design``, the climbing orbit's K2 follows the slope it meets, ``K2 V M`` held at
        this value (< 1: no trapping region; docs/climb.md, "Staying in the basin"); 0: the
        designed K2 throughout (the trapping region's straight runs across contour lines).
    curving_orbit_scale : float
        With ``design``, where the probe measured the ascent path through the seed curving
        significantly (``ProbeMeasurement.path_turn_side``), the climbing orbit's radius is
        this fraction of ``r0`` (the test and estimate orbits follow it); 1: ``r0`` throughout
        (:data:`~spm_scan.control.design.CURVING_ORBIT_SCALE`; docs/climb.md, "Staying in the
        basin").
    turn : str
        Which way the orbits after the probe turn (:data:`TURNS`): ``ccw`` (counter-clockwise,
        the paper's; the default here and in :class:`~spm_scan.jobs.climb.ClimbSettings`,
        which the tracker's loop accounting assumes), ``cw``, ``short`` (measured, not the
        default: docs/climb.md, section 4): per climb, the way whose lead-in to
        ``lead_phase_rad`` is the shorter turn from where the test loop ends
        (:func:`lead_turns_rad`, from the gradient the probe measured; counter-clockwise where
        there is no lead-in), or ``auto``: clockwise where
        the probe measured the steepest-ascent path through the seed curving significantly
        to the *left* (``ProbeMeasurement.path_turn_side``), counter-clockwise otherwise --
        measured, not the intuition's sign (docs/climb.md, "Staying in the basin").  Without
        a probe ``auto`` and ``short`` are ``ccw``.
    """

    start_nm: tuple[float, float]
    heading_rad: float = 0.0
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    probe: ProbeConfig | None = None
    design: bool = False
    lock: LockConfig | None = field(default_factory=LockConfig)
    precision_nm: float | None = None
    min_prominence_nm: float | None = None
    dac_lsb_nm: float = 0.0
    dac_zero_nm: float = 0.0
    stage_f0_hz: float = math.inf
    z_bandwidth_hz: float = math.inf
    k2_scale: float = 1.0
    tau_follows_orbit: bool = False
    approach_kappa: float = APPROACH_KAPPA
    curving_orbit_scale: float = CURVING_ORBIT_SCALE
    turn: str = "ccw"
    lead_phase_rad: float | None = LEAD_PHASE_RAD

    def __post_init__(self) -> None:
        if len(self.start_nm) != 2:
            raise ConfigError(f"start_nm: expected (x, y), got {self.start_nm!r}")
        check_finite("start x_nm", self.start_nm[0])
        check_finite("start y_nm", self.start_nm[1])
        check_finite("heading_rad", self.heading_rad)
        if self.design and self.probe is None:
            raise ConfigError("design: the gains are designed from a probe; give probe=")
        if self.precision_nm is not None:
            check_positive("precision_nm", self.precision_nm)
        if self.min_prominence_nm is not None:
            check_positive("min_prominence_nm", self.min_prominence_nm)
        check_positive("dac_lsb_nm", self.dac_lsb_nm, allow_zero=True)
        check_positive("k2_scale", self.k2_scale)
        check_finite("dac_zero_nm", self.dac_zero_nm)
        if not (math.isfinite(self.approach_kappa) and 0.0 <= self.approach_kappa < 1.0):
            raise ConfigError(
                f"approach_kappa: expected K2 V M in [0, 1) (below the trapping region), "
                f"got {self.approach_kappa!r}"
            )
        check_curving_orbit_scale(self.curving_orbit_scale)
        check_turn(self.turn)
        if self.lead_phase_rad is not None:
            check_finite("lead_phase_rad", self.lead_phase_rad)
        c = self.controller
        if self.lock is not None:
            turn = c.coefficients()[0] * self.lock.shrink * c.dt_s
            if turn > 0.5:
                raise ConfigError(
                    f"lock shrink: the test orbit turns {turn:.3g} rad per tick (expected <= 0.5); "
                    "lower the shrink factor, K1 or dt_s"
                )
        ticks = c.loop_period_s / c.dt_s
        if not ticks <= MAX_LOOP_TICKS:
            raise ConfigError(
                f"dt_s: one orbit loop of {c.loop_period_s:.3g} s takes {ticks:.3g} ticks of "
                f"{c.dt_s:.3g} s (limit {MAX_LOOP_TICKS:.0e}); raise dt_s or the speed"
            )

    @property
    def extremum(self) -> str:
        return "min" if self.controller.law == "descend" else "max"

    def probe_ticks(self) -> tuple[int, int]:
        """Rows of the dwell and of dwell + test loop (0, 0 without a probe)."""
        if self.probe is None:
            return 0, 0
        return self.probe.ticks(self.controller.speed_nm_s, self.controller.dt_s)


def climb_params(config: ClimbConfig) -> np.ndarray:
    """Parameter vector of the compiled climb (:func:`spm_scan.engine.ticks.climb_tick`)."""
    p = controller_params(
        config.controller,
        N_CLIMB_PARAMS,
        dac=(config.dac_lsb_nm, config.dac_zero_nm),
        probe=config.probe,
    )
    lk = config.lock
    if lk is not None:
        p[K_LOCKING] = 1.0
        p[K_CAND_TOL] = lk.candidate_tolerance
        p[K_TEST_LOOPS] = lk.test_loops
        p[K_SKIP_LOOPS] = lk.skip_loops
        p[K_EST_LOOPS] = lk.estimate_loops
        p[K_SETTLE_MAX] = lk.settle_loops
        p[K_EST_EVERY] = 1.0 if config.precision_nm is None else 0.0
    if config.probe is None and config.turn == "cw":
        p[K_CLOCKWISE] = 1.0  # no probe: clockwise from the start (with one: after it)
    return p


def climb_state(config: ClimbConfig) -> np.ndarray:
    """Initial state of the compiled climb: at the seed, dwelling (or climbing without a probe)."""
    x0, y0 = config.start_nm
    s = controller_state(
        x0,
        y0,
        config.heading_rad,
        N_CLIMB_STATE,
        dac_lsb_nm=config.dac_lsb_nm,
        dac_zero_nm=config.dac_zero_nm,
    )
    s[S_PHASE] = PH_DWELL if config.probe is not None else PH_CLIMB
    s[C_LOOP_H0] = config.heading_rad
    return s


def heading_grid(n: int) -> np.ndarray:
    """``n`` initial headings evenly spread over [0, 2 pi), rad."""
    return np.arange(n) * (2.0 * math.pi / n)
