"""Pipelines behind the CLI: one function per job, configuration in, files and results out.

``scan`` loads a sample, builds the stage and the planner, runs the climb and records it to
HDF5; ``gains`` analyses a region of a sample and designs gains.  The CLI only parses
arguments into these dataclasses and prints what they return.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from instruments.factory import StageConfig, open_stage
from spm_scan.control import ControllerConfig, Gains, check_gains, design_gains
from spm_scan.errors import ConfigError, check_positive
from spm_scan.levelling import Preprocessing, preprocess
from spm_scan.lock import LockConfig
from spm_scan.planners import ClimbConfig, Planner, ReactivePlanner
from spm_scan.recording import ScanWriter
from spm_scan.runner import MemorySink, ScanResult, Sink, StopRules, run_scan
from spm_scan.surface import FieldBounds, Surface, estimate_field_bounds, image_surface
from spm_scan.topography import Topography, load_topography

__all__ = [
    "PATTERNS",
    "GainsReport",
    "RasterJob",
    "ReconstructJob",
    "SampleSpec",
    "ScanJob",
    "auto_gains",
    "gains_report",
    "load_sample",
    "path_vertices",
    "run_raster_job",
    "run_reconstruct_job",
    "run_scan_job",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SampleSpec:
    """Which image to scan and how to prepare it.

    Attributes
    ----------
    path : str
        Topography file, or the name of a bundled dataset (``spm-scan datasets list``).
    pixel_size_nm : float or None
        Pixel size for files that do not store one (``.npy`` without sidecar).
    channel : str or None
        Channel of a multi-channel file.
    preprocessing : Preprocessing
        Levelling, tip model, smoothing (recorded in the scan file).
    """

    path: str
    pixel_size_nm: float | None = None
    channel: str | None = None
    preprocessing: Preprocessing = field(default_factory=Preprocessing)


def load_sample(spec: SampleSpec) -> tuple[Topography, Surface]:
    """Load, preprocess and make the continuous surface of a sample."""
    from spm_scan.registry import resolve_sample

    path, channel, px = resolve_sample(spec.path)  # a registry name or a path
    topo = load_topography(
        path, pixel_size_nm=spec.pixel_size_nm or px, channel=spec.channel or channel
    )
    topo = preprocess(topo, spec.preprocessing)
    return topo, image_surface(topo)


def check_start(surface: Surface, start_nm: tuple[float, float]) -> None:
    """``--start`` must lie on the sample's surface (a ConfigError naming its span otherwise)."""
    if not surface.contains(*start_nm):
        b = surface.bounds_nm
        raise ConfigError(
            f"--start: ({start_nm[0]:g}, {start_nm[1]:g}) nm is outside the sample, whose surface "
            f"spans x {b[0]:g}..{b[1]:g} nm, y {b[2]:g}..{b[3]:g} nm"
        )


def sample_record(topo: Topography) -> dict[str, Any]:
    """What ``/entry/sample`` holds: provenance and geometry."""
    md = dict(topo.metadata)
    return {
        "source": str(md.get("source", "")),
        "sha256": str(md.get("sha256", "")),
        "format": str(md.get("format", "")),
        "channel": str(md.get("channel", "")),
        "pixel_size_nm": float(topo.pixel_size_nm),
        "shape": list(topo.height_nm.shape),
        "origin_nm": list(topo.origin_nm),
        "processing": json.dumps(list(md.get("processing", [])), default=str),
    }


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
    extremum's neighbourhood (:func:`spm_scan.surface.estimate_field_bounds`); the flat part,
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


