"""Gain and noise studies: many climbs per grid point through the batch engine.

``spm-scan sweep SAMPLE --param k1=... --param k2=... --param noise_nm=... --seeds N`` runs,
at every point of the grid (the Cartesian product of the given values), ``N`` climbs from
random seeds near the sample's prominent features, and reports per point the lock rate
(Wilson 95 % interval), the median and 90th percentile localisation error and the median
path to lock (bootstrap 95 % intervals of the medians).  It is the study a user runs to
choose gains for an instrument.

The method:

* **Targets** are the prominent extrema of the sample (as in :mod:`spm_scan.jobs.compare`;
  ground truth, used for drawing seeds and for scoring only).
* **Seeds**: ``N`` seeds are drawn once (the run's ``seed``): a feature uniformly among the
  targets, a start uniform over the disc of ``seed_radius_px`` around it, a uniform heading
  and a noise seed.  Every grid point runs the *same* seeds (common random numbers), so
  differences between points are the parameters' doing, not the draw's.  The controller
  sees only its start point and heading.
* **Gains** not swept are designed from each climb's probe exactly as ``scan`` does
  (docs/climb.md: the noise and slope measured at the seed, orbit one pixel);
  ``k1_scale`` divides the orbit radius (K1 = V / r0), ``k2_scale`` multiplies the designed
  K2; ``k1``/``k2`` give the gains outright.  Each climb's gains are then checked against
  Theorem 1's bounds over the 10-px region around its seed (``theorem1_ok``, with the bounds
  ``k1_min_rad_s``, ``k2_min_s_nm``: the image's geometry, evaluation only).
* **Budget**: the same path for every climb of the sweep (default: 100 circumferences of a
  one-pixel orbit + 4 seed radii, the budget ``compare`` gives a designed climb), so points
  are compared at equal path.
* **Scoring**: the estimate is the last lock's orbit centre (unlocked climbs: the tip's last
  position); its error is the distance to the *nearest* target (``nearest_is_target`` says
  whether that is the feature the seed was drawn near).  Error statistics are over the
  locked climbs; the lock rate over all.

Memory is bounded by the batch size: climbs run through :func:`spm_scan.engine.swarm.run_climbs`
``batch_size`` at a time, each batch's per-climb records are appended to the output file
and dropped; of a grid point only its climbs' scores (11 numbers per climb) are kept, until
its last climb is done.

Streamed and resumable: ``SWEEP.h5`` exists under its name from the start and every batch
is one commit (:class:`spm_scan.records.sweep.SweepWriter`).  ``resume=True`` continues a
killed or interrupted sweep in its file from its last committed climb: the seeds are drawn
from the configuration, each climb from its own seed, and each grid point's bootstrap from
its own generator (``seed + 1`` and the point's index), so a resumed sweep's climbs and
points are those of an uninterrupted one (tested).

Bounded: at most :data:`MAX_CLIMBS` climbs (grid points x seeds) per sweep, refused before
any work.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from instruments.direct import DirectStage
from instruments.factory import fit_travel
from instruments.sim import PlantConfig
from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.base.stats import _quantile, bootstrap_median_ci, wilson_interval
from spm_scan.control.design import check_gains
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import StopRules
from spm_scan.engine.swarm import ClimbOutcome, run_climbs
from spm_scan.jobs.climb import DEFAULT_ORBIT_PX, ClimbSettings, climb_config, resolved_climb
from spm_scan.jobs.common import PreparedSample, prepare_sample, sample_record
from spm_scan.jobs.compare import CompareConfig, target_prominence_nm
from spm_scan.jobs.gains import gain_region_nm
from spm_scan.jobs.sweep_params import MAX_CLIMBS, PARAMETERS, check_grid, parse_param
from spm_scan.sample.spec import SampleSpec
from spm_scan.sample.surface import FieldBounds, Surface, estimate_field_bounds
from spm_scan.sample.topography import Topography
from spm_scan.sample.truth import Extremum, prominent_extrema

__all__ = [
    "MAX_CLIMBS",
    "PARAMETERS",
    "SweepConfig",
    "SweepResult",
    "parse_param",
    "run_sweep",
]


@dataclass(frozen=True, kw_only=True)
class SweepConfig:
    """A gain/noise study (every field is recorded in the output's ``config_json``).

    Attributes
    ----------
    grid : tuple of (name, values)
        Swept parameters (canonical names of :data:`PARAMETERS`) and their values; the grid
        is their Cartesian product, first name slowest.  Empty: one point at the defaults.
    seeds_per_point : int
        Climbs per grid point (the same seeds at every point).
    seed_radius_px : float
        Seeds are uniform over the disc of this radius around a target, image px.
    features : int or None
        Draw seeds near the N most prominent targets (None: all).
    prominence_nm, prominence_fraction, border_px
        Which extrema are targets (as :class:`spm_scan.jobs.compare.CompareConfig`).
    kind : str
        ``max`` (ascend law) or ``min`` (descend law).
    climb : ClimbSettings
        How each climb runs (:mod:`spm_scan.jobs.climb`), unless swept.
    plant : PlantConfig
        Instrument physics.
    noise_nm : float or None
        Height noise overriding the plant's, unless swept.
    max_path_nm : float or None
        Path budget of every climb (default: 100 circumferences of a one-pixel orbit + 4
        seed radii).
    batch_size : int
        Climbs advanced together (memory is proportional to it).
    seed : int
        Random seed of the seeds, headings and instrument noise.
    """

    grid: tuple[tuple[str, tuple[float, ...]], ...] = ()
    seeds_per_point: int = 16
    seed_radius_px: float = 3.0
    features: int | None = None
    prominence_nm: float | None = None
    prominence_fraction: float = 0.2
    border_px: int = 8
    kind: str = "max"
    climb: ClimbSettings = field(default_factory=ClimbSettings)
    plant: PlantConfig = field(default_factory=PlantConfig.realistic)
    noise_nm: float | None = None
    max_path_nm: float | None = None
    batch_size: int = 256
    seed: int = 0

    def __post_init__(self) -> None:
        check_grid(self.grid)
        for name, v in (("seeds_per_point", self.seeds_per_point), ("batch_size", self.batch_size)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"{name}: expected an integer >= 1, got {v!r}")
        if self.features is not None and (not isinstance(self.features, int) or self.features < 1):
            raise ConfigError(f"features: expected None or an integer >= 1, got {self.features!r}")
        check_positive("seed_radius_px", self.seed_radius_px, allow_zero=True)
        if self.kind not in ("max", "min"):
            raise ConfigError(f"kind: expected 'max' or 'min', got {self.kind!r}")
        if self.noise_nm is not None:
            check_positive("noise_nm", self.noise_nm, allow_zero=True)
        if self.max_path_nm is not None:
            check_positive("max_path_nm", self.max_path_nm)
        points = math.prod(len(v) for _, v in self.grid)
        if points * self.seeds_per_point > MAX_CLIMBS:
            raise ConfigError(
                f"sweep: {points:,} grid points x {self.seeds_per_point:,} seeds = "
                f"{points * self.seeds_per_point:,} climbs, more than the cap of {MAX_CLIMBS:,} "
                "per sweep; use fewer --param values or --seeds"
            )
        # the target rule is compare's: let it validate the shared fields
        self.target_rule()

    def target_rule(self) -> CompareConfig:
        """The comparison configuration whose target rule (prominence, border) this sweep uses."""
        return CompareConfig(
            prominence_nm=self.prominence_nm,
            prominence_fraction=self.prominence_fraction,
            border_px=self.border_px,
        )

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.grid)

    @property
    def n_points(self) -> int:
        """Grid points (1 without a grid)."""
        return math.prod(len(v) for _, v in self.grid)

    def points(self) -> list[dict[str, float]]:
        """The grid points, first parameter slowest (one empty point without a grid)."""
        return [
            dict(zip(self.names, combo, strict=True))
            for combo in itertools.product(*(v for _, v in self.grid))
        ]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["grid"] = {n: list(v) for n, v in self.grid}
        d["plant"] = self.plant.to_dict()
        return d


# --------------------------------------------------------------------------------------
# seeds and climbs
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Seeds:
    """The sweep's seeds (shared by every grid point): start, heading, target, noise seed."""

    x_nm: np.ndarray
    y_nm: np.ndarray
    heading_rad: np.ndarray
    feature: np.ndarray
    noise_seed: np.ndarray


def draw_seeds(
    targets: list[Extremum], surface: Surface, n: int, radius_nm: float, seed: int
) -> Seeds:
    """``n`` seeds uniform over discs of ``radius_nm`` around uniformly chosen targets.

    Draws falling outside the surface are drawn again (targets lie ``border_px`` inside).
    """
    rng = np.random.default_rng(seed)
    xs, ys, hs, fs = np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=np.int64)
    for k in range(n):
        for _ in range(1000):
            f = int(rng.integers(len(targets)))
            r = radius_nm * math.sqrt(float(rng.uniform()))
            a = float(rng.uniform(0.0, 2.0 * math.pi))
            x, y = targets[f].x_nm + r * math.cos(a), targets[f].y_nm + r * math.sin(a)
            if surface.contains(x, y):
                break
        else:  # pragma: no cover - targets lie inside the border
            raise ConfigError("sweep: cannot draw a seed inside the sample")
        xs[k], ys[k], fs[k] = x, y, f
        hs[k] = float(rng.uniform(0.0, 2.0 * math.pi))
    noise = rng.integers(0, 2**31 - 1, n)
    return Seeds(x_nm=xs, y_nm=ys, heading_rad=hs, feature=fs, noise_seed=noise)


