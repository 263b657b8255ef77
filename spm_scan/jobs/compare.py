"""Non-raster versus raster and atom tracking: localisation error against path, per feature.

The method (also in the README):

* **Targets** are the prominent maxima of the sample (dynamic >= ``prominence_nm``), refined
  to sub-pixel on the continuous surface (:mod:`spm_scan.sample.truth`; evaluation only).
* **Prior knowledge** is a seed per feature and a radius ``seed_radius_px``: the user knows
  the feature lies within that radius of the seed (from an overview image, or from a seeds
  file), or a cheap coarse survey found it (``survey_spacing_px``: a serpentine over the
  whole image whose maxima are the seeds, prior radius = the spacing, and whose path is
  shared out over the features and counted in both methods' paths).
  Simulated seeds lie ``seed_offset_px`` from the truth in a direction set by the run's
  seed.  Every method gets the same prior and the same simulated instrument (plant, noise,
  tip speed, control period).
* **Non-raster**: the climb from the seed with ``scan``'s defaults (the probe, the design
  from the measured noise, the statistical lock and the estimate: docs/climb.md), until the
  estimate is complete (or its path budget); its path is the whole path up to the stop.
* **Atom tracking**: the tuned tracker (:mod:`spm_scan.engine.atom_tracking`) from the same
  seed, with the same probe, budget and instrument: what SPM users reach for today.
* **Cramer-Rao bounds** of each run's own samples, for the noise the probe measured
  (:mod:`reconstruction.bounds`: the known surface translated; the top known to be locally
  quadratic within ``CRB_RADIUS_PX``); ``error_over_bound`` is the error over the latter.
* **Raster**: trace lines (+x) with fly-back over the square the prior demands (half-width
  ``seed_radius_px`` around the seed), at the same speed and sampling.  The samples make
  the raster image as an instrument does (per-pixel mean, pixel = line spacing); the
  extremum is the image's argmax refined by a
  local quadratic fit to the raw samples within ``raster_fit_radius_px`` image pixels of it
  (at least 1.5 line spacings) -- the paraboloid an analyst fits to the top of a peak.  At
  fine line spacing a 3x3 fit on the grid would see less curvature than noise (the top 2 nm
  of a 150 nm-wide particle drop by 0.05 nm); the 3x3 grid refinement
  (:func:`reconstruction.localisation.subpixel_peak`) is the fallback when the fit fails.
  - *matched*: the line count whose path is closest to the non-raster path;
  - *sweep*: line counts ``sweep_lines``; the raster path at equal error is interpolated
    (log-log) between the first sweep point at or below the non-raster error and the one
    before it; if no sweep point reaches it, the value is reported as a lower bound (the
    longest sweep path) and flagged ``censored``.
* **Neighbourhood reconstruction**: the samples of each run, gridded with
  ``reconstruction_method`` on a grid of the image's pixel size, against the continuous
  surface over the disc of ``roi_radius_px`` around the truth: RMSE, MAE, PSNR, SSIM and
  coverage (:func:`reconstruction.metrics.compare_maps`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from instruments.factory import fit_travel
from instruments.sim import scanner_for
from spm_scan.base.errors import ConfigError
from spm_scan.base.rows import COL_X_NM, COL_X_SET_NM, COL_Y_NM, COL_Y_SET_NM
from spm_scan.engine.atom_tracking import AtomTrackConfig, AtomTrackingPlanner
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.paths import raster_path
from spm_scan.engine.planners import PathPlanner, ReactivePlanner
from spm_scan.engine.runner import StopRules
from spm_scan.jobs.climb import climb_config, resolved_climb
from spm_scan.jobs.common import PreparedSample, prepare_sample
from spm_scan.jobs.compare_metrics import (
    equal_error_path,
    neighbourhood_metrics,
    raster_extremum,
    raster_image,
    raster_lines_for_path,
    sample_bounds,
)
from spm_scan.jobs.compare_seeds import (
    assign_seeds,
    read_seeds,
    simulated_seeds,
    survey_seeds,
    target_prominence_nm,
)
from spm_scan.jobs.compare_setup import (
    MAX_SEED_RADIUS_PX,
    CompareConfig,
    Run,
    config_dict,
    direct_stage,
    run_all,
    tip_speed_nm_s,
)
from spm_scan.sample.spec import SampleSpec
from spm_scan.sample.surface import Surface
from spm_scan.sample.topography import Topography
from spm_scan.sample.truth import Extremum, prominent_extrema

__all__ = [
    "MAX_SEED_RADIUS_PX",
    "ClimbRun",
    "ClimbSetup",
    "CompareConfig",
    "Comparison",
    "FeatureResult",
    "RunResult",
    "climb_setup",
    "compare_feature",
    "compare_sample",
    "config_dict",
    "equal_error_path",
    "raster_image",
    "read_seeds",
    "run_feature_climbs",
    "run_raster",
    "simulated_seeds",
    "target_prominence_nm",
]

log = logging.getLogger(__name__)

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))

#: one feature's climb as it ran (:class:`~spm_scan.jobs.compare_setup.Run`)
ClimbRun = Run


@dataclass(frozen=True, kw_only=True)
class RunResult:
    """One run (non-raster climb or raster) and how well it localised the target."""

    method: str
    x_nm: float
    y_nm: float
    error_nm: float
    path_nm: float
    samples: int
    time_s: float
    ok: bool
    lines: int = 0
    uncertainty_nm: float = math.nan
    reconstruction: dict[str, float] = field(default_factory=dict)
    crb_translation_nm: float = math.nan
    crb_quadratic_nm: float = math.nan

    @property
    def error_over_bound(self) -> float:
        """Localisation error over the local-quadratic Cramer-Rao bound of its own samples."""
        return self.error_nm / self.crb_quadratic_nm if self.crb_quadratic_nm > 0 else math.nan

    def summary(self) -> dict[str, Any]:
        return {
            "x_nm": self.x_nm,
            "y_nm": self.y_nm,
            "error_nm": self.error_nm,
            "path_nm": self.path_nm,
            "crb_translation_nm": self.crb_translation_nm,
            "crb_quadratic_nm": self.crb_quadratic_nm,
            "error_over_bound": self.error_over_bound,
        }


@dataclass(frozen=True, kw_only=True)
class FeatureResult:
    """Everything measured for one target."""

    index: int
    truth: Extremum
    seed_nm: tuple[float, float]
    region_nm: tuple[float, float, float, float]
    nonraster: RunResult
    raster: RunResult
    sweep: tuple[RunResult, ...]
    raster_path_for_equal_error_nm: float
    censored: bool
    rows: dict[str, np.ndarray]
    maps: dict[str, Any]
    atom: RunResult  # atom tracking from the same seed

    @property
    def path_ratio(self) -> float:
        """Raster path needed for the non-raster error, over the non-raster path."""
        return self.raster_path_for_equal_error_nm / self.nonraster.path_nm

    def to_json(self, pixel_size_nm: float) -> dict[str, Any]:
        return {
            "truth_x_nm": self.truth.x_nm,
            "truth_y_nm": self.truth.y_nm,
            "prominence_nm": self.truth.prominence_nm,
            "seed_x_nm": self.seed_nm[0],
            "seed_y_nm": self.seed_nm[1],
            "nonraster": {
                **self.nonraster.summary(),
                "error_px": self.nonraster.error_nm / pixel_size_nm,
                "locked": self.nonraster.ok,
                "samples": self.nonraster.samples,
            },
            "raster": {
                **self.raster.summary(),
                "error_px": self.raster.error_nm / pixel_size_nm,
                "lines": self.raster.lines,
                "samples": self.raster.samples,
            },
            "raster_path_for_equal_error_nm": self.raster_path_for_equal_error_nm,
            "raster_path_for_equal_error_censored": self.censored,
            "path_ratio_at_equal_error": self.path_ratio,
            "reconstruction_nonraster": self.nonraster.reconstruction,
            "reconstruction_raster": self.raster.reconstruction,
            "atom_tracking": {
                **self.atom.summary(),
                "error_px": self.atom.error_nm / pixel_size_nm,
                "locked": self.atom.ok,
                "samples": self.atom.samples,
            },
        }


@dataclass(frozen=True, kw_only=True)
class Comparison:
    """A whole comparison on one sample."""

    config: CompareConfig
    sample: SampleSpec
    topography: Topography
    features: tuple[FeatureResult, ...]
    prominence_nm: float = math.nan
    survey_path_nm: float = 0.0

    @property
    def pixel_size_nm(self) -> float:
        return float(self.topography.pixel_size_nm)

    def aggregate(self) -> dict[str, float]:
        """Median and 90th percentile of the per-feature numbers."""
        px = self.pixel_size_nm
        if not self.features:
            return {"features": 0}
        cols = {
            "nonraster_error_nm": [f.nonraster.error_nm for f in self.features],
            "raster_error_nm": [f.raster.error_nm for f in self.features],
            "nonraster_path_nm": [f.nonraster.path_nm for f in self.features],
            "raster_path_nm": [f.raster.path_nm for f in self.features],
            "raster_path_for_equal_error_nm": [
                f.raster_path_for_equal_error_nm for f in self.features
            ],
            "path_ratio_at_equal_error": [f.path_ratio for f in self.features],
            "nonraster_rmse_nm": [
                f.nonraster.reconstruction.get("rmse", math.nan) for f in self.features
            ],
            "raster_rmse_nm": [
                f.raster.reconstruction.get("rmse", math.nan) for f in self.features
            ],
            "nonraster_crb_quadratic_nm": [f.nonraster.crb_quadratic_nm for f in self.features],
            "nonraster_crb_translation_nm": [f.nonraster.crb_translation_nm for f in self.features],
            "nonraster_error_over_bound": [f.nonraster.error_over_bound for f in self.features],
            "raster_error_over_bound": [f.raster.error_over_bound for f in self.features],
            "atom_error_nm": [f.atom.error_nm for f in self.features],
            "atom_path_nm": [f.atom.path_nm for f in self.features],
            "atom_error_over_bound": [f.atom.error_over_bound for f in self.features],
        }
        out: dict[str, float] = {
            "features": len(self.features),
            "prominence_nm": self.prominence_nm,
            "locked": sum(f.nonraster.ok for f in self.features),
            "atom_locked": sum(f.atom.ok for f in self.features),
            "censored": sum(f.censored for f in self.features),
        }
        for k, v in cols.items():
            a = np.asarray(v, float)
            out[f"{k}_median"] = float(np.nanmedian(a)) if np.isfinite(a).any() else math.nan
            out[f"{k}_p90"] = float(np.nanpercentile(a, 90)) if np.isfinite(a).any() else math.nan
        out["survey_path_nm"] = self.survey_path_nm
        out["nonraster_error_px_median"] = out["nonraster_error_nm_median"] / px
        out["raster_error_px_median"] = out["raster_error_nm_median"] / px
        out["atom_error_px_median"] = out["atom_error_nm_median"] / px
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "features": [f.to_json(self.pixel_size_nm) for f in self.features],
            "aggregate": self.aggregate(),
        }


# --------------------------------------------------------------------------------------
# the runs of each method (set up here, run by compare_setup.run_all)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class ClimbSetup:
    """One feature's climb: its configuration, noise seed and path budget (nm)."""

    config: ClimbConfig
    noise_seed: int
    budget_nm: float


