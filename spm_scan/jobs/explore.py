"""The ``spm-scan explore`` job: every feature of a region, found and located with the
instrument alone (no seeds, no overview raster), in one crash-safe record.

The run is one :class:`~spm_scan.engine.explore.ExplorePlanner` (probe, survey, candidates,
route, climbs, re-locks of a reference for the drift; docs/explore.md) driven by the runner
on the stage; every climb is ``scan``'s (:func:`spm_scan.jobs.climb.climb_config` with the
job's :class:`~spm_scan.jobs.climb.ClimbSettings`).  The record is a scan record (every row of
every segment in ``/entry/samples``) with appendable tables written as things happen
(:data:`TABLES`): ``/entry/features`` gets a row the moment a feature is accepted, so Ctrl-C,
SIGTERM or kill -9 keep every feature found so far.  At the end the features' positions are
rewritten drift-corrected (``x_measured_nm`` keeps what the lock said) and ``FILE.csv``
beside the record holds the same table.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from instruments.factory import StageConfig
from spm_scan.base.errors import ConfigError, RecordingError, check_positive
from spm_scan.base.files import atomic_path
from spm_scan.base.serial import jsonable
from spm_scan.control.survey import SAMPLES_PER_SIZE, SPACING_PER_SIZE, default_feature_size_nm
from spm_scan.engine.explore import ExploreConfig, ExplorePlanner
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
from spm_scan.jobs.common import _flat, known_plant, record_run, with_height_noise
from spm_scan.jobs.scan import MAX_TICKS, check_ticks
from spm_scan.records.scan import ScanWriter
from spm_scan.sample.spec import SampleSpec, load_sample

__all__ = [
    "CSV_COLUMNS",
    "FEATURE_COLUMNS",
    "TABLES",
    "ExploreJob",
    "ExploreResult",
    "csv_path_for",
    "run_explore_job",
]

log = logging.getLogger(__name__)

FEATURE_COLUMNS = (
    ("x_nm", "f"),
    ("y_nm", "f"),
    ("uncertainty_nm", "f"),
    ("height_nm", "f"),
    ("prominence_nm", "f"),
    ("saddle_nm", "f"),
    ("curvature_per_nm", "f"),
    ("lock_z", "f"),
    ("t_s", "f"),
    ("row_start", "i"),
    ("row_end", "i"),
    ("candidate", "i"),
    ("climbs", "i"),
    ("x_measured_nm", "f"),
    ("y_measured_nm", "f"),
    ("uncertainty_measured_nm", "f"),
)
"""``/entry/features``: one row per feature.  ``x_nm, y_nm`` are the position at the run's
start (drift-corrected once the run ends; the lock's own in ``x_measured_nm``, measured at
``t_s``); ``uncertainty_nm`` the lock's (plus the drift correction's); ``height_nm`` the top's
height from the climb's samples, ``prominence_nm`` its height above the key saddle the survey
map gives it; ``curvature_per_nm`` and ``lock_z`` the lock test's; ``row_start``/``row_end``
the climb's rows in ``/entry/samples``; ``candidate`` the survey candidate it was climbed from;
``climbs`` how many climbs (merged ones and re-locks included) ended on it."""

TABLES: dict[str, tuple[tuple[str, str], ...]] = {
    "features": FEATURE_COLUMNS,
    "explore/design": (
        ("pattern", "s16"),
        ("x0_nm", "f"),
        ("y0_nm", "f"),
        ("x1_nm", "f"),
        ("y1_nm", "f"),
        ("feature_size_nm", "f"),
        ("feature_size_given", "i"),
        ("spacing_nm", "f"),
        ("speed_nm_s", "f"),
        ("speed_limited_by", "s16"),
        ("grid_pixel_nm", "f"),
        ("min_prominence_nm", "f"),
        ("prominence_given", "i"),
        ("candidate_fraction", "f"),
        ("noise_sigmas", "f"),
        ("noise_nm", "f"),
        ("slope", "f"),
        ("dt_s", "f"),
        ("survey_path_nm", "f"),
        ("notes", "s1024"),
    ),
    "explore/candidates": (
        ("x_nm", "f"),
        ("y_nm", "f"),
        ("height_nm", "f"),
        ("prominence_nm", "f"),
        ("saddle_nm", "f"),
        ("floor_nm", "f"),
        ("t_seen_s", "f"),
        ("route_order", "i"),
    ),
    "explore/climbs": (
        ("kind", "s8"),
        ("candidate", "i"),
        ("feature", "i"),
        ("outcome", "s16"),
        ("reason", "s200"),
        ("row_start", "i"),
        ("row_end", "i"),
        ("t_s", "f"),
        ("x_nm", "f"),
        ("y_nm", "f"),
        ("uncertainty_nm", "f"),
        ("height_nm", "f"),
        ("prominence_nm", "f"),
        ("lock_z", "f"),
        ("path_nm", "f"),
    ),
    "explore/segments": (
        ("kind", "s8"),
        ("index", "i"),
        ("row_start", "i"),
        ("row_end", "i"),
        ("t_start_s", "f"),
        ("t_end_s", "f"),
        ("path_nm", "f"),
    ),
    "explore/reference": (
        ("t_s", "f"),
        ("x_nm", "f"),
        ("y_nm", "f"),
        ("uncertainty_nm", "f"),
        ("climb", "i"),
    ),
}
"""The record's appendable tables (:mod:`spm_scan.records.tables`), written as things happen:
the design after the probe, the candidates (with their place on the route) after the survey,
one row per segment, per climb (dropped ones with the reason), per feature, per lock of the
reference."""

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
    max_path_nm: float | None = None
    max_time_s: float | None = None
    noise_nm: float = 0.0
    seed: int = 0
    stage: StageConfig = field(default_factory=StageConfig)
    out: str = "explore.h5"
    overwrite: bool = False

    def __post_init__(self) -> None:
        check_positive("noise_nm", self.noise_nm, allow_zero=True)
        check_positive("spacing_per_size", self.spacing_per_size)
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


def _design_row(payload: dict[str, Any], prominence_given: bool) -> dict[str, Any]:
    x0, y0, x1, y1 = payload["region_nm"]
    keys = (
        "pattern",
        "feature_size_nm",
        "spacing_nm",
        "speed_nm_s",
        "speed_limited_by",
        "grid_pixel_nm",
        "min_prominence_nm",
        "candidate_fraction",
        "noise_sigmas",
        "noise_nm",
        "slope",
        "dt_s",
        "survey_path_nm",
    )
    return {
        **{k: payload[k] for k in keys},
        "x0_nm": x0,
        "y0_nm": y0,
        "x1_nm": x1,
        "y1_nm": y1,
        "feature_size_given": int(payload["feature_size_given"]),
        "prominence_given": int(prominence_given),
        "notes": "; ".join(payload["notes"]),
    }


class ExploreRecorder:
    """The record's sink for an explore run: the rows (the scan writer), and the planner's
    events (:data:`spm_scan.engine.explore.EVENTS`) into :data:`TABLES`, each written after
    the rows of the block it happened in (a feature's ``row_end`` is on disk with it); the
    CSV beside the record after every feature and at the end."""

    def __init__(
        self, writer: ScanWriter, planner: ExplorePlanner, csv_path: Path, *, prominence_given: bool
    ) -> None:
        self.writer = writer
        self.planner = planner
        self.csv_path = csv_path
        self.prominence_given = prominence_given
        self._pending: list[tuple[str, dict[str, Any]]] = []
        self._features: list[dict[str, Any]] = []
        self._corrected = False
        planner.listener = self.event

    # the planner's listener
    def event(self, kind: str, payload: dict[str, Any]) -> None:
        self._pending.append((kind, payload))

    def _drain(self) -> None:
        w = self.writer
        while self._pending:
            kind, p = self._pending.pop(0)
            if kind == "design":
                w.append_rows("explore/design", _design_row(p, self.prominence_given))
            elif kind == "candidates":
                cols = {k: p[k] for k, _ in TABLES["explore/candidates"]}
                w.append_rows("explore/candidates", cols)
                w.overwrite_column("explore/design", "min_prominence_nm", [p["min_prominence_nm"]])
            elif kind == "segment":
                w.append_rows("explore/segments", p)
            elif kind == "climb":
                w.append_rows("explore/climbs", p)
                f = p["feature"]
                if p["outcome"] in ("merged", "reference") and 0 <= f < len(self._features):
                    self._features[f]["climbs"] += 1
                    w.overwrite_column("features", "climbs", [r["climbs"] for r in self._features])
            elif kind == "feature":
                row = {k: p[k] for k, _ in FEATURE_COLUMNS if k in p}
                row.update(
                    x_measured_nm=p["x_nm"],
                    y_measured_nm=p["y_nm"],
                    uncertainty_measured_nm=p["uncertainty_nm"],
                )
                w.append_rows("features", row)
                self._features.append({**row, "index": p["index"], "drift_corrected": 0})
                self._write_csv()
            elif kind == "reference":
                w.append_rows("explore/reference", p)
            elif kind == "finish":
                fc = p["features"]
                n = len(self._features)
                if n and bool(np.all(fc["corrected"][:n])):
                    for name in ("x_nm", "y_nm", "uncertainty_nm"):
                        w.overwrite_column("features", name, fc[name][:n])
                        for k in range(n):
                            self._features[k][name] = float(fc[name][k])
                    for r in self._features:
                        r["drift_corrected"] = 1
                    self._corrected = True
                self._write_csv()

    def _write_csv(self) -> None:
        try:
            with atomic_path(self.csv_path, what="the feature table") as tmp:
                with open(tmp, "w", newline="", encoding="utf-8") as fh:
                    out = csv.writer(fh)
                    out.writerow(CSV_COLUMNS)
                    for r in self._features:
                        out.writerow([_csv_value(r.get(c, "")) for c in CSV_COLUMNS])
        except RecordingError as exc:  # the record is the data; the CSV a copy of a table
            log.warning("%s", exc)

    # the Sink protocol
    def append(self, block: np.ndarray) -> None:
        self.writer.append(block)
        self._drain()

    def set_lock(self, lock: dict[str, Any]) -> None:  # explore has features, not one lock
        return

    def set_extra(self, group: str, items: dict[str, Any]) -> None:
        self.writer.set_extra(group, items)

    def close(self, exit_status: str, reason: str = "") -> None:
        try:
            self._drain()
        except RecordingError as exc:  # the writer's own failure already ends the run
            log.warning("%s", exc)
            self._pending.clear()
        finally:
            self.writer.close(exit_status, ended_because(self.planner, reason))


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
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return v


def run_explore_job(job: ExploreJob) -> ExploreResult:
    """The ``spm-scan explore`` job: load, connect, probe, survey, climb, re-lock, record."""
    topo = surface = None
    if job.sample is not None:
        topo, surface = load_sample(job.sample)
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
        max_path_nm=job.max_path_nm,
        stage_f0_hz=plant.f0_hz if plant is not None and plant.f0_hz > 0 else math.inf,
        z_bandwidth_hz=plant.z_bandwidth_hz if plant is not None else math.inf,
        seed=job.seed,
    )

    def make_climb(start_nm: tuple[float, float], heading_rad: float) -> ReactivePlanner:
        return ReactivePlanner(
            climb_config(
                settings, start_nm=start_nm, heading_rad=heading_rad, pixel_size_nm=px, plant=plant
            )
        )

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
    config = {
        "job": jsonable(asdict(job)),
        "explore": jsonable(cfg.to_dict()),
        "rules": asdict(rules),
    }
    recorder: list[ExploreRecorder] = []

    def wrap(writer: ScanWriter) -> ExploreRecorder:
        r = ExploreRecorder(
            writer, planner, csv_path, prominence_given=job.min_prominence_nm is not None
        )
        recorder.append(r)
        return r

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
        tables=TABLES,
        wrap=wrap,
    )
    fin = planner.finalise()
    corr = fin["features"]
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
        scan=replace(result, path_nm=planner.path_nm),
        features=features,
        path_nm=planner.path_nm,
        samples=planner.samples,
        exit_status=result.exit_status,
        reason=reason,
        drift=fin["drift"],
        candidates=int(planner.candidates["x_nm"].size) if planner.candidates else 0,
        dropped=dropped,
        min_prominence_nm=float(planner.min_prominence_nm or math.nan),
        out=job.out,
        csv=str(csv_path),
    )