@dataclass(frozen=True, kw_only=True)
class ClimbSpec:
    """One climb of the sweep: grid point, seed, and everything its planner and stage need."""

    point: int
    climb: int
    feature: int
    config: ClimbConfig
    noise_nm: float
    noise_seed: int
    bounds: FieldBounds


class _Bounds:
    """The image's field bounds around each seed (for the Theorem 1 check), computed once."""

    def __init__(self, topo: Topography, surface: Surface, seeds: Seeds, kind: str) -> None:
        self._topo, self._surface, self._seeds, self._kind = topo, surface, seeds, kind
        self._cache: dict[int, FieldBounds] = {}

    def __call__(self, k: int) -> FieldBounds:
        if k not in self._cache:
            start = (float(self._seeds.x_nm[k]), float(self._seeds.y_nm[k]))
            self._cache[k] = estimate_field_bounds(
                self._surface, gain_region_nm(self._topo, start), extremum=self._kind
            )
        return self._cache[k]


def point_settings(
    cfg: SweepConfig, values: dict[str, float], pixel_size_nm: float
) -> ClimbSettings:
    """The climb settings at one grid point (the swept values applied to ``cfg.climb``)."""
    s = replace(cfg.climb, law="ascend" if cfg.kind == "max" else "descend")
    if "speed_nm_s" in values:
        s = replace(s, speed_nm_s=values["speed_nm_s"])
    if "tau_s" in values:
        s = replace(s, estimator_tau_s=values["tau_s"])
    if "k2_scale" in values:
        s = replace(s, k2_scale=values["k2_scale"])
    r0 = s.orbit_radius_nm if s.orbit_radius_nm is not None else DEFAULT_ORBIT_PX * pixel_size_nm
    if "k1_scale" in values:
        r0 /= values["k1_scale"]
        s = replace(s, orbit_radius_nm=r0)
    if "k2_s_nm" in values:
        assert s.speed_nm_s is not None
        k1 = values.get("k1_rad_s", s.speed_nm_s / r0)
        s = replace(s, k1_rad_s=k1, k2_s_nm=values["k2_s_nm"])
    elif "k1_rad_s" in values:
        assert s.speed_nm_s is not None
        s = replace(s, orbit_radius_nm=s.speed_nm_s / values["k1_rad_s"])
    return s


