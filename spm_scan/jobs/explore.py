"""The ``spm-scan explore`` job: every feature of a region, found and located with the
instrument alone (no seeds, no overview raster), in one crash-safe record.

The run is one :class:`~spm_scan.engine.explore.ExplorePlanner` (probe, survey, candidates,
route, climbs, re-locks of a reference for the drift; docs/explore.md) driven by the runner
on the stage; every climb is ``scan``'s (:func:`spm_scan.jobs.climb.climb_config` with the
job's :class:`~spm_scan.jobs.climb.ClimbSettings`).  The record is a scan record (every row of
every segment in ``/entry/samples``) with the planner's tables
(:data:`spm_scan.engine.explore_tables.TABLES`), whose rows its events carry to the writer as
they happen: ``/entry/features`` gets a row the moment a feature is accepted, so Ctrl-C, SIGTERM
or kill -9 keep every feature found so far.  At the end the features' positions are rewritten
drift-corrected (``x_measured_nm`` keeps what the lock said) and ``FILE.csv`` beside the
record holds the same table (:class:`FeatureCsvSink`, rewritten at every change).
"""

from __future__ import annotations

import csv
import json
import logging
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from instruments.factory import StageConfig
from spm_scan.base.errors import ConfigError, RecordingError, check_positive, check_seed
from spm_scan.base.files import atomic_path
from spm_scan.base.serial import jsonable
from spm_scan.control.survey import SAMPLES_PER_SIZE, SPACING_PER_SIZE, default_feature_size_nm
from spm_scan.engine.events import EventGroups, Sink
from spm_scan.engine.explore import ExplorePlanner
from spm_scan.engine.explore_config import (
    ANCHOR_LOCKS,
    SUMMIT_PER_SIZE,
    WAY_PER_SIZE,
    ExploreConfig,
)
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import ScanResult, StopRules
from spm_scan.engine.survey import SURVEY_PATTERNS, check_region
from spm_scan.jobs.climb import (
    DEFAULT_ORBIT_PX,
    PIXEL_WITHOUT_IMAGE_NM,
    ClimbSettings,
    climb_config,
    resolved_climb,
)
from spm_scan.jobs.common import (
    PreparedSample,
    _flat,
    job_sample,
    known_plant,
    record_run,
    with_height_noise,
)
from spm_scan.jobs.scan import MAX_TICKS, check_ticks
from spm_scan.sample.spec import SampleSpec

__all__ = [
    "CSV_COLUMNS",
    "ExploreJob",
    "ExploreResult",
    "FeatureCsvSink",
    "csv_path_for",
    "run_explore_job",
]

log = logging.getLogger(__name__)

CSV_COLUMNS = (
    "index",
    "x_nm",
    "y_nm",
    "uncertainty_nm",
    "height_nm",
    "prominence_nm",
    "curvature_per_nm",
    "lock_z",
    "t_s",
    "x_measured_nm",
    "y_measured_nm",
    "climbs",
    "row_start",
    "row_end",
    "drift_corrected",
)
"""``FILE.csv``: the features, one per line (the record's ``/entry/features``)."""


def csv_path_for(out: str | Path) -> Path:
    """The CSV beside a record: ``FILE.h5`` -> ``FILE.csv``."""
    return Path(out).with_suffix(".csv")


