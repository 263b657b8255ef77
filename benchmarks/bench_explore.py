"""``spm-scan explore`` against the truth and against the rasters a user would run instead.

Every run is the real job (:func:`spm_scan.jobs.explore.run_explore_job`: the record, the CSV)
at its defaults, on the matched instrument (``--plant auto``'s scanner class) with the probe's
height noise at a fraction of the field's height range (its 0.5-99.9 percentiles).  Scored
against the truth only here (:func:`spm_scan.sample.truth.prominent_extrema`, the maxima of the
continuous surface with their dynamic, 3 px from the border):

* **recall**: the share of true maxima of prominence >= 1.5 H (H the asked minimum, here the
  one the run took: a fifth of the height range its survey measured) with a feature within
  1 px (``recall@H``: of those >= H);
* **precision**: the share of features within 1 px of a true maximum of prominence >= H / 2 (a
  real maximum near the asked size; a feature on noise or on no maximum is a false one;
  ``precision@H``: of prominence >= H, the size asked for);
* **error**: the distance of each recalled maximum's feature, px (median, 90th percentile);
  **coverage**: the share of them within two stated uncertainties (``uncertainty_nm``) of the
  truth, and beside it the median uncertainty over the error's own spread (median / 1.1774);
* **path**: every segment's (probe, survey, travel, climbs, re-locks), px, and its ratio to a
  1 px raster of the region with fly-back (``spm-scan raster``'s pattern) and to a 1 px
  serpentine (no fly-back);
* beside it, on the same instrument and noise, at the survey's tip speed: **(a)** rasters of the
  region with fly-back at line spacings 4, 2, 1, 0.5, 0.25 px (up to ``--max-raster-ticks``),
  each image's peaks of prominence >= H (the same map rules as explore's) located by a local
  quadratic on the raster's samples, with the better (chosen with the truth: the raster's best
  case) of two fit radii, ``compare``'s 1.5 line spacings and the feature's scale ``D / 4``;
  the coarsest that reaches explore's recall and median error gives the path ratio (explore's
  path over the raster's; ``<`` when none does); **(b)** a raster of explore's
  total path; **(c)** the survey alone: its kriging map's candidates placed to sub-pixel
  (explore's own survey, before any climb).

Fields: every bundled height image; synthetic particle fields (12 Gaussian particles of
2-12 px height and 2-4 px sigma on a tilt, 128 px) and crowded fields (80 particles of 2-6 px
height and 1-1.6 px sigma, at least 8 px apart, on a tilt, 320 px: smaller than the default
``D``) and strand fields (:func:`strands`: DNA-like ridges with beads, small bumps and a
texture, 256 px) at 0.02-40 nm/px; fields without an extremum
(flat, tilted, ridge; 96 px) at the same scales.  Noise 0.1, 0.5 and 1 %.

Examples::

    python benchmarks/bench_explore.py                          # everything (long)
    python benchmarks/bench_explore.py --quick                  # 0.5 % noise, fewer cells
    python benchmarks/bench_explore.py --images pto-particles --no-synthetic --no-featureless
    python benchmarks/bench_explore.py --patterns               # serpentine vs spiral vs mu-path
    python benchmarks/bench_explore.py --drift 0.5              # plant drift on, nm/s
    python benchmarks/bench_explore.py --can                    # over CAN with an external node
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# the climb benchmark's evaluation grid (every bundled height image, its pixel sizes and noise
# levels) and its reader of FILE[:plane][:polyN][:align=median]
from bench_robustness import NOISES, SCALES, image_spec
from bench_robustness import REAL as IMAGES

from instruments.direct import DirectStage
from instruments.factory import StageConfig, fit_travel
from instruments.sim import PlantConfig, scanner_for
from reconstruction.features import map_peaks
from reconstruction.grid import GridSpec
from reconstruction.localisation import fit_quadratic_extremum
from spm_scan.base.rows import COL_T_S, COL_X_NM, COL_Y_NM, COL_Z_NM
from spm_scan.base.serial import json_text
from spm_scan.base.units import pixel_to_xy
from spm_scan.control.survey import SPACING_PER_SIZE
from spm_scan.engine.explore_config import ANCHOR_LOCKS, SUMMIT_PER_SIZE, WAY_PER_SIZE
from spm_scan.engine.paths import raster_path
from spm_scan.engine.planners import PathPlanner
from spm_scan.engine.runner import StopRules, run_scan
from spm_scan.jobs.common import PreparedSample, prepare_sample
from spm_scan.jobs.compare import raster_image
from spm_scan.jobs.explore import ExploreJob, run_explore_job
from spm_scan.records.scan import read_scan
from spm_scan.sample.readers.gsf import write_gsf
from spm_scan.sample.spec import SampleSpec
from spm_scan.sample.surface import Surface, image_surface
from spm_scan.sample.synthetic import feature_image, gaussian_particles
from spm_scan.sample.topography import Topography
from spm_scan.sample.truth import Extremum, prominent_extrema

FEATURELESS = ("flat", "tilt", "ridge")
RASTER_SPACINGS_PX = (4.0, 2.0, 1.0, 0.5, 0.25)
MATCH_PX = 1.0
#: print each target's fate under its row (``--targets``)
SHOW_TARGETS = False


def height_span(topo: Topography) -> float:
    lo, hi = np.percentile(topo.height_nm, [0.5, 99.9])
    span = float(hi - lo)
    return span if span > 1e-12 * max(1.0, abs(float(hi))) else float(topo.pixel_size_nm)


def particles(px: float, seed: int) -> Topography:
    s = gaussian_particles(
        n_px=128,
        pixel_size_nm=px,
        n_particles=12,
        height_nm=(2.0 * px, 12.0 * px),
        sigma_px=(2.0, 4.0),
        tilt_nm_per_px=(0.02 * px, -0.01 * px),
        noise_nm=0.0,
        border_px=8,
        seed=seed,
    )
    return s.topography


def crowded(px: float, seed: int) -> Topography:
    """Many small particles (FWHM 2.4-3.8 px, 80 on 320 px): smaller than the default D (10 px),
    so only the survey's own measurement of the feature size finds them."""
    s = gaussian_particles(
        n_px=320,
        pixel_size_nm=px,
        n_particles=80,
        height_nm=(2.0 * px, 6.0 * px),
        sigma_px=(1.0, 1.6),
        tilt_nm_per_px=(0.02 * px, -0.01 * px),
        noise_nm=0.0,
        border_px=8,
        min_separation_px=8.0,
        seed=seed,
    )
    return s.topography


