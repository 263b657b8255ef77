"""What the instrument measures at the seed before it climbs (ours): the height noise and the
local slope, from the instrument's own readings only -- never assumed, never from the image.

The probe is two short moves at the seed:

1. a **dwell**: the set-point held for ``dwell_ticks`` control periods.  The heights then
   differ only by the instrument's noise (and any slow drift, removed by a straight-line
   fit), so their robust spread is the height noise per sample, ``noise_nm``.
2. a **test loop**: one circle of radius ``r_t`` at constant turn rate ``V / r_t``.  Centred
   (the default): the tip first goes straight out ``r_t`` from the seed, then circles the seed,
   so the slope is measured *at the seed* and the climb's first orbit is centred on it (its
   centre of curvature is the seed when the climb starts); not centred: the circle starts at
   the seed, its centre ``r_t`` to the left of the first heading.  A plane fitted to its
   heights over the executed set-points gives the gradient at the loop's centre (on a circle
   a plane fit is the first harmonic: a quadratic field's curvature adds only a constant and a
   second harmonic, which the fit ignores), hence the local slope ``|grad S|`` and its direction.
   The second differences of the loop's heights give a second, independent noise reading
   (``noise_loop_nm``, white noise assumed).
3. the same loop's **second harmonic**: on a circle of radius ``r`` a quadratic field's
   heights are ``c0 + r (gx cos t + gy sin t) + (r^2 / 4) [(Hxx - Hyy) cos 2t + 2 Hxy sin 2t]``,
   so a fit of ``(dx^2 - dy^2) / 2`` and ``dx dy`` measures the Hessian's anisotropic part
   ``d = (Hxx - Hyy) / 2``, ``e = Hxy`` (the trace adds a constant).  That part alone bends the
   steepest-ascent path through the seed: its curvature is ``kappa = n^T H g_hat / |g|`` with
   ``g_hat`` the unit gradient and ``n`` its left normal, ``n^T H g_hat = e cos 2phi - d sin 2phi``
   at the gradient's direction ``phi`` (``path_turn_per_nm``, with its standard error from the
   fit's residual).  ``kappa > 0``: the ascent path curves to the left (docs/climb.md, section 4).

Both use the set-points the controller itself commanded for positions: the stage's position
sensors are noisier than the stage's tracking of a slow circle, and the controller knows its
own commands exactly.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from spm_scan.base.errors import ConfigError, check_positive

__all__ = [
    "MAD_TO_SIGMA",
    "TURN_Z",
    "ProbeConfig",
    "ProbeMeasurement",
    "measure_probe",
    "robust_sigma",
]

#: 1 / Phi^-1(3/4): the median absolute deviation of a normal sample times this is its sigma
MAD_TO_SIGMA = 1.482602218505602

#: the ascent path's turn (``path_turn_per_nm``) counts where it exceeds this many standard errors
TURN_Z = 2.0


@dataclass(frozen=True, kw_only=True)
class ProbeConfig:
    """The probe before a climb.

    Attributes
    ----------
    dwell_ticks : int
        Control periods of the dwell at the seed (noise), >= 16.
    loop_radius_nm : float
        Radius of the test loop (slope), nm.
    loops : float
        Turns of the test loop (>= 1).
    centred : bool
        The loop circles the seed (after a straight move out to its radius); False: it starts
        at the seed.
    """

    dwell_ticks: int = 64
    loop_radius_nm: float
    loops: float = 1.0
    centred: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.dwell_ticks, bool) or not isinstance(self.dwell_ticks, int):
            raise ConfigError(f"probe dwell_ticks: expected an integer, got {self.dwell_ticks!r}")
        if not 16 <= self.dwell_ticks <= 10**6:
            raise ConfigError(
                f"probe dwell_ticks: expected 16 .. 1000000 control periods, got {self.dwell_ticks}"
            )
        check_positive("probe loop_radius_nm", self.loop_radius_nm)
        if not (math.isfinite(self.loops) and 1.0 <= self.loops <= 100.0):
            raise ConfigError(
                f"probe loops: expected a number of turns in [1, 100], got {self.loops!r}"
            )

    def loop_ticks(self, speed_nm_s: float, dt_s: float) -> int:
        """Control periods of the test loop at tip speed V."""
        n = math.ceil(self.loops * 2.0 * math.pi * self.loop_radius_nm / (speed_nm_s * dt_s))
        if n < 16:
            raise ConfigError(
                f"probe: a test loop of radius {self.loop_radius_nm:.4g} nm at {speed_nm_s:.4g} nm/s "
                f"takes {n} control periods of {dt_s:g} s (expected >= 16); lower the speed or dt_s"
            )
        return n

    def ticks(self, speed_nm_s: float, dt_s: float) -> tuple[int, int]:
        """Rows of the dwell, and of the whole probe (dwell, move out, test loop)."""
        d = self.dwell_ticks
        return d, d + self.out_ticks(speed_nm_s, dt_s) + self.loop_ticks(speed_nm_s, dt_s)

    def out_ticks(self, speed_nm_s: float, dt_s: float) -> int:
        """Control periods of the straight move out to the loop's radius (0 when not centred)."""
        if not self.centred:
            return 0
        return max(1, round(self.loop_radius_nm / (speed_nm_s * dt_s)))

    def turn_rate_rad_s(self, speed_nm_s: float) -> float:
        """The test loop's constant turn rate ``V / r_t``, rad/s."""
        return speed_nm_s / self.loop_radius_nm


