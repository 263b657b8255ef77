"""Atom tracking beside the climb on synthetic isolated features: error, lock rate and path.

    python benchmarks/bench_atom_tracking.py [--n 40] [--noise 0.005[,0.01]] [--plants ideal,realistic]
        [--classes gauss2.5,gauss4,ellip,skew] [--pixels 1,5] [--methods atom,climb]
        [--seed-px 2.5,3] [--jobs 2] [atom.FIELD=VALUE[,VALUE2,...] ...]

Every run: a 48 x 48 px synthetic image turned into the package's bicubic surface, the feature
at a random sub-pixel offset from the image centre, its true maximum refined on that surface
(BFGS), seeds 2.5-3 px from it (``--seed-px``) in a random direction with a random heading,
tip speed 25 px/s, dt = 1 ms, height noise a fraction of the feature's height (``--noise``),
the same path budget for both methods (the one ``compare`` gives the climb: 100 orbit
circumferences + 4 seed radii, 640 px).  ``ideal`` is the ideal stage; ``realistic`` is
``PlantConfig.realistic()`` (100 um flexure, 0.3 nm sensors, 20-bit DAC) with the run's height
noise.  The climb is ``ClimbSettings()`` through ``climb_config`` (its defaults: designed
gains, the statistical lock); the atom tracker is
:meth:`~spm_scan.engine.atom_tracking.AtomTrackConfig.for_pixel` (its tuned defaults) at the
climb's speed, dt and probe, with any ``atom.FIELD=VALUE`` overrides.  Comma-separated values
make a grid: one summary line per setting follows the table (how the defaults were tuned,
docs/atom_tracking.md).

Prints per (noise, plant, pixel, class, method): right-feature lock rate (locked within 1 px
of the true maximum), the fraction of runs that stopped on a lock at all, median and p90
error over the right locks (px), median path to the stop (px), and ``err/se``: the RMS of the
per-axis error over the reported ``uncertainty_nm`` (1: the prediction is right).  Classes
``flat`` and ``ridge`` have no maximum: every lock there is false.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.optimize import minimize

from instruments.direct import DirectStage
from instruments.factory import fit_travel
from instruments.sim import PlantConfig
from spm_scan.engine.atom_tracking import AtomTrackConfig, AtomTrackingPlanner
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import StopRules, run_scan
from spm_scan.jobs.climb import ClimbSettings, climb_config
from spm_scan.sample.surface import image_surface
from spm_scan.sample.synthetic import feature_profile
from spm_scan.sample.topography import Topography

N_PX = 48
SPEED_PX_S = 25.0
DT_S = 1e-3
BUDGET_PX = 100 * 2 * math.pi * 1.0 + 4 * 3.0
RIGHT_PX = 1.0
PEAKS = ("gauss2.5", "gauss4", "ellip", "skew", "lorentz")
NO_EXTREMUM = ("flat", "ridge")


class Field:
    """A synthetic feature on the package's surface, and its true maximum (nm)."""

    def __init__(self, kind: str, px: float, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.kind, self.px, self.a_nm = kind, px, px  # 1 px high: slopes equal at every scale
        self.c_px = (N_PX / 2 + rng.uniform(-0.5, 0.5), N_PX / 2 + rng.uniform(-0.5, 0.5))
        jj, ii = np.meshgrid(np.arange(N_PX) + 0.5, np.arange(N_PX) + 0.5)
        h = self.a_nm * feature_profile(kind, jj - self.c_px[0], ii - self.c_px[1])
        self.surface = image_surface(Topography(height_nm=h, pixel_size_nm=px))
        self.has_max = kind in PEAKS
        self.truth_nm = self._true_max() if self.has_max else (self.c_px[0] * px, self.c_px[1] * px)

    def _true_max(self) -> tuple[float, float]:
        px = self.px

        def f(p: np.ndarray) -> tuple[float, np.ndarray]:
            d = self.surface.derivatives(np.array([p[0] * px]), np.array([p[1] * px]))
            return -d[0, 0] / self.a_nm, -np.array([d[1, 0], d[2, 0]]) * px / self.a_nm

        res = minimize(f, np.array(self.c_px), jac=True, method="BFGS", options={"gtol": 1e-12})
        return float(res.x[0] * px), float(res.x[1] * px)


def plant_for(kind: str, field: Field, noise: float) -> PlantConfig:
    base = PlantConfig() if kind == "ideal" else PlantConfig.realistic()
    return fit_travel(replace(base, height_noise_nm=noise * field.a_nm), field.surface.bounds_nm)


def seeds(field: Field, n: int, seed: int, within_px: tuple[float, float]) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cx, cy = field.truth_nm
    r = rng.uniform(within_px[0], within_px[1], n) * field.px
    a = rng.uniform(0, 2 * math.pi, n)
    h = rng.uniform(0, 2 * math.pi, n)
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a), h])