def _climb_spec(
    cfg: SweepConfig,
    point: int,
    values: dict[str, float],
    k: int,
    seeds: Seeds,
    bounds: _Bounds,
    pixel_size_nm: float,
    plant: PlantConfig,
) -> ClimbSpec:
    where = ", ".join(f"{n}={v:g}" for n, v in values.items()) or "the default point"
    try:
        climb = climb_config(
            point_settings(cfg, values, pixel_size_nm),
            start_nm=(float(seeds.x_nm[k]), float(seeds.y_nm[k])),
            heading_rad=float(seeds.heading_rad[k]),
            pixel_size_nm=pixel_size_nm,
            plant=plant,
        )
    except ConfigError as exc:
        raise ConfigError(f"sweep at {where}: {exc}") from None
    noise = values.get(
        "noise_nm", cfg.noise_nm if cfg.noise_nm is not None else cfg.plant.height_noise_nm
    )
    return ClimbSpec(
        point=point,
        climb=k,
        feature=int(seeds.feature[k]),
        config=climb,
        noise_nm=noise,
        noise_seed=int(seeds.noise_seed[k]),
        bounds=bounds(k),
    )


#: columns of the per-climb table, in order
CLIMB_COLUMNS = (
    "point",
    "climb",
    "seed_x_nm",
    "seed_y_nm",
    "heading_rad",
    "feature",
    "k1_rad_s",
    "k2_s_nm",
    "speed_nm_s",
    "noise_nm",
    "tau_s",
    "theorem1_ok",
    "k1_min_rad_s",
    "k2_min_s_nm",
    "locked",
    "x_nm",
    "y_nm",
    "uncertainty_nm",
    "nearest_feature",
    "nearest_is_target",
    "error_nm",
    "error_px",
    "path_nm",
    "path_to_lock_nm",
    "samples",
    "stop",
)