def strands(px: float, seed: int) -> Topography:
    """DNA-like strands: 8 smooth curves 80-160 px long, a Gaussian ridge 1.2 px wide (sigma)
    and 2 px high, their crossings summed, with beads on them every 20-40 px (Gaussian bumps
    of sigma 1.2-1.8 px, 0.6-2 times the strand's height) and small bumps every 4-10 px
    (sigma 1-1.5 px, 0.1-0.5 times), a texture, on a small tilt, 256 px: the maxima are
    bumps on ridges, whose cols lie along the strands -- a development field for the
    shoulders and sub-tops of strand images, not tuned on any real one."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    n, w, h_strand = 256, 1.2, 2.0
    line = np.zeros((n, n))
    beads = []
    for _ in range(8):
        x, y = rng.uniform(32, n - 32, 2)
        a = rng.uniform(0, 2 * math.pi)
        length = rng.uniform(80, 160)
        next_bead, next_bump = rng.uniform(10, 30), rng.uniform(2, 8)
        for k in range(int(2 * length)):  # steps of 0.5 px, the heading a persistent walk
            a += rng.normal(0.0, 0.04)
            x, y = x + 0.5 * math.cos(a), y + 0.5 * math.sin(a)
            if not (4 <= x < n - 4 and 4 <= y < n - 4):
                break
            line[int(y), int(x)] += 0.5  # the strand's length per pixel
            if 0.5 * k >= next_bead:
                beads.append((x, y, rng.uniform(1.2, 1.8), rng.uniform(0.6, 2.0) * h_strand))
                next_bead += rng.uniform(20, 40)
            if 0.5 * k >= next_bump:  # the strand's own small bumps, every 4-10 px
                beads.append((x, y, rng.uniform(1.0, 1.5), rng.uniform(0.1, 0.5) * h_strand))
                next_bump += rng.uniform(4, 10)
    h = h_strand * math.sqrt(2 * math.pi) * w * gaussian_filter(line, w)
    jj, ii = np.meshgrid(np.arange(n) + 0.5, np.arange(n) + 0.5)
    for bx, by, bs, bh in beads:
        h += bh * np.exp(-((jj - bx) ** 2 + (ii - by) ** 2) / (2 * bs * bs))
    h += 0.004 * jj - 0.002 * ii  # a levelled image's residual tilt: 1 px over the field
    # the image's own texture (a recorded image's noise and roughness, 0.1 px RMS before
    # smoothing at 0.7 px): small sub-tops on every bead, as a real strand image has
    h += gaussian_filter(rng.normal(0.0, 0.1, (n, n)), 0.7)
    meta = {"source": "bench_explore:strands", "params": {"seed": seed, "beads": len(beads)}}
    return Topography(height_nm=h * px, pixel_size_nm=px, metadata=meta)


class Keep:
    """A sink that keeps some columns of every row (a raster's or a survey's samples)."""

    def __init__(self, columns: list[int]) -> None:
        self.columns = columns
        self.parts: list[np.ndarray] = []

    def start(self, document: Any) -> None:
        pass

    def append(self, block: np.ndarray) -> None:
        self.parts.append(np.array(block[:, self.columns], copy=True))

    def event(self, name: str, document: Any) -> None:
        pass

    def close(self, exit_status: str, reason: str = "") -> None:
        pass

    def rows(self) -> np.ndarray:
        return np.concatenate(self.parts) if self.parts else np.zeros((0, len(self.columns)))


# -- scoring -----------------------------------------------------------------------------------
def score(
    fx: np.ndarray,
    fy: np.ndarray,
    truth: list[Extremum],
    h: float,
    px: float,
    every: list[Extremum] | None = None,
) -> dict[str, float]:
    """Recall (>= 1.5 H, >= H) of ``truth``, precision (within 1 px of a maximum >= H / 2 of
    ``every``, default ``truth``; ``precision_at_h``: of a maximum >= H, what was asked), errors
    (px)."""
    fx, fy = np.asarray(fx, float), np.asarray(fy, float)

    def nearest(e: Extremum) -> float:
        return float(np.hypot(fx - e.x_nm, fy - e.y_nm).min()) / px if fx.size else math.inf

    targets = [e for e in truth if e.prominence_nm >= 1.5 * h]
    at_h = [e for e in truth if e.prominence_nm >= h]
    d = np.array([nearest(e) for e in targets])
    hits = d[d <= MATCH_PX]
    d1 = np.array([nearest(e) for e in at_h])

    def on_real(least_nm: float) -> int:
        real = [e for e in (truth if every is None else every) if e.prominence_nm >= least_nm]
        tx = np.array([e.x_nm for e in real])
        ty = np.array([e.y_nm for e in real])
        return sum(
            1
            for x, y in zip(fx, fy, strict=True)
            if tx.size and np.hypot(tx - x, ty - y).min() / px <= MATCH_PX
        )

    good, asked = on_real(0.5 * h), on_real(h)
    return {
        "targets": len(targets),
        "recall": float(hits.size / len(targets)) if targets else math.nan,
        "recall_at_h": float(np.mean(d1 <= MATCH_PX)) if at_h else math.nan,
        "found": int(fx.size),
        "precision": float(good / fx.size) if fx.size else math.nan,
        "precision_at_h": float(asked / fx.size) if fx.size else math.nan,
        "median_px": float(np.median(hits)) if hits.size else math.nan,
        "p90_px": float(np.percentile(hits, 90)) if hits.size else math.nan,
    }


def target_fates(
    truth: list[Extremum],
    h: float,
    px: float,
    feature_nm: float,
    ex: dict[str, Any],
    feats: dict[str, np.ndarray],
) -> list[dict[str, Any]]:
    """Where each target (a true maximum of prominence >= 1.5 H) was found or lost, px: a
    feature within ``MATCH_PX``; else the climbs of the candidates within ``D / 2`` of it (their
    outcome and reason from ``/entry/explore/climbs``, where they locked); else no candidate."""
    cand, climbs = ex["candidates"], ex["climbs"]
    cx, cy = np.asarray(cand["x_nm"], float), np.asarray(cand["y_nm"], float)
    kind = [str(k) for k in climbs["kind"]]
    out = []
    for e in truth:
        if e.prominence_nm < 1.5 * h:
            continue
        d = np.hypot(feats["x_nm"] - e.x_nm, feats["y_nm"] - e.y_nm) / px
        row: dict[str, Any] = {
            "x_px": e.x_nm / px,
            "y_px": e.y_nm / px,
            "prominence_nm": e.prominence_nm,
            "feature_px": float(d.min()) if d.size else math.inf,
        }
        dc = np.hypot(cx - e.x_nm, cy - e.y_nm) / px
        near = np.flatnonzero(dc <= 0.5 * feature_nm / px)
        fates = []
        for k in near:
            for j in range(len(kind)):
                if kind[j] != "climb" or int(climbs["candidate"][j]) != k:
                    continue
                lx, ly = float(climbs["x_nm"][j]), float(climbs["y_nm"][j])
                off = math.hypot(lx - e.x_nm, ly - e.y_nm) / px
                what = str(climbs["outcome"][j])
                if what in ("feature", "merged") and off > MATCH_PX:
                    what += f" {off:.3g} px away"
                elif what == "dropped":
                    what += f": {climbs['reason'][j]}"
                fates.append(f"candidate {k} ({dc[k]:.3g} px): {what}")
        if row["feature_px"] <= MATCH_PX:
            row["fate"] = "found"
        elif fates:
            row["fate"] = "; ".join(fates)
        else:
            nearest = f" (nearest {dc.min():.3g} px)" if dc.size else ""
            row["fate"] = f"no candidate within D/2{nearest}"
        out.append(row)
    return out


# -- the rasters ---------------------------------------------------------------------------------
def raster_run(
    surface: Surface,
    plant: PlantConfig,
    region: tuple[float, float, float, float],
    spacing_nm: float,
    h: float,
    speed_nm_s: float,
    dt_s: float,
    px: float,
    seed: int,
    max_ticks: int,
    feature_nm: float,
) -> dict[str, Any] | None:
    """A raster with fly-back over ``region`` at ``spacing_nm``: its peaks >= ``h`` (same map
    rules as explore), each placed by a local quadratic on the raster's samples, once within
    ``max(0.5 px, 1.5 spacings)`` (``compare``'s) and once within ``max(1.5 spacings, D / 4)``
    (the top at the feature's scale): :func:`best_placed` keeps the better."""
    x0, y0, x1, y1 = region
    lines = max(2, math.ceil((y1 - y0) / spacing_nm))
    planner = PathPlanner(
        raster_path(region, lines), speed_nm_s=speed_nm_s, dt_s=dt_s, kind="raster"
    )
    if planner.n_ticks > max_ticks:
        return None
    start = (float(planner.points[0, 0]), float(planner.points[0, 1]))
    stage = DirectStage(surface, dt_s=dt_s, config=plant, seed=seed, start_nm=start)
    keep = Keep([COL_X_NM, COL_Y_NM, COL_Z_NM])
    step = speed_nm_s * dt_s
    res = run_scan(
        planner,
        stage,
        StopRules(max_path_nm=planner.path_nm + 10 * step, stop_on_lock=False),
        step_nm=step,
        sinks=(keep,),
    )
    xyz = keep.rows()
    g = (y1 - y0) / lines
    grid = GridSpec(
        x0_nm=x0, y0_nm=y0, pixel_size_nm=g, nx=max(3, round((x1 - x0) / g)), ny=max(3, lines)
    )
    rows = np.zeros((xyz.shape[0], 8))
    rows[:, COL_X_NM], rows[:, COL_Y_NM], rows[:, COL_Z_NM] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    img, valid = raster_image(rows, grid)
    pk = map_peaks(img, valid)
    sel = np.flatnonzero(pk.interior & (pk.prominence_nm >= h))
    from scipy.spatial import cKDTree

    tree = cKDTree(xyz[:, :2])
    placed: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for label, rad in (
        ("spacing", max(0.5 * px, 1.5 * g)),
        ("feature", max(1.5 * g, 0.25 * feature_nm)),
    ):
        fx, fy = [], []
        for k in sel:
            cx, cy = pixel_to_xy(float(pk.row[k]), float(pk.col[k]), g, (x0, y0))
            near = tree.query_ball_point((float(cx), float(cy)), rad)
            x, y = float(cx), float(cy)
            if len(near) >= 7:
                q = xyz[near]
                fit = fit_quadratic_extremum(q[:, 0], q[:, 1], q[:, 2])
                if fit.ok and fit.kind == "max" and math.hypot(fit.x_nm - x, fit.y_nm - y) <= rad:
                    x, y = fit.x_nm, fit.y_nm
            fx.append(x)
            fy.append(y)
        placed[label] = (np.array(fx), np.array(fy))
    return {"placed": placed, "path_nm": res.path_nm, "spacing_nm": g}


def best_placed(
    got: dict[str, Any], truth: list[Extremum], h: float, px: float
) -> dict[str, float]:
    """The raster's score with the better of its two fit radii (``compare``'s, at 1.5 line
    spacings, or at the feature's scale, ``D / 4``), chosen with the truth: its best case."""
    scores = [score(fx, fy, truth, h, px) for fx, fy in got["placed"].values()]
    return min(scores, key=lambda c: (-c["recall"] if math.isfinite(c["recall"]) else 0.0,
                                      c["median_px"] if math.isfinite(c["median_px"]) else math.inf))  # fmt: skip


# -- one field ----------------------------------------------------------------------------------
def explore_field(
    name: str,
    prepared: PreparedSample,
    noise_fraction: float,
    *,
    seed: int,
    baselines: bool,
    max_raster_ticks: int,
    drift_nm_s: tuple[float, float] = (0.0, 0.0),
    region_nm: tuple[float, float, float, float] | None = None,
    stage: StageConfig | None = None,
    featureless: bool = False,
    spacing_per_size: float = SPACING_PER_SIZE,
    feature_size_px: float | None = None,
    summit_per_size: float = SUMMIT_PER_SIZE,
    way_per_size: float = WAY_PER_SIZE,
    anchor_locks: int = ANCHOR_LOCKS,
) -> dict[str, Any]:
    topo, surface = prepared.topography, prepared.surface
    px = float(topo.pixel_size_nm)
    noise = noise_fraction * (height_span(topo) if not featureless else px)
    plant = replace(scanner_for(topo), height_noise_nm=noise, drift_nm_s=drift_nm_s)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "explore.h5"
        job = ExploreJob(
            sample=prepared.spec,
            region_nm=region_nm,
            feature_size_nm=None if feature_size_px is None else feature_size_px * px,
            seed=seed,
            spacing_per_size=spacing_per_size,
            summit_per_size=summit_per_size,
            way_per_size=way_per_size,
            anchor_locks=anchor_locks,
            stage=stage or StageConfig(kind="direct", plant=plant),
            out=str(out),
        )
        t0 = time.perf_counter()
        r = run_explore_job(job, prepared=prepared)
        wall = time.perf_counter() - t0
        rec = read_scan(out)
    ex = rec.extras["explore"]
    # the last survey pass's design (the in-fill's when the first pass measured smaller features)
    design = {
        k: (v[-1] if hasattr(v, "__len__") and not isinstance(v, str) else v)
        for k, v in ex["design"].items()
    }
    d_first = float(np.atleast_1d(ex["design"]["feature_size_nm"])[0])
    h = float(r.min_prominence_nm)
    region = (design["x0_nm"], design["y0_nm"], design["x1_nm"], design["y1_nm"])
    w, hh = (region[2] - region[0]) / px, (region[3] - region[1]) / px
    raster1 = 2.0 * w * hh  # 1 px lines with fly-back, px of path
    if not math.isfinite(h):  # the survey did not finish (the tip left the sample for good)
        return {"field": name, "px_nm": px, "noise": noise_fraction, "exit": r.reason, "found": 0,
                "failed": True, "wall_s": wall}  # fmt: skip
    truth = (
        prominent_extrema(topo, surface, prominence_nm=0.5 * h, border_px=3)
        if not featureless
        else []
    )
    every = truth  # precision: a feature anywhere on a real maximum is right
    if region_nm is not None:  # recall: only what lies in the region (at t = 0) can be found
        t_run = float(rec.columns["t_s"][-1]) if rec.n_committed else 0.0
        # the sample's motion the run did not follow: all of it until the drift was fed forward
        # (the anchor), what the feed-forward missed after; of the survey before it, what its
        # last piece then saw (the anchor's dwell moves no survey line)
        dr = rec.extras["explore"]["drift"]
        t_ff = float(dr.get("feed_forward_from_s", math.nan))
        if math.isfinite(t_ff):
            seg = rec.extras["explore"]["segments"]
            before = [
                float(t1) for k, t1 in zip(seg["kind"], seg["t_end_s"], strict=True)
                if k == "survey" and float(t1) <= t_ff
            ]  # fmt: skip
            t_ff = max(before, default=t_ff)
        else:
            t_ff = t_run
        vx_ff, vy_ff = (
            float(dr.get(k, 0.0)) for k in ("feed_forward_vx_nm_s", "feed_forward_vy_nm_s")
        )
        missed = math.hypot(drift_nm_s[0] - vx_ff, drift_nm_s[1] - vy_ff)
        m = 3.0 * px + math.hypot(*drift_nm_s) * t_ff + missed * (t_run - t_ff)
        truth = [
            e for e in truth
            if region[0] + m <= e.x_nm <= region[2] - m and region[1] + m <= e.y_nm <= region[3] - m
        ]  # fmt: skip
    feats = rec.extras["features"]
    sc = score(feats["x_nm"], feats["y_nm"], truth, h, px, every)
    moved = []  # the recalled features' positions as locked (no drift correction), px off
    errs, sigmas = [], []  # the recalled features' errors and stated uncertainties, nm
    for e in truth:
        if feats["x_nm"].size and e.prominence_nm >= 1.5 * h:
            k = int(np.argmin(np.hypot(feats["x_nm"] - e.x_nm, feats["y_nm"] - e.y_nm)))
            err = math.hypot(feats["x_nm"][k] - e.x_nm, feats["y_nm"][k] - e.y_nm)
            if err <= MATCH_PX * px:
                errs.append(err)
                sigmas.append(float(feats["uncertainty_nm"][k]))
                moved.append(
                    math.hypot(
                        feats["x_measured_nm"][k] - e.x_nm, feats["y_measured_nm"][k] - e.y_nm
                    )
                    / px
                )
    seg = ex["segments"]
    survey_nm = float(
        sum(p for k, p in zip(seg["kind"], seg["path_nm"], strict=True) if k in ("probe", "survey"))
    )
    row: dict[str, Any] = {
        "field": name,
        "px_nm": px,
        "noise": noise_fraction,
        "H_nm": h,
        "D_nm": design["feature_size_nm"],
        "D_first_nm": d_first,
        "spacing_px": design["spacing_nm"] / px,
        **sc,
        "candidates": int(ex["candidates"]["x_nm"].size),
        "dropped": int(np.sum(ex["climbs"]["outcome"] == "dropped")),
        "shoulders": int(sum("a shoulder" in str(r) for r in ex["climbs"]["reason"])),
        "path_px": r.path_nm / px,
        "survey_px": survey_nm / px,
        "path_vs_raster1": r.path_nm / px / raster1,
        "path_vs_serpentine1": r.path_nm / px / (0.5 * raster1),
        "wall_s": wall,
        "exit": r.exit_status,
        "drift": {k: v for k, v in r.drift.items() if k != "model"},
        "drift_true": drift_nm_s,
        "measured_median_px": float(np.median(moved)) if moved else math.nan,
        # the stated uncertainty: the share of recalled features within two of it (as
        # bench_robustness's coverage), and its median over the error's own spread
        "coverage": float(np.mean(np.array(errs) <= 2.0 * np.array(sigmas))) if errs else math.nan,
        "sigma_over_spread": float(np.median(sigmas) / (np.median(errs) / 1.1774))
        if errs and np.median(errs) > 0
        else math.nan,
        "targets_fate": target_fates(truth, h, px, float(design["feature_size_nm"]), ex, feats),
    }
    if featureless or not baselines or not truth:
        return row
    # (c) the survey alone: its map's candidates
    cand = ex["candidates"]
    c = score(cand["x_nm"], cand["y_nm"], truth, h, px)
    row["survey_only"] = {**c, "path_px": survey_nm / px}
    speed, dt = float(design["speed_nm_s"]), float(design["dt_s"])
    plant_fit = fit_travel(plant, surface.bounds_nm)
    # (b) a raster of the same path
    same = raster_run(
        surface, plant_fit, region, max(2.0 * (region[2] - region[0]) * (region[3] - region[1]) / r.path_nm, 1e-9),
        h, speed, dt, px, seed, max_raster_ticks, float(design["feature_size_nm"]),
    )  # fmt: skip
    if same is not None:
        row["raster_same_path"] = {
            **best_placed(same, truth, h, px),
            "spacing_px": same["spacing_nm"] / px,
        }
    # (a) the sweep
    sweep = []
    for s_px in RASTER_SPACINGS_PX:
        got = raster_run(
            surface, plant_fit, region, s_px * px, h, speed, dt, px, seed, max_raster_ticks,
            float(design["feature_size_nm"]),
        )  # fmt: skip
        if got is None:
            sweep.append({"spacing_px": s_px, "censored": True})
            continue
        sweep.append(
            {
                **best_placed(got, truth, h, px),
                "spacing_px": s_px,
                "path_px": got["path_nm"] / px,
            }
        )
    row["raster_sweep"] = sweep
    reach = [
        s for s in sweep
        if not s.get("censored") and s["recall"] >= sc["recall"] - 1e-9
        and math.isfinite(s["median_px"]) and s["median_px"] <= sc["median_px"]
    ]  # fmt: skip
    err_only = [
        s
        for s in sweep
        if not s.get("censored")
        and math.isfinite(s["median_px"])
        and s["median_px"] <= sc["median_px"]
    ]
    done = [s for s in sweep if not s.get("censored")]
    finest = max((s["path_px"] for s in done), default=math.nan)
    row["raster_for_same_recall_and_error"] = (
        {"path_px": reach[0]["path_px"], "ratio": row["path_px"] / reach[0]["path_px"], "censored": False}
        if reach else {"path_px": finest, "ratio": row["path_px"] / finest, "censored": True}
    )  # fmt: skip
    row["raster_for_same_error"] = (
        {"path_px": err_only[0]["path_px"], "ratio": row["path_px"] / err_only[0]["path_px"], "censored": False}
        if err_only else {"path_px": finest, "ratio": row["path_px"] / finest, "censored": True}
    )  # fmt: skip
    return row


def fmt(v: Any, spec: str = ".3g") -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else format(v, spec)
    return str(v)


def print_row(r: dict[str, Any]) -> None:
    if r.get("failed"):
        print(
            f"{r['field']:<26} {r['px_nm']:>6g} {100 * r['noise']:>4.1f}% FAILED: {r['exit']}",
            flush=True,
        )
        return
    head = (
        f"{r['field']:<26} {r['px_nm']:>6g} {100 * r['noise']:>4.1f}% H={fmt(r['H_nm'])} "
        + (
            f"D={fmt(r['D_first_nm'] / r['px_nm'])}->{fmt(r['D_nm'] / r['px_nm'])}px"
            if r.get("D_first_nm", r["D_nm"]) != r["D_nm"]
            else f"D={fmt(r['D_nm'] / r['px_nm'])}px"
        )
        + f"  recall {fmt(r['recall'])} ({r['targets']}) "
        f"@H {fmt(r['recall_at_h'])} prec {fmt(r['precision'])} ({r['found']}) "
        f"@H {fmt(r.get('precision_at_h', math.nan))} "
        f"err {fmt(r['median_px'])}/{fmt(r['p90_px'])} px  cov {fmt(r.get('coverage', math.nan))} "
        f"(x{fmt(r.get('sigma_over_spread', math.nan), '.2g')})  cand {r['candidates']} drop {r['dropped']} "
        f"(shoulder {r.get('shoulders', 0)})  "
        f"path {r['path_px']:.0f} px = {r['path_vs_raster1']:.3f} raster1 ({r['path_vs_serpentine1']:.3f} serp)  "
        f"{r['wall_s']:.1f} s"
    )
    print(head, flush=True)
    if SHOW_TARGETS:
        for t in r.get("targets_fate", []):
            print(
                f"    target ({t['x_px']:.1f}, {t['y_px']:.1f}) px, prominence "
                f"{t['prominence_nm']:.4g} nm: {t['fate']}"
            )
    d = r.get("drift", {})
    if d.get("corrected") and any(v != 0 for v in r.get("drift_true", (0.0, 0.0))):
        vx, vy = r["drift_true"]
        print(
            f"    drift ({fmt(d['vx_nm_s'], '.4g')} +- {fmt(d['vx_se_nm_s'], '.2g')}, {fmt(d['vy_nm_s'], '.4g')} "
            f"+- {fmt(d['vy_se_nm_s'], '.2g')}) nm/s (true {vx:g}, {vy:g}) from {d['reference_locks']} locks; "
            f"features as locked: median {fmt(r['measured_median_px'])} px from the truth"
        )
    if "survey_only" in r:
        s = r["survey_only"]
        print(
            f"    (c) survey alone: recall {fmt(s['recall'])} prec {fmt(s['precision'])} "
            f"err {fmt(s['median_px'])} px, path {s['path_px']:.0f} px"
        )
    if "raster_same_path" in r:
        s = r["raster_same_path"]
        print(
            f"    (b) raster, same path ({s['spacing_px']:.3g} px lines): recall {fmt(s['recall'])} "
            f"prec {fmt(s['precision'])} err {fmt(s['median_px'])} px"
        )
    if "raster_sweep" in r:
        parts = [
            f"{s['spacing_px']:g}px:"
            + ("censored" if s.get("censored") else f"{fmt(s['recall'])}/{fmt(s['median_px'])}")
            for s in r["raster_sweep"]
        ]
        a, e = r["raster_for_same_recall_and_error"], r["raster_for_same_error"]

        def ratio(q: dict[str, Any]) -> str:
            return ("< " if q["censored"] else "") + fmt(q["ratio"])

        print(f"    (a) raster sweep (recall/median px) {' '.join(parts)}")
        print(
            f"        explore path / raster path for the same recall and error {ratio(a)}, for the "
            f"same error {ratio(e)} (censored: no raster up to {a['path_px']:.0f} px reaches it)"
        )


def run_patterns(args: argparse.Namespace) -> None:
    """Recall of the survey's candidates per path: serpentine, spiral, µ-path, at spacings."""
    from spm_scan.control.probe import ProbeMeasurement
    from spm_scan.control.survey import design_survey
    from spm_scan.engine.explore_candidates import find_candidates
    from spm_scan.engine.survey import survey_path

    fields: list[tuple[str, Topography, Surface]] = []
    for name in args.images:
        ps = prepare_sample(image_spec(name))
        fields.append((name, ps.topography, ps.surface))
    for px in (1.0, 40.0):
        for seed in (1, 2):
            topo = particles(px, seed)
            fields.append((f"particles {px:g} nm/px #{seed}", topo, image_surface(topo)))
    print(
        "field                       pattern     grid     spacing/D  path px   recall(>=1.5H)  candidates  false"
    )
    for name, topo, surf in fields:
        px = float(topo.pixel_size_nm)
        h = 0.2 * height_span(topo)
        plant = fit_travel(
            replace(scanner_for(topo), height_noise_nm=0.005 * height_span(topo)), surf.bounds_nm
        )
        bx0, bx1, by0, by1 = surf.bounds_nm
        region = (bx0 + 0.25 * px, by0 + 0.25 * px, bx1 - 0.25 * px, by1 - 0.25 * px)
        truth = prominent_extrema(topo, surf, prominence_nm=0.5 * h, border_px=3)
        probe = ProbeMeasurement(
            noise_nm=plant.height_noise_nm, noise_loop_nm=plant.height_noise_nm, z_seed_nm=0.0,
            slope=0.0, slope_se=1.0, slope_direction_rad=0.0, drift_nm_s=0.0, dwell_samples=64,
            loop_samples=200,
        )  # fmt: skip
        configs = (
            [("serpentine", c, m) for m in args.grid_methods for c in (0.5, 1.0)]
            if args.grid_methods
            else [
                (pat, c, "kriging")
                for pat in ("serpentine", "spiral", "mupath")
                for c in (0.5, 0.75, 1.0)
            ]
        )
        for pattern, c, method in configs:
            d = design_survey(
                probe, region_nm=region, pixel_size_nm=px, dt_s=1e-3, pattern=pattern,
                spacing_per_size=c, stage_f0_hz=plant.f0_hz, z_bandwidth_hz=plant.z_bandwidth_hz,
            )  # fmt: skip
            v = d.speed_nm_s
            verts = survey_path(pattern, region, d.spacing_nm, step_nm=v * 1e-3, seed=args.seed)
            pl = PathPlanner(verts, speed_nm_s=v, dt_s=1e-3)
            stage = DirectStage(
                surf, dt_s=1e-3, config=plant, seed=args.seed, start_nm=tuple(verts[0])
            )
            k = Keep([COL_X_NM, COL_Y_NM, COL_Z_NM, COL_T_S])
            res = run_scan(
                pl,
                stage,
                StopRules(max_path_nm=pl.path_nm * 1.01 + 1.0, stop_on_lock=False),
                step_nm=v * 1e-3,
                sinks=(k,),
            )
            samples = k.rows()
            found = find_candidates(samples, d, min_prominence_nm=h, seed=args.seed, method=method)
            # a candidate counts when it lies in the feature's basin: within D/2 (not 1 px)
            targets = [e for e in truth if e.prominence_nm >= 1.5 * h]
            dd = [
                float(np.hypot(found.x_nm - e.x_nm, found.y_nm - e.y_nm).min())
                if found.x_nm.size
                else math.inf
                for e in targets
            ]
            rec_c = (
                float(np.mean(np.array(dd) <= max(0.5 * d.feature_size_nm, 2 * px)))
                if targets
                else math.nan
            )
            real = np.array([(e.x_nm, e.y_nm) for e in truth]) if truth else np.zeros((0, 2))
            near = max(0.5 * d.feature_size_nm, 2 * px)
            false = sum(
                1 for x, y in zip(found.x_nm, found.y_nm, strict=True)
                if real.size == 0 or np.hypot(real[:, 0] - x, real[:, 1] - y).min() > near
            )  # fmt: skip
            print(
                f"{name:<27} {pattern:<11} {method:<8} {c:>5.2f}  {res.path_nm / px:>9.0f}   "
                f"{fmt(rec_c):>6} ({len(targets)})   {found.x_nm.size:>6}     {false}",
                flush=True,
            )


def run_can(args: argparse.Namespace) -> None:
    """The same exploration over CAN with an external node (``spm-scan stage-sim`` through
    ``spm-scan can-hub``, two more processes; the controller has no image) and on the direct
    stage: the features matched one to one."""
    import json as _json
    import subprocess

    from spm_scan.jobs.climb import ClimbSettings
    from tests.children import first_line, stop

    cli = [sys.executable, "-m", "spm_scan.cli"]

    def spawn(a: list[str]) -> subprocess.Popen[str]:
        return subprocess.Popen(
            [*cli, *a], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )

    for name in args.images:
        ps = prepare_sample(SampleSpec(path=name))
        topo, surf = ps.topography, ps.surface
        px = float(topo.pixel_size_nm)
        noise = 0.005 * height_span(topo)
        plant = replace(scanner_for(topo), height_noise_nm=noise)
        b = surf.bounds_nm
        region = (b[0] + 0.25 * px, b[2] + 0.25 * px, b[1] - 0.25 * px, b[3] - 0.25 * px)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            direct = run_explore_job(
                ExploreJob(
                    sample=ps.spec, region_nm=region, seed=args.seed,
                    stage=StageConfig(kind="direct", plant=plant), out=str(Path(tmp) / "direct.h5"),
                ),
                prepared=ps,
            )  # fmt: skip
            t_direct = time.perf_counter() - t0
            hub = spawn(["can-hub", "--port", "0"])
            port = int(first_line(hub, 300).rsplit(":", 1)[1])
            cfg = {"host": "127.0.0.1", "port": port}
            node = spawn(
                ["stage-sim", name, "--can-interface", "socketcand", "--can-config", _json.dumps(cfg),
                 "--noise-nm", str(noise), "--seed", str(args.seed)]
            )  # fmt: skip
            try:
                first_line(node, 300)
                t0 = time.perf_counter()
                can = run_explore_job(
                    ExploreJob(
                        sample=None, region_nm=region, seed=args.seed,
                        climb=ClimbSettings(orbit_radius_nm=px, speed_nm_s=25.0 * px),
                        stage=StageConfig(
                            kind="can", interface="socketcand", bus_config=cfg, embedded_node=False,
                            timeout_s=2.0, plant=plant,
                        ),
                        out=str(Path(tmp) / "can.h5"),
                    )
                )  # fmt: skip
                t_can = time.perf_counter() - t0
            finally:
                stop(node)
                stop(hub)
        a = np.array([(f["x_nm"], f["y_nm"]) for f in direct.features]).reshape(-1, 2)
        c = np.array([(f["x_nm"], f["y_nm"]) for f in can.features]).reshape(-1, 2)
        d = [float(np.hypot(*(c - p).T).min()) / px if c.size else math.inf for p in a]
        same = sum(1 for v in d if v < 0.1)
        print(
            f"{name}: direct {len(a)} features ({t_direct:.0f} s), CAN with an external node "
            f"{len(c)} features ({t_can:.0f} s, {can.samples} samples); {same} of the direct's within "
            f"0.1 px of a CAN feature, median distance {fmt(float(np.median(d)) if d else math.nan)} px, "
            f"max {fmt(max(d) if d else math.nan)} px",
            flush=True,
        )


#: the synthetic development fields, by name
SYNTHETIC = {"particles": particles, "crowded": crowded, "strands": strands}


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--images",
        nargs="*",
        default=list(IMAGES),
        metavar="NAME|FILE[:plane][:polyN][:align=median]",
        help="bundled names or your own files, levelled as asked after a colon",
    )
    p.add_argument("--scales", type=float, nargs="*", default=list(SCALES))
    p.add_argument(
        "--kinds",
        nargs="*",
        choices=sorted(SYNTHETIC),
        default=list(SYNTHETIC),
        help="which synthetic fields (default: all)",
    )
    p.add_argument("--noises", type=float, nargs="*", default=list(NOISES))
    p.add_argument("--no-images", action="store_true")
    p.add_argument("--no-synthetic", action="store_true")
    p.add_argument("--no-featureless", action="store_true")
    p.add_argument("--no-baselines", action="store_true")
    p.add_argument("--quick", action="store_true", help="0.5 %% noise only, two synthetic scales")
    p.add_argument("--patterns", action="store_true", help="the survey pattern study only")
    p.add_argument(
        "--grid-methods",
        nargs="*",
        default=[],
        help="with --patterns: the gridding methods instead",
    )
    p.add_argument(
        "--drift", type=float, default=0.0, help="plant drift speed, nm/s (0.8, -0.6 direction)"
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--spacing-per-size", type=float, default=SPACING_PER_SIZE)
    p.add_argument(
        "--summit-per-size",
        type=float,
        default=SUMMIT_PER_SIZE,
        help="the circle round a new top, in D (0: no summit check; the ablation)",
    )
    p.add_argument(
        "--way-per-size",
        type=float,
        default=WAY_PER_SIZE,
        help="the longest map's way to higher ground walked to measure a top's saddle, in D "
        "(0: none; the ablation)",
    )
    p.add_argument(
        "--anchor-locks",
        type=int,
        default=ANCHOR_LOCKS,
        help=f"locks of the anchor before the survey, its drift fed forward (default {ANCHOR_LOCKS}: "
        "none; 3 to measure it)",
    )
    p.add_argument(
        "--feature-size-px",
        type=float,
        help="explore's --feature-size-nm D, in pixels of each image (default: explore's own)",
    )
    p.add_argument("--max-raster-ticks", type=int, default=4_000_000)
    p.add_argument("--json", metavar="FILE", help="write every row here")
    p.add_argument(
        "--targets",
        action="store_true",
        help="print each target's fate: found, its candidate's climb dropped (the reason), "
        "locked elsewhere, or no candidate",
    )
    p.add_argument("--can", action="store_true", help="direct against CAN with an external node")
    args = p.parse_args()
    global SHOW_TARGETS
    SHOW_TARGETS = args.targets
    if args.patterns:
        run_patterns(args)
        return
    if args.can:
        run_can(args)
        return
    if args.quick:
        args.noises, args.scales = [0.005], [0.2, 5.0]
    rows: list[dict[str, Any]] = []
    drift = (0.8 * args.drift, -0.6 * args.drift)
    with tempfile.TemporaryDirectory() as tmp:
        if not args.no_images:
            for name in args.images:
                ps = prepare_sample(image_spec(name))
                topo, surf = ps.topography, ps.surface
                region = None
                if args.drift:  # the sample drifts under the region, not off it
                    px = float(topo.pixel_size_nm)
                    b = surf.bounds_nm
                    m = 16 * px
                    region = (b[0] + m, b[2] + m, b[1] - m, b[3] - m)
                for noise in args.noises:
                    r = explore_field(
                        name, ps, noise, seed=args.seed,
                        baselines=not args.no_baselines, max_raster_ticks=args.max_raster_ticks,
                        drift_nm_s=drift, region_nm=region, spacing_per_size=args.spacing_per_size,
                        feature_size_px=args.feature_size_px, summit_per_size=args.summit_per_size,
                        way_per_size=args.way_per_size, anchor_locks=args.anchor_locks,
                    )  # fmt: skip
                    print_row(r)
                    rows.append(r)
        if not args.no_synthetic:
            for (kind, make), px in itertools.product(
                ((k, SYNTHETIC[k]) for k in args.kinds), args.scales
            ):
                topo = make(px, args.seed)
                path = Path(tmp) / f"{kind}-{px:g}.gsf"
                write_gsf(path, topo)
                ps = prepare_sample(SampleSpec(path=str(path)))
                surf = ps.surface
                region = None
                if args.drift:
                    b = surf.bounds_nm
                    m = 12 * px
                    region = (b[0] + m, b[2] + m, b[1] - m, b[3] - m)
                for noise in args.noises:
                    r = explore_field(
                        f"{kind} {px:g} nm/px", ps, noise,
                        seed=args.seed, baselines=not args.no_baselines,
                        max_raster_ticks=args.max_raster_ticks, drift_nm_s=drift, region_nm=region,
                        spacing_per_size=args.spacing_per_size, summit_per_size=args.summit_per_size,
                        way_per_size=args.way_per_size, anchor_locks=args.anchor_locks,
                    )  # fmt: skip
                    print_row(r)
                    rows.append(r)
        if not args.no_featureless and not args.drift:
            for kind in FEATURELESS:
                for px in args.scales:
                    topo = feature_image(kind, n_px=96, pixel_size_nm=px)
                    path = Path(tmp) / f"{kind}-{px:g}.gsf"
                    write_gsf(path, topo)
                    ps = prepare_sample(SampleSpec(path=str(path)))
                    for noise in args.noises:
                        r = explore_field(
                            f"{kind} {px:g} nm/px", ps, noise,
                            seed=args.seed, baselines=False, max_raster_ticks=0, featureless=True,
                            summit_per_size=args.summit_per_size, way_per_size=args.way_per_size,
                            anchor_locks=args.anchor_locks,
                        )  # fmt: skip
                        print(
                            f"{r['field']:<26} {100 * noise:>4.1f}%  features {r['found']}  candidates "
                            f"{r['candidates']}  path {r['path_px']:.0f} px  {r['wall_s']:.1f} s",
                            flush=True,
                        )
                        rows.append(r)
    if args.json:
        Path(args.json).write_text(json_text(rows))


if __name__ == "__main__":
    main()
