"""How ``compare`` sets up every run: its configuration (:class:`CompareConfig`), the simulated
instrument of each run, and :func:`run_all`, which runs a list of planners to their stops
(on the batch engine, or one ``run_scan`` each: the same rows, to the bit) and keeps what each
run gave (:class:`Run`: its rows, its stop, its lock and the noise its probe measured).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from instruments.direct import DirectStage
from instruments.factory import fit_travel
from instruments.sim import PlantConfig
from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.engine.kernel import CompiledPlanner
from spm_scan.engine.lock import LockResult
from spm_scan.engine.runner import MemorySink, StopRules, run_scan
from spm_scan.engine.swarm import run_climbs
from spm_scan.jobs.climb import ClimbSettings
from spm_scan.sample.surface import Surface

__all__ = [
    "MAX_SEED_RADIUS_PX",
    "RUN_BATCH",
    "CompareConfig",
    "Run",
    "config_dict",
    "direct_stage",
    "run_all",
    "tip_speed_nm_s",
]

MAX_SEED_RADIUS_PX = 1000.0
"""The largest prior radius (px): 10^300 made the climbs' path budget overflow (exit 1)."""


@dataclass(frozen=True, kw_only=True)
class CompareConfig:
    """How a comparison is run (every field is recorded in the report).

    Attributes
    ----------
    features : int or None
        Compare the N most prominent maxima (None: all of them).
    prominence_nm : float or None
        Dynamic a maximum needs to be a target, nm; None: ``prominence_fraction`` of the
        image's robust height range (0.5th to 99.9th percentile), so that atomic-scale and
        micrometre images are handled alike.
    prominence_fraction : float
        See ``prominence_nm``.
    border_px : int
        Targets closer than this to the image border are left out.
    seed_offset_px, seed_radius_px : float
        Simulated seeds' distance from the truth; the prior radius (raster region half-width).
    climb : ClimbSettings
        The climb's settings (:mod:`spm_scan.jobs.climb`); its tip speed and control period
        are every run's, the rasters' and the atom tracker's too (speed None: 25 image
        pixels per second, within the stage's bandwidth).
    plant : PlantConfig or None
        Instrument physics (noise included); None (the default): the scanner class matched
        to each sample (:func:`instruments.sim.scanner_for`, as ``--plant auto``), resolved
        when the sample is loaded.
    noise_nm : float or None
        Height noise overriding the plant's.
    seed : int
        Random seed: seed directions and instrument noise.
    max_path_nm : float or None
        Non-raster path budget (default: 100 orbit circumferences + 4 seed radii).
    sweep_lines : tuple of int
        Raster line counts of the sweep.
    roi_radius_px : float
        Radius of the neighbourhood scored for reconstruction, px.
    reconstruction_method : str
        Gridding for the neighbourhood maps (``reconstruction.grid.METHODS``).
    raster_fit_radius_px : float
        Radius of the raster's local quadratic fit around its argmax, image px.
    survey_spacing_px : float or None
        Find the seeds by a coarse serpentine survey of the whole image with this line
        spacing (px) instead of simulating them: its maxima are the seeds, the prior radius
        becomes the spacing, and the survey's path is shared out over the features and added
        to both methods' paths.
    """

    features: int | None = None
    prominence_nm: float | None = None
    prominence_fraction: float = 0.2
    border_px: int = 8
    seed_offset_px: float = 3.0
    seed_radius_px: float = 4.0
    climb: ClimbSettings = field(default_factory=ClimbSettings)
    plant: PlantConfig | None = None
    noise_nm: float | None = None
    seed: int = 0
    max_path_nm: float | None = None
    sweep_lines: tuple[int, ...] = (4, 6, 8, 11, 16, 23, 32, 45, 64, 91, 128)
    roi_radius_px: float = 3.0
    reconstruction_method: str = "linear"
    raster_fit_radius_px: float = 0.5
    survey_spacing_px: float | None = None

    def __post_init__(self) -> None:
        if self.features is not None and (not isinstance(self.features, int) or self.features < 1):
            raise ConfigError(
                f"features: expected 'auto' or an integer >= 1, got {self.features!r}"
            )
        if self.prominence_nm is not None:
            check_positive("prominence_nm", self.prominence_nm)
        if not 0 < self.prominence_fraction < 1:
            raise ConfigError(
                f"prominence_fraction: expected 0 < f < 1, got {self.prominence_fraction!r}"
            )
        check_positive("seed_offset_px", self.seed_offset_px, allow_zero=True)
        if not check_positive("seed_radius_px", self.seed_radius_px) <= MAX_SEED_RADIUS_PX:
            raise ConfigError(
                f"seed_radius_px: expected at most {MAX_SEED_RADIUS_PX:g} px (a prior, not the "
                f"image), got {self.seed_radius_px!r}"
            )
        if self.seed_offset_px >= self.seed_radius_px:
            raise ConfigError(
                f"seed_offset_px: the simulated seeds must lie inside the prior radius "
                f"({self.seed_radius_px:g} px), got {self.seed_offset_px:g}"
            )
        check_positive("roi_radius_px", self.roi_radius_px)
        if self.noise_nm is not None:
            check_positive("noise_nm", self.noise_nm, allow_zero=True)
        if self.max_path_nm is not None:
            check_positive("max_path_nm", self.max_path_nm)
        check_positive("raster_fit_radius_px", self.raster_fit_radius_px)
        if self.survey_spacing_px is not None:
            check_positive("survey_spacing_px", self.survey_spacing_px)
        if not self.sweep_lines or any(not isinstance(n, int) or n < 2 for n in self.sweep_lines):
            raise ConfigError(f"sweep_lines: expected integers >= 2, got {self.sweep_lines!r}")

    @property
    def effective_plant(self) -> PlantConfig:
        if self.plant is None:
            raise ConfigError("compare: the plant is resolved per sample (compare_sample)")
        return (
            replace(self.plant, height_noise_nm=self.noise_nm)
            if self.noise_nm is not None
            else self.plant
        )