def climb_setup(
    index: int,
    truth: Extremum,
    seed_nm: tuple[float, float],
    topo: Topography,
    surface: Surface,
    cfg: CompareConfig,
) -> ClimbSetup:
    """The climb on one target: from the seed, probe, design, climb, lock (docs/climb.md)."""
    px = float(topo.pixel_size_nm)
    law = "ascend" if truth.kind == "max" else "descend"
    heading = (GOLDEN_ANGLE * (index + 1) + cfg.seed) % (2 * math.pi)
    config = climb_config(
        replace(cfg.climb, law=law),
        start_nm=seed_nm,
        heading_rad=heading,
        pixel_size_nm=px,
        plant=fit_travel(cfg.effective_plant, surface.bounds_nm),
    )
    budget = cfg.max_path_nm or (
        100 * 2 * math.pi * config.controller.orbit_radius_nm + 4 * cfg.seed_radius_px * px
    )
    return ClimbSetup(config=config, noise_seed=cfg.seed * 1000 + index, budget_nm=budget)


def run_feature_climbs(
    setups: list[ClimbSetup], surface: Surface, cfg: CompareConfig, *, batch: bool = True
) -> list[Run]:
    """Run the features' climbs on the in-process stage (:class:`DirectStage`): on the batch
    engine, or (``batch=False``) one ``run_scan`` after another; the same rows, locks, stops
    and probe events (tested bit for bit)."""
    runs = [
        (
            ReactivePlanner(s.config),
            direct_stage(surface, cfg, s.config.start_nm, s.noise_seed),
            StopRules(max_path_nm=s.budget_nm),
        )
        for s in setups
    ]
    return run_all(runs, tip_speed_nm_s(cfg) * cfg.climb.dt_s, batch=batch)


