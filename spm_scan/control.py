"""The control laws, the dS/dt estimator and gain design (paper: Baronov & Baillieul).

Pure math.  The laws steer a unicycle moving at constant speed ``V`` (nm/s) using only the
height samples under the tip:

* ascend (eq. 11): ``omega = K1 (1 - K2 dS/dt)``; descend: the same law on ``-S``;
* moving source (eq. 28): ``omega = K1 Theta1 (1 - K2 Theta2 dS/dt)``;
* known gradient magnitude (eq. 25): ``omega = K1 (1 - dS/dt / (V M))``;
* isoline following -- ours, not the paper's (derived from eq. 10, see
  :func:`check_isoline_gains`): ``omega = side (omega0 - kp e - kd dS/dt - ki int e)``.

All three are ``omega = A (1 - B * sign * dS/dt)``; :func:`law_coefficients` maps each law
and its gains to ``(A, B)`` in one place, and the compiled tick loop evaluates
:func:`omega_rad_s`.

Units: K1 in rad/s, K2 in s/nm, dS/dt in nm/s, heights in nm, V in nm/s, sigma in nm/nm
(a slope), eta in 1/nm (a curvature).  With tip speed V the paper's unit-speed bounds
become (Theorem 1) ``K1 >= Theta sqrt(2) V eta`` and ``K2 >= (1 + V eta / K1) / (V sigma)``;
Corollary 1's limit orbit has radius ``V / K1``; Proposition 1 asks
``Theta1 >= Theta (1 + Vmax)^2`` and ``Theta2 >= (Theta1 + Vmax) / (Theta1 (1 - Vmax))``
with ``Vmax`` the source speed as a fraction of V.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from numba import njit

from spm_scan.errors import ConfigError, check_finite, check_positive

__all__ = [
    "LAWS",
    "ContourConfig",
    "ControllerConfig",
    "GainCheck",
    "Gains",
    "check_gains",
    "check_isoline_gains",
    "design_gains",
    "estimator_alpha",
    "isoline_bandwidth_rad_s",
    "isoline_gains",
    "isoline_omega_rad_s",
    "law_coefficients",
    "omega_rad_s",
    "orbit_radius_nm",
    "tracking_thetas",
]

LAWS = ("ascend", "descend", "track", "known-gradient")


# --------------------------------------------------------------------------------------
# compiled scalar pieces (called inside tick loops)
# --------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def omega_rad_s(a_rad_s: float, b_s_nm: float, sign: float, dsdt_nm_s: float) -> float:
    """Turn rate ``A (1 - B sign dS/dt)``, rad/s (``sign = -1`` descends)."""
    return a_rad_s * (1.0 - b_s_nm * sign * dsdt_nm_s)


@njit(cache=True, inline="always")
def estimate_dsdt(
    z_nm: float, z_prev_nm: float, d_prev_nm_s: float, alpha: float, dt_s: float
) -> float:
    """One step of the causal dS/dt estimator: a first-order low-pass of the finite difference.

    ``d_k = d_{k-1} + alpha ((z_k - z_{k-1}) / dt - d_{k-1})`` with
    ``alpha = 1 - exp(-dt / tau)`` (see :func:`estimator_alpha`); ``alpha = 1`` is the raw
    finite difference.
    """
    return d_prev_nm_s + alpha * ((z_nm - z_prev_nm) / dt_s - d_prev_nm_s)


def estimator_alpha(tau_s: float, dt_s: float) -> float:
    """Low-pass coefficient ``1 - exp(-dt/tau)`` (exact discretisation); ``tau = 0`` gives 1."""
    check_positive("estimator_tau_s", tau_s, allow_zero=True)
    check_positive("dt_s", dt_s)
    return 1.0 if tau_s == 0 else 1.0 - math.exp(-dt_s / tau_s)


# --------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Gains:
    """Gains of the reactive law.

    Attributes
    ----------
    k1_rad_s : float
        K1, rad/s (sets the orbit radius ``V / K1``).
    k2_s_nm : float
        K2, s/nm (the trapping region regulates dS/dt toward ``1 / K2``).
    theta1, theta2 : float
        Proposition 1's factors for the moving-source law (1 for the plain law).
    known_slope : float
        Known gradient magnitude M (a slope, nm/nm) for law (25) (0: unused).
    """

    k1_rad_s: float
    k2_s_nm: float
    theta1: float = 1.0
    theta2: float = 1.0
    known_slope: float = 0.0

    def __post_init__(self) -> None:
        check_positive("k1_rad_s", self.k1_rad_s)
        check_positive("k2_s_nm", self.k2_s_nm)
        check_positive("theta1", self.theta1)
        check_positive("theta2", self.theta2)
        check_positive("known_slope", self.known_slope, allow_zero=True)


@dataclass(frozen=True, kw_only=True)
class ControllerConfig:
    """Everything the reactive controller needs: law, gains, speed, period, estimator.

    Attributes
    ----------
    law : str
        One of :data:`LAWS`.
    gains : Gains
        The law's gains.
    speed_nm_s : float
        Tip speed V, nm/s.
    dt_s : float
        Control period, s.
    estimator_tau_s : float
        Time constant of the dS/dt low-pass, s (0: raw finite difference).
    """

    law: str = "ascend"
    gains: Gains = field(default_factory=lambda: Gains(k1_rad_s=1.0, k2_s_nm=1.0))
    speed_nm_s: float = 1.0
    dt_s: float = 1e-3
    estimator_tau_s: float = 0.0

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise ConfigError(f"law: expected one of {', '.join(LAWS)}, got {self.law!r}")
        check_positive("speed_nm_s", self.speed_nm_s)
        check_positive("dt_s", self.dt_s)
        check_positive("estimator_tau_s", self.estimator_tau_s, allow_zero=True)
        if self.law == "known-gradient" and self.gains.known_slope <= 0:
            raise ConfigError("known_slope: the known-gradient law (25) needs M > 0, got 0")
        # the unicycle must turn well below the control rate, else the discrete loop aliases
        turn = self.coefficients()[0] * self.dt_s
        if turn > 0.5:
            raise ConfigError(
                f"dt_s: K1*dt = {turn:.3g} rad per tick is too coarse (expected <= 0.5); "
                f"lower dt_s or K1"
            )

    @property
    def orbit_radius_nm(self) -> float:
        """Corollary 1's limit-orbit radius ``V / A`` (A = K1, or K1 Theta1 when tracking), nm."""
        return orbit_radius_nm(self.speed_nm_s, self.coefficients()[0])

    @property
    def loop_period_s(self) -> float:
        """Period of one orbit, ``2 pi / A``, s (exact for any closed orbit)."""
        return 2.0 * math.pi / self.coefficients()[0]

    def coefficients(self) -> tuple[float, float, float]:
        """``(A, B, sign)`` of ``omega = A (1 - B sign dS/dt)``."""
        return law_coefficients(self.law, self.gains, self.speed_nm_s)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        a, b, s = self.coefficients()
        d.update(
            a_rad_s=a,
            b_s_nm=b,
            sign=s,
            orbit_radius_nm=self.orbit_radius_nm,
            estimator="first-order low-pass (time constant estimator_tau_s) of the finite difference",
        )
        return d


