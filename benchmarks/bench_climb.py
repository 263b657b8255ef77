"""Control ticks per second of one direct climb on an image surface, whole runner included.

Compares the compiled engine (run_scan + DirectStage, lock detection on, with and without the
HDF5 writer) against naive per-tick Python loops that evaluate the same bicubic surface with
``scipy.ndimage.map_coordinates`` or ``RectBivariateSpline.ev`` once per tick.  Prints the
ratios; target >= 200,000 ticks/s on one core.

    python benchmarks/bench_climb.py
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.interpolate import RectBivariateSpline

from instruments.direct import DirectStage
from instruments.sim import PlantConfig
from spm_scan.base.units import xy_to_pixel
from spm_scan.control.laws import ControllerConfig, Gains
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import StopRules, run_scan
from spm_scan.records.scan import ScanWriter
from spm_scan.sample.spec import load_sample
from spm_scan.studies.demo import demo_sample

TARGET = 200_000
START = (9555.8 + 100.0, 4131.8)
CC = ControllerConfig(gains=Gains(k1_rad_s=25.5, k2_s_nm=0.06), speed_nm_s=1000.0, dt_s=1e-3)


def engine(n: int, hdf5: bool) -> float:
    _, surf = load_sample(demo_sample())
    stage = DirectStage(surf, dt_s=CC.dt_s, config=PlantConfig(height_noise_nm=0.2), seed=0)
    planner = ReactivePlanner(ClimbConfig(start_nm=START, heading_rad=1.0, controller=CC))
    rules = StopRules(max_path_nm=n * CC.speed_nm_s * CC.dt_s, stop_on_lock=False)
    with tempfile.TemporaryDirectory() as d:
        sinks = ()
        if hdf5:
            sinks = (
                ScanWriter(Path(d) / "b.h5", config={}, instrument={}, sample={}, controller={}),
            )
        t = time.perf_counter()
        res = run_scan(planner, stage, rules, step_nm=CC.speed_nm_s * CC.dt_s, sinks=sinks)
        el = time.perf_counter() - t
    assert res.samples == n, res
    return n / el


def naive(n: int, method: str) -> float:
    topo, _ = load_sample(demo_sample())
    h = topo.height_nm
    px = topo.pixel_size_nm
    coeffs = ndimage.spline_filter(h, order=3, mode="mirror")
    spline = RectBivariateSpline(np.arange(h.shape[0]), np.arange(h.shape[1]), h, kx=3, ky=3)
    rng = np.random.default_rng(0)
    x, y = START
    heading, zp, d = 1.0, None, 0.0
    a, b = CC.gains.k1_rad_s, CC.gains.k2_s_nm
    step = CC.speed_nm_s * CC.dt_s
    t = time.perf_counter()
    for _ in range(n):
        r, c = xy_to_pixel(x, y, px)
        if method == "map_coordinates":
            z = float(
                ndimage.map_coordinates(
                    coeffs, [[r], [c]], order=3, mode="mirror", prefilter=False
                )[0]
            )
        else:
            z = float(spline.ev(r, c))
        z += 0.2 * rng.standard_normal()
        if zp is not None:
            d = (z - zp) / CC.dt_s
        zp = z
        heading += a * (1 - b * d) * CC.dt_s
        x += step * math.cos(heading)
        y += step * math.sin(heading)
    return n / (time.perf_counter() - t)


def main() -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    engine(10_000, False)  # compile
    rows = [
        ("engine: run_scan + DirectStage (lock detection on)", engine(2_000_000, False)),
        ("engine + HDF5 writer (SWMR, gzip)", engine(2_000_000, True)),
        ("naive per-tick loop, map_coordinates", naive(20_000, "map_coordinates")),
        ("naive per-tick loop, RectBivariateSpline.ev", naive(20_000, "ev")),
    ]
    base = rows[0][1]
    print(f"{'path':<52} {'ticks/s':>12} {'vs target':>10} {'engine is':>10}")
    for name, rate in rows:
        print(f"{name:<52} {rate:>12,.0f} {rate / TARGET:>9.2f}x {base / rate:>9.1f}x")


if __name__ == "__main__":
    main()