@dataclass(frozen=True, kw_only=True)
class ScanJob:
    """One reactive scan.

    Attributes
    ----------
    sample : SampleSpec or None
        The image the simulated stage carries (None: an external CAN node carries it).
    start_nm : (float, float)
        Seed position.
    heading_rad : float
        Initial heading.
    law : str
        ``ascend`` or ``descend`` (or ``known-gradient``).
    k1_rad_s, k2_s_nm : float or None
        Gains; None: designed from the sample around the seed (``auto``).
    orbit_radius_nm : float or None
        With automatic gains: the desired orbit radius (default: one pixel).
    speed_nm_s, dt_s, estimator_tau_s : float
        Tip speed (None: ``DEFAULT_SPEED_PX_S`` pixels of the image per second, 1000 nm/s
        without an image), control period, dS/dt low-pass time constant.
    max_path_nm, max_time_s : float or None
        Budgets (default: 400 orbit circumferences of path if neither is given).
    stop_on_lock : bool
        Stop at lock.
    strict : bool
        Given gains outside Theorem 1's bounds are an error (default: a warning).
    refine : tuple of float
        Orbit shrink factors after each lock (ours, not the paper's: see
        :class:`spm_scan.planners.ClimbConfig`); default one halving, which on the bundled
        image cuts the median localisation error 3.7x for 30 % more path.
    noise_nm : float
        RMS height noise of the probe.
    seed : int
        Noise generator seed.
    stage : StageConfig
        Which stage (direct or CAN, transport, node) and its physics; ``noise_nm``, when
        given, replaces the plant's height noise.
    out : str
        HDF5 file to write.
    overwrite : bool
        Replace an existing file.
    """

    sample: SampleSpec | None
    start_nm: tuple[float, float]
    heading_rad: float = 0.0
    law: str = "ascend"
    k1_rad_s: float | None = None
    k2_s_nm: float | None = None
    orbit_radius_nm: float | None = None
    speed_nm_s: float | None = None
    dt_s: float = 1e-3
    estimator_tau_s: float = 0.0
    max_path_nm: float | None = None
    max_time_s: float | None = None
    stop_on_lock: bool = True
    refine: tuple[float, ...] = (2.0,)
    strict: bool = False
    noise_nm: float = 0.0
    seed: int = 0
    stage: StageConfig = field(default_factory=StageConfig)
    out: str = "scan.h5"
    overwrite: bool = False

    def __post_init__(self) -> None:
        if (self.k1_rad_s is None) != (self.k2_s_nm is None):
            raise ConfigError("gains: give both --k1 and --k2, or --gains auto")
        if self.speed_nm_s is not None:
            check_positive("speed_nm_s", self.speed_nm_s)
        check_positive("dt_s", self.dt_s)
        check_positive("noise_nm", self.noise_nm, allow_zero=True)
        if self.orbit_radius_nm is not None:
            check_positive("orbit_radius_nm", self.orbit_radius_nm)
        if self.sample is None and self.k1_rad_s is None:
            raise ConfigError(
                "gains: without a SAMPLE (external node) give --k1 and --k2; auto gains need the image"
            )


#: default tip speed, image pixels per second (1000 nm/s on the bundled 39 nm-pixel image)
DEFAULT_SPEED_PX_S = 25.0


def default_speed_nm_s(speed_nm_s: float | None, topo: Topography | None) -> float:
    """The given tip speed, or ``DEFAULT_SPEED_PX_S`` pixels per second (1000 nm/s without an image)."""
    if speed_nm_s is not None:
        return speed_nm_s
    return DEFAULT_SPEED_PX_S * float(topo.pixel_size_nm) if topo is not None else 1000.0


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


