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

The per-tick work is compiled (:func:`~spm_scan.engine.atom_tick.atom_track_tick`, the
kernel's tick, :mod:`spm_scan.engine.kernel`), so the planner runs on any stage through
:func:`~spm_scan.engine.kernel.run_block` (compiled by the stage where it can, one call per
tick over CAN; the rows are bit-identical) and on the batch engine
(:func:`~spm_scan.engine.swarm.run_climbs`).  Blocks end exactly where the planner must act
(the probe's end, the test's end, the estimate's end), never in between.

Rows are :data:`spm_scan.base.rows.ROW`; ``heading_rad`` is the direction of the set-point's
last move (unwrapped) and ``dsdt_nm_s`` the raw height difference per control period (the
tracker has no dS/dt estimator; recorded for the row schema).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from spm_scan.base.errors import ConfigError, check_finite, check_positive
from spm_scan.control.design import ORBIT_BANDWIDTH_FRACTION, ORBIT_MIN_DAC_STEPS, dac_too_coarse
from spm_scan.control.probe import ProbeConfig, ProbeMeasurement
from spm_scan.engine.atom_tick import (
    N_ATOM_PARAMS,
    N_ATOM_STATE,
    P_DELTA,
    P_DPHI,
    P_EPS,
    P_EPS_NOISE,
    P_FORGET,
    P_KCONV,
    P_LOOP_GAIN,
    P_MAX_STEP,
    P_MU_MAX,
    P_NAVG,
    P_NPER,
    P_RADIUS,
    P_RULE,
    P_SCHED_Z,
    P_SCHEDULED,
    P_SIGMA_G,
    P_TEST_PERIODS,
    PH_AVERAGE,
    PH_TEST,
    PH_TRACK,
    S_AVG_GX,
    S_AVG_GY,
    S_AVG_N,
    S_AVG_SX,
    S_AVG_SY,
    S_BAD_FITS,
    S_CONV_ROWS,
    S_CSX,
    S_CSY,
    S_CTX,
    S_CTY,
    S_HAVE_G,
    S_HHAT,
    S_J,
    S_MU,
    S_PERIODS,
    S_SATURATED,
    S_STREAK,
    S_TEST_CX,
    S_TEST_CY,
    S_TEST_K,
    TEST_PATTERN_PERIODS,
    atom_track_tick,
    start_dither,
)
from spm_scan.engine.kernel import (
    P_SIGN,
    PENDING_DESIGN,
    PENDING_ESTIMATED,
    PENDING_TESTED,
    PH_DWELL,
    PH_PROBE,
    S_PHASE,
    S_TICKS,
    CompiledPlanner,
    controller_state,
    prefix_params,
)
from spm_scan.engine.lock import (
    H_T,
    H_X,
    H_Y,
    H_Z,
    History,
    LockResult,
    extremum_test,
)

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
    "GainDesign",
    "atom_track_params",
    "atom_track_state",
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
        if dac_too_coarse(self.dither_radius_nm, lsb):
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
            # the climb's dwell and test loop; the loop starts at the seed (not centred), so
            # that the dither circle drawn from its end is the tracker's own, as tuned
            else ProbeConfig(dwell_ticks=64, loop_radius_nm=PROBE_LOOP_PX * px, centred=False),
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
        return self.probe.ticks(self.speed_nm_s, self.dt_s)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["start_nm"] = list(self.start_nm)
        d["radius_drawn_nm"] = self.radius_drawn_nm
        d["period_ticks"] = self.period_ticks
        return d


def atom_track_params(config: AtomTrackConfig) -> np.ndarray:
    """Parameter vector of the compiled tracker (:func:`~spm_scan.engine.atom_tick.atom_track_tick`)."""
    c = config
    p = prefix_params(
        N_ATOM_PARAMS,
        speed_nm_s=c.speed_nm_s,
        dt_s=c.dt_s,
        alpha=-1.0,  # the tracker has no dS/dt estimator: the raw difference (the row's)
        dac=(c.dac_lsb_nm, c.dac_zero_nm),
        probe=c.probe,
        law=(0.0, 0.0, 1.0 if c.extremum == "max" else -1.0),  # P_SIGN: +1 maximum, -1 minimum
    )
    n = c.period_ticks
    r = c.radius_drawn_nm
    p[P_RADIUS] = r
    p[P_NPER] = n
    p[P_DPHI] = 2.0 * math.pi / n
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
    x0, y0 = c.start_nm
    s = controller_state(
        x0, y0, c.heading_rad, N_ATOM_STATE, dac_lsb_nm=c.dac_lsb_nm, dac_zero_nm=c.dac_zero_nm
    )
    if c.probe is not None:
        s[S_PHASE] = PH_DWELL
    else:
        s[S_MU] = float(c.fixed_gain_nm or 0.0)
        start_dither(s, c.radius_drawn_nm, (0.0, 0.0))
    return s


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
    with ``stop="lock"``); ``lock`` is the running estimate from the convergence on.  Its
    events: ``probe`` (after the probe), ``test`` (each extremum test of the ``extremum``
    rule) and, at the end, ``atom_tracking`` (the gain and the counters).
    """

    tick = staticmethod(atom_track_tick)
    history: History

    def __init__(self, config: AtomTrackConfig) -> None:
        super().__init__(atom_track_state(config), atom_track_params(config))
        self.config = config
        self.probe_result: ProbeMeasurement | None = None
        self.gain_design: GainDesign | None = None
        self._test_curvature = math.nan
        self._test_z = math.nan
        # the rows the planner looks back on: the probe's, the test pattern's
        test = TEST_PATTERN_PERIODS * config.period_ticks + 16 if config.rule == "extremum" else 0
        self.history = History(max(config.probe_ticks()[1], test, 1))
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
            return self.probe_block()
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
    def mu_nm(self) -> float:
        """The integral gain in use, nm of centre move per unit slope."""
        return float(self.cstate[S_MU])

    @property
    def periods(self) -> int:
        """Whole dither periods completed."""
        return int(self.cstate[S_PERIODS])

    def on_pending(self, code: int) -> None:
        """What the tick asked for at the end of this block."""
        if code == PENDING_DESIGN:
            self._after_probe()
        elif code == PENDING_TESTED:
            self._decide()
        elif code == PENDING_ESTIMATED:
            self.final_lock = self._estimate(final=True)
            self._final = True

    # the steps -------------------------------------------------------------------------
    def _after_probe(self) -> None:
        cfg = self.config
        cs, cp = self.cstate, self.cparams
        pm = self.measure_probe()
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
        start_dither(cs, r, (mx, my))

    def _decide(self) -> None:
        cfg = self.config
        cs, cp = self.cstate, self.cparams
        n = int(cp[P_NPER]) * TEST_PATTERN_PERIODS
        rows = self.history.last(n)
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
        self.record_test(float(rows[-1, H_T]), test)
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
        """``atom_tracking``: the gain, the counters, the averaged gradient
        (``/entry/atom_tracking``)."""
        cs = self.cstate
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
        return [("atom_tracking", at)]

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