def _kind(name: str) -> str:
    """The HDF5 column type of a per-climb column (``S16``: UTF-8, at most 16 bytes)."""
    if name == "stop":
        return "S16"
    if name in ("locked", "theorem1_ok", "nearest_is_target"):
        return "?"
    if name in ("point", "climb", "feature", "nearest_feature", "samples"):
        return "i8"
    return "f8"


#: the per-climb columns and their HDF5 types
CLIMB_KINDS = {c: _kind(c) for c in CLIMB_COLUMNS}

#: the statistics of a grid point, after ``point`` and the swept values (:func:`point_record`)
POINT_STATS = (
    "climbs",
    "locked",
    "lock_rate",
    "lock_rate_lo",
    "lock_rate_hi",
    "on_target_rate",
    "error_nm_median",
    "error_nm_median_lo",
    "error_nm_median_hi",
    "error_nm_p90",
    "error_px_median",
    "error_px_median_lo",
    "error_px_median_hi",
    "error_px_p90",
    "path_to_lock_nm_median",
    "path_to_lock_nm_median_lo",
    "path_to_lock_nm_median_hi",
    "path_nm_median",
    "samples",
    "theorem1_ok_fraction",
    "k1_rad_s_median",
    "k2_s_nm_median",
)


def point_columns(names: tuple[str, ...]) -> tuple[str, ...]:
    """The per-point table's columns: ``point``, the swept names, :data:`POINT_STATS`."""
    return ("point", *names, *POINT_STATS)


def point_rng(seed: int, point: int) -> np.random.Generator:
    """The bootstrap generator of one grid point (its own, so a resumed sweep's are the same)."""
    return np.random.default_rng([seed + 1, point])


