"""Timing and accuracy of the scattered-to-grid reconstruction methods.

Run as a script from the repository root::

    python benchmarks/bench_reconstruction.py             # timing: 1e5 samples -> 512 x 512
    python benchmarks/bench_reconstruction.py --accuracy  # RMSE table on sparse tracks

Timing prints seconds per method and the ratio to the 2 s target set for ``linear``; no
timed asserts.  The accuracy table is the measurement quoted in ``reconstruction.grid``.
Collected by pytest only with ``-m benchmark``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

try:
    import pytest
except ImportError:  # a plain script run without the dev extras
    pass
else:
    pytestmark = pytest.mark.benchmark

if __name__ == "__main__":  # run as a script from a checkout: make the packages importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from reconstruction.grid import METHODS, GridSpec, reconstruct
from reconstruction.metrics import rmse

TARGET_S = 2.0


def bump_surface(
    size_nm: float, n_bumps: int, seed: int
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A smooth surface: a tilt plus ``n_bumps`` Gaussians (sd 10-24 % of ``size_nm``, +-5 nm)."""
    rng = np.random.default_rng(seed)
    cx, cy = rng.uniform(0.1 * size_nm, 0.9 * size_nm, (2, n_bumps))
    w = rng.uniform(0.1, 0.24, n_bumps) * size_nm
    a = rng.uniform(-5.0, 5.0, n_bumps)

    def height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        z = 0.004 * x - 0.002 * y
        for k in range(n_bumps):
            z = z + a[k] * np.exp(-((x - cx[k]) ** 2 + (y - cy[k]) ** 2) / (2.0 * w[k] ** 2))
        return z

    return height