@dataclass(frozen=True, kw_only=True)
class ExploreJob:
    """One exploration of a region, recorded.

    Attributes
    ----------
    sample : SampleSpec or None
        The image the simulated stage carries (None: an external CAN node carries it; then
        ``region_nm`` is required).
    region_nm : (float, float, float, float) or None
        ``(x0, y0, x1, y1)`` to explore, nm (default: the whole sample).
    min_prominence_nm : float or None
        ``H``, the least prominence of a feature (default: a fifth of the height range the
        survey measures).
    feature_size_nm : float or None
        ``D``, the smallest feature diameter (at half prominence) looked for (default: 1/32 of
        the region's shorter side, at least 4 pixels).
    climb : ClimbSettings
        Every climb's settings, as ``scan``'s (the law: ``ascend`` for maxima, ``descend``
        for minima).
    pattern : str
        Survey pattern (``serpentine``, ``spiral``, ``mupath``).
    spacing_per_size : float
        Survey line spacing over ``D`` (:data:`spm_scan.control.survey.SPACING_PER_SIZE`,
        chosen by measurement: docs/explore.md).
    relocks : int
        Re-locks of the reference during the climbing (one more at the end).
    anchor_locks : int
        Locks of the anchor before the survey, the drift measured on them fed forward once
        confirmed (0: none; :class:`~spm_scan.engine.explore_config.ExploreConfig`).
    summit_per_size : float
        A new top is circled at this many ``D`` before it is a feature, to tell a summit
        from a shoulder of higher ground (0: not, an ablation; docs/explore.md).
    way_per_size : float
        The map's way from a new top to higher ground is walked, and its lowest reading bounds
        the top's prominence, when it is at most this many ``D`` long (0: not; an ablation).
    max_path_nm, max_time_s : float or None
        Budgets of the whole run.
    noise_nm, seed, stage, out, overwrite
        As for ``scan``.
    """

    sample: SampleSpec | None
    region_nm: tuple[float, float, float, float] | None = None
    min_prominence_nm: float | None = None
    feature_size_nm: float | None = None
    climb: ClimbSettings = field(default_factory=ClimbSettings)
    pattern: str = "serpentine"
    spacing_per_size: float = SPACING_PER_SIZE
    relocks: int = 2
    anchor_locks: int = ANCHOR_LOCKS
    summit_per_size: float = SUMMIT_PER_SIZE
    way_per_size: float = WAY_PER_SIZE
    max_path_nm: float | None = None
    max_time_s: float | None = None
    noise_nm: float = 0.0
    seed: int = 0
    stage: StageConfig = field(default_factory=StageConfig)
    out: str = "explore.h5"
    overwrite: bool = False

    def __post_init__(self) -> None:
        check_seed("seed", self.seed)
        check_positive("noise_nm", self.noise_nm, allow_zero=True)
        check_positive("spacing_per_size", self.spacing_per_size)
        check_positive("summit_per_size", self.summit_per_size, allow_zero=True)
        check_positive("way_per_size", self.way_per_size, allow_zero=True)
        for name in ("min_prominence_nm", "feature_size_nm", "max_path_nm", "max_time_s"):
            if getattr(self, name) is not None:
                check_positive(name, getattr(self, name))
        if self.region_nm is not None:
            object.__setattr__(self, "region_nm", check_region(self.region_nm))
        if self.pattern not in SURVEY_PATTERNS:
            raise ConfigError(
                f"pattern: expected one of {', '.join(SURVEY_PATTERNS)}, got {self.pattern!r}"
            )
        if self.climb.law not in ("ascend", "descend"):
            raise ConfigError(
                f"law: explore climbs to maxima (ascend) or minima (descend), got {self.climb.law!r}"
            )
        if self.climb.given_gains is not None:
            raise ConfigError(
                "gains: explore designs every climb from the probe at its candidate; "
                "--k1/--k2 are not taken (give --orbit-radius-nm and --speed-nm-s)"
            )
        if self.sample is None and self.region_nm is None:
            raise ConfigError(
                "--region: required when the node carries the sample (the controller has no "
                "image to take the region from)"
            )


@dataclass(frozen=True, kw_only=True)
class ExploreResult:
    """How an exploration ended, as the job saw it (the record holds the rest)."""

    scan: ScanResult
    features: list[dict[str, Any]]
    path_nm: float
    samples: int
    exit_status: str
    reason: str
    drift: dict[str, Any]
    candidates: int
    dropped: int
    min_prominence_nm: float
    out: str
    csv: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "features": self.features,
            "path_nm": self.path_nm,
            "samples": self.samples,
            "exit_status": self.exit_status,
            "reason": self.reason,
            "candidates": self.candidates,
            "dropped": self.dropped,
            "min_prominence_nm": self.min_prominence_nm,
            "drift": self.drift,
            "out": self.out,
            "csv": self.csv,
        }


def _region(
    job: ExploreJob, bounds: tuple[float, float, float, float] | None, px: float
) -> tuple[float, float, float, float]:
    """The region to explore: the one given (inside the sample), or the sample's whole surface
    inset by a quarter pixel (the stage's DAC must not put the tip a hair off it)."""
    if bounds is None:
        assert job.region_nm is not None
        return job.region_nm
    bx0, bx1, by0, by1 = bounds
    if job.region_nm is None:
        inset = 0.25 * px
        return (bx0 + inset, by0 + inset, bx1 - inset, by1 - inset)
    x0, y0, x1, y1 = job.region_nm
    if x0 < bx0 or x1 > bx1 or y0 < by0 or y1 > by1:
        raise ConfigError(
            f"--region: ({x0:g}, {y0:g}) - ({x1:g}, {y1:g}) nm is not inside the sample, whose "
            f"surface spans x {bx0:g}..{bx1:g} nm, y {by0:g}..{by1:g} nm"
        )
    return job.region_nm