def resolve_gains(job: ScanJob, topo: Topography, surface: Surface) -> tuple[Gains, dict[str, Any]]:
    """The job's gains: given, or designed around the seed; and how they were obtained.

    Given gains are checked against Theorem 1 over the same region: each violated bound is a
    warning, or with ``strict`` an error naming the bound.
    """
    region = gain_region_nm(topo, job.start_nm)
    extremum = "min" if job.law == "descend" else "max"
    speed_nm_s = default_speed_nm_s(job.speed_nm_s, topo)
    if job.k1_rad_s is not None and job.k2_s_nm is not None:
        given = Gains(k1_rad_s=job.k1_rad_s, k2_s_nm=job.k2_s_nm)
        b = estimate_field_bounds(surface, region, extremum=extremum)
        chk = check_gains(
            given,
            sigma=b.sigma,
            eta=b.eta,
            speed_nm_s=speed_nm_s,
            flat_fraction=b.flat_fraction,
        )
        bounds = [v for v in chk.violations if v.startswith(("K1", "K2"))]
        if bounds and job.strict:
            raise ConfigError(f"gains (--strict): {bounds[0]} over the region around the seed")
        for v in bounds:
            log.warning("given gains: %s", v)
        return given, {"gains": "given", "violations": list(chk.violations)}
    radius = job.orbit_radius_nm if job.orbit_radius_nm is not None else topo.pixel_size_nm
    rep = auto_gains(
        surface, region, speed_nm_s=speed_nm_s, extremum=extremum, orbit_radius_nm=radius
    )
    for v in rep.violations:
        # a partly flat region is normal on real images (substrate between features)
        (log.info if v.startswith("Assumption 1 fails on") else log.warning)("auto gains: %s", v)
    return rep.gains, {"gains": "auto", **rep.to_dict()}


def run_scan_job(job: ScanJob, *, keep_rows: bool = False) -> tuple[ScanResult, MemorySink | None]:
    """The ``spm-scan scan`` job: load, design, connect, climb, record.

    Parameters
    ----------
    job : ScanJob
        What to do.
    keep_rows : bool
        Also keep every row in memory (for figures) and return that sink.
    """
    topo: Topography | None = None
    surface: Surface | None = None
    if job.sample is not None:
        topo, surface = load_sample(job.sample)
        check_start(surface, job.start_nm)
        speed_nm_s = default_speed_nm_s(job.speed_nm_s, topo)
        job = replace(job, speed_nm_s=speed_nm_s)
        gains, gains_info = resolve_gains(job, topo, surface)
    else:
        speed_nm_s = default_speed_nm_s(job.speed_nm_s, None)
        job = replace(job, speed_nm_s=speed_nm_s)
        assert job.k1_rad_s is not None and job.k2_s_nm is not None
        gains, gains_info = Gains(k1_rad_s=job.k1_rad_s, k2_s_nm=job.k2_s_nm), {"gains": "given"}
    controller = ControllerConfig(
        law=job.law,
        gains=gains,
        speed_nm_s=speed_nm_s,
        dt_s=job.dt_s,
        estimator_tau_s=job.estimator_tau_s,
    )
    max_path = job.max_path_nm
    if max_path is None and job.max_time_s is None:
        extra = 2.0 * max(topo.size_nm) if topo is not None else 0.0
        max_path = 400.0 * 2.0 * math.pi * controller.orbit_radius_nm + extra
    rules = StopRules(
        max_path_nm=max_path, max_time_s=job.max_time_s, stop_on_lock=job.stop_on_lock
    )
    planner = ReactivePlanner(
        ClimbConfig(
            start_nm=job.start_nm,
            heading_rad=job.heading_rad,
            controller=controller,
            lock=LockConfig(),
            refine=job.refine,
        )
    )
    config = {"job": _jsonable(asdict(job)), "rules": asdict(rules), "gains_design": gains_info}
    return record_run(
        planner,
        with_height_noise(job.stage, job.noise_nm),
        rules,
        out=job.out,
        overwrite=job.overwrite,
        surface=surface,
        topo=topo,
        dt_s=job.dt_s,
        seed=job.seed,
        start_nm=job.start_nm,
        step_nm=speed_nm_s * job.dt_s,
        config=config,
        controller={
            "law": job.law,
            **_flat(controller.to_dict()),
            "planner": json.dumps(planner.describe()),
        },
        keep_rows=keep_rows,
    )


def with_height_noise(stage: StageConfig, noise_nm: float | None) -> StageConfig:
    """The stage with the probe's RMS height noise overridden (None or 0: the plant's own)."""
    if not noise_nm:
        return stage
    return replace(stage, plant=replace(stage.plant, height_noise_nm=noise_nm))