#: the per-climb columns a grid point's statistics need (kept until the point completes)
STAT_COLUMNS = (
    "point",
    "locked",
    "nearest_is_target",
    "error_nm",
    "error_px",
    "path_nm",
    "path_to_lock_nm",
    "samples",
    "theorem1_ok",
    "k1_rad_s",
    "k2_s_nm",
)


def climb_records(
    specs: list[ClimbSpec],
    planners: list[ReactivePlanner],
    outcomes: list[ClimbOutcome],
    truths: list[Extremum],
    pixel_size_nm: float,
) -> dict[str, np.ndarray]:
    """The per-climb table of one batch (columns :data:`CLIMB_COLUMNS`).

    ``feature`` and ``nearest_feature`` index ``truths`` (the targets are its first ones).
    """
    tx = np.array([t.x_nm for t in truths])
    ty = np.array([t.y_nm for t in truths])
    rows: dict[str, list[Any]] = {c: [] for c in CLIMB_COLUMNS}
    for s, pl, o in zip(specs, planners, outcomes, strict=True):
        c = s.config.controller
        gains = pl.gains_used or c.gains
        b = s.bounds
        chk = check_gains(
            gains, sigma=b.sigma, eta=b.eta, speed_nm_s=c.speed_nm_s, flat_fraction=b.flat_fraction
        )
        lk = o.lock
        x, y = (lk.x_nm, lk.y_nm) if lk is not None else (o.last_x_nm, o.last_y_nm)
        d = np.hypot(tx - x, ty - y)
        j = int(np.argmin(d))
        rec = {
            "point": s.point,
            "climb": s.climb,
            "seed_x_nm": s.config.start_nm[0],
            "seed_y_nm": s.config.start_nm[1],
            "heading_rad": s.config.heading_rad,
            "feature": s.feature,
            "k1_rad_s": gains.k1_rad_s,
            "k2_s_nm": gains.k2_s_nm,
            "speed_nm_s": c.speed_nm_s,
            "noise_nm": s.noise_nm,
            "tau_s": pl.estimator_tau_used_s,
            "theorem1_ok": not any(v.startswith(("K1", "K2")) for v in chk.violations),
            "k1_min_rad_s": chk.k1_min_rad_s,
            "k2_min_s_nm": chk.k2_min_s_nm,
            "locked": lk is not None,
            "x_nm": x,
            "y_nm": y,
            "uncertainty_nm": lk.uncertainty_nm if lk is not None else math.nan,
            "nearest_feature": j,
            "nearest_is_target": j == s.feature,
            "error_nm": float(d[j]),
            "error_px": float(d[j]) / pixel_size_nm,
            "path_nm": o.path_nm,
            "path_to_lock_nm": lk.path_to_lock_nm if lk is not None else math.nan,
            "samples": o.samples,
            "stop": o.stop,
        }
        for k, v in rec.items():
            rows[k].append(v)
    return {k: _column(k, v) for k, v in rows.items()}


def _column(name: str, values: list[Any]) -> np.ndarray:
    kind = CLIMB_KINDS[name]
    if kind.startswith("S"):
        return np.array(values, dtype=object)
    return np.array(values, dtype=bool if kind == "?" else np.int64 if kind == "i8" else float)