def law_coefficients(law: str, gains: Gains, speed_nm_s: float) -> tuple[float, float, float]:
    """Map a law and its gains to ``(A, B, sign)`` of ``omega = A (1 - B sign dS/dt)``.

    ``ascend``: ``(K1, K2, +1)``; ``descend``: ``(K1, K2, -1)`` (eq. 11 on ``-S``);
    ``track``: ``(K1 Theta1, K2 Theta2, +1)`` (eq. 28); ``known-gradient``:
    ``(K1, 1 / (V M), +1)`` (eq. 25 at speed V, where ``dS/dt`` peaks at ``V M``).
    """
    if law == "ascend":
        return gains.k1_rad_s, gains.k2_s_nm, 1.0
    if law == "descend":
        return gains.k1_rad_s, gains.k2_s_nm, -1.0
    if law == "track":
        return gains.k1_rad_s * gains.theta1, gains.k2_s_nm * gains.theta2, 1.0
    if law == "known-gradient":
        return gains.k1_rad_s, 1.0 / (speed_nm_s * gains.known_slope), 1.0
    raise ConfigError(f"law: expected one of {', '.join(LAWS)}, got {law!r}")


# --------------------------------------------------------------------------------------
# gain design from the field's geometry
# --------------------------------------------------------------------------------------
def orbit_radius_nm(speed_nm_s: float, k1_rad_s: float) -> float:
    """Corollary 1: the limit orbit's radius ``V / K1``, nm."""
    return check_positive("speed_nm_s", speed_nm_s) / check_positive("k1_rad_s", k1_rad_s)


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
# isoline (contour) following -- OUR law, derived from the paper's framework (eq. 10);
# the authors' own isoline law is in their earlier paper [1], which we do not have.
# --------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def isoline_omega_rad_s(
    error_nm: float,
    dsdt_nm_s: float,
    integral_nm_s: float,
    side: float,
    omega0_rad_s: float,
    kp_rad_s_nm: float,
    kd_rad_nm: float,
    ki_rad_s2_nm: float,
    omega_max_rad_s: float,
) -> float:
    """Turn rate of our isoline-following law (not the paper's), rad/s.

    ``omega = side (omega0 - kp e - kd dS/dt - ki int e dt)``, clipped to
    ``|omega| <= omega_max``, with ``e = S - c`` the measured height minus the level (nm),
    ``dS/dt`` the causal estimate (nm/s), ``int e dt`` in nm s.  ``side = +1`` keeps the
    higher ground on the left (counter-clockwise around a peak), ``-1`` on the right;
    ``omega0`` is the feed-forward turn toward the higher side (``V kappa`` on a contour of
    curvature ``kappa``; 0: left to the integral).  Derivation and conditions:
    :func:`check_isoline_gains`; gains: :func:`isoline_gains`.
    """
    w = side * (
        omega0_rad_s - kp_rad_s_nm * error_nm - kd_rad_nm * dsdt_nm_s - ki_rad_s2_nm * integral_nm_s
    )
    return min(max(w, -omega_max_rad_s), omega_max_rad_s)