def config_dict(cfg: CompareConfig) -> dict[str, Any]:
    """JSON-serialisable configuration."""
    d = asdict(cfg)
    d["plant"] = cfg.plant.to_dict() if cfg.plant is not None else "auto"
    d["sweep_lines"] = list(cfg.sweep_lines)
    return d


def tip_speed_nm_s(cfg: CompareConfig) -> float:
    """The tip speed, nm/s, of a configuration :func:`~spm_scan.jobs.compare.compare_sample`
    has resolved (every run's: climbs, atom trackers, rasters)."""
    if cfg.climb.speed_nm_s is None:
        raise ConfigError("compare: speed_nm_s: expected a resolved speed (nm/s), got None")
    return cfg.climb.speed_nm_s


def direct_stage(
    surface: Surface, cfg: CompareConfig, start: tuple[float, float], seed: int
) -> DirectStage:
    """The simulated instrument of one run: the plant fitted to the surface, at ``start``."""
    plant = fit_travel(cfg.effective_plant, surface.bounds_nm)
    return DirectStage(surface, dt_s=cfg.climb.dt_s, config=plant, seed=seed, start_nm=start)


@dataclass(frozen=True, kw_only=True)
class Run:
    """One run as it ran: every row (``engine.ROW`` layout), how it ended, what it measured."""

    rows: np.ndarray
    samples: int
    path_nm: float
    time_s: float
    stop: str
    lock: LockResult | None
    noise_nm: float = math.nan  # the height noise the run's probe measured (its probe event)
    groups: dict[str, dict[str, Any]] = field(default_factory=dict, repr=False)


#: runs advanced together by the batch engine (bounds its page buffers and the rows it keeps)
RUN_BATCH = 64


def run_all(
    runs: Sequence[tuple[CompiledPlanner, DirectStage, StopRules]],
    step_nm: float,
    *,
    batch: bool = True,
) -> list[Run]:
    """Every ``(planner, stage, rules)`` run to its stop, its rows and events kept.

    ``batch``: through the batch engine (:func:`spm_scan.engine.swarm.run_climbs`),
    ``RUN_BATCH`` at a time; otherwise one :func:`~spm_scan.engine.runner.run_scan` after
    another.  Both give the same rows, locks, stops and events (tested bit for bit).
    """
    out: list[Run] = []
    for k in range(0, len(runs), RUN_BATCH if batch else 1):
        chunk = runs[k : k + (RUN_BATCH if batch else 1)]
        sinks = [MemorySink() for _ in chunk]
        if batch:
            ends = run_climbs(
                [p for p, _, _ in chunk],
                [s for _, s, _ in chunk],
                [r for _, _, r in chunk],
                sinks=[(s,) for s in sinks],
            )
            got = [(o.samples, o.path_nm, o.time_s, o.stop, o.lock) for o in ends]
        else:
            (planner, stage, rules), sink = chunk[0], sinks[0]
            r = run_scan(planner, stage, rules, step_nm=step_nm, sinks=(sink,))
            got = [(r.samples, r.path_nm, r.time_s, r.stop, r.lock)]
        for sink, (samples, path_nm, time_s, stop, lock) in zip(sinks, got, strict=True):
            noise = float(sink.groups.get("probe", {}).get("noise_nm", math.nan))
            out.append(
                Run(
                    rows=sink.rows,
                    samples=samples,
                    path_nm=path_nm,
                    time_s=time_s,
                    stop=stop,
                    lock=lock,
                    noise_nm=noise,
                    groups=sink.groups,
                )
            )
    return out
