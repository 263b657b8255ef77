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
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from instruments.direct import DirectStage
from instruments.factory import fit_travel
from instruments.sim import PlantConfig, scanner_for
from reconstruction.bounds import quadratic_crb_nm, translation_crb_nm
from reconstruction.grid import GridSpec, reconstruct
from reconstruction.localisation import fit_quadratic_extremum, subpixel_peak
from reconstruction.metrics import compare_maps
from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.base.rows import COL_X_NM, COL_X_SET_NM, COL_Y_NM, COL_Y_SET_NM, COL_Z_NM
from spm_scan.base.serial import parse_json
from spm_scan.base.units import pixel_to_xy, xy_to_pixel
from spm_scan.engine.atom_tracking import AtomTrackConfig, AtomTrackingPlanner
from spm_scan.engine.lock import LockResult
from spm_scan.engine.paths import raster_path
from spm_scan.engine.planners import ClimbConfig, PathPlanner, ReactivePlanner
from spm_scan.engine.runner import MemorySink, StopRules, run_scan
from spm_scan.engine.swarm import run_climbs
from spm_scan.jobs.climb import ClimbSettings, climb_config, resolved_climb
from spm_scan.sample.spec import SampleSpec, load_sample
from spm_scan.sample.surface import Surface
from spm_scan.sample.topography import Topography
from spm_scan.sample.truth import Extremum, prominent_extrema

__all__ = [
    "CompareConfig",
    "Comparison",
    "FeatureResult",
    "RunResult",
    "compare_sample",
]

log = logging.getLogger(__name__)

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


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
def _raster_lines_for_path(width_nm: float, path_nm: float) -> int:
    """Line count whose raster path over a square of side ``width_nm`` is closest to ``path_nm``."""
    best, best_d = 2, math.inf
    for n in range(2, 4097):
        p = n * width_nm + (n - 1) * (width_nm + width_nm / n)
        d = abs(p - path_nm)
        if d < best_d:
            best, best_d = n, d
        if p > path_nm:
            break
    return best


def _speed_nm_s(cfg: CompareConfig) -> float:
    """The tip speed, nm/s, of a configuration :func:`compare_sample` has resolved."""
    if cfg.climb.speed_nm_s is None:
        raise ConfigError("compare: speed_nm_s: expected a resolved speed (nm/s), got None")
    return cfg.climb.speed_nm_s


def _direct_stage(
    surface: Surface, cfg: CompareConfig, start: tuple[float, float], seed: int
) -> DirectStage:
    plant = fit_travel(cfg.effective_plant, surface.bounds_nm)
    return DirectStage(surface, dt_s=cfg.climb.dt_s, config=plant, seed=seed, start_nm=start)


def run_raster(
    surface: Surface,
    cfg: CompareConfig,
    region: tuple[float, float, float, float],
    lines: int,
    truth: Extremum,
    seed: int,
    px_image: float,
) -> tuple[RunResult, np.ndarray, tuple[np.ndarray, np.ndarray, GridSpec]]:
    """One raster over ``region`` and its localisation; returns ``(result, rows, (image, valid, grid))``."""
    planner = PathPlanner(
        raster_path(region, lines), speed_nm_s=_speed_nm_s(cfg), dt_s=cfg.climb.dt_s, kind="raster"
    )
    start = (float(planner.points[0, 0]), float(planner.points[0, 1]))
    stage = _direct_stage(surface, cfg, start, seed)
    sink = MemorySink()
    res = run_scan(
        planner,
        stage,
        StopRules(
            max_path_nm=planner.path_nm + 10 * _speed_nm_s(cfg) * cfg.climb.dt_s, stop_on_lock=False
        ),
        step_nm=_speed_nm_s(cfg) * cfg.climb.dt_s,
        sinks=(sink,),
    )
    rows = sink.rows
    x0, y0, x1, y1 = region
    h = (y1 - y0) / lines
    grid = GridSpec(x0_nm=x0, y0_nm=y0, pixel_size_nm=h, nx=max(1, round((x1 - x0) / h)), ny=lines)
    img, valid = raster_image(rows, grid)
    r, c, ok = subpixel_peak(img, extremum=truth.kind)
    x, y = pixel_to_xy(r, c, h, (x0, y0))
    rad = max(cfg.raster_fit_radius_px * px_image, 1.5 * h)
    near = np.hypot(rows[:, COL_X_NM] - x, rows[:, COL_Y_NM] - y) <= rad
    fit = fit_quadratic_extremum(rows[near, 3], rows[near, 4], rows[near, 5])
    if fit.ok and fit.kind == truth.kind and math.hypot(fit.x_nm - x, fit.y_nm - y) <= rad:
        x, y, ok = fit.x_nm, fit.y_nm, True
    err = math.hypot(float(x) - truth.x_nm, float(y) - truth.y_nm)
    return (
        RunResult(
            method="raster",
            x_nm=float(x),
            y_nm=float(y),
            error_nm=err,
            path_nm=res.path_nm,
            samples=res.samples,
            time_s=res.time_s,
            ok=ok,
            lines=lines,
        ),
        rows,
        (img, valid, grid),
    )