@njit(cache=True)
def isoline_gains(
    slope: float, speed_nm_s: float, bandwidth_rad_s: float
) -> tuple[float, float, float]:
    """``(kp, kd, ki)`` placing the linearised error dynamics' three poles at ``-wn`` for slope ``sigma``.

    ``(s + wn)^3 = s^3 + V sigma kd s^2 + V sigma kp s + V sigma ki``:
    ``kd = 3 wn / (V sigma)`` (rad/nm), ``kp = 3 wn^2 / (V sigma)`` (rad/s/nm),
    ``ki = wn^3 / (V sigma)`` (rad/s^2/nm).
    """
    g = speed_nm_s * slope
    wn = bandwidth_rad_s
    return 3.0 * wn * wn / g, 3.0 * wn / g, wn * wn * wn / g


def isoline_bandwidth_rad_s(
    speed_nm_s: float, eta_per_nm: float, dt_s: float, estimator_tau_s: float = 0.0
) -> float:
    """The isoline loop's bandwidth ``wn = 4 V eta``, capped at ``0.05 / dt`` and ``0.25 / tau``, rad/s.

    ``4 V eta``: the lateral error settles within a quarter of the shortest radius of
    curvature ``1/eta`` of the contour, so curvature changes are tracked.  The caps keep the
    discrete loop (period ``dt``) close to the continuous one and the dS/dt low-pass
    (time constant ``tau``) from adding more than about 14 degrees of phase lag at ``wn``
    (the linear analysis ignores that lag; measured: stable at ``tau wn = 0.2`` and 0.25,
    limit-cycling at 0.4).
    """
    check_positive("speed_nm_s", speed_nm_s)
    check_positive("eta_per_nm", eta_per_nm)
    check_positive("dt_s", dt_s)
    check_positive("estimator_tau_s", estimator_tau_s, allow_zero=True)
    wn = min(4.0 * speed_nm_s * eta_per_nm, 0.05 / dt_s)
    return min(wn, 0.25 / estimator_tau_s) if estimator_tau_s > 0 else wn