def _budget_nm(cfg: CompareConfig, px: float) -> float:
    """The atom tracker's path budget: the climb's (100 orbits of a pixel and 4 prior radii)."""
    return cfg.max_path_nm or (100 * 2 * math.pi * px + 4 * cfg.seed_radius_px * px)


def _atom_run(
    surface: Surface,
    cfg: CompareConfig,
    truth: Extremum,
    seed_nm: tuple[float, float],
    seed: int,
    px: float,
) -> tuple[AtomTrackingPlanner, Any, StopRules]:
    """Atom tracking (:mod:`spm_scan.engine.atom_tracking`, its tuned defaults and the climb's
    probe) from the climb's seed, at its speed, on the same instrument and budget."""
    plant = fit_travel(cfg.effective_plant, surface.bounds_nm)
    acfg = AtomTrackConfig.for_pixel(
        px, start_nm=seed_nm, speed_nm_s=tip_speed_nm_s(cfg), dt_s=cfg.climb.dt_s,
        extremum="max" if truth.kind == "max" else "min",
        dac_lsb_nm=plant.dac_lsb_nm, dac_zero_nm=plant.travel_min_nm,
        stage_f0_hz=plant.f0_hz if plant.f0_hz > 0 else math.inf,
        z_bandwidth_hz=plant.z_bandwidth_hz,
    )  # fmt: skip
    stage = direct_stage(surface, cfg, seed_nm, seed)
    return AtomTrackingPlanner(acfg), stage, StopRules(max_path_nm=_budget_nm(cfg, px))


