"""Gain design from the field's geometry: Theorem 1 at tip speed V, Proposition 1's Theta1 and
Theta2 for a moving source, and the checks that name the bound or assumption that fails.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from spm_scan.base.errors import ConfigError, check_finite, check_positive
from spm_scan.control.laws import Gains

__all__ = [
    "APPROACH_KAPPA",
    "APPROACH_LOOPS",
    "CURVING_ORBIT_SCALE",
    "FINE_RESIDUAL",
    "FINE_SHRINK",
    "FINE_Z",
    "LOCK_SHRINK",
    "ClimbDesign",
    "GainCheck",
    "check_gains",
    "dac_too_coarse",
    "design_climb",
    "design_gains",
    "orbit_drawable",
    "orbit_speed_limit_nm_s",
    "theorem1_region",
    "tracking_thetas",
]


def design_gains(
    *,
    sigma: float,
    eta: float,
    speed_nm_s: float,
    theta: float = 1.05,
    orbit_radius_nm: float | None = None,
) -> Gains:
    """Gains satisfying Theorem 1 for a field with bounds ``sigma`` and ``eta``.

    Parameters
    ----------
    sigma : float
        Gradient lower bound (nm/nm) outside the extremum's neighbourhood (Assumption 1).
    eta : float
        Curvature bound (1/nm) of isolines and streamlines there (Assumption 2).
    speed_nm_s : float
        Tip speed V.
    theta : float
        Theorem 1's margin ``Theta > 1``, ``Theta - 1 << 1``.
    orbit_radius_nm : float, optional
        Desired orbit radius; K1 is raised to ``V / r`` if that exceeds the bound (a
        smaller orbit), never lowered below the bound.

    Returns
    -------
    Gains
        ``K1 = max(Theta sqrt(2) V eta, V / r)`` and ``K2 = Theta (1 + V eta / K1) / (V sigma)``.
    """
    check_positive("sigma", sigma)
    check_positive("eta", eta)
    check_positive("speed_nm_s", speed_nm_s)
    if not theta > 1:
        raise ConfigError(f"theta: expected Theta > 1, got {theta}")
    k1 = theta * math.sqrt(2.0) * speed_nm_s * eta
    if orbit_radius_nm is not None:
        k1 = max(k1, speed_nm_s / check_positive("orbit_radius_nm", orbit_radius_nm))
    k2 = theta * (1.0 + speed_nm_s * eta / k1) / (speed_nm_s * sigma)
    return Gains(k1_rad_s=k1, k2_s_nm=k2)


def tracking_thetas(vmax_fraction: float, theta: float = 1.05) -> tuple[float, float]:
    """Proposition 1's ``(Theta1, Theta2)`` for a source moving at ``Vmax = vmax_fraction * V``.

    ``Theta1 = Theta (1 + Vmax)^2`` (39), ``Theta2 = Theta (Theta1 + Vmax) / (Theta1 (1 - Vmax))``
    (40, with the same margin).
    """
    v = check_finite("vmax_fraction", vmax_fraction)
    if not 0 <= v < 1:
        raise ConfigError(
            f"vmax_fraction: Proposition 1 needs the source slower than the tip, 0 <= Vmax/V < 1, got {v}"
        )
    th1 = theta * (1.0 + v) ** 2
    th2 = theta * (th1 + v) / (th1 * (1.0 - v))
    return th1, th2


def check_drift_admissible(drift_nm_s: float, vmax_nm_s: float, speed_nm_s: float) -> None:
    """Proposition 1 (Assumption 3) at tip speed V: the source speed ``Vt < Vmax < V``.

    Raises
    ------
    ConfigError
        Naming both numbers of the violated inequality.
    """
    vt = check_positive("drift speed (nm/s)", drift_nm_s, allow_zero=True)
    vmax = check_positive("vmax_nm_s", vmax_nm_s, allow_zero=True)
    v = check_positive("speed_nm_s", speed_nm_s)
    if not vt < v:
        raise ConfigError(
            f"drift {vt:.4g} nm/s is not below the tip speed V = {v:.4g} nm/s: Proposition 1 "
            "needs drift < Vmax < V (raise --speed-nm-s)"
        )
    if not vmax < v:
        raise ConfigError(
            f"vmax_nm_s: Proposition 1 needs Vmax below the tip speed V = {v:.4g} nm/s, got {vmax:.4g} nm/s"
        )
    if not vt < vmax:
        raise ConfigError(
            f"drift {vt:.4g} nm/s exceeds Vmax {vmax:.4g} nm/s of Proposition 1 at tip speed "
            f"V = {v:.4g} nm/s (expected drift < Vmax < V)"
        )


def default_vmax_nm_s(drift_nm_s: float, speed_nm_s: float) -> float:
    """Proposition 1's Vmax for an expected drift speed: twice it, at least 1 % of V, below V.

    ``min(max(2 Vt, 0.01 V), (Vt + V) / 2)``, nm/s: a margin over the drift without a larger
    Theta1, Theta2 (a smaller, stiffer orbit) than the drift needs.
    """
    vt = check_positive("drift speed (nm/s)", drift_nm_s, allow_zero=True)
    v = check_positive("speed_nm_s", speed_nm_s)
    return min(max(2.0 * vt, 0.01 * v), 0.5 * (vt + v))


@dataclass(frozen=True, kw_only=True)
class GainCheck:
    """Result of :func:`check_gains`: the bounds and which of them fail.

    Attributes
    ----------
    k1_min_rad_s, k2_min_s_nm : float
        Theorem 1's lower bounds for the given field and speed.
    violations : tuple of str
        One sentence per violated bound or assumption (empty: all hold).
    """

    k1_min_rad_s: float
    k2_min_s_nm: float
    violations: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.violations


def check_gains(
    gains: Gains,
    *,
    sigma: float,
    eta: float,
    speed_nm_s: float,
    theta: float = 1.0,
    flat_fraction: float = 0.0,
) -> GainCheck:
    """Check Theorem 1's bounds (12, 13) and the assumptions behind them.

    Reports, in words a user can act on, each failure: Assumption 1 (``sigma = 0`` or part of
    the region flat: the tip only circles there), Assumption 2 (unbounded curvature), K1 below
    (12), K2 below (13).
    """
    v = check_positive("speed_nm_s", speed_nm_s)
    out: list[str] = []
    if not sigma > 0:
        out.append(
            "Assumption 1 fails: the gradient has no positive lower bound in the region "
            "(flat areas); the tip circles there instead of climbing"
        )
    elif flat_fraction > 0:
        out.append(
            f"Assumption 1 fails on {100 * flat_fraction:.1f}% of the region (flat): "
            "from there the tip circles instead of climbing"
        )
    if not math.isfinite(eta):
        out.append("Assumption 2 fails: the curvature of isolines/streamlines is unbounded")
    k1_min = theta * math.sqrt(2.0) * v * eta if math.isfinite(eta) else math.inf
    k1 = gains.k1_rad_s
    k2_min = (1.0 + v * eta / k1) / (v * sigma) if sigma > 0 and math.isfinite(eta) else math.inf
    if k1 < k1_min:
        out.append(
            f"K1 = {k1:.4g} rad/s is below Theorem 1's bound (12) Theta*sqrt(2)*V*eta = {k1_min:.4g}"
        )
    if gains.k2_s_nm < k2_min:
        out.append(
            f"K2 = {gains.k2_s_nm:.4g} s/nm is below Theorem 1's bound (13) "
            f"(1 + V*eta/K1)/(V*sigma) = {k2_min:.4g}"
        )
    return GainCheck(k1_min_rad_s=k1_min, k2_min_s_nm=k2_min, violations=tuple(out))


# --------------------------------------------------------------------------------------
# the climb's design with noise in it -- OURS (docs/climb.md derives it), from what the
# instrument measured at the seed (spm_scan.control.probe), never from the image
# --------------------------------------------------------------------------------------
#: K2 = CLIMB_KAPPA / (V M0): the trapping region regulates dS/dt to 1/K2 = V M0 / kappa
CLIMB_KAPPA = 2.0
#: the approach: the climbing orbit's K2 follows the slope it meets, K2 = APPROACH_KAPPA / (V M),
#: below 1 so that K2 V M < 1 (no trapping region: the orbit circles and its centre ascends the
#: gradient, which keeps the tip in the basin it starts in; docs/climb.md), at most the designed K2
APPROACH_KAPPA = 0.5
#: where the probe measures the steepest-ascent path through the seed curving significantly
#: (``ProbeMeasurement.path_turn_side``: a watershed or a neighbour's flank is near), the climbing
#: orbit is drawn at this fraction of r0: an orbit as wide as r0 straddles a watershed a fraction
#: of r0 away and its centre drifts across it (the basin escapes of docs/climb.md, "Staying in
#: the basin"); where the path runs straight (broad, flat tops such as an atom's) r0 stays, since
#: a smaller orbit's tests there need more loops than the budget holds
CURVING_ORBIT_SCALE = 0.75
#: the slope's running mean square averages about this many loops of the climbing orbit
APPROACH_LOOPS = 4.0
#: the heading jitter K1 K2 sigma_z the design allows, rad
JITTER_MAX_RAD = 0.25
#: estimator time constant tau = ESTIMATOR_TURN / K1 (the low-pass lags a quarter radian of turn)
ESTIMATOR_TURN = 0.25
#: the orbit's frequency stays below this fraction of the stage's resonance and z bandwidth
ORBIT_BANDWIDTH_FRACTION = 0.05
#: the smallest orbit the climb draws is at least this many DAC steps in radius
ORBIT_MIN_DAC_STEPS = 4.0
#: the lock's test orbit (and its estimate's, on a top whose curvature the test barely resolves)
#: is ``r0 / LOCK_SHRINK`` by default
LOCK_SHRINK = 2.0
#: where the extremum test resolves the top's curvature by at least ``FINE_Z`` standard errors
#: and its local quadratic leaves a residual of at least ``FINE_RESIDUAL`` times the measured
#: noise (the top departs from a quadratic at the orbit's scale), the estimate's orbit is
#: ``FINE_SHRINK`` times smaller again, with as many times more loops (the same path): there the
#: top's asymmetry, which moves an orbit's centre as ``r^2``, limits the estimate more than the
#: noise does (measured: docs/climb.md, section 6)
FINE_SHRINK = 1.5
FINE_Z = 20.0
FINE_RESIDUAL = 1.3


def dac_too_coarse(radius_nm: float, dac_lsb_nm: float) -> bool:
    """Whether a DAC of step ``dac_lsb_nm`` (0: none) draws an orbit of this radius with fewer
    than ``ORBIT_MIN_DAC_STEPS`` steps in radius."""
    return dac_lsb_nm > 0 and radius_nm < ORBIT_MIN_DAC_STEPS * dac_lsb_nm


def orbit_speed_limit_nm_s(radius_nm: float, bandwidth_hz: float) -> float:
    """The fastest tip speed on an orbit of this radius whose frequency ``V / (2 pi r)`` stays
    below ``ORBIT_BANDWIDTH_FRACTION`` of ``bandwidth_hz`` (the smaller of the stage's resonance
    and the z feedback bandwidth), nm/s."""
    return 2.0 * math.pi * radius_nm * ORBIT_BANDWIDTH_FRACTION * bandwidth_hz


def orbit_drawable(
    radius_nm: float,
    *,
    speed_nm_s: float,
    dt_s: float,
    dac_lsb_nm: float = 0.0,
    stage_f0_hz: float = math.inf,
    z_bandwidth_hz: float = math.inf,
) -> bool:
    """Whether the instrument draws an orbit of this radius at this speed: at least
    ``ORBIT_MIN_DAC_STEPS`` DAC steps in radius, at most half a radian of turn per control
    period, and a frequency below ``ORBIT_BANDWIDTH_FRACTION`` of the stage's resonance and of
    the z feedback bandwidth (the limits the climb's design applies to its test orbit)."""
    if not radius_nm > 0:
        return False
    if dac_too_coarse(radius_nm, dac_lsb_nm):
        return False
    if speed_nm_s * dt_s / radius_nm > 0.5:
        return False
    return speed_nm_s <= orbit_speed_limit_nm_s(radius_nm, min(stage_f0_hz, z_bandwidth_hz))


def lowpass_dsdt_noise_nm_s(noise_nm: float, alpha: float, dt_s: float) -> float:
    """RMS of the dS/dt estimator's output for white height noise (ours, exact).

    The estimator ``d_k = d_{k-1} + alpha ((z_k - z_{k-1}) / dt - d_{k-1})`` driven by white
    noise of RMS ``sigma`` has output RMS ``(alpha / dt) sigma sqrt(2 / (2 - alpha))``
    (``sqrt(2) sigma / dt`` for the raw difference, ``alpha = 1``).
    """
    return alpha / dt_s * noise_nm * math.sqrt(2.0 / (2.0 - alpha))


def theorem1_region(gains: Gains, speed_nm_s: float, theta: float = 1.05) -> tuple[float, float]:
    """The fields on which given gains satisfy Theorem 1: ``(sigma_min, eta_max)``.

    Bounds (12, 13) at tip speed V inverted: ``eta <= K1 / (Theta sqrt(2) V)`` and
    ``|grad S| >= (1 + V eta_max / K1) / (V K2)``.
    """
    v = check_positive("speed_nm_s", speed_nm_s)
    eta_max = gains.k1_rad_s / (theta * math.sqrt(2.0) * v)
    sigma_min = (1.0 + v * eta_max / gains.k1_rad_s) / (v * gains.k2_s_nm)
    return sigma_min, eta_max


@dataclass(frozen=True, kw_only=True)
class ClimbDesign:
    """The climb's speed, gains and estimator, and what they predict (ours: docs/climb.md).

    Attributes
    ----------
    speed_nm_s, dt_s : float
        Tip speed and control period.
    orbit_radius_nm : float
        Radius ``r0 = V / K1`` of the climbing orbit, nm.
    shrink : float
        The test and estimate orbit is ``r0 / shrink``.
    k1_rad_s, k2_s_nm : float
        Gains of law (11).
    estimator_tau_s : float
        dS/dt low-pass time constant.
    k2_limited_by : str
        ``slope`` (``K2 = kappa / (V M0)``) or ``noise`` (the heading-jitter cap).
    k2_approach_s_nm : float
        The climbing orbit's first K2, ``min(K2, approach_kappa / (V M0))``; while it climbs,
        K2 follows the slope it meets, ``approach_kappa / (V M)``, at most ``k2_s_nm`` (the
        test and estimate orbits use ``k2_s_nm``).  0 with given gains (no approach design).
    approach_kappa : float
        ``K2 V M`` held during the approach (< 1: no trapping region).
    heading_jitter_rad : float
        ``K1 K2 sigma_z``: how far one noisy height turns the heading (bounded, not summed).
    climb_rate_nm_s : float
        ``1 / K2``: the rate of climb the trapping region regulates to (Corollary 2).
    dsdt_signal_nm_s, dsdt_noise_nm_s : float
        ``V M0`` at the seed and the estimator's output noise; their ratio is the per-tick SNR
        (small: the orbit itself demodulates over a loop).
    centre_gain_nm_s : float
        ``V^2 K2 / 2``: near the top the orbit centre ascends the gradient at this gain,
        ``dc/dt = (V^2 K2 / 2) grad S`` (converging at ``V^2 K2 h / 2`` for curvature h).
    theorem1_sigma_min, theorem1_eta_max : float
        Theorem 1 holds for these gains wherever ``|grad S| >= sigma_min`` and the curvatures
        stay below ``eta_max`` (:func:`theorem1_region`).
    notes : tuple of str
        What limited the design (speed lowered for the stage, K2 capped by the noise,
        Assumption 1 doubtful at the seed), in words.
    """

    speed_nm_s: float
    dt_s: float
    orbit_radius_nm: float
    shrink: float
    k1_rad_s: float
    k2_s_nm: float
    estimator_tau_s: float
    k2_limited_by: str
    k2_approach_s_nm: float
    approach_kappa: float
    noise_nm: float
    slope: float
    heading_jitter_rad: float
    climb_rate_nm_s: float
    dsdt_signal_nm_s: float
    dsdt_noise_nm_s: float
    centre_gain_nm_s: float
    theorem1_sigma_min: float
    theorem1_eta_max: float
    notes: tuple[str, ...] = ()

    @property
    def gains(self) -> Gains:
        return Gains(k1_rad_s=self.k1_rad_s, k2_s_nm=self.k2_s_nm)

    @property
    def test_radius_nm(self) -> float:
        return self.orbit_radius_nm / self.shrink

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["notes"] = list(self.notes)
        d["test_radius_nm"] = self.test_radius_nm
        d["dsdt_snr_per_tick"] = (
            self.dsdt_signal_nm_s / self.dsdt_noise_nm_s if self.dsdt_noise_nm_s > 0 else math.inf
        )
        return d


def design_climb(
    probe: Any,
    *,
    speed_nm_s: float,
    orbit_radius_nm: float,
    dt_s: float,
    shrink: float = LOCK_SHRINK,
    stage_f0_hz: float = math.inf,
    z_bandwidth_hz: float = math.inf,
    dac_lsb_nm: float = 0.0,
    given: Gains | None = None,
    kappa: float = CLIMB_KAPPA,
    jitter_max_rad: float = JITTER_MAX_RAD,
    approach_kappa: float = APPROACH_KAPPA,
) -> ClimbDesign:
    """Speed, gains and estimator of a climb from what the probe measured (ours).

    ``probe`` is a :class:`spm_scan.control.probe.ProbeMeasurement`.  ``K1 = V / r0``;
    ``K2 = min(kappa / (V M0), jitter_max / (K1 sigma_z))`` with ``M0`` the measured slope
    (at least three of its standard errors) and ``sigma_z`` the measured noise; the dS/dt
    low-pass has ``tau = ESTIMATOR_TURN / K1``.  The tip speed is lowered, if needed, so
    that the small orbit's frequency stays below ``ORBIT_BANDWIDTH_FRACTION`` of the
    stage's resonance and of the z feedback bandwidth.  ``given`` gains replace the
    designed ones (the rest is still reported).

    Raises
    ------
    ConfigError
        The instrument cannot draw the orbit (its DAC step is coarser than the small orbit
        allows) or the probe measured nothing usable.
    """
    check_positive("orbit_radius_nm", orbit_radius_nm)
    check_positive("dt_s", dt_s)
    v = check_positive("speed_nm_s", speed_nm_s)
    notes: list[str] = []
    r1 = orbit_radius_nm / shrink
    if dac_too_coarse(r1, dac_lsb_nm):
        raise ConfigError(
            f"the stage's DAC step {dac_lsb_nm:.3g} nm is too coarse for an orbit of "
            f"{r1:.3g} nm (needs <= {r1 / ORBIT_MIN_DAC_STEPS:.3g} nm): use a scanner matched to "
            "the sample (--plant auto) or a larger --orbit-radius-nm"
        )
    bandwidth = min(stage_f0_hz, z_bandwidth_hz)
    v_max = orbit_speed_limit_nm_s(r1, bandwidth)
    if v > v_max:
        notes.append(
            f"tip speed lowered from {v:.4g} to {v_max:.4g} nm/s: the {r1:.3g} nm orbit must stay "
            f"below {100 * ORBIT_BANDWIDTH_FRACTION:g} % of the stage's {bandwidth:.4g} Hz bandwidth"
        )
        v = v_max
    sigma_z = float(probe.noise_nm)
    if not (math.isfinite(sigma_z) and sigma_z >= 0):
        raise ConfigError(f"probe: the measured height noise is not usable ({sigma_z!r})")
    m_design = max(float(probe.slope), 3.0 * float(probe.slope_se))
    if not probe.slope_significant:
        notes.append(
            f"the slope at the seed ({probe.slope:.3g} +- {probe.slope_se:.2g}) is not above its "
            "noise: Assumption 1 is doubtful here (flat), the tip may only circle"
        )
    k1 = v / orbit_radius_nm
    if given is not None:
        k1, k2, limited = given.k1_rad_s, given.k2_s_nm, "given"
    else:
        k2_slope = kappa / (v * m_design) if m_design > 0 else math.inf
        k2_noise = jitter_max_rad / (k1 * sigma_z) if sigma_z > 0 else math.inf
        k2 = min(k2_slope, k2_noise)
        limited = "slope" if k2_slope <= k2_noise else "noise"
        if not math.isfinite(k2):
            raise ConfigError("probe: neither a slope nor any noise was measured at the seed")
        if limited == "noise":
            notes.append(
                f"K2 capped by the noise: the slope alone asks {k2_slope:.3g} s/nm, the heading "
                f"jitter K1 K2 sigma_z <= {jitter_max_rad:g} rad allows {k2_noise:.3g} s/nm"
            )
    tau = ESTIMATOR_TURN / k1
    alpha = 1.0 - math.exp(-dt_s / tau)
    s1, e1 = theorem1_region(Gains(k1_rad_s=k1, k2_s_nm=k2), v)
    return ClimbDesign(
        speed_nm_s=v,
        dt_s=dt_s,
        orbit_radius_nm=v / k1,
        shrink=shrink,
        k1_rad_s=k1,
        k2_s_nm=k2,
        estimator_tau_s=tau,
        k2_limited_by=limited,
        k2_approach_s_nm=0.0
        if given is not None
        else (min(k2, approach_kappa / (v * m_design)) if m_design > 0 else k2),
        approach_kappa=0.0 if given is not None else approach_kappa,
        noise_nm=sigma_z,
        slope=float(probe.slope),
        heading_jitter_rad=k1 * k2 * sigma_z,
        climb_rate_nm_s=1.0 / k2,
        dsdt_signal_nm_s=v * float(probe.slope),
        dsdt_noise_nm_s=lowpass_dsdt_noise_nm_s(sigma_z, alpha, dt_s),
        centre_gain_nm_s=0.5 * v * v * k2,
        theorem1_sigma_min=s1,
        theorem1_eta_max=e1,
        notes=tuple(notes),
    )