def check_isoline_gains(
    kp_rad_s_nm: float,
    kd_rad_nm: float,
    ki_rad_s2_nm: float,
    *,
    sigma: float,
    eta: float,
    speed_nm_s: float,
) -> tuple[str, ...]:
    """The conditions under which our isoline law is locally stable; one sentence per failure.

    Along the contour ``S = c`` (paper eq. 10 at speed V, ``psi`` the heading minus the
    tangent with the higher side on the left): ``de/dt = V M sin psi`` and
    ``dpsi/dt = omega - V kappa_S cos psi - V kappa_Q sin psi``.  Linearised with the law
    and differentiated once:
    ``e''' + (V M kd + V kappa_Q) e'' + V M kp e' + V M ki e = V M d/dt (omega0 - V kappa_S)``.
    Routh-Hurwitz for every ``M >= sigma`` and ``|kappa_Q| <= eta``: ``kd > eta / sigma``,
    ``kp > 0``, ``ki > 0`` and ``ki < kp V (sigma kd - eta)``.  The right side vanishes on a
    contour of constant curvature: the integral removes the steady error
    ``(omega0 - V kappa_S) / kp`` that PD alone leaves.
    """
    v = check_positive("speed_nm_s", speed_nm_s)
    out: list[str] = []
    if not sigma > 0:
        out.append(
            "Assumption violated: the gradient vanishes on the contour (|grad S| >= sigma > 0 "
            "fails: flat region), the level cannot be sensed there"
        )
        return tuple(out)
    if not math.isfinite(eta):
        out.append("contour curvature unbounded (eta = inf): the contour has a corner or a cusp")
        return tuple(out)
    if not kp_rad_s_nm > 0:
        out.append(f"kp = {kp_rad_s_nm:.4g} rad/s/nm: expected > 0")
    if not ki_rad_s2_nm > 0:
        out.append(f"ki = {ki_rad_s2_nm:.4g} rad/s^2/nm: expected > 0 (no integral action)")
    if not kd_rad_nm > eta / sigma:
        out.append(f"kd = {kd_rad_nm:.4g} rad/nm: expected > eta/sigma = {eta / sigma:.4g}")
    ki_max = kp_rad_s_nm * v * (sigma * kd_rad_nm - eta)
    if not ki_rad_s2_nm < ki_max:
        out.append(
            f"ki = {ki_rad_s2_nm:.4g} rad/s^2/nm: Routh-Hurwitz needs ki < kp V (sigma kd - eta) = {ki_max:.4g}"
        )
    return tuple(out)