def point_record(
    point: int,
    values: dict[str, float],
    climbs: dict[str, np.ndarray],
    rng: np.random.Generator,
    pixel_size_nm: float,
) -> dict[str, float]:
    """One grid point's statistics from its climbs' columns.

    Lock rate with its Wilson 95 % interval over all climbs; errors and path to lock over
    the locked climbs, medians with percentile-bootstrap 95 % intervals.
    """
    n = int(climbs["locked"].size)
    locked = climbs["locked"]
    k = int(locked.sum())
    lo, hi = wilson_interval(k, n)
    err = climbs["error_nm"][locked]
    err_px = climbs["error_px"][locked]
    ptl = climbs["path_to_lock_nm"][locked]
    e_lo, e_hi = bootstrap_median_ci(err, rng)
    p_lo, p_hi = bootstrap_median_ci(ptl, rng)
    return {
        "point": float(point),
        **{name: float(v) for name, v in values.items()},
        "climbs": float(n),
        "locked": float(k),
        "lock_rate": k / n if n else math.nan,
        "lock_rate_lo": lo,
        "lock_rate_hi": hi,
        "on_target_rate": float(np.mean(climbs["nearest_is_target"] & locked)) if n else math.nan,
        "error_nm_median": _quantile(err, 50),
        "error_nm_median_lo": e_lo,
        "error_nm_median_hi": e_hi,
        "error_nm_p90": _quantile(err, 90),
        "error_px_median": _quantile(err_px, 50),
        "error_px_median_lo": e_lo / pixel_size_nm,
        "error_px_median_hi": e_hi / pixel_size_nm,
        "error_px_p90": _quantile(err_px, 90),
        "path_to_lock_nm_median": _quantile(ptl, 50),
        "path_to_lock_nm_median_lo": p_lo,
        "path_to_lock_nm_median_hi": p_hi,
        "path_nm_median": _quantile(climbs["path_nm"], 50),
        "samples": float(climbs["samples"].sum()),
        "theorem1_ok_fraction": float(np.mean(climbs["theorem1_ok"])) if n else math.nan,
        "k1_rad_s_median": _quantile(climbs["k1_rad_s"], 50),
        "k2_s_nm_median": _quantile(climbs["k2_s_nm"], 50),
    }


@dataclass(frozen=True, kw_only=True)
class SweepResult:
    """What a sweep did: the per-point table (small) and totals; per-climb rows are in ``out``."""

    config: SweepConfig
    points: dict[str, np.ndarray]
    targets: int
    prominence_nm: float
    pixel_size_nm: float
    climbs: int
    ticks: int
    seconds: float
    out: str

    def to_json(self) -> dict[str, Any]:
        return {
            "out": self.out,
            "params": list(self.config.names),
            "points": [
                {k: _json_float(v[i]) for k, v in self.points.items()}
                for i in range(self.points["point"].size)
            ],
            "targets": self.targets,
            "prominence_nm": self.prominence_nm,
            "pixel_size_nm": self.pixel_size_nm,
            "climbs": self.climbs,
            "ticks": self.ticks,
            "seconds": self.seconds,
        }


def _json_float(v: Any) -> float | None:
    f = float(v)
    return f if math.isfinite(f) else None


def _batches(
    cfg: SweepConfig,
    seeds: Seeds,
    bounds: _Bounds,
    pixel_size_nm: float,
    plant: PlantConfig,
    start: int = 0,
) -> Iterator[list[ClimbSpec]]:
    """The sweep's climbs from the ``start``-th on, in grid order, ``batch_size`` at a time."""
    points = cfg.points()
    n = cfg.seeds_per_point
    batch: list[ClimbSpec] = []
    for j in range(start, len(points) * n):
        p, k = divmod(j, n)
        batch.append(_climb_spec(cfg, p, points[p], k, seeds, bounds, pixel_size_nm, plant))
        if len(batch) == cfg.batch_size:
            yield batch
            batch = []
    if batch:
        yield batch


def _comparable(config_json: str) -> str:
    """A sweep configuration as JSON that a resume must match (the batch size may differ)."""
    d = json.loads(config_json)
    d.get("sweep", {}).pop("batch_size", None)
    return json.dumps(d, sort_keys=True)