def _raster_run(
    surface: Surface,
    cfg: CompareConfig,
    region: tuple[float, float, float, float],
    lines: int,
    seed: int,
) -> tuple[PathPlanner, Any, StopRules]:
    """A raster (trace lines with fly-back) of ``lines`` lines over ``region``."""
    planner = PathPlanner(
        raster_path(region, lines), speed_nm_s=tip_speed_nm_s(cfg), dt_s=cfg.climb.dt_s,
        kind="raster",
    )  # fmt: skip
    start = (float(planner.points[0, 0]), float(planner.points[0, 1]))
    step = tip_speed_nm_s(cfg) * cfg.climb.dt_s
    rules = StopRules(max_path_nm=planner.path_nm + 10 * step, stop_on_lock=False)
    return planner, direct_stage(surface, cfg, start, seed), rules


def _raster_result(
    run: Run,
    region: tuple[float, float, float, float],
    lines: int,
    truth: Extremum,
    cfg: CompareConfig,
    px_image: float,
) -> tuple[RunResult, tuple[np.ndarray, np.ndarray, Any]]:
    """A raster's localisation (:func:`~spm_scan.jobs.compare_metrics.raster_extremum`)."""
    x, y, ok, image = raster_extremum(
        run.rows, region, lines, truth.kind, cfg.raster_fit_radius_px * px_image
    )
    return (
        RunResult(
            method="raster",
            x_nm=x,
            y_nm=y,
            error_nm=math.hypot(x - truth.x_nm, y - truth.y_nm),
            path_nm=run.path_nm,
            samples=run.samples,
            time_s=run.time_s,
            ok=ok,
            lines=lines,
        ),
        image,
    )


def run_raster(
    surface: Surface,
    cfg: CompareConfig,
    region: tuple[float, float, float, float],
    lines: int,
    truth: Extremum,
    seed: int,
    px_image: float,
) -> tuple[RunResult, np.ndarray, tuple[np.ndarray, np.ndarray, Any]]:
    """One raster over ``region`` and its localisation: ``(result, rows, (image, valid, grid))``."""
    step = tip_speed_nm_s(cfg) * cfg.climb.dt_s
    (run,) = run_all([_raster_run(surface, cfg, region, lines, seed)], step, batch=False)
    result, image = _raster_result(run, region, lines, truth, cfg, px_image)
    return result, run.rows, image