@dataclass(frozen=True, kw_only=True)
class ContourConfig:
    """Our isoline-following controller (not the paper's) and its approach to the level.

    The tip first approaches the level with the paper's law (eq. 11: ascend when it starts
    below the level, descend above), then, from the first sample past the level, follows it
    with :func:`isoline_omega_rad_s`.  The gains are placed by :func:`isoline_gains` at that
    switch, from the slope the instrument measured on one probe loop at the turn rate K1
    (radius ``r = V / K1``) across the level: ``sigma = slope_fraction * (z_max - z_min) / (2 r)``,
    unless ``slope`` is given (see :func:`spm_scan.engine.contour_tick`).

    Attributes
    ----------
    level_nm : float
        The contour's height c, nm.
    side : int
        +1: higher ground on the left (counter-clockwise around a peak); -1: on the right.
    bandwidth_rad_s : float
        wn of the linearised error dynamics (see :func:`isoline_bandwidth_rad_s`), rad/s.
    omega0_rad_s : float
        Feed-forward turn toward the higher side, rad/s (0: the integral finds it).
    omega_max_rad_s : float or None
        Turn-rate limit, rad/s (None: ``0.25 / dt``).
    slope : float
        Gradient magnitude sigma on the contour for the gain design, nm/nm (0: measured).
    slope_fraction : float
        With a measured slope: the fraction of it designed for (margin against a steeper
        crossing than the rest of the contour), in (0, 1].
    approach_k1_rad_s, approach_k2_s_nm : float
        Gains of the approach law (eq. 11).
    speed_nm_s, dt_s, estimator_tau_s : float
        Tip speed, control period, dS/dt low-pass time constant (as :class:`ControllerConfig`).
    """

    level_nm: float
    side: int = 1
    bandwidth_rad_s: float
    omega0_rad_s: float = 0.0
    omega_max_rad_s: float | None = None
    slope: float = 0.0
    slope_fraction: float = 0.5
    approach_k1_rad_s: float
    approach_k2_s_nm: float
    speed_nm_s: float
    dt_s: float = 1e-3
    estimator_tau_s: float = 0.0

    def __post_init__(self) -> None:
        check_finite("level_nm", self.level_nm)
        if self.side not in (1, -1):
            raise ConfigError(f"side: expected +1 (higher on the left) or -1, got {self.side!r}")
        check_positive("bandwidth_rad_s", self.bandwidth_rad_s)
        check_finite("omega0_rad_s", self.omega0_rad_s)
        check_positive("slope", self.slope, allow_zero=True)
        if not (math.isfinite(self.slope_fraction) and 0 < self.slope_fraction <= 1):
            raise ConfigError(
                f"slope_fraction: expected a number in (0, 1], got {self.slope_fraction!r}"
            )
        check_positive("speed_nm_s", self.speed_nm_s)
        check_positive("dt_s", self.dt_s)
        check_positive("estimator_tau_s", self.estimator_tau_s, allow_zero=True)
        # the approach law is validated by ControllerConfig (turn per tick)
        self.approach_controller()
        if self.bandwidth_rad_s * self.dt_s > 0.1:
            raise ConfigError(
                f"bandwidth_rad_s: wn*dt = {self.bandwidth_rad_s * self.dt_s:.3g} is too coarse "
                "for the discrete loop (expected <= 0.1); lower it or dt_s"
            )
        if self.omega_max_rad_s is not None:
            check_positive("omega_max_rad_s", self.omega_max_rad_s)
            if self.omega_max_rad_s * self.dt_s > 0.5:
                raise ConfigError(
                    f"omega_max_rad_s: {self.omega_max_rad_s:g} rad/s turns "
                    f"{self.omega_max_rad_s * self.dt_s:.3g} rad per tick (expected <= 0.5)"
                )

    @property
    def omega_limit_rad_s(self) -> float:
        """The turn-rate limit in force, rad/s."""
        return self.omega_max_rad_s if self.omega_max_rad_s is not None else 0.25 / self.dt_s

    def approach_controller(self) -> ControllerConfig:
        """The eq. (11) controller of the approach (its sign is chosen from the first height)."""
        return ControllerConfig(
            law="ascend",
            gains=Gains(k1_rad_s=self.approach_k1_rad_s, k2_s_nm=self.approach_k2_s_nm),
            speed_nm_s=self.speed_nm_s,
            dt_s=self.dt_s,
            estimator_tau_s=self.estimator_tau_s,
        )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.update(
            law="isoline (ours): omega = side (omega0 - kp e - kd dS/dt - ki int e dt), e = S - c",
            omega_limit_rad_s=self.omega_limit_rad_s,
            gains_rule="triple pole at -wn for the slope sigma: kd = 3 wn/(V sigma), "
            "kp = 3 wn^2/(V sigma), ki = wn^3/(V sigma)",
        )
        return d