def _first_difference(a: Any, b: Any, where: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b or json.dumps(a[k]) != json.dumps(b[k]):
                return _first_difference(a.get(k), b.get(k), f"{where}.{k}" if where else k)
    text = f"{json.dumps(a)[:60]} in the file, {json.dumps(b)[:60]} now"
    return f"{where or 'the configuration'}: {text}"


class _Stats:
    """The per-point statistics as climbs come in (grid order): a point's when its last is in."""

    def __init__(self, cfg: SweepConfig, points: list[dict[str, float]], px: float) -> None:
        self._cfg, self._points, self._px = cfg, points, px
        self.rows: list[dict[str, float]] = []
        self._pending: dict[str, np.ndarray] | None = None

    def add(self, climbs: dict[str, np.ndarray], done: int) -> list[dict[str, float]]:
        """Add climb rows (:data:`STAT_COLUMNS`); ``done`` climbs are in; the points completed."""
        part = {k: np.asarray(climbs[k]) for k in STAT_COLUMNS}
        if self._pending is not None:
            part = {k: np.concatenate([self._pending[k], part[k]]) for k in STAT_COLUMNS}
        last = done // self._cfg.seeds_per_point  # points complete so far
        new = []
        for p in range(len(self.rows), last):
            sel = part["point"] == p
            new.append(
                point_record(
                    p,
                    self._points[p],
                    {k: v[sel] for k, v in part.items()},
                    point_rng(self._cfg.seed, p),
                    self._px,
                )
            )
        self.rows.extend(new)
        keep = part["point"] >= last
        self._pending = {k: v[keep] for k, v in part.items()} if keep.any() else None
        return new


def _columns_of(rows: list[dict[str, float]], names: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {k: np.array([r[k] for r in rows], float) for k in point_columns(names)}


def run_sweep(
    sample: SampleSpec | PreparedSample,
    cfg: SweepConfig,
    out: str,
    *,
    overwrite: bool = False,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> SweepResult:
    """Run the sweep, streaming ``out`` (see :mod:`spm_scan.records.sweep` for the layout).

    Parameters
    ----------
    sample : SampleSpec or PreparedSample
        The image (a file or a registry name) and its preparation (read and prepared here
        unless it is a :class:`~spm_scan.jobs.common.PreparedSample`).
    cfg : SweepConfig
        The grid and how each climb runs.
    out : str
        Output HDF5 file, under its name from the first climb on, one commit per batch.
    overwrite : bool
        Replace an existing file.
    resume : bool
        Continue the sweep in ``out`` (killed, interrupted or failed) from its last committed
        climb; its configuration must be this one (the batch size may differ).  A finished
        sweep is read back, nothing is run; a missing ``out`` starts a new sweep.
    progress : callable, optional
        Called with ``(climbs done, climbs in all)`` once the file is open and after each batch.
    """
    from spm_scan.records.sweep import SweepWriter, read_for_resume

    if resume and overwrite:
        raise ConfigError("sweep: --resume continues the file, --overwrite replaces it: give one")
    t0 = time.perf_counter()
    ps = sample if isinstance(sample, PreparedSample) else prepare_sample(sample)
    sample, topo, surface = ps.spec, ps.topography, ps.surface
    px = float(topo.pixel_size_nm)
    plant = fit_travel(cfg.plant, surface.bounds_nm)
    cfg = replace(cfg, climb=resolved_climb(cfg.climb, px, plant))
    prominence = target_prominence_nm(topo, cfg.target_rule())
    truths = prominent_extrema(
        topo, surface, prominence_nm=prominence, kind=cfg.kind, border_px=cfg.border_px
    )
    targets = truths[: cfg.features] if cfg.features is not None else truths
    if not targets:
        raise ConfigError(
            f"sweep: no target on {sample.path}: no {cfg.kind}imum with a dynamic >= {prominence:.4g} nm "
            f"at least {cfg.border_px} px from the border"
        )
    seeds = draw_seeds(targets, surface, cfg.seeds_per_point, cfg.seed_radius_px * px, cfg.seed)
    bounds = _Bounds(topo, surface, seeds, cfg.kind)
    points = cfg.points()
    total = len(points) * cfg.seeds_per_point
    for p, values in enumerate(points):  # every configuration valid before any runs
        _climb_spec(cfg, p, values, 0, seeds, bounds, px, plant)
    budget = cfg.max_path_nm or 100 * 2 * math.pi * px + 4 * cfg.seed_radius_px * px
    rules = StopRules(max_path_nm=budget)
    plants: dict[float, PlantConfig] = {}
    config_json = json.dumps(
        {
            "sweep": cfg.to_dict(),
            "sample": asdict(sample),
            "prominence_nm": prominence,
            "max_path_nm": budget,
            "targets": [asdict(t) for t in targets],
        },
        default=str,
    )

    def result(table: dict[str, np.ndarray], done: int, ticks: int, seconds: float) -> SweepResult:
        return SweepResult(
            config=cfg,
            points=table,
            targets=len(targets),
            prominence_nm=prominence,
            pixel_size_nm=px,
            climbs=done,
            ticks=ticks,
            seconds=seconds,
            out=str(out),
        )

    stats = _Stats(cfg, points, px)
    if resume and Path(out).exists():
        d = read_for_resume(out)
        if _comparable(d["config_json"]) != _comparable(config_json):
            why = _first_difference(
                json.loads(_comparable(d["config_json"])), json.loads(_comparable(config_json))
            )
            raise ConfigError(
                f"sweep --resume: {out} was written with another configuration ({why}); "
                "run it as it was, or start again with --overwrite"
            )
        state = d["state"]
        if state.complete and state.climbs_committed == total:
            if progress is not None:
                progress(total, total)
            return result(
                d["points"], total, int(d["totals"]["ticks"]), float(d["totals"]["seconds"])
            )
        writer = SweepWriter.resume(out)
    else:
        writer = SweepWriter.create(
            out,
            overwrite=overwrite,
            config_json=config_json,
            sample=sample_record(topo),
            grid={n: np.asarray(v, float) for n, v in cfg.grid},
            climb_columns=CLIMB_KINDS,
            point_columns=point_columns(cfg.names),
            climbs_planned=total,
        )
    with writer:
        done, ticks = writer.climbs_committed, writer.ticks
        spent = writer.seconds  # earlier runs' time (a resumed sweep)
        n = cfg.seeds_per_point
        kept = writer.points_committed
        if kept:
            stats.rows.extend(
                {k: float(v[i]) for k, v in writer.committed_points().items()} for i in range(kept)
            )
        if done > kept * n:  # climbs of points not complete yet (or not yet scored: a kill)
            new = stats.add(writer.committed_climbs(STAT_COLUMNS, kept * n), done)
            if new:
                writer.commit(
                    None,
                    _columns_of(new, cfg.names),
                    ticks=ticks,
                    seconds=spent + time.perf_counter() - t0,
                )
        if progress is not None:
            progress(done, total)
        for batch in _batches(cfg, seeds, bounds, px, plant, start=done):
            stages = []
            for s in batch:
                if s.noise_nm not in plants:
                    plants[s.noise_nm] = replace(plant, height_noise_nm=s.noise_nm)
                stages.append(
                    DirectStage(
                        surface,
                        dt_s=s.config.controller.dt_s,
                        config=plants[s.noise_nm],
                        seed=s.noise_seed,
                        start_nm=s.config.start_nm,
                    )
                )
            planners = [ReactivePlanner(s.config) for s in batch]
            outcomes = run_climbs(planners, stages, rules)
            rec = climb_records(batch, planners, outcomes, truths, px)
            done += len(batch)
            ticks += int(rec["samples"].sum())
            new = stats.add(rec, done)
            writer.commit(
                rec,
                _columns_of(new, cfg.names) if new else None,
                ticks=ticks,
                seconds=spent + time.perf_counter() - t0,
            )
            if progress is not None:
                progress(done, total)
        seconds = spent + time.perf_counter() - t0
    return result(_columns_of(stats.rows, cfg.names), done, ticks, seconds)