class FeatureCsvSink:
    """``FILE.csv`` beside the record: ``/entry/features`` as the run's events build it
    (:data:`spm_scan.engine.explore_tables.TABLES`), rewritten whole (atomically) at every change
    of the table: a new feature, a merge, the drift correction at the end."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._groups = EventGroups()

    def start(self, document: Mapping[str, Any]) -> None:
        self._groups.declare(document.get("tables", {}))

    def append(self, block: np.ndarray) -> None:
        pass

    def event(self, name: str, document: Mapping[str, Any]) -> None:
        if name == "features" and self._groups.add(name, document) is not None:
            self.write()

    def close(self, exit_status: str, reason: str = "") -> None:
        pass

    def write(self) -> None:
        """The table as it is now (a warning, not an error, when it cannot: the record is
        the data, the CSV a copy of one of its tables)."""
        t = self._groups.groups.get("features", {})
        n = len(t.get("x_nm", ()))
        try:
            with atomic_path(self.path, what="the feature table") as tmp:
                with open(tmp, "w", newline="", encoding="utf-8") as fh:
                    out = csv.writer(fh)
                    out.writerow(CSV_COLUMNS)
                    for k in range(n):
                        out.writerow(
                            [k if c == "index" else _csv_value(t[c][k]) for c in CSV_COLUMNS]
                        )
        except (RecordingError, OSError) as exc:
            log.warning("%s", exc)


def ended_because(planner: ExplorePlanner, reason: str) -> str:
    """The run's reason in explore's words: the runner counts path at the climbs' speed, the
    planner every segment at its own, so a finished run or a spent time budget says the
    planner's path and what was found; an interruption or a failure keeps its own words."""
    found = f"{len(planner.features)} features, {planner.path_nm:.6g} nm of path"
    if planner.finished or reason.startswith("path complete"):
        return f"{planner.end_reason or 'explored'}: {found}"
    if reason.startswith("budget spent"):
        return f"time budget spent at {planner.samples} samples: {found}"
    return reason


def _csv_value(v: Any) -> Any:
    if isinstance(v, float | np.floating):
        return "" if math.isnan(v) else repr(float(v))
    if isinstance(v, np.integer):
        return int(v)
    return v


