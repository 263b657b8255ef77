"""The ``spm-scan contour`` job: approach a level (or climb to a feature first) and follow its
contour with our isoline law; the record gets ``/entry/contour``.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from instruments.factory import StageConfig
from spm_scan.base.errors import ConfigError, check_finite, check_positive
from spm_scan.base.geometry import densify_polyline, polygon_area_nm2, polyline_length_nm
from spm_scan.control.isoline import ContourConfig, check_isoline_gains, isoline_bandwidth_rad_s
from spm_scan.engine.contour import (
    TWO_PI,
    AssumptionViolated,
    ContourPlanner,
    ContourResult,
    FeaturePlanner,
)
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import ScanResult, StopRules
from spm_scan.jobs.common import PreparedSample
from spm_scan.jobs.scan import check_ticks
from spm_scan.sample.surface import Surface
from spm_scan.sample.truth import TrueContour, true_contour

__all__ = [
    "ContourJob",
    "run_contour_job",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class ContourJob:
    """One ``spm-scan contour`` run.

    Attributes
    ----------
    sample : SampleSpec
        The image the simulated stage carries.
    start_nm : (float, float)
        Seed position, nm.
    level_nm : float or None
        Contour height c, nm; None with ``fraction``.
    fraction : float or None
        Climb to the feature first, then trace at ``base + fraction (peak - base)``, base and
        peak from the heights measured on the climb; in (0, 1).
    heading_rad, side : float, int
        Initial heading; +1: higher ground on the left (counter-clockwise around a peak).
    speed_nm_s, dt_s, estimator_tau_s : float
        As for :class:`spm_scan.jobs.scan.ScanJob` (speed default: 25 pixels/s).
    eta_per_nm : float or None
        Contour curvature bound for the bandwidth (default: 1 / (5 pixels)).
    bandwidth_rad_s : float or None
        Override the designed bandwidth wn.
    slope : float or None
        Gradient magnitude on the contour for the gains (default: measured by the probe loop).
    close_radius_nm : float or None
        Loop closure radius (default: one pixel).
    max_path_nm : float or None
        Path budget (default: twice the sample's perimeter plus the climb's budget).
    noise_nm, seed, stage, out, overwrite
        As for :class:`spm_scan.jobs.scan.ScanJob`.
    keep_rows : bool
        Keep every row in the report (:attr:`ContourReport.rows`: what the figures of
        :func:`spm_scan.reports.contour.contour_figures` draw).
    """

    sample: Any
    start_nm: tuple[float, float]
    level_nm: float | None = None
    fraction: float | None = None
    heading_rad: float = 0.0
    side: int = 1
    speed_nm_s: float | None = None
    dt_s: float = 1e-3
    estimator_tau_s: float = 0.0
    eta_per_nm: float | None = None
    bandwidth_rad_s: float | None = None
    slope: float | None = None
    close_radius_nm: float | None = None
    max_path_nm: float | None = None
    noise_nm: float = 0.0
    seed: int = 0
    stage: StageConfig = field(default_factory=StageConfig)
    out: str = "contour.h5"
    overwrite: bool = False
    keep_rows: bool = False

    def __post_init__(self) -> None:
        if (self.level_nm is None) == (self.fraction is None):
            raise ConfigError("level: give exactly one of --level-nm C or --fraction F")
        if self.level_nm is not None:
            check_finite("level_nm", self.level_nm)
        if self.fraction is not None and not (0.0 < self.fraction < 1.0):
            raise ConfigError(f"--fraction: expected a number in (0, 1), got {self.fraction!r}")
        if self.side not in (1, -1):
            raise ConfigError(f"--side: expected +1 or -1, got {self.side!r}")
        for name in ("speed_nm_s", "eta_per_nm", "bandwidth_rad_s", "slope", "close_radius_nm"):
            v = getattr(self, name)
            if v is not None:
                check_positive(name, v)
        if self.max_path_nm is not None:
            check_positive("max_path_nm", self.max_path_nm)
        check_positive("dt_s", self.dt_s)
        check_positive("noise_nm", self.noise_nm, allow_zero=True)


@dataclass(frozen=True, kw_only=True)
class ContourReport:
    """What a contour job gives back: the scan's end, the contour, its errors, the feature."""

    scan: ScanResult
    contour: ContourResult
    errors: dict[str, float]
    feature: dict[str, float]
    files: list[str]
    stop: str
    rows: np.ndarray | None = field(default=None, compare=False, repr=False)
    truth: TrueContour | None = field(default=None, compare=False, repr=False)
    surface: Surface | None = field(default=None, compare=False, repr=False)
    pixel_size_nm: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        return {
            "stop": self.stop,
            "scan": self.scan.to_dict(),
            "contour": self.contour.summary(),
            "errors_vs_surface": self.errors,
            "feature": self.feature,
            "files": self.files,
        }