def run_one(method: str, field: Field, plant: PlantConfig, s: np.ndarray, i: int, over: dict):
    """One run: (locked, error px, path px, reported standard error px)."""
    px = field.px
    start = (float(s[0]), float(s[1]))
    # the climb's own configuration: its speed (within the stage's bandwidth) and its probe
    # are the atom tracker's too
    cc = climb_config(
        ClimbSettings(), start_nm=start, heading_rad=float(s[2]), pixel_size_nm=px, plant=plant
    )
    v = cc.controller.speed_nm_s
    planner: Any
    if method == "atom":
        cfg = AtomTrackConfig.for_pixel(
            px,
            start_nm=start,
            heading_rad=float(s[2]),
            speed_nm_s=v,
            dt_s=cc.controller.dt_s,
            probe=cc.probe,
            dac_lsb_nm=plant.dac_lsb_nm,
            dac_zero_nm=plant.travel_min_nm,
            stage_f0_hz=plant.f0_hz if plant.f0_hz > 0 else math.inf,
            z_bandwidth_hz=plant.z_bandwidth_hz,
            **over,
        )
        planner = AtomTrackingPlanner(cfg)
    else:
        planner = ReactivePlanner(cc)
    stage = DirectStage(field.surface, dt_s=DT_S, config=plant, seed=1000 + i, start_nm=start)
    res = run_scan(planner, stage, StopRules(max_path_nm=BUDGET_PX * px), step_nm=v * DT_S)
    locked = res.stop == "lock" and res.lock is not None
    err = se = math.nan
    if res.lock is not None and locked:
        err = math.hypot(res.lock.x_nm - field.truth_nm[0], res.lock.y_nm - field.truth_nm[1]) / px
        se = res.lock.uncertainty_nm / px
    return locked, err, res.path_nm / px, se


def cell(args: tuple) -> dict:
    method, kind, px, plant_kind, noise, n, over, within_px = args
    field = Field(kind, px)
    plant = plant_for(plant_kind, field, noise)
    out = np.array(
        [
            run_one(method, field, plant, s, i, over)
            for i, s in enumerate(seeds(field, n, 7, within_px))
        ]
    )
    locked = out[:, 0] > 0
    right = locked & (out[:, 1] <= RIGHT_PX) if field.has_max else np.zeros(n, bool)
    e = out[right, 1]
    # the predicted per-axis standard error against the error: sqrt(mean(err^2 / (2 se^2)))
    zs = out[right, 1] / out[right, 3]
    zs = zs[np.isfinite(zs)]
    return {
        "method": method,
        "noise": noise,
        "over": over,
        "kind": kind,
        "px": px,
        "plant": plant_kind,
        "lock": float(locked.mean()),
        "right": float(right.mean()),
        "med": float(np.median(e)) if e.size else math.nan,
        "p90": float(np.quantile(e, 0.9)) if e.size else math.nan,
        "path": float(np.median(out[right, 2])) if right.any() else float(np.median(out[:, 2])),
        "z": float(np.sqrt(np.mean(zs**2) / 2.0)) if zs.size else math.nan,
    }


def _value(text: str) -> Any:
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--noise", default="0.005", help="fractions of the feature height, a,b,...")
    ap.add_argument("--plants", default="ideal,realistic")
    ap.add_argument("--classes", default="gauss2.5,gauss4,ellip,skew")
    ap.add_argument("--pixels", default="1")
    ap.add_argument("--methods", default="atom,climb")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--seed-px", default="2.5,3", help="seeds this far from the maximum, px")
    ap.add_argument(
        "overrides", nargs="*", help="atom.FIELD=VALUE, or atom.FIELD=V1,V2,... for a grid"
    )
    a = ap.parse_args(argv)
    axes: dict[str, list[Any]] = {}
    for item in a.overrides:
        key, _, val = item.partition("=")
        if not key.startswith("atom."):
            ap.error(f"override {item!r}: expected atom.FIELD=VALUE")
        axes[key[5:]] = [_value(v) for v in val.split(",")]
    lo, hi = (float(v) for v in a.seed_px.split(","))
    within = (lo, hi)
    grid = [dict(zip(axes, combo, strict=True)) for combo in itertools.product(*axes.values())]
    tasks = [
        (m, k, float(p), pl, float(nz), a.n, over if m == "atom" else {}, within)
        for over in grid
        for nz in a.noise.split(",")
        for pl in a.plants.split(",")
        for p in a.pixels.split(",")
        for k in a.classes.split(",")
        for m in a.methods.split(",")
        if m == "atom" or over is grid[0]
    ]
    t0 = time.perf_counter()
    print(
        f"{a.n} seeds per cell, budget {BUDGET_PX:.0f} px, V = {SPEED_PX_S:g} px/s, "
        f"dt = {DT_S * 1e3:g} ms"
    )
    head = f"{'noise':>6s} {'plant':9s} {'px nm':>6s} {'class':9s} {'method':6s}"
    print(f"{head} | right  lock    median    p90   path  err/se  overrides")
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            results = list(ex.map(cell, tasks))
    else:
        results = list(map(cell, tasks))
    for r in results:
        print(
            f"{100 * r['noise']:5.2g}% {r['plant']:9s} {r['px']:6g} {r['kind']:9s} "
            f"{r['method']:6s} | {r['right']:.2f}  {r['lock']:.3f}  {r['med']:.4f}  "
            f"{r['p90']:.4f}  {r['path']:5.0f}  {r['z']:6.2f}  {r['over'] or ''}",
            flush=True,
        )
    if len(grid) > 1:  # the grid's summary: over every cell of each setting
        print("\nsetting | min right  mean right  mean median  max median  mean path")
        for over in grid:
            rs = [r for r in results if r["method"] == "atom" and r["over"] == over]
            right = np.array([r["right"] for r in rs])
            med = np.array([r["med"] for r in rs])
            path = np.array([r["path"] for r in rs])
            fin = med[np.isfinite(med)]
            mean_med, max_med = (fin.mean(), fin.max()) if fin.size else (math.nan, math.nan)
            print(
                f"{over} | {right.min():.2f}  {right.mean():.3f}  {mean_med:.4f}  "
                f"{max_med:.4f}  {path.mean():.0f}"
            )
    print(f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)


if __name__ == "__main__":
    main()
