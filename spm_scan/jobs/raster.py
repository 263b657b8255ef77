"""The ``spm-scan raster`` job: an open-loop baseline path (raster, serpentine, spiral) over a
region, recorded like a climb.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from instruments.factory import StageConfig
from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.base.serial import jsonable
from spm_scan.engine.runner import ScanResult, StopRules
from spm_scan.jobs.common import PreparedSample, default_speed_nm_s, job_sample, record_run
from spm_scan.jobs.scan import check_ticks
from spm_scan.sample.spec import SampleSpec

__all__ = [
    "PATTERNS",
    "RasterJob",
    "path_vertices",
    "run_raster_job",
]


PATTERNS = ("raster", "serpentine", "spiral")


@dataclass(frozen=True, kw_only=True)
class RasterJob:
    """An open-loop baseline scan over a region (same record layout as a climb).

    Attributes
    ----------
    sample : SampleSpec
        The image the simulated stage carries.
    region_nm : (x0, y0, x1, y1)
        Region to cover, nm.
    lines : int
        Line count (raster, serpentine) or turns (spiral: pitch = width / lines).
    pattern : str
        ``raster`` (trace lines with fly-back), ``serpentine`` or ``spiral``.
    speed_nm_s, dt_s, seed, stage, out, overwrite
        As for :class:`ScanJob`.
    """

    sample: SampleSpec
    region_nm: tuple[float, float, float, float]
    lines: int
    pattern: str = "raster"
    speed_nm_s: float | None = None
    dt_s: float = 1e-3
    seed: int = 0
    stage: StageConfig = field(default_factory=StageConfig)
    out: str = "raster.h5"
    overwrite: bool = False

    def __post_init__(self) -> None:
        if self.pattern not in PATTERNS:
            raise ConfigError(
                f"pattern: expected one of {', '.join(PATTERNS)}, got {self.pattern!r}"
            )
        if not isinstance(self.lines, int) or self.lines < 2:
            raise ConfigError(f"--lines: expected an integer >= 2, got {self.lines!r}")
        if self.speed_nm_s is not None:
            check_positive("speed_nm_s", self.speed_nm_s)
        check_positive("dt_s", self.dt_s)


def path_vertices(
    pattern: str, region_nm: tuple[float, float, float, float], lines: int, step_nm: float
) -> Any:
    """Vertices of a baseline path over a region."""
    from spm_scan.engine.paths import raster_path, serpentine_path, spiral_path

    if pattern == "raster":
        return raster_path(region_nm, lines)
    if pattern == "serpentine":
        return serpentine_path(region_nm, lines)
    x0, y0, x1, y1 = region_nm
    half = 0.5 * min(x1 - x0, y1 - y0)
    return spiral_path((0.5 * (x0 + x1), 0.5 * (y0 + y1)), half, 2 * half / lines, step_nm)


def run_raster_job(job: RasterJob, *, prepared: PreparedSample | None = None) -> ScanResult:
    """The ``spm-scan raster`` job (``prepared``: ``job.sample`` already read and prepared)."""
    from spm_scan.engine.planners import PathPlanner

    ps = job_sample(job.sample, prepared)
    assert ps is not None  # a raster always has its sample
    topo, surface = ps.topography, ps.surface
    job = replace(job, speed_nm_s=default_speed_nm_s(job.speed_nm_s, topo))
    assert job.speed_nm_s is not None
    step = job.speed_nm_s * job.dt_s
    planner = PathPlanner(
        path_vertices(job.pattern, job.region_nm, job.lines, step),
        speed_nm_s=job.speed_nm_s,
        dt_s=job.dt_s,
        kind=job.pattern,
    )
    for p in (planner.points[0], planner.points[-1]):
        if not surface.contains(float(p[0]), float(p[1])):
            b = surface.bounds_nm
            raise ConfigError(
                f"--region: {job.region_nm} is not inside the sample, whose surface spans x {b[0]:g}..{b[1]:g} nm, "
                f"y {b[2]:g}..{b[3]:g} nm"
            )
    rules = StopRules(max_path_nm=planner.path_nm + 10 * step, stop_on_lock=False)
    check_ticks(rules.max_ticks(step, job.dt_s), "raster: the pattern's path / (V dt)")
    start = (float(planner.points[0, 0]), float(planner.points[0, 1]))
    config = {"job": jsonable(asdict(job)), "rules": asdict(rules)}
    result, _ = record_run(
        planner,
        job.stage,
        rules,
        out=job.out,
        overwrite=job.overwrite,
        surface=surface,
        topo=topo,
        dt_s=job.dt_s,
        seed=job.seed,
        start_nm=start,
        step_nm=step,
        config=config,
        controller={"law": "open-loop " + job.pattern, "planner": json.dumps(planner.describe())},
    )
    return result