class GroupAtCloseSink:
    """The scan record, plus one ``/entry/<group>`` written from ``items(reason)`` as it closes."""

    def __init__(
        self, writer: ScanWriter, group: str, items: Callable[[str], dict[str, Any]]
    ) -> None:
        self.writer = writer
        self.group = group
        self.items = items

    def append(self, block: np.ndarray) -> None:
        self.writer.append(block)

    def set_lock(self, lock: dict[str, Any]) -> None:
        self.writer.set_lock(lock)

    def set_extra(self, group: str, items: dict[str, Any]) -> None:
        self.writer.set_extra(group, items)

    def close(self, exit_status: str, reason: str = "") -> None:
        try:
            self.writer.set_extra(self.group, self.items(reason))
        finally:
            self.writer.close(exit_status, reason)


def record_run(
    planner: Planner,
    stage_cfg: StageConfig,
    rules: StopRules,
    *,
    out: str | Path,
    overwrite: bool,
    surface: Surface | None,
    topo: Topography | None,
    dt_s: float,
    seed: int,
    start_nm: tuple[float, float],
    step_nm: float,
    config: dict[str, Any],
    controller: dict[str, Any],
    final_group: tuple[str, Callable[[str], dict[str, Any]]] | None = None,
    keep_rows: bool = False,
) -> tuple[ScanResult, MemorySink | None]:
    """Open the stage, create the scan record and run the planner: what every scan job shares.

    ``final_group = (name, items)`` writes ``/entry/<name>`` from ``items(reason)`` when the
    run ends, however it ends (the job's own results: track, contour); ``keep_rows`` also keeps
    every row in memory (figures).
    """
    sample_info = (
        sample_record(topo)
        if topo is not None
        else {"source": "carried by the external stage node"}
    )
    with open_stage(stage_cfg, surface=surface, dt_s=dt_s, seed=seed, start_nm=start_nm) as stage:
        instrument = {
            **stage.describe(),
            "transport": "in-process" if stage_cfg.kind == "direct" else stage_cfg.interface,
            "embedded_node": stage_cfg.embedded,
            "stage_config": json.dumps(_jsonable(asdict(stage_cfg))),
        }
        writer = ScanWriter(
            Path(out),
            config=config,
            instrument=instrument,
            sample=sample_info,
            controller=controller,
            overwrite=overwrite,
        )
        sinks: list[Sink] = [
            writer if final_group is None else GroupAtCloseSink(writer, *final_group)
        ]
        memory = MemorySink() if keep_rows else None
        if memory is not None:
            sinks.append(memory)
        result = run_scan(planner, stage, rules, step_nm=step_nm, sinks=tuple(sinks))
    return result, memory


def _flat(d: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                out[f"{kk}"] = vv
        else:
            out[k] = v
    return out


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=str))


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
    from spm_scan.planners import raster_path, serpentine_path, spiral_path

    if pattern == "raster":
        return raster_path(region_nm, lines)
    if pattern == "serpentine":
        return serpentine_path(region_nm, lines)
    x0, y0, x1, y1 = region_nm
    half = 0.5 * min(x1 - x0, y1 - y0)
    return spiral_path((0.5 * (x0 + x1), 0.5 * (y0 + y1)), half, 2 * half / lines, step_nm)


def run_raster_job(job: RasterJob) -> ScanResult:
    """The ``spm-scan raster`` job."""
    from spm_scan.planners import PathPlanner

    topo, surface = load_sample(job.sample)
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
    start = (float(planner.points[0, 0]), float(planner.points[0, 1]))
    config = {"job": _jsonable(asdict(job)), "rules": asdict(rules)}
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


@dataclass(frozen=True, kw_only=True)
class ReconstructJob:
    """Grid the samples of a scan record.

    Attributes
    ----------
    scan : str
        Scan record (``spm-scan scan`` / ``raster``).
    method : str
        One of ``reconstruction.grid.METHODS``.
    pixel_size_nm : float or None
        Output pixel (default: the sample's pixel size recorded in the scan).
    region_nm : (x0, y0, x1, y1) or None
        Output region (default: the samples' bounding box).
    max_gap_nm : float or None
        Pixels farther than this from every sample are invalid (default: 3 pixels).
    out : str
        Map file (NeXus HDF5).
    gsf : str or None
        Also export for Gwyddion: the map (invalid pixels set to the lowest valid height) and
        ``<stem>.mask.gsf`` (1 = valid).
    overwrite : bool
        Replace existing outputs.
    """

    scan: str
    method: str = "linear"
    pixel_size_nm: float | None = None
    region_nm: tuple[float, float, float, float] | None = None
    max_gap_nm: float | None = None
    out: str = "map.h5"
    gsf: str | None = None
    overwrite: bool = False


