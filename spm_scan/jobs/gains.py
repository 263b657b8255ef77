"""The ``spm-scan gains`` jobs: the climb's design from the probe at a seed (what the climb
itself does before it climbs, :func:`design_at_seed`), and the analysis of a region of the image
(Theorem 1's field bounds sigma and eta, and the gains they ask for: an analysis of the sample,
which the controller does not use), with the check of given gains against those bounds.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

from spm_scan.base.errors import ConfigError
from spm_scan.control.design import check_gains, design_gains
from spm_scan.control.laws import Gains
from spm_scan.jobs.common import PreparedSample, default_speed_nm_s, prepare_sample
from spm_scan.sample.spec import SampleSpec, load_sample
from spm_scan.sample.surface import FieldBounds, Surface, estimate_field_bounds
from spm_scan.sample.topography import Topography

__all__ = [
    "GainsReport",
    "SeedDesign",
    "auto_gains",
    "design_at_seed",
    "gains_report",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class GainsReport:
    """Field bounds over a region, the designed gains, and what fails."""

    bounds: FieldBounds
    gains: Gains
    speed_nm_s: float
    violations: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "sigma": self.bounds.sigma,
            "eta_per_nm": self.bounds.eta,
            "flat_fraction": self.bounds.flat_fraction,
            "region_nm": list(self.bounds.region_nm),
            "excluded_radius_nm": self.bounds.excluded_radius_nm,
            "speed_nm_s": self.speed_nm_s,
            "k1_rad_s": self.gains.k1_rad_s,
            "k2_s_nm": self.gains.k2_s_nm,
            "orbit_radius_nm": self.speed_nm_s / self.gains.k1_rad_s,
            "violations": list(self.violations),
        }


def auto_gains(
    surface: Surface,
    region_nm: tuple[float, float, float, float],
    *,
    speed_nm_s: float,
    extremum: str = "max",
    orbit_radius_nm: float | None = None,
) -> GainsReport:
    """Design Theorem 1 gains from the field's geometry over a region.

    sigma and eta are robust quantiles over the non-flat part of the region minus the
    extremum's neighbourhood (:func:`spm_scan.sample.surface.estimate_field_bounds`); the flat part,
    where Assumption 1 fails, is reported, not designed for (K2 would be unbounded).
    """
    b = estimate_field_bounds(surface, region_nm, extremum=extremum)
    if not b.sigma > 0:
        raise ConfigError(
            f"gains: the region {region_nm} is flat (no gradient): Assumption 1 fails everywhere; "
            "give --k1/--k2 or a region around a feature"
        )
    sigma = b.sigma
    eta = (
        b.eta
        if math.isfinite(b.eta) and b.eta > 0
        else 1.0 / max(region_nm[2] - region_nm[0], 1e-9)
    )
    gains = design_gains(
        sigma=sigma, eta=eta, speed_nm_s=speed_nm_s, orbit_radius_nm=orbit_radius_nm
    )
    chk = check_gains(
        gains, sigma=b.sigma, eta=b.eta, speed_nm_s=speed_nm_s, flat_fraction=b.flat_fraction
    )
    return GainsReport(bounds=b, gains=gains, speed_nm_s=speed_nm_s, violations=chk.violations)


def gains_report(
    spec: SampleSpec,
    region_nm: tuple[float, float, float, float],
    *,
    speed_nm_s: float | None,
    extremum: str = "max",
    given: Gains | None = None,
) -> GainsReport:
    """The ``spm-scan gains`` job: design gains, or check ``given`` gains, over a region."""
    topo, surface = load_sample(spec)
    speed_nm_s = default_speed_nm_s(speed_nm_s, topo)
    rep = auto_gains(surface, region_nm, speed_nm_s=speed_nm_s, extremum=extremum)
    if given is None:
        return rep
    b = rep.bounds
    chk = check_gains(
        given, sigma=b.sigma, eta=b.eta, speed_nm_s=speed_nm_s, flat_fraction=b.flat_fraction
    )
    return GainsReport(bounds=b, gains=given, speed_nm_s=speed_nm_s, violations=chk.violations)


def _auto_region(
    topo: Topography, start: tuple[float, float], half_width_nm: float
) -> tuple[float, float, float, float]:
    x0, x1, y0, y1 = topo.extent_nm
    return (
        max(x0, start[0] - half_width_nm),
        max(y0, start[1] - half_width_nm),
        min(x1, start[0] + half_width_nm),
        min(y1, start[1] + half_width_nm),
    )


def gain_region_nm(
    topo: Topography, start_nm: tuple[float, float]
) -> tuple[float, float, float, float]:
    """The region around a seed over which gains are designed and checked: 10 px each way, nm."""
    return _auto_region(topo, start_nm, 10.0 * topo.pixel_size_nm)


def resolve_gains(
    topo: Topography,
    surface: Surface,
    start_nm: tuple[float, float],
    *,
    speed_nm_s: float,
    law: str = "ascend",
    given: Gains | None = None,
    orbit_radius_nm: float | None = None,
    strict: bool = False,
) -> tuple[Gains, dict[str, Any]]:
    """The gains of a climb from ``start_nm``: ``given``, or designed around the seed; and how
    they were obtained.

    Given gains are checked against Theorem 1 over the same region: each violated bound is a
    warning, or with ``strict`` an error naming the bound.  ``orbit_radius_nm`` (designed gains
    only; default one pixel) is the orbit asked for.
    """
    region = gain_region_nm(topo, start_nm)
    extremum = "min" if law == "descend" else "max"
    if given is not None:
        b = estimate_field_bounds(surface, region, extremum=extremum)
        chk = check_gains(
            given,
            sigma=b.sigma,
            eta=b.eta,
            speed_nm_s=speed_nm_s,
            flat_fraction=b.flat_fraction,
        )
        bounds = [v for v in chk.violations if v.startswith(("K1", "K2"))]
        if bounds and strict:
            raise ConfigError(f"gains (--strict): {bounds[0]} over the region around the seed")
        for v in bounds:
            log.warning("given gains: %s", v)
        return given, {"gains": "given", "violations": list(chk.violations)}
    radius = orbit_radius_nm if orbit_radius_nm is not None else topo.pixel_size_nm
    rep = auto_gains(
        surface, region, speed_nm_s=speed_nm_s, extremum=extremum, orbit_radius_nm=radius
    )
    for v in rep.violations:
        # a partly flat region is normal on real images (substrate between features)
        (log.info if v.startswith("Assumption 1 fails on") else log.warning)("auto gains: %s", v)
    return rep.gains, {"gains": "auto", **rep.to_dict()}


@dataclass(frozen=True, kw_only=True)
class SeedDesign:
    """What the probe measured at a seed and the climb's design from it (docs/climb.md)."""

    probe: Any  # spm_scan.control.probe.ProbeMeasurement
    design: Any  # spm_scan.control.design.ClimbDesign
    seed_nm: tuple[float, float]
    pixel_size_nm: float | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "seed_nm": list(self.seed_nm),
            "pixel_size_nm": self.pixel_size_nm,
            "probe": self.probe.to_dict(),
            "design": self.design.to_dict(),
        }