@dataclass(frozen=True, kw_only=True)
class ProbeMeasurement:
    """What the probe measured.

    Attributes
    ----------
    noise_nm : float
        Height noise per sample (robust sigma of the dwell's detrended heights), nm.
    noise_loop_nm : float
        Second opinion: from the test loop's second differences (white noise assumed), nm.
    z_seed_nm : float
        Median height of the dwell, nm.
    slope : float
        ``|grad S|`` at the test loop's centre (plane fit), nm/nm.
    slope_se : float
        Standard error of ``slope`` from the fit's residuals (at least the measured noise).
    slope_direction_rad : float
        Direction of the gradient (uphill), rad.
    drift_nm_s : float
        Slope of the straight line fitted to the dwell's heights, nm/s (z drift, creep).
    dwell_samples, loop_samples : int
        Samples used.
    hessian_d_per_nm, hessian_e_per_nm : float
        The Hessian's anisotropic part at the loop's centre from the loop's second harmonic:
        ``d = (Hxx - Hyy) / 2`` and ``e = Hxy``, 1/nm (NaN: not measured).
    hessian_aniso_se_per_nm : float
        Standard error of each of ``d`` and ``e`` (the fit's residual, at least the noise), 1/nm.
    path_turn_per_nm : float
        ``n^T H g_hat``, 1/nm: the steepest-ascent path's curvature at the seed times the slope
        (``kappa = path_turn_per_nm / slope``); > 0: the path curves to the left of the gradient.
    path_turn_se_per_nm : float
        Its standard error (the gradient's direction taken as exact), 1/nm.
    """

    noise_nm: float
    noise_loop_nm: float
    z_seed_nm: float
    slope: float
    slope_se: float
    slope_direction_rad: float
    drift_nm_s: float
    dwell_samples: int
    loop_samples: int
    hessian_d_per_nm: float = math.nan
    hessian_e_per_nm: float = math.nan
    hessian_aniso_se_per_nm: float = math.nan
    path_turn_per_nm: float = math.nan
    path_turn_se_per_nm: float = math.nan

    @property
    def slope_significant(self) -> bool:
        """The slope is distinguishable from zero (> 3 standard errors): Assumption 1 holds here."""
        return self.slope > 3.0 * self.slope_se

    @property
    def path_curvature_per_nm(self) -> float:
        """``kappa``: the steepest-ascent path's signed curvature at the seed, 1/nm (> 0: left)."""
        return self.path_turn_per_nm / self.slope if self.slope > 0 else math.nan

    @property
    def path_turn_side(self) -> int:
        """+1 where the ascent path significantly curves left (``TURN_Z`` standard errors),
        -1 right, 0 not significant (or not measured)."""
        t, se = self.path_turn_per_nm, self.path_turn_se_per_nm
        if not (math.isfinite(t) and math.isfinite(se)) or abs(t) <= TURN_Z * se:
            return 0
        return 1 if t > 0 else -1

    def to_dict(self) -> dict[str, Any]:
        return {
            **asdict(self),
            "slope_significant": self.slope_significant,
            "path_curvature_per_nm": self.path_curvature_per_nm,
            "path_turn_side": self.path_turn_side,
        }


def robust_sigma(values: np.ndarray) -> float:
    """``MAD_TO_SIGMA * median(|v - median(v)|)``: a normal sample's sigma, robust to outliers."""
    v = np.asarray(values, float)
    if v.size == 0:
        return math.nan
    return float(MAD_TO_SIGMA * np.median(np.abs(v - np.median(v))))