def _located(
    method: str,
    run: Run,
    truth: Extremum,
    surface: Surface,
    noise_nm: float,
    px: float,
    *,
    end_columns: tuple[int, int],
) -> RunResult:
    """A climb's or atom tracker's result: its lock (the estimate), else where it ended
    (``end_columns`` of the last row), and the Cramer-Rao bounds of its own samples."""
    lk = run.lock
    if lk is not None:
        ex, ey = lk.x_nm, lk.y_nm
    else:
        ex, ey = float(run.rows[-1, end_columns[0]]), float(run.rows[-1, end_columns[1]])
    crb_t, crb_q = sample_bounds(run.rows, surface, truth, noise_nm, px)
    return RunResult(
        method=method,
        x_nm=ex,
        y_nm=ey,
        error_nm=math.hypot(ex - truth.x_nm, ey - truth.y_nm),
        path_nm=run.path_nm,
        samples=run.samples,
        time_s=run.time_s,
        ok=lk is not None if method == "nonraster" else run.stop == "lock" and lk is not None,
        uncertainty_nm=lk.uncertainty_nm if lk is not None else math.nan,
        crb_translation_nm=crb_t,
        crb_quadratic_nm=crb_q,
    )


# --------------------------------------------------------------------------------------
# one feature, one sample
# --------------------------------------------------------------------------------------
def compare_feature(
    index: int,
    truth: Extremum,
    seed_nm: tuple[float, float],
    topo: Topography,
    surface: Surface,
    cfg: CompareConfig,
    climb: Run | None = None,
    atom: Run | None = None,
    *,
    batch: bool = False,
) -> FeatureResult:
    """Every method on one target: its climb and atom tracker (``climb``, ``atom``: already
    run; None: run here), and the rasters over the prior's square, matched and swept (run
    here, together on the batch engine with ``batch``, else one ``run_scan`` each)."""
    px = float(topo.pixel_size_nm)
    noise_seed = cfg.seed * 1000 + index
    step = tip_speed_nm_s(cfg) * cfg.climb.dt_s
    if climb is None:
        setup = climb_setup(index, truth, seed_nm, topo, surface, cfg)
        climb = run_feature_climbs([setup], surface, cfg, batch=batch)[0]
    if atom is None:
        spec = _atom_run(surface, cfg, truth, seed_nm, noise_seed + 700, px)
        atom = run_all([spec], step, batch=batch)[0]
    roi = cfg.roi_radius_px * px
    nonraster = _located(
        "nonraster", climb, truth, surface, climb.noise_nm, px, end_columns=(COL_X_NM, COL_Y_NM)
    )
    rec_nr, map_nr = neighbourhood_metrics(
        climb.rows, surface, truth, px, roi, cfg.reconstruction_method
    )
    nonraster = replace(nonraster, reconstruction=rec_nr)
    # the rasters over the square the prior demands: the one matched to the climb's path
    # (the path up to its stop: a given-up refinement's path counts too), and the sweep
    r = cfg.seed_radius_px * px
    region = (seed_nm[0] - r, seed_nm[1] - r, seed_nm[0] + r, seed_nm[1] + r)
    n_match = raster_lines_for_path(2 * r, nonraster.path_nm)
    lines = (n_match, *cfg.sweep_lines)
    seeds = (noise_seed + 500, *(noise_seed + 500 + n for n in cfg.sweep_lines))
    rasters = run_all(
        [_raster_run(surface, cfg, region, n, s) for n, s in zip(lines, seeds, strict=True)],
        step,
        batch=batch,
    )
    results = [
        _raster_result(run, region, n, truth, cfg, px)[0]
        for run, n in zip(rasters, lines, strict=True)
    ]
    r_rows = rasters[0].rows
    rec_r, map_r = neighbourhood_metrics(r_rows, surface, truth, px, roi, cfg.reconstruction_method)
    crb_t, crb_q = sample_bounds(r_rows, surface, truth, climb.noise_nm, px)
    matched = replace(
        results[0],
        method="raster-matched",
        reconstruction=rec_r,
        crb_translation_nm=crb_t,
        crb_quadratic_nm=crb_q,
    )
    sweep = results[1:]
    eq_path, censored = equal_error_path(sweep, nonraster.error_nm)
    atom_result = _located(
        "atom-tracking", atom, truth, surface, climb.noise_nm, px,
        end_columns=(COL_X_SET_NM, COL_Y_SET_NM),
    )  # fmt: skip
    return FeatureResult(
        index=index,
        truth=truth,
        seed_nm=seed_nm,
        region_nm=region,
        nonraster=nonraster,
        raster=matched,
        sweep=tuple(sweep),
        raster_path_for_equal_error_nm=eq_path,
        censored=censored,
        rows={"nonraster": climb.rows, "raster": r_rows, "atom": atom.rows},
        maps={"nonraster": map_nr, "raster": map_r},
        atom=atom_result,
    )