def raster_image(rows: np.ndarray, grid: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """The raster image an instrument makes: the mean of the samples in each pixel (NaN: none)."""
    r, c = xy_to_pixel(
        rows[:, COL_X_NM], rows[:, COL_Y_NM], grid.pixel_size_nm, (grid.x0_nm, grid.y0_nm)
    )
    i, j = np.rint(r).astype(int), np.rint(c).astype(int)
    inside = (i >= 0) & (i < grid.ny) & (j >= 0) & (j < grid.nx)
    lin = i[inside] * grid.nx + j[inside]
    count = np.bincount(lin, minlength=grid.nx * grid.ny).reshape(grid.ny, grid.nx)
    total = np.bincount(lin, weights=rows[inside, 5], minlength=grid.nx * grid.ny).reshape(
        grid.ny, grid.nx
    )
    valid = count > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(valid, total / np.maximum(count, 1), np.nan), valid


def equal_error_path(sweep: list[RunResult], target_error_nm: float) -> tuple[float, bool]:
    """Raster path reaching ``target_error_nm``, log-log interpolated on the sweep; ``(path, censored)``."""
    pts = sorted(sweep, key=lambda r: r.path_nm)
    for k, r in enumerate(pts):
        if r.error_nm <= target_error_nm:
            if k == 0:
                return r.path_nm, False
            a = pts[k - 1]
            if a.error_nm <= 0 or r.error_nm <= 0 or a.error_nm == r.error_nm:
                return r.path_nm, False
            t = (math.log(target_error_nm) - math.log(a.error_nm)) / (
                math.log(r.error_nm) - math.log(a.error_nm)
            )
            t = min(max(t, 0.0), 1.0)
            return math.exp(
                math.log(a.path_nm) + t * (math.log(r.path_nm) - math.log(a.path_nm))
            ), False
    return pts[-1].path_nm, True


def neighbourhood_metrics(
    rows: np.ndarray,
    surface: Surface,
    truth: Extremum,
    pixel_size_nm: float,
    radius_nm: float,
    method: str,
) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """Reconstruction of the samples around the truth, scored on the disc of ``radius_nm``."""
    half = radius_nm + pixel_size_nm
    n = max(4, math.ceil(2 * half / pixel_size_nm))
    x0 = truth.x_nm - 0.5 * n * pixel_size_nm
    y0 = truth.y_nm - 0.5 * n * pixel_size_nm
    grid = GridSpec(x0_nm=x0, y0_nm=y0, pixel_size_nm=pixel_size_nm, nx=n, ny=n)
    gx, gy = grid.centres()
    true_map = surface.height_nm(gx, gy)
    roi = (np.hypot(gx - truth.x_nm, gy - truth.y_nm) <= radius_nm) & np.isfinite(true_map)
    near = (
        np.hypot(rows[:, COL_X_NM] - truth.x_nm, rows[:, COL_Y_NM] - truth.y_nm)
        <= half + 4 * pixel_size_nm
    )
    sel = rows[near]
    if sel.shape[0] < 8:
        return {"rmse": math.nan, "coverage": 0.0}, {}
    img, valid = reconstruct(
        sel[:, COL_X_NM], sel[:, COL_Y_NM], sel[:, COL_Z_NM], grid, method, max_gap_nm=pixel_size_nm
    )
    m = compare_maps(img, true_map, roi, valid)
    return m, {
        "image_nm": img,
        "valid": valid,
        "truth_nm": true_map,
        "roi": roi,
        "x0_nm": np.array(x0),
        "y0_nm": np.array(y0),
        "pixel_size_nm": np.array(pixel_size_nm),
    }


#: the local-quadratic Cramer-Rao bound uses the samples within this many image pixels of the
#: extremum (the climb's orbits are 1 and 0.5 px: within 1.5 px is its whole estimate)
CRB_RADIUS_PX = 1.5


def sample_bounds(
    rows: np.ndarray, surface: Surface, truth: Extremum, noise_nm: float, px: float
) -> tuple[float, float]:
    """The Cramer-Rao bounds of a run's own samples (``reconstruction.bounds``): the surface's
    shape known (translation) and the top only known to be locally quadratic, both for the
    measured noise at the commanded positions (evaluation only: the true surface is used)."""
    if rows.shape[0] == 0 or not noise_nm > 0:
        return math.nan, math.nan
    x, y = rows[:, COL_X_SET_NM], rows[:, COL_Y_SET_NM]
    d = surface.derivatives(x, y)
    ok = np.isfinite(d[1]) & np.isfinite(d[2])
    t = translation_crb_nm(d[1][ok], d[2][ok], noise_nm)
    h = surface.derivatives(np.array([truth.x_nm]), np.array([truth.y_nm]))[:, 0]
    hess = np.array([[h[3], h[4]], [h[4], h[5]]])
    q = quadratic_crb_nm(
        x, y, extremum_nm=(truth.x_nm, truth.y_nm), hessian_per_nm=hess, noise_nm=noise_nm,
        radius_nm=CRB_RADIUS_PX * px,
    )  # fmt: skip
    return t, q


@dataclass(frozen=True, kw_only=True)
class ClimbSetup:
    """One feature's climb: its configuration, noise seed and path budget (nm)."""

    config: ClimbConfig
    noise_seed: int
    budget_nm: float


@dataclass(frozen=True, kw_only=True)
class ClimbRun:
    """One feature's climb as it ran: every row (``engine.ROW`` layout), and how it ended."""

    rows: np.ndarray
    samples: int
    path_nm: float
    time_s: float
    stop: str
    lock: LockResult | None
    noise_nm: float = math.nan  # the height noise the climb's probe measured


def _measured_noise(planner: ReactivePlanner) -> float:
    return planner.probe_result.noise_nm if planner.probe_result is not None else math.nan


def climb_setup(
    index: int,
    truth: Extremum,
    seed_nm: tuple[float, float],
    topo: Topography,
    surface: Surface,
    cfg: CompareConfig,
    sample: SampleSpec,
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


#: climbs advanced together by the batch engine in ``compare`` (bounds its page buffers)
CLIMB_BATCH = 64


def run_feature_climbs(
    setups: list[ClimbSetup], surface: Surface, cfg: CompareConfig, *, batch: bool = True
) -> list[ClimbRun]:
    """Run the features' climbs on the in-process stage (:class:`DirectStage`).

    ``batch``: through the batch engine (:func:`spm_scan.engine.swarm.run_climbs`, rows captured),
    ``CLIMB_BATCH`` at a time; otherwise one :func:`~spm_scan.engine.runner.run_scan` after another.
    Both give the same rows, locks and stops (tested bit for bit).
    """
    step = _speed_nm_s(cfg) * cfg.climb.dt_s
    out: list[ClimbRun] = []
    if not batch:
        for s in setups:
            sink = MemorySink()
            planner = ReactivePlanner(s.config)
            res = run_scan(
                planner,
                _direct_stage(surface, cfg, s.config.start_nm, s.noise_seed),
                StopRules(max_path_nm=s.budget_nm),
                step_nm=step,
                sinks=(sink,),
            )
            out.append(
                ClimbRun(
                    rows=sink.rows,
                    samples=res.samples,
                    path_nm=res.path_nm,
                    time_s=res.time_s,
                    stop=res.stop,
                    lock=res.lock,
                    noise_nm=_measured_noise(planner),
                )
            )
        return out
    for k in range(0, len(setups), CLIMB_BATCH):
        chunk = setups[k : k + CLIMB_BATCH]
        planners = [ReactivePlanner(s.config) for s in chunk]
        outcomes = run_climbs(
            planners,
            [_direct_stage(surface, cfg, s.config.start_nm, s.noise_seed) for s in chunk],
            [StopRules(max_path_nm=s.budget_nm) for s in chunk],
            capture=True,
        )
        for o, planner in zip(outcomes, planners, strict=True):
            assert o.rows is not None  # captured
            out.append(
                ClimbRun(
                    rows=o.rows,
                    samples=o.samples,
                    path_nm=o.path_nm,
                    time_s=o.time_s,
                    stop=o.stop,
                    lock=o.lock,
                    noise_nm=_measured_noise(planner),
                )
            )
    return out


def run_atom_tracking(
    surface: Surface,
    cfg: CompareConfig,
    truth: Extremum,
    seed_nm: tuple[float, float],
    seed: int,
    px: float,
    noise_nm: float,
) -> tuple[RunResult, np.ndarray]:
    """Atom tracking (:mod:`spm_scan.engine.atom_tracking`, its tuned defaults and the climb's
    probe) from the climb's seed, at its speed, on the same instrument and budget:
    ``(result, rows)``."""
    plant = fit_travel(cfg.effective_plant, surface.bounds_nm)
    v, dt = _speed_nm_s(cfg), cfg.climb.dt_s
    acfg = AtomTrackConfig.for_pixel(
        px, start_nm=seed_nm, speed_nm_s=v, dt_s=dt,
        extremum="max" if truth.kind == "max" else "min",
        dac_lsb_nm=plant.dac_lsb_nm, dac_zero_nm=plant.travel_min_nm,
        stage_f0_hz=plant.f0_hz if plant.f0_hz > 0 else math.inf,
        z_bandwidth_hz=plant.z_bandwidth_hz,
    )  # fmt: skip
    planner = AtomTrackingPlanner(acfg)
    sink = MemorySink()
    budget = cfg.max_path_nm or (100 * 2 * math.pi * px + 4 * cfg.seed_radius_px * px)
    res = run_scan(
        planner,
        DirectStage(surface, dt_s=dt, config=plant, seed=seed, start_nm=seed_nm),
        StopRules(max_path_nm=budget),
        step_nm=v * dt,
        sinks=(sink,),
    )
    lk = res.lock
    ok = res.stop == "lock" and lk is not None
    rows = sink.rows
    if lk is not None:
        ex, ey = lk.x_nm, lk.y_nm
    else:
        ex, ey = float(rows[-1, COL_X_SET_NM]), float(rows[-1, COL_Y_SET_NM])
    crb_t, crb_q = sample_bounds(rows, surface, truth, noise_nm, px)
    result = RunResult(
        method="atom-tracking",
        x_nm=ex,
        y_nm=ey,
        error_nm=math.hypot(ex - truth.x_nm, ey - truth.y_nm),
        path_nm=res.path_nm,
        samples=res.samples,
        time_s=res.time_s,
        ok=ok,
        uncertainty_nm=lk.uncertainty_nm if lk is not None else math.nan,
        crb_translation_nm=crb_t,
        crb_quadratic_nm=crb_q,
    )
    return result, rows


def compare_feature(
    index: int,
    truth: Extremum,
    seed_nm: tuple[float, float],
    topo: Topography,
    surface: Surface,
    cfg: CompareConfig,
    sample: SampleSpec,
    climb: ClimbRun | None = None,
) -> FeatureResult:
    """Both methods on one target (``climb``: its climb, already run; None: run it here)."""
    px = float(topo.pixel_size_nm)
    noise_seed = cfg.seed * 1000 + index
    if climb is None:
        setup = climb_setup(index, truth, seed_nm, topo, surface, cfg, sample)
        climb = run_feature_climbs([setup], surface, cfg, batch=False)[0]
    res = climb
    nr_rows = climb.rows
    if res.lock is not None:
        ex, ey, ok, unc = res.lock.x_nm, res.lock.y_nm, True, res.lock.uncertainty_nm
        nr_path = res.path_nm  # up to the stop: a given-up refinement's path counts too
    else:  # no lock: the best the run can say is where the tip ended
        ex, ey, ok, unc = (
            float(nr_rows[-1, COL_X_NM]),
            float(nr_rows[-1, COL_Y_NM]),
            False,
            math.nan,
        )
        nr_path = res.path_nm
    rec_nr, map_nr = neighbourhood_metrics(
        nr_rows, surface, truth, px, cfg.roi_radius_px * px, cfg.reconstruction_method
    )
    crb_t, crb_q = sample_bounds(nr_rows, surface, truth, climb.noise_nm, px)
    nonraster = RunResult(
        method="nonraster",
        x_nm=ex,
        y_nm=ey,
        error_nm=math.hypot(ex - truth.x_nm, ey - truth.y_nm),
        path_nm=nr_path,
        samples=res.samples,
        time_s=res.time_s,
        ok=ok,
        uncertainty_nm=unc,
        reconstruction=rec_nr,
        crb_translation_nm=crb_t,
        crb_quadratic_nm=crb_q,
    )
    # raster over the square the prior demands
    r = cfg.seed_radius_px * px
    region = (seed_nm[0] - r, seed_nm[1] - r, seed_nm[0] + r, seed_nm[1] + r)
    n_match = _raster_lines_for_path(2 * r, nr_path)
    matched, r_rows, _ = run_raster(surface, cfg, region, n_match, truth, noise_seed + 500, px)
    rec_r, map_r = neighbourhood_metrics(
        r_rows, surface, truth, px, cfg.roi_radius_px * px, cfg.reconstruction_method
    )
    crb_t, crb_q = sample_bounds(r_rows, surface, truth, climb.noise_nm, px)
    matched = replace(
        matched,
        method="raster-matched",
        reconstruction=rec_r,
        crb_translation_nm=crb_t,
        crb_quadratic_nm=crb_q,
    )
    sweep = [
        run_raster(surface, cfg, region, n, truth, noise_seed + 500 + n, px)[0]
        for n in cfg.sweep_lines
    ]
    eq_path, censored = equal_error_path(sweep, nonraster.error_nm)
    atom, a_rows = run_atom_tracking(
        surface, cfg, truth, seed_nm, noise_seed + 700, px, climb.noise_nm
    )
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
        rows={"nonraster": nr_rows, "raster": r_rows, "atom": a_rows},
        maps={"nonraster": map_nr, "raster": map_r},
        atom=atom,
    )


def survey_seeds(
    topo: Topography, surface: Surface, cfg: CompareConfig, prominence_nm: float
) -> tuple[list[tuple[float, float]], float]:
    """Seeds from a coarse serpentine survey of the whole image: ``(seeds, survey path nm)``."""
    from skimage.morphology import h_maxima

    from spm_scan.engine.paths import serpentine_path

    if cfg.survey_spacing_px is None:
        raise ConfigError(
            "compare: survey_spacing_px: expected a spacing (px) for a survey, got None"
        )
    px = float(topo.pixel_size_nm)
    spacing = float(cfg.survey_spacing_px) * px
    bx0, bx1, by0, by1 = surface.bounds_nm
    inset = 0.25 * px  # DAC quantisation must not put the tip a hair outside the domain
    x0, x1, y0, y1 = bx0 + inset, bx1 - inset, by0 + inset, by1 - inset
    lines = max(2, math.ceil((y1 - y0) / spacing))
    planner = PathPlanner(
        serpentine_path((x0, y0, x1, y1), lines),
        speed_nm_s=_speed_nm_s(cfg),
        dt_s=cfg.climb.dt_s,
        kind="survey",
    )
    stage = _direct_stage(
        surface, cfg, (float(planner.points[0, 0]), float(planner.points[0, 1])), cfg.seed + 7
    )
    sink = MemorySink()
    res = run_scan(
        planner,
        stage,
        StopRules(
            max_path_nm=planner.path_nm + 10 * _speed_nm_s(cfg) * cfg.climb.dt_s, stop_on_lock=False
        ),
        step_nm=_speed_nm_s(cfg) * cfg.climb.dt_s,
        sinks=(sink,),
    )
    h = (y1 - y0) / lines
    grid = GridSpec(
        x0_nm=x0, y0_nm=y0, pixel_size_nm=h, nx=max(1, math.ceil((x1 - x0) / h)), ny=lines
    )
    img, valid = raster_image(sink.rows, grid)
    filled = np.where(valid, img, np.nanmin(img) if valid.any() else 0.0)
    labels = h_maxima(filled, prominence_nm)
    rr, cc = np.nonzero(labels)
    seeds: list[tuple[float, float]] = []
    for r, c in zip(rr, cc, strict=True):
        x, y = pixel_to_xy(float(r), float(c), h, (x0, y0))
        if all(math.hypot(float(x) - a, float(y) - b) > h for a, b in seeds):
            seeds.append((float(x), float(y)))
    return seeds, res.path_nm


def simulated_seeds(
    truths: list[Extremum], cfg: CompareConfig, pixel_size_nm: float
) -> list[tuple[float, float]]:
    """Seeds ``seed_offset_px`` from each target, directions from the run's seed."""
    rng = np.random.default_rng(cfg.seed)
    d = cfg.seed_offset_px * pixel_size_nm
    out = []
    for t in truths:
        a = rng.uniform(0, 2 * math.pi)
        out.append((t.x_nm + d * math.cos(a), t.y_nm + d * math.sin(a)))
    return out


def assign_seeds(
    truths: list[Extremum], seeds: list[tuple[float, float]], radius_nm: float
) -> list[tuple[Extremum, tuple[float, float]]]:
    """Each user seed's target: the nearest prominent extremum within the prior radius."""
    pairs = []
    for s in seeds:
        if not truths:
            break
        d = [math.hypot(t.x_nm - s[0], t.y_nm - s[1]) for t in truths]
        k = int(np.argmin(d))
        if d[k] <= radius_nm:
            pairs.append((truths[k], s))
        else:
            log.warning(
                "seed (%.6g, %.6g) nm: no prominent extremum within %.4g nm; skipped",
                s[0],
                s[1],
                radius_nm,
            )
    return pairs


def compare_sample(
    sample: SampleSpec,
    cfg: CompareConfig,
    *,
    seeds: list[tuple[float, float]] | None = None,
    progress: Callable[[int, int], None] | None = None,
    batch: bool = True,
) -> Comparison:
    """Run the comparison on every target of a sample.

    ``batch``: the climbs run on the batch engine (:func:`run_feature_climbs`); False runs one
    ``run_scan`` after another (the same results, tested; kept for checks and benchmarks).
    """
    topo, surface = load_sample(sample)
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
    setups = [climb_setup(k, t, s, topo, surface, cfg, sample) for k, (t, s) in enumerate(pairs)]
    climbs = run_feature_climbs(setups, surface, cfg, batch=batch)  # the stage is direct
    for k, (t, s) in enumerate(pairs):
        f = compare_feature(k, t, s, topo, surface, cfg, sample, climbs[k])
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


def target_prominence_nm(topo: Topography, cfg: CompareConfig) -> float:
    """The dynamic a maximum needs to be a target (given, or a fraction of the height range)."""
    if cfg.prominence_nm is not None:
        return cfg.prominence_nm
    lo, hi = np.percentile(topo.height_nm, [0.5, 99.9])
    p = cfg.prominence_fraction * float(hi - lo)
    if not p > 0:
        raise ConfigError(
            f"compare: the image {topo.metadata.get('source', '')} is flat; nothing to localise"
        )
    return p


def config_dict(cfg: CompareConfig) -> dict[str, Any]:
    """JSON-serialisable configuration."""
    d = asdict(cfg)
    d["plant"] = cfg.plant.to_dict() if cfg.plant is not None else "auto"
    d["sweep_lines"] = list(cfg.sweep_lines)
    return d


def read_seeds(path: str) -> list[tuple[float, float]]:
    """Seeds from a file: JSON (``[[x, y], ...]`` or ``[{"x_nm": .., "y_nm": ..}, ...]``) or CSV
    (two columns ``x_nm,y_nm``, optional header)."""
    from pathlib import Path

    p = Path(path)
    limit = 16 << 20  # bounded: /dev/zero or a huge file is refused, not read
    try:
        with open(p, "rb") as fh:
            raw = fh.read(limit + 1)
    except OSError as exc:
        raise ConfigError(f"--seeds: cannot read {path} ({exc.strerror or exc})") from None
    if len(raw) > limit:
        raise ConfigError(f"--seeds: {path}: larger than {limit >> 20} MiB")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"--seeds: {path}: not a text file (byte {exc.start} is not UTF-8); "
            "expected CSV x_nm,y_nm or JSON"
        ) from None
    seeds: list[tuple[float, float]] = []
    try:
        if p.suffix.lower() == ".json":
            data = parse_json(text, what=f"--seeds: {path}")
            for item in data:
                if isinstance(item, dict):
                    seeds.append((float(item["x_nm"]), float(item["y_nm"])))
                else:
                    seeds.append((float(item[0]), float(item[1])))
        else:
            for k, line in enumerate(text.splitlines()):
                parts = [v.strip() for v in line.split(",")]
                if not line.strip() or line.lstrip().startswith("#"):
                    continue
                try:
                    seeds.append((float(parts[0]), float(parts[1])))
                except (ValueError, IndexError):
                    if k == 0 and seeds == []:
                        continue  # a header line
                    raise
    except ConfigError:
        raise
    except (ValueError, KeyError, IndexError, TypeError, OverflowError) as exc:
        raise ConfigError(
            f"--seeds: {path}: expected x_nm,y_nm pairs ({type(exc).__name__}: {exc})"
        ) from None
    if not seeds or not all(math.isfinite(v) for s in seeds for v in s):
        raise ConfigError(f"--seeds: {path}: no finite x_nm,y_nm pair found")
    return seeds