def measure_probe(
    dwell_t_s: np.ndarray,
    dwell_z_nm: np.ndarray,
    loop_x_nm: np.ndarray,
    loop_y_nm: np.ndarray,
    loop_z_nm: np.ndarray,
) -> ProbeMeasurement:
    """Noise and slope from the probe's readings (arrays in; see the module docstring).

    Parameters
    ----------
    dwell_t_s, dwell_z_nm : ndarray
        Times and heights of the dwell.
    loop_x_nm, loop_y_nm, loop_z_nm : ndarray
        The test loop's set-points and heights.
    """
    t = np.asarray(dwell_t_s, float)
    z = np.asarray(dwell_z_nm, float)
    if z.size < 16 or not np.all(np.isfinite(z)):
        raise ConfigError(f"probe: the dwell gave {z.size} usable heights (expected >= 16 finite)")
    a = np.column_stack([np.ones_like(t), t - t.mean()])
    coef, *_ = np.linalg.lstsq(a, z, rcond=None)
    noise = robust_sigma(z - a @ coef)
    x = np.asarray(loop_x_nm, float)
    y = np.asarray(loop_y_nm, float)
    zl = np.asarray(loop_z_nm, float)
    if zl.size < 16 or not np.all(np.isfinite(zl)):
        raise ConfigError(f"probe: the test loop gave {zl.size} usable heights (expected >= 16)")
    noise_loop = robust_sigma(np.diff(zl, 2)) / math.sqrt(6.0)
    b = np.column_stack([np.ones_like(x), x - x.mean(), y - y.mean()])
    c, *_ = np.linalg.lstsq(b, zl, rcond=None)
    res = zl - b @ c
    s = max(math.hypot(*res) / math.sqrt(max(zl.size - 3, 1)), noise)  # hypot: no overflow
    cov = s * s * np.linalg.inv(b.T @ b)
    gx, gy = float(c[1]), float(c[2])
    slope = math.hypot(gx, gy)
    se = math.sqrt(max(0.5 * (cov[1, 1] + cov[2, 2]), 0.0))
    d, e, aniso_se, turn, turn_se = _second_harmonic(x, y, zl, math.atan2(gy, gx), noise)
    return ProbeMeasurement(
        noise_nm=noise,
        noise_loop_nm=noise_loop,
        z_seed_nm=float(np.median(z)),
        slope=slope,
        slope_se=se,
        slope_direction_rad=math.atan2(gy, gx),
        drift_nm_s=float(coef[1]),
        dwell_samples=int(z.size),
        loop_samples=int(zl.size),
        hessian_d_per_nm=d,
        hessian_e_per_nm=e,
        hessian_aniso_se_per_nm=aniso_se,
        path_turn_per_nm=turn,
        path_turn_se_per_nm=turn_se,
    )


def _second_harmonic(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, phi_rad: float, noise_nm: float
) -> tuple[float, float, float, float, float]:
    """The Hessian's anisotropic part ``(d, e)`` from a loop's heights, its standard error, and
    the ascent path's turn ``n^T H g_hat = e cos 2phi - d sin 2phi`` with its standard error
    (1/nm each).  A fit of ``1, dx, dy, (dx^2 - dy^2) / 2, dx dy`` about the loop's centre (the
    mean set-point); on a circle the trace's share is a constant.  The first harmonic's own fit
    (the slope) is left as it was: on a whole loop the harmonics are orthogonal."""
    dx, dy = x - x.mean(), y - y.mean()
    b = np.column_stack([np.ones_like(x), dx, dy, 0.5 * (dx * dx - dy * dy), dx * dy])
    c, *_ = np.linalg.lstsq(b, z, rcond=None)
    res = z - b @ c
    s = max(math.hypot(*res) / math.sqrt(max(z.size - 5, 1)), noise_nm)
    try:
        cov = s * s * np.linalg.inv(b.T @ b)
    except np.linalg.LinAlgError:
        return (math.nan,) * 5
    d, e = float(c[3]), float(c[4])
    w = np.array([-math.sin(2.0 * phi_rad), math.cos(2.0 * phi_rad)])
    sub = cov[3:5, 3:5]
    turn_var = float(w @ sub @ w)
    aniso_se = math.sqrt(max(0.5 * (sub[0, 0] + sub[1, 1]), 0.0))
    return d, e, aniso_se, float(w @ c[3:5]), math.sqrt(max(turn_var, 0.0))