def compare_sample(
    sample: SampleSpec | PreparedSample,
    cfg: CompareConfig,
    *,
    seeds: list[tuple[float, float]] | None = None,
    progress: Callable[[int, int], None] | None = None,
    batch: bool = True,
) -> Comparison:
    """Run the comparison on every target of a sample.

    ``sample``: the image, read and prepared here unless it is a :class:`PreparedSample`.
    ``batch``: the climbs and the atom trackers of every feature, and each feature's rasters,
    run together on the batch engine; False runs one ``run_scan`` after another (the same
    results, tested; kept for checks and benchmarks).
    """
    ps = sample if isinstance(sample, PreparedSample) else prepare_sample(sample)
    sample, topo, surface = ps.spec, ps.topography, ps.surface
    if cfg.plant is None:  # the scanner a user would pick for this image
        cfg = replace(cfg, plant=scanner_for(topo))
    cfg = replace(
        cfg, climb=resolved_climb(cfg.climb, float(topo.pixel_size_nm), cfg.effective_plant)
    )
    prominence = target_prominence_nm(topo, cfg)
    truths = prominent_extrema(topo, surface, prominence_nm=prominence, border_px=cfg.border_px)
    survey_path = 0.0
    if seeds is None and cfg.survey_spacing_px is not None:
        seeds, survey_path = survey_seeds(topo, surface, cfg, prominence)
        cfg = replace(
            cfg, seed_radius_px=max(cfg.seed_radius_px, cfg.survey_spacing_px), seed_offset_px=0.0
        )
    if seeds is None:
        if cfg.features is not None:
            truths = truths[: cfg.features]
        pairs = list(zip(truths, simulated_seeds(truths, cfg, topo.pixel_size_nm), strict=True))
    else:
        pairs = assign_seeds(truths, seeds, cfg.seed_radius_px * topo.pixel_size_nm)
        if cfg.features is not None:
            pairs = pairs[: cfg.features]
    if not pairs:
        raise ConfigError(
            f"compare: no target on {sample.path}: no maximum with a dynamic >= {prominence:.4g} nm "
            f"at least {cfg.border_px} px from the border"
            + (" near the given seeds" if seeds else "")
        )
    results = []
    share = survey_path / max(len(pairs), 1)
    px = float(topo.pixel_size_nm)
    setups = [climb_setup(k, t, s, topo, surface, cfg) for k, (t, s) in enumerate(pairs)]
    climbs = run_feature_climbs(setups, surface, cfg, batch=batch)  # the stage is direct
    atoms = run_all(
        [
            _atom_run(surface, cfg, t, s, cfg.seed * 1000 + k + 700, px)
            for k, (t, s) in enumerate(pairs)
        ],
        tip_speed_nm_s(cfg) * cfg.climb.dt_s,
        batch=batch,
    )
    for k, (t, s) in enumerate(pairs):
        f = compare_feature(k, t, s, topo, surface, cfg, climbs[k], atoms[k], batch=batch)
        if share:  # both methods relied on the survey: each feature carries its share
            f = replace(
                f,
                nonraster=replace(f.nonraster, path_nm=f.nonraster.path_nm + share),
                raster=replace(f.raster, path_nm=f.raster.path_nm + share),
                sweep=tuple(replace(r, path_nm=r.path_nm + share) for r in f.sweep),
                raster_path_for_equal_error_nm=f.raster_path_for_equal_error_nm + share,
            )
        results.append(f)
        if progress is not None:
            progress(k + 1, len(pairs))
    return Comparison(
        config=cfg,
        sample=sample,
        topography=topo,
        features=tuple(results),
        prominence_nm=prominence,
        survey_path_nm=survey_path,
    )