def stop_reason(planner: ContourPlanner, runner_reason: str) -> str:
    """Why the trace ended, in the contour's own words (the runner only sees a finished path):
    ``loop closed`` only for a loop that came back within the close radius of its start."""
    if planner.gave_up:
        return f"level not reached within {planner.approach_max_nm:.6g} nm of approach"
    if planner.finished and planner.closed:
        return "loop closed"
    if planner.finished:
        gap = planner.result().closure_gap_nm
        return (
            f"open: a turn and a quarter of the heading without coming back within "
            f"{planner.close_radius_nm:.4g} nm of the loop's start (gap {gap:.4g} nm)"
        )
    return f"open: {runner_reason}"


def run_contour_job(job: ContourJob, *, prepared: PreparedSample | None = None) -> ContourReport:
    """The ``spm-scan contour`` job: load, design, (climb,) trace, record, evaluate
    (``prepared``: ``job.sample`` already read and prepared).

    Raises
    ------
    ConfigError
        Level outside the sample's height range, start off the sample, flat region.
    AssumptionViolated
        The tip never reached the level (written to the record first).
    """
    from spm_scan.base.serial import jsonable
    from spm_scan.jobs.climb import ClimbSettings, climb_config, resolved_climb
    from spm_scan.jobs.common import (
        check_start,
        job_sample,
        known_plant,
        record_run,
        with_height_noise,
    )
    from spm_scan.jobs.gains import design_at_seed

    ps = job_sample(job.sample, prepared)
    if ps is None:
        raise ConfigError("contour: the sample is needed (the job evaluates the contour on it)")
    topo, surface = ps.topography, ps.surface
    check_start(surface, job.start_nm)
    zmin, zmax = float(np.nanmin(topo.height_nm)), float(np.nanmax(topo.height_nm))
    if job.level_nm is not None and not zmin < job.level_nm < zmax:
        raise ConfigError(
            f"--level-nm: {job.level_nm:g} nm is outside the sample's height range "
            f"{zmin:g}..{zmax:g} nm: there is no such contour"
        )
    px = float(topo.pixel_size_nm)
    stage_cfg = with_height_noise(job.stage, job.noise_nm)
    settings = resolved_climb(
        ClimbSettings(speed_nm_s=job.speed_nm_s, dt_s=job.dt_s), px, known_plant(stage_cfg)
    )
    assert settings.speed_nm_s is not None
    speed = settings.speed_nm_s
    climb_cfg = climb_config(
        settings,
        start_nm=job.start_nm,
        heading_rad=job.heading_rad,
        pixel_size_nm=px,
        plant=known_plant(stage_cfg),
    )
    if job.fraction is None:
        # the approach to the level runs law (11) with the climb's design: the probe at the
        # start measures the noise and the slope there first (on the instrument: no image)
        seed_design = design_at_seed(
            ps, job.start_nm, settings=settings, stage=job.stage, seed=job.seed,
            noise_nm=job.noise_nm,
        )  # fmt: skip
        gains = seed_design.design.gains
        gains_info = {"gains": "designed from the probe at the start", **seed_design.to_dict()}
    else:
        gains = climb_cfg.controller.gains
        gains_info = {"gains": "the climb: designed from its probe (docs/climb.md)"}
    eta = job.eta_per_nm if job.eta_per_nm is not None else 1.0 / (5.0 * px)
    wn = (
        job.bandwidth_rad_s
        if job.bandwidth_rad_s is not None
        else isoline_bandwidth_rad_s(speed, eta, job.dt_s, job.estimator_tau_s)
    )
    template = ContourConfig(
        level_nm=job.level_nm if job.level_nm is not None else 0.5 * (zmin + zmax),
        side=job.side,
        bandwidth_rad_s=wn,
        slope=job.slope or 0.0,
        approach_k1_rad_s=gains.k1_rad_s,
        approach_k2_s_nm=gains.k2_s_nm,
        speed_nm_s=speed,
        dt_s=job.dt_s,
        estimator_tau_s=job.estimator_tau_s,
    )
    close_r = job.close_radius_nm if job.close_radius_nm is not None else px
    poly_step = 0.25 * px

    climb = ReactivePlanner(climb_cfg) if job.fraction is not None else None

    def make(
        level: float, start: tuple[float, float], heading: float, offset: int
    ) -> ContourPlanner:
        cfg = replace(template, level_nm=level)
        used = climb.gains_used if climb is not None else None
        if used is not None:  # after a climb: approach the level with the climb's design
            cfg = replace(cfg, approach_k1_rad_s=used.k1_rad_s, approach_k2_s_nm=used.k2_s_nm)
        return ContourPlanner(
            cfg,
            start_nm=start,
            heading_rad=heading,
            close_radius_nm=close_r,
            polyline_step_nm=poly_step,
            row_offset=offset,
            min_loop_nm=math.pi / eta,
            dac_lsb_nm=climb_cfg.dac_lsb_nm,  # the stage's DAC, as the climb knows it
            dac_zero_nm=climb_cfg.dac_zero_nm,
        )

    planner: ContourPlanner | FeaturePlanner
    if job.fraction is None:
        assert job.level_nm is not None
        planner = make(job.level_nm, job.start_nm, job.heading_rad, 0)
        climb_budget = 0.0
    else:
        assert climb is not None
        planner = FeaturePlanner(climb, make, job.fraction)
        climb_budget = 400.0 * TWO_PI * speed / gains.k1_rad_s + 2.0 * max(topo.size_nm)
    max_path = job.max_path_nm
    if max_path is None:
        max_path = 4.0 * sum(topo.size_nm) + climb_budget
    rules = StopRules(max_path_nm=max_path, stop_on_lock=False)
    check_ticks(rules.max_ticks(speed * job.dt_s, job.dt_s), "contour: --max-path-nm / (V dt)")

    def trace() -> ContourPlanner | None:
        return planner if isinstance(planner, ContourPlanner) else planner.trace

    def feature() -> dict[str, float]:
        tp = trace()
        if tp is None:
            return {}
        r = tp.result()
        d = {
            "level_nm": r.level_nm,
            "perimeter_nm": r.length_nm,
            "area_nm2": r.area_nm2,
            "equivalent_diameter_nm": r.equivalent_diameter_nm,
        }
        if isinstance(planner, FeaturePlanner):
            d.update(
                fraction=planner.fraction,
                base_nm=planner.base_nm,
                peak_nm=planner.peak_nm,
                climb_rows=planner.climb_rows,
            )
        return d

    def finish(reason: str) -> dict[str, Any]:
        tp = trace()
        if tp is None:
            return {"reached": 0, "closed": 0, "stop": f"the climb did not lock ({reason})"}
        return {
            **tp.result().to_record(),
            "stop": stop_reason(tp, reason),
            **{f"feature_{k}": v for k, v in feature().items()},
        }

    config = {
        "job": jsonable(asdict(job)),
        "rules": asdict(rules),
        "approach_gains": gains_info,
        "contour": template.to_dict(),
    }
    result, memory = record_run(
        planner,
        stage_cfg,
        rules,
        out=job.out,
        overwrite=job.overwrite,
        surface=surface,
        topo=topo,
        dt_s=job.dt_s,
        seed=job.seed,
        start_nm=job.start_nm,
        step_nm=speed * job.dt_s,
        config=config,
        controller={
            "law": "isoline (ours)" if job.fraction is None else "ascend (11), then isoline (ours)",
            "planner": json.dumps(planner.describe(), default=str),
        },
        final_group=("contour", finish),
        keep_rows=job.keep_rows,
    )
    tp = trace()
    if tp is None:
        raise AssumptionViolated(
            f"the climb from ({job.start_nm[0]:g}, {job.start_nm[1]:g}) nm did not lock on a feature "
            f"({result.reason}); record kept in {job.out}"
        )
    contour = tp.result()
    if not contour.reached:
        raise AssumptionViolated(
            f"Assumption violated: the tip never reached the level {contour.level_nm:g} nm "
            f"({stop_reason(tp, result.reason)}): flat region (|grad S| = 0) or no such contour near the start; "
            f"record kept in {job.out}"
        )
    errors: dict[str, float] = {}
    truth = None
    if contour.x_nm.size >= 2:
        truth = true_contour(
            surface,
            contour.level_nm,
            contour.x_nm,
            contour.y_nm,
            step_nm=0.1 * px,
            margin_nm=5.0 * px,
        )
        if truth is not None:
            errors = contour_errors(contour, truth, resolution_nm=0.05 * px)
    violations = check_isoline_gains(*contour.gains, sigma=contour.slope, eta=eta, speed_nm_s=speed)
    for v in violations:
        log.warning("isoline gains: %s", v)
    return ContourReport(
        scan=result,
        contour=contour,
        errors=errors,
        feature=feature(),
        files=[job.out],
        stop=stop_reason(tp, result.reason),
        rows=memory.rows if memory is not None else None,
        truth=truth,
        surface=surface,
        pixel_size_nm=px,
    )