def run_reconstruct_job(job: ReconstructJob) -> dict[str, Any]:
    """The ``spm-scan reconstruct`` job; returns a summary (pixels, coverage, files)."""
    from reconstruction.grid import METHODS, GridSpec, reconstruct
    from spm_scan.recording import read_scan
    from spm_scan.report import write_map
    from spm_scan.topography import write_gsf

    if job.method not in METHODS:
        raise ConfigError(f"--method: expected one of {', '.join(METHODS)}, got {job.method!r}")
    rec = read_scan(job.scan)
    if rec.n_committed < 3:
        raise ConfigError(
            f"{job.scan}: {rec.n_committed} committed samples; a map needs at least 3"
        )
    x, y, z = rec.columns["x_nm"], rec.columns["y_nm"], rec.columns["z_nm"]
    px = job.pixel_size_nm
    if px is None:
        px = rec.sample.get("pixel_size_nm")
        if px is None:
            raise ConfigError(f"{job.scan}: no sample pixel size recorded; give --pixel-size-nm")
        px = float(np.asarray(px))
    check_positive("pixel_size_nm", px)
    x0, y0, x1, y1 = (
        job.region_nm if job.region_nm is not None else (x.min(), y.min(), x.max(), y.max())
    )
    nx, ny = max(1, math.ceil((x1 - x0) / px)), max(1, math.ceil((y1 - y0) / px))
    if nx * ny > 2**24:
        raise ConfigError(
            f"--pixel-size-nm: {px:g} nm gives a {ny}x{nx} map; choose a larger pixel"
        )
    grid = GridSpec(x0_nm=float(x0), y0_nm=float(y0), pixel_size_nm=px, nx=nx, ny=ny)
    opts = {"max_gap_nm": job.max_gap_nm} if job.max_gap_nm is not None else {}
    img, valid = reconstruct(x, y, z, grid, job.method, **opts)
    meta = {
        "scan": str(job.scan),
        "scan_run_uid": rec.run_uid,
        "method": job.method,
        "pixel_size_nm": px,
        "samples": rec.n_committed,
        "sample": rec.sample,
        **opts,
    }
    write_map(
        job.out,
        img,
        valid,
        x0_nm=float(x0),
        y0_nm=float(y0),
        pixel_size_nm=px,
        metadata=meta,
        overwrite=job.overwrite,
    )
    files = [job.out]
    if job.gsf is not None:
        if not valid.any():
            raise ConfigError(f"{job.scan}: no valid pixel to export")
        filled = np.where(valid, img, np.nanmin(img[valid]))
        gsf = Path(job.gsf)
        mask_path = gsf.with_name(gsf.stem + ".mask.gsf")
        for p in (gsf, mask_path):
            if p.exists() and not job.overwrite:
                raise ConfigError(f"{p}: exists; pass --overwrite to replace it")
        md = {
            "source": str(job.scan),
            "processing": [{"step": "reconstruct", "method": job.method}],
        }
        write_gsf(
            gsf,
            Topography(
                height_nm=filled, pixel_size_nm=px, origin_nm=(float(x0), float(y0)), metadata=md
            ),
        )
        write_gsf(
            mask_path,
            Topography(
                height_nm=valid.astype(float),
                pixel_size_nm=px,
                origin_nm=(float(x0), float(y0)),
                metadata=md,
            ),
        )
        files += [str(gsf), str(mask_path)]
    return {
        "shape": [ny, nx],
        "pixel_size_nm": px,
        "coverage": float(valid.mean()),
        "files": files,
        "method": job.method,
    }