def track_positions(size_nm: float, step_nm: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step_nm`` along 2 spirals, 3 circles and 3 lines inside the square."""
    rng = np.random.default_rng(seed)
    paths = []

    def resample(p: np.ndarray) -> np.ndarray:
        s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
        t = np.arange(0.0, s[-1], step_nm)
        return np.column_stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])])

    for _ in range(2):
        c = rng.uniform(0.3, 0.7, 2) * size_nm
        t = np.linspace(0.0, 4.0 * np.pi, 4000)
        r = (0.02 + 0.3 * t / t[-1]) * size_nm
        paths.append(resample(np.column_stack([c[0] + r * np.cos(t), c[1] + r * np.sin(t)])))
    for _ in range(3):
        c = rng.uniform(0.2, 0.8, 2) * size_nm
        r = rng.uniform(0.05, 0.15) * size_nm
        t = np.linspace(0.0, 2.0 * np.pi, 2000)
        paths.append(resample(np.column_stack([c[0] + r * np.cos(t), c[1] + r * np.sin(t)])))
    for _ in range(3):
        p0, p1 = rng.uniform(0.0, size_nm, (2, 2))
        paths.append(resample(np.vstack([p0, p1])))
    p = np.concatenate(paths)
    inside = (p >= 0.0).all(axis=1) & (p <= size_nm).all(axis=1)
    return p[inside, 0], p[inside, 1]


def timing(n_samples: int = 100_000, n_pixels: int = 512, repeat: int = 3) -> dict[str, float]:
    """Best-of-``repeat`` seconds per method: ``n_samples`` (60 % on tracks) onto a square grid.

    The best of several runs is the figure least disturbed by other load on the machine (the
    load average is printed alongside).
    """
    size = float(n_pixels)
    rng = np.random.default_rng(0)
    tx, ty = track_positions(size, 0.05, 1)
    pick = rng.choice(tx.size, size=min(tx.size, int(0.6 * n_samples)), replace=False)
    rx, ry = rng.uniform(0.0, size, (2, n_samples - pick.size))
    x = np.r_[tx[pick], rx]
    y = np.r_[ty[pick], ry]
    z = bump_surface(size, 40, 2)(x, y) + rng.normal(0.0, 0.05, x.size)
    grid = GridSpec(x0_nm=0.0, y0_nm=0.0, pixel_size_nm=1.0, nx=n_pixels, ny=n_pixels)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    print(
        f"{x.size} samples -> {n_pixels} x {n_pixels}; best of {repeat}; "
        f"target for linear: {TARGET_S:g} s; load average {load:.2f} on {os.cpu_count()} CPUs"
    )
    times = {}
    for method in METHODS:
        runs = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            _, valid = reconstruct(x, y, z, grid, method)
            runs.append(time.perf_counter() - t0)
        times[method] = min(runs)
        ratio = times[method] / TARGET_S
        print(f"{method:>10s}: {times[method]:7.2f} s  ratio to target {ratio:5.2f}", end="")
        print(f"  (worst {max(runs):.2f} s)  valid {valid.mean():.3f}")
    return times


def accuracy(
    max_gaps_px: tuple[float, ...] = (3.0, 12.0), seeds: tuple[int, ...] = (0, 1, 2)
) -> dict[float, dict[str, float]]:
    """Mean RMSE (nm) per method on sparse noisy tracks, over pixels valid for every method.

    One scene per seed: :func:`bump_surface` with 12 bumps on 128 x 128 px of 1 nm, sampled
    every 0.25 nm along :func:`track_positions`, noise sd 0.05 nm.  ``kriging`` fits its
    covariance family (it picks the Gaussian kernel here, the shape of the bumps);
    ``kriging/m52`` is forced to Matern 5/2, a prior that does not match the surface.
    """
    size = 128.0
    grid = GridSpec(x0_nm=0.0, y0_nm=0.0, pixel_size_nm=1.0, nx=128, ny=128)
    gx, gy = grid.centres()
    names = (*METHODS, "kriging/m52", "baseline")
    table = {g: dict.fromkeys((*names, "coverage", "samples"), 0.0) for g in max_gaps_px}
    for seed in seeds:
        height = bump_surface(size, 12, 10 + seed)
        x, y = track_positions(size, 0.25, 20 + seed)
        z = height(x, y) + np.random.default_rng(30 + seed).normal(0.0, 0.05, x.size)
        truth = height(gx, gy)
        for gap in max_gaps_px:
            images = {m: reconstruct(x, y, z, grid, m, max_gap_nm=gap) for m in METHODS}
            images["kriging/m52"] = reconstruct(
                x, y, z, grid, "kriging", max_gap_nm=gap, kernel="matern52"
            )
            common = np.logical_and.reduce([v for _, v in images.values()])
            row = {m: rmse(img, truth, common) for m, (img, _) in images.items()}
            row["baseline"] = rmse(np.full(grid.shape, z.mean()), truth, common)
            row["coverage"] = float(common.mean())
            row["samples"] = float(x.size)
            print(f"seed {seed}, max_gap {gap:g} px, {x.size} samples, {common.mean():.1%} valid:")
            print("   " + "  ".join(f"{m} {row[m]:.4f}" for m in names))
            for key, value in row.items():
                table[gap][key] += value / len(seeds)
    print(f"mean over {len(seeds)} scenes (RMSE nm on the pixels valid for every method):")
    for gap, row in table.items():
        print(f"  max_gap {gap:g} px ({row['coverage']:.1%} valid, {row['samples']:.0f} samples):")
        for m in names:
            print(f"    {m:>12s}: {row[m]:.4f}")
    return table


def test_benchmark_timing() -> None:
    """Timing run under ``pytest -m benchmark`` (prints; no timed assert)."""
    times = timing()
    assert all(math.isfinite(t) for t in times.values())


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--accuracy", action="store_true", help="print the sparse-track RMSE table")
    parser.add_argument("--samples", type=int, default=100_000)
    parser.add_argument("--pixels", type=int, default=512)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    if args.accuracy:
        accuracy()
    else:
        timing(args.samples, args.pixels, args.repeat)
