"""The control laws, the dS/dt estimator and gain design (paper: Baronov & Baillieul).

Pure math.  The laws steer a unicycle moving at constant speed ``V`` (nm/s) using only the
height samples under the tip:

* ascend (eq. 11): ``omega = K1 (1 - K2 dS/dt)``; descend: the same law on ``-S``;
* moving source (eq. 28): ``omega = K1 Theta1 (1 - K2 Theta2 dS/dt)``;
* known gradient magnitude (eq. 25): ``omega = K1 (1 - dS/dt / (V M))``.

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
    "ControllerConfig",
    "GainCheck",
    "Gains",
    "check_gains",
    "design_gains",
    "estimator_alpha",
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
