"""How a job sets up a climb: the one place where speed, period, orbit, gains and estimator
become a :class:`~spm_scan.engine.climb_config.ClimbConfig` (scan, compare, sweep, contour, demo).

Defaults, in the units of the scan's resolution (the sample's pixel): tip speed
``DEFAULT_SPEED_PX_S`` pixels per second, climbing orbit ``DEFAULT_ORBIT_PX`` pixel, gains
designed from the probe at the seed (docs/climb.md), the statistical lock.  The speed is
lowered where the stage could not draw the small orbit (:func:`plan_speed`), and the climb is
refused where the stage's DAC is too coarse for it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, replace
from typing import Any

from instruments.sim import PlantConfig
from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.control.design import (
    CURVING_ORBIT_SCALE,
    LOCK_SHRINK,
    ORBIT_BANDWIDTH_FRACTION,
    ORBIT_MIN_DAC_STEPS,
    dac_too_coarse,
    orbit_speed_limit_nm_s,
)
from spm_scan.control.laws import LAWS, ControllerConfig, Gains
from spm_scan.control.probe import ProbeConfig
from spm_scan.engine.climb_config import ClimbConfig, check_curving_orbit_scale, check_turn
from spm_scan.engine.lock import LockConfig

__all__ = [
    "DEFAULT_ORBIT_PX",
    "DEFAULT_SPEED_PX_S",
    "ClimbSettings",
    "climb_config",
    "plan_speed",
    "resolved_climb",
]

log = logging.getLogger(__name__)

#: default tip speed, pixels of the scan's resolution per second
DEFAULT_SPEED_PX_S = 25.0
#: default climbing orbit radius, pixels
DEFAULT_ORBIT_PX = 1.0
#: without an image (an external node carries the sample) lengths default to this pixel, nm
PIXEL_WITHOUT_IMAGE_NM = 40.0


@dataclass(frozen=True, kw_only=True)
class ClimbSettings:
    """A climb's settings as a user gives them (every field recorded with the job).

    Attributes
    ----------
    law : str
        ``ascend`` (maxima) or ``descend`` (minima), or ``known-gradient`` with given gains.
    speed_nm_s : float or None
        Tip speed V (None: ``DEFAULT_SPEED_PX_S`` pixels per second, within the stage's
        bandwidth).
    dt_s : float
        Control period.
    orbit_radius_nm : float or None
        Climbing orbit ``r0`` (None: ``DEFAULT_ORBIT_PX`` pixel); ``K1 = V / r0``.
    k1_rad_s, k2_s_nm : float or None
        Given gains (both or neither); None: designed from the probe.
    estimator_tau_s : float or None
        dS/dt low-pass time constant (None: designed, ``0.25 / K1``; 0: raw difference).
    refine : float or None
        The lock's test and estimate orbit is ``r0 / refine``; None (the default): the test's
        is ``r0 / 2`` and the estimate's ``r0 / 3`` where the test resolved the top's curvature
        well and found it departing from a quadratic at that scale
        (:class:`~spm_scan.engine.lock.LockConfig`: ``shrink``, ``fine_shrink``, ``fine_z``,
        ``fine_residual``).
    precision_nm : float or None
        Per-axis precision asked of the estimate (the estimate's loops are chosen for it).
    min_prominence_nm : float or None
        A lock whose prominence, as the climb saw it, is below this is refused.
    probe_dwell_ticks : int
        Control periods of the dwell that measures the noise.
    k2_scale : float
        Multiplies the designed K2 (gain studies).
    strict : bool
        Given gains outside Theorem 1's bounds are an error (default: a warning).
    curving_orbit_scale : float or None
        The climbing orbit's fraction of ``r0`` where the probe measures the ascent path through
        the seed curving (:attr:`~spm_scan.engine.climb_config.ClimbConfig.curving_orbit_scale`;
        1: ``r0`` throughout); None (the default): the command's, ``CURVING_ORBIT_SCALE`` for a
        seeded climb, 1 for explore's climbs (docs/climb.md, section 4).
    turn : str
        Which way the orbits turn after the probe: ``ccw`` (the default), ``cw``, ``auto``
        (from the ascent path's curvature the probe measured), or ``short`` (per climb, the way
        whose lead-in is the shorter turn; measured and not the default: docs/climb.md,
        section 4; :attr:`~spm_scan.engine.climb_config.ClimbConfig.turn`).
    """

    law: str = "ascend"
    speed_nm_s: float | None = None
    dt_s: float = 1e-3
    orbit_radius_nm: float | None = None
    k1_rad_s: float | None = None
    k2_s_nm: float | None = None
    estimator_tau_s: float | None = None
    refine: float | None = None
    precision_nm: float | None = None
    min_prominence_nm: float | None = None
    probe_dwell_ticks: int = 64
    k2_scale: float = 1.0
    strict: bool = False
    curving_orbit_scale: float | None = None
    turn: str = "ccw"

    def __post_init__(self) -> None:
        if self.law not in LAWS or self.law == "track":
            raise ConfigError(f"law: expected ascend, descend or known-gradient, got {self.law!r}")
        for name in ("k1_rad_s", "k2_s_nm"):  # each value first, then the pair
            if getattr(self, name) is not None:
                check_positive(name, getattr(self, name))
        if (self.k1_rad_s is None) != (self.k2_s_nm is None):
            raise ConfigError("gains: give both --k1 and --k2, or neither (designed)")
        if self.speed_nm_s is not None:
            check_positive("speed_nm_s", self.speed_nm_s)
        check_positive("dt_s", self.dt_s)
        if self.orbit_radius_nm is not None:
            check_positive("orbit_radius_nm", self.orbit_radius_nm)
        if self.k1_rad_s is not None:
            Gains(k1_rad_s=self.k1_rad_s, k2_s_nm=float(self.k2_s_nm or 0.0))
        if self.estimator_tau_s is not None:
            check_positive("estimator_tau_s", self.estimator_tau_s, allow_zero=True)
        if self.refine is not None and not (
            math.isfinite(self.refine) and 1.0 < self.refine <= 8.0
        ):
            raise ConfigError(
                f"refine: expected an orbit shrink factor in (1, 8], got {self.refine!r}"
            )
        if self.precision_nm is not None:
            check_positive("precision_nm", self.precision_nm)
        if self.min_prominence_nm is not None:
            check_positive("min_prominence_nm", self.min_prominence_nm)
        check_positive("k2_scale", self.k2_scale)
        if self.curving_orbit_scale is not None:
            check_curving_orbit_scale(self.curving_orbit_scale)
        check_turn(self.turn)
        if self.law == "known-gradient" and self.k1_rad_s is None:
            raise ConfigError("law known-gradient (25): give --k1 and the slope as --k2 (M)")

    @property
    def given_gains(self) -> Gains | None:
        if self.k1_rad_s is None or self.k2_s_nm is None:
            return None
        return Gains(k1_rad_s=self.k1_rad_s, k2_s_nm=self.k2_s_nm)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def test_shrink(self) -> float:
        """The extremum test's orbit is ``r0 / test_shrink``."""
        return LOCK_SHRINK if self.refine is None else self.refine

    def lock_config(self) -> LockConfig:
        """The lock: the default's orbits, or exactly ``r0 / refine`` for the test and the
        estimate when ``refine`` is given (no finer estimate orbit)."""
        if self.refine is None:
            return LockConfig()
        return LockConfig(shrink=self.refine, fine_shrink=1.0)


def plan_speed(
    speed_nm_s: float, test_radius_nm: float, plant: PlantConfig | None
) -> tuple[float, str]:
    """The tip speed within the stage's bandwidth: the small orbit's frequency
    ``V / (2 pi r)`` at most ``ORBIT_BANDWIDTH_FRACTION`` of the resonance and of the z
    feedback bandwidth.  Returns ``(speed, note)`` (note empty when unchanged)."""
    if plant is None:
        return speed_nm_s, ""
    bw = min(plant.f0_hz if plant.f0_hz > 0 else math.inf, plant.z_bandwidth_hz)
    v_max = orbit_speed_limit_nm_s(test_radius_nm, bw)
    if speed_nm_s <= v_max:
        return speed_nm_s, ""
    return v_max, (
        f"tip speed lowered from {speed_nm_s:.4g} to {v_max:.4g} nm/s: the {test_radius_nm:.3g} nm "
        f"orbit must stay below {100 * ORBIT_BANDWIDTH_FRACTION:g} % of the stage's {bw:.4g} Hz"
    )


def resolved_climb(
    settings: ClimbSettings, pixel_size_nm: float | None, plant: PlantConfig | None
) -> ClimbSettings:
    """``settings`` with the tip speed decided (the default and the stage's limit applied), so
    that every run of a study (climb, raster, atom tracker) moves at the same speed."""
    s = settings
    px = float(pixel_size_nm) if pixel_size_nm is not None else PIXEL_WITHOUT_IMAGE_NM
    v = s.speed_nm_s if s.speed_nm_s is not None else DEFAULT_SPEED_PX_S * px
    given = s.given_gains
    r0 = s.orbit_radius_nm if s.orbit_radius_nm is not None else DEFAULT_ORBIT_PX * px
    if given is not None and s.law != "known-gradient":
        r0 = v / given.k1_rad_s
    v, note = plan_speed(v, r0 / s.test_shrink, plant)
    if note:
        log.warning("%s", note)
    return replace(s, speed_nm_s=v)


def climb_config(
    settings: ClimbSettings,
    *,
    start_nm: tuple[float, float],
    heading_rad: float,
    pixel_size_nm: float | None,
    plant: PlantConfig | None,
    lock: bool = True,
) -> ClimbConfig:
    """The :class:`ClimbConfig` of a climb from ``start_nm``.

    ``pixel_size_nm`` is the scan's resolution (the sample's pixel; None: an external node
    carries the sample and ``PIXEL_WITHOUT_IMAGE_NM`` is taken); ``plant`` is the stage's
    physics when the controller knows it (DAC, resonance, z bandwidth; None for an external
    node).  ``lock`` False: the plain law, no statistical lock.
    """
    s = settings
    px = float(pixel_size_nm) if pixel_size_nm is not None else PIXEL_WITHOUT_IMAGE_NM
    r0 = s.orbit_radius_nm if s.orbit_radius_nm is not None else DEFAULT_ORBIT_PX * px
    given = s.given_gains
    v = s.speed_nm_s if s.speed_nm_s is not None else DEFAULT_SPEED_PX_S * px
    if given is not None and s.law != "known-gradient":
        r0 = v / given.k1_rad_s
    v, note = plan_speed(v, r0 / s.test_shrink, plant)
    if note:
        log.warning("%s", note)
        if given is not None and s.law != "known-gradient":
            r0 = v / given.k1_rad_s
    lsb = plant.dac_lsb_nm if plant is not None else 0.0
    if dac_too_coarse(r0 / s.test_shrink, lsb):
        raise ConfigError(
            f"the stage's DAC step {lsb:.3g} nm is too coarse for the climb's {r0 / s.test_shrink:.3g} nm "
            f"test orbit (needs <= {r0 / s.test_shrink / ORBIT_MIN_DAC_STEPS:.3g} nm): use a scanner "
            "matched to the sample (--plant auto) or a larger --orbit-radius-nm"
        )
    gains = given if given is not None else Gains(k1_rad_s=v / r0, k2_s_nm=1.0)
    tau = s.estimator_tau_s if s.estimator_tau_s is not None else 0.25 / gains.k1_rad_s
    controller = ControllerConfig(
        law=s.law, gains=gains, speed_nm_s=v, dt_s=s.dt_s, estimator_tau_s=tau
    )
    probe = ProbeConfig(dwell_ticks=s.probe_dwell_ticks, loop_radius_nm=r0)
    return ClimbConfig(
        start_nm=(float(start_nm[0]), float(start_nm[1])),
        heading_rad=float(heading_rad),
        controller=controller,
        probe=probe,
        design=given is None,
        lock=s.lock_config() if lock else None,
        precision_nm=s.precision_nm,
        min_prominence_nm=s.min_prominence_nm,
        k2_scale=s.k2_scale,
        tau_follows_orbit=s.estimator_tau_s is None,
        dac_lsb_nm=lsb,
        dac_zero_nm=plant.travel_min_nm if plant is not None else 0.0,
        stage_f0_hz=plant.f0_hz if plant is not None and plant.f0_hz > 0 else math.inf,
        z_bandwidth_hz=plant.z_bandwidth_hz if plant is not None else math.inf,
        curving_orbit_scale=(
            s.curving_orbit_scale if s.curving_orbit_scale is not None else CURVING_ORBIT_SCALE
        ),
        turn=s.turn,
    )