def design_at_seed(
    spec: SampleSpec | PreparedSample | None,
    start_nm: tuple[float, float],
    *,
    settings: Any,
    stage: Any,
    seed: int = 0,
    noise_nm: float = 0.0,
) -> SeedDesign:
    """The ``spm-scan gains --start`` job: run the probe at the seed on the instrument (a dwell
    and a test loop, no record) and design the climb from what it measured.

    ``spec``: the sample (read and prepared here unless it is a :class:`PreparedSample`; None:
    an external node carries it); ``settings`` is a :class:`spm_scan.jobs.climb.ClimbSettings`,
    ``stage`` a :class:`instruments.factory.StageConfig`.
    """
    from instruments.factory import open_stage
    from spm_scan.engine.planners import ReactivePlanner
    from spm_scan.engine.runner import StopRules, run_scan
    from spm_scan.jobs.climb import climb_config
    from spm_scan.jobs.common import check_start, known_plant, with_height_noise

    topo = surface = None
    if spec is not None:
        ps = spec if isinstance(spec, PreparedSample) else prepare_sample(spec)
        topo, surface = ps.topography, ps.surface
        check_start(surface, start_nm)
    stage_cfg = with_height_noise(stage, noise_nm)
    px = float(topo.pixel_size_nm) if topo is not None else None
    cfg = climb_config(
        settings, start_nm=start_nm, heading_rad=0.0, pixel_size_nm=px, plant=known_plant(stage_cfg)
    )
    planner = ReactivePlanner(cfg)
    c = cfg.controller
    step = c.speed_nm_s * c.dt_s
    rules = StopRules(max_path_nm=cfg.probe_ticks()[1] * step, stop_on_lock=False)
    with open_stage(stage_cfg, surface=surface, dt_s=c.dt_s, seed=seed, start_nm=start_nm) as st:
        run_scan(planner, st, rules, step_nm=step)
    if planner.probe_result is None or planner.design is None:
        raise ConfigError(
            f"gains: the probe at ({start_nm[0]:g}, {start_nm[1]:g}) nm did not complete"
        )
    return SeedDesign(
        probe=planner.probe_result, design=planner.design, seed_nm=start_nm, pixel_size_nm=px
    )
