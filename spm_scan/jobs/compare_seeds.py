"""Which features ``compare`` scores and where each climb starts: the targets' prominence
(:func:`target_prominence_nm`), seeds simulated near each target (:func:`simulated_seeds`),
read from a file (:func:`read_seeds`, matched to targets by :func:`assign_seeds`) or found by a
coarse serpentine survey (:func:`survey_seeds`).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from reconstruction.grid import GridSpec
from spm_scan.base.errors import ConfigError
from spm_scan.base.serial import parse_json
from spm_scan.base.units import pixel_to_xy
from spm_scan.engine.paths import serpentine_path
from spm_scan.engine.planners import PathPlanner
from spm_scan.engine.runner import StopRules
from spm_scan.jobs.compare_metrics import raster_image
from spm_scan.jobs.compare_setup import CompareConfig, direct_stage, run_all, tip_speed_nm_s
from spm_scan.sample.surface import Surface
from spm_scan.sample.topography import Topography
from spm_scan.sample.truth import Extremum

__all__ = [
    "assign_seeds",
    "read_seeds",
    "simulated_seeds",
    "survey_seeds",
    "target_prominence_nm",
]

log = logging.getLogger(__name__)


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


def survey_seeds(
    topo: Topography, surface: Surface, cfg: CompareConfig, prominence_nm: float
) -> tuple[list[tuple[float, float]], float]:
    """Seeds from a coarse serpentine survey of the whole image: ``(seeds, survey path nm)``."""
    from skimage.morphology import h_maxima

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
    step = tip_speed_nm_s(cfg) * cfg.climb.dt_s
    planner = PathPlanner(
        serpentine_path((x0, y0, x1, y1), lines),
        speed_nm_s=tip_speed_nm_s(cfg),
        dt_s=cfg.climb.dt_s,
        kind="survey",
    )
    stage = direct_stage(
        surface, cfg, (float(planner.points[0, 0]), float(planner.points[0, 1])), cfg.seed + 7
    )
    rules = StopRules(max_path_nm=planner.path_nm + 10 * step, stop_on_lock=False)
    (res,) = run_all([(planner, stage, rules)], step, batch=False)
    h = (y1 - y0) / lines
    grid = GridSpec(
        x0_nm=x0, y0_nm=y0, pixel_size_nm=h, nx=max(1, math.ceil((x1 - x0) / h)), ny=lines
    )
    img, valid = raster_image(res.rows, grid)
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