def run_explore_job(
    job: ExploreJob, *, prepared: PreparedSample | None = None, sinks: tuple[Sink, ...] = ()
) -> ExploreResult:
    """The ``spm-scan explore`` job: load, connect, probe, survey, climb, re-lock, record.

    Parameters
    ----------
    job : ExploreJob
        What to do.
    prepared : PreparedSample, optional
        ``job.sample`` already read and prepared (not read again).
    sinks : tuple of Sink
        Receive the run's documents too (a progress report, a benchmark's collector).
    """
    topo = surface = None
    ps = job_sample(job.sample, prepared)
    if ps is not None:
        topo, surface = ps.topography, ps.surface
    stage = with_height_noise(job.stage, job.noise_nm)
    plant = known_plant(stage)
    if topo is not None:
        px = float(topo.pixel_size_nm)
    elif job.climb.orbit_radius_nm is not None:  # the node carries the sample: its resolution
        px = job.climb.orbit_radius_nm / DEFAULT_ORBIT_PX
    else:
        px = PIXEL_WITHOUT_IMAGE_NM
    region = _region(job, surface.bounds_nm if surface is not None else None, px)
    settings = resolved_climb(job.climb, px, plant)
    centre = (0.5 * (region[0] + region[2]), 0.5 * (region[1] + region[3]))
    probe_cfg = climb_config(
        settings, start_nm=centre, heading_rad=0.0, pixel_size_nm=px, plant=plant
    )
    c = probe_cfg.controller
    csv_path = csv_path_for(job.out)
    if csv_path.exists() and not job.overwrite:
        raise ConfigError(f"{csv_path}: exists; pass --overwrite to replace it")
    if csv_path.resolve() == Path(job.out).resolve():
        raise ConfigError(f"--out: {job.out} would be overwritten by its own CSV; name it FILE.h5")
    cfg = ExploreConfig(
        region_nm=region,
        extremum="min" if job.climb.law == "descend" else "max",
        pixel_size_nm=px,
        dt_s=c.dt_s,
        climb_speed_nm_s=c.speed_nm_s,
        climb_orbit_nm=c.orbit_radius_nm,
        min_prominence_nm=job.min_prominence_nm,
        feature_size_nm=job.feature_size_nm,
        pattern=job.pattern,
        spacing_per_size=job.spacing_per_size,
        relocks=job.relocks,
        anchor_locks=job.anchor_locks,
        summit_per_size=job.summit_per_size,
        way_per_size=job.way_per_size,
        max_path_nm=job.max_path_nm,
        stage_f0_hz=plant.f0_hz if plant is not None and plant.f0_hz > 0 else math.inf,
        z_bandwidth_hz=plant.z_bandwidth_hz if plant is not None else math.inf,
        seed=job.seed,
    )

    def make_climb(start_nm: tuple[float, float], heading_rad: float) -> ReactivePlanner:
        # explore's climbs keep the climbing orbit r0 unless asked (ClimbSettings): they
        # start at a map candidate, near its top, where the probe finds the ascent path curving
        # on most climbs, and the smaller orbit stopped on sub-tops of the DNA on mica within
        # 2 px of the top (recall 0.79 -> 0.72; docs/explore.md, "Choices, by measurement")
        cfg = climb_config(
            settings, start_nm=start_nm, heading_rad=heading_rad, pixel_size_nm=px, plant=plant
        )
        asked = settings.curving_orbit_scale
        return ReactivePlanner(replace(cfg, curving_orbit_scale=asked or 1.0))

    # the survey alone: about 2 area / D of path at D / (32 dt) per tick (control.survey)
    d = (
        job.feature_size_nm
        if job.feature_size_nm is not None
        else default_feature_size_nm(region, px)
    )
    area = (region[2] - region[0]) * (region[3] - region[1])
    survey_ticks = area / (job.spacing_per_size * d) / (d / SAMPLES_PER_SIZE)
    if not survey_ticks <= MAX_TICKS:
        raise ConfigError(
            f"--feature-size-nm: a survey for features of {d:.4g} nm (lines "
            f"{job.spacing_per_size * d:.4g} nm apart, "
            f"{d / SAMPLES_PER_SIZE:.3g} nm per control period) over this region is "
            f"{survey_ticks:.3g} control periods, above the limit of {MAX_TICKS:.0e}; give a "
            "larger feature size or a smaller --region"
        )
    planner = ExplorePlanner(cfg, make_climb=make_climb)
    max_time = job.max_time_s if job.max_time_s is not None else MAX_TICKS * c.dt_s
    check_ticks(max_time / c.dt_s, f"--max-time-s {max_time:g} s at --dt-s {c.dt_s:g} s")
    rules = StopRules(max_time_s=max_time, stop_on_lock=False)
    config: dict[str, Any] = {
        "job": jsonable(asdict(job)),
        "explore": jsonable(cfg.to_dict()),
        "rules": asdict(rules),
    }
    result, _ = record_run(
        planner,
        stage,
        rules,
        out=job.out,
        overwrite=job.overwrite,
        surface=surface,
        topo=topo,
        dt_s=c.dt_s,
        seed=job.seed,
        start_nm=cfg.start_nm,
        step_nm=c.speed_nm_s * c.dt_s,
        config=config,
        controller={
            "law": c.law,
            **_flat(c.to_dict()),
            "planner": json.dumps(jsonable(planner.describe())),
            "climb_settings": json.dumps(jsonable(settings.to_dict())),
        },
        sinks=(FeatureCsvSink(csv_path), *sinks),
        close_reason=lambda reason: ended_because(planner, reason),
    )
    corr = planner.corrected()
    features = [
        {
            "index": k,
            "x_nm": float(corr["x_nm"][k]),
            "y_nm": float(corr["y_nm"][k]),
            "uncertainty_nm": float(corr["uncertainty_nm"][k]),
            "height_nm": f.height_nm,
            "prominence_nm": f.prominence_nm,
            "curvature_per_nm": f.curvature_per_nm,
            "lock_z": f.lock_z,
            "t_s": f.t_s,
            "x_measured_nm": f.x_nm,
            "y_measured_nm": f.y_nm,
            "climbs": f.climbs,
            "row_start": f.row_start,
            "row_end": f.row_end,
        }
        for k, f in enumerate(planner.features)
    ]
    dropped = sum(1 for c_ in planner.climbs if c_["outcome"] == "dropped")
    reason = ended_because(planner, result.reason)
    return ExploreResult(
        scan=replace(result, path_nm=planner.path_nm, reason=reason),
        features=features,
        path_nm=planner.path_nm,
        samples=planner.samples,
        exit_status=result.exit_status,
        reason=reason,
        drift=planner.drift(),
        candidates=int(planner.candidates["x_nm"].size) if planner.candidates else 0,
        dropped=dropped,
        min_prominence_nm=float(planner.min_prominence_nm or math.nan),
        out=job.out,
        csv=str(csv_path),
    )