def contour_errors(
    trace: ContourResult, truth: TrueContour, *, resolution_nm: float
) -> dict[str, float]:
    """Errors of a traced contour against the surface's contour (nm, nm^2, relative).

    Distances are between the polylines densified to ``resolution_nm``: ``mean_distance_nm``
    (trace to truth), ``hausdorff_nm`` (symmetric for closed loops; trace to truth for open
    ones, whose truth extends beyond the traced part).  Closed: ``length_error`` and
    ``area_error`` relative to the true contour's length and shoelace area.
    """
    from scipy.spatial import cKDTree

    a = densify_polyline(trace.x_nm, trace.y_nm, resolution_nm, trace.closed)
    b = densify_polyline(truth.x_nm, truth.y_nm, resolution_nm, truth.closed)
    d_ab = cKDTree(b).query(a)[0]
    out = {
        "mean_distance_nm": float(d_ab.mean()),
        "max_distance_nm": float(d_ab.max()),
        "true_closed": float(truth.closed),
        "true_grid_step_nm": truth.grid_step_nm,
    }
    if trace.closed and truth.closed:
        d_ba = cKDTree(a).query(b)[0]
        true_len = polyline_length_nm(truth.x_nm, truth.y_nm, closed=True)
        true_area = polygon_area_nm2(truth.x_nm, truth.y_nm)
        out.update(
            hausdorff_nm=float(max(d_ab.max(), d_ba.max())),
            true_length_nm=true_len,
            true_area_nm2=true_area,
            length_error=trace.length_nm / true_len - 1.0,
            area_error=trace.area_nm2 / true_area - 1.0,
        )
    else:
        out["hausdorff_nm"] = float(d_ab.max())
    return out
