"""Probe-ticks per second of the batch engine against the single-climb loops, measured in one run.

    python benchmarks/bench_swarm.py [--probes 256] [--ticks 20000]

Every path runs the same kind of climb (bundled image, realistic plant, no stop on lock, so
every probe runs its whole budget, lock detection on throughout):

* the batch engine (:func:`spm_scan.engine.swarm.run_climbs`) on one core (numba threads = 1, the
  process pinned to one CPU) and on all the cores it may use (``threads=``, ``prange``);
* the single-climb whole runner, ``run_scan`` on a ``DirectStage`` (compiled), one climb
  after another, on one core;
* the naive per-tick Python loops of ``bench_climb.py`` (``map_coordinates`` and
  ``RectBivariateSpline.ev`` once per tick), on one core.

Targets (issue 7): >= 5,000,000 probe-ticks/s on one core and >= 20x the single-climb loop.
Rates are wall clock (what a user waits); the CPU-time rate of the one-core batch is printed
beside it, since on a shared machine the two differ.  BLAS is limited to one thread (the lock
fits are small; OpenBLAS threads fighting over one pinned core cost far more than they give).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np
from numba import config as numba_config
from numba import set_num_threads

from instruments.direct import DirectStage
from instruments.factory import fit_travel
from instruments.sim import PlantConfig
from spm_scan.control.laws import ControllerConfig, Gains
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import StopRules, run_scan
from spm_scan.engine.swarm import run_climbs
from spm_scan.sample.spec import load_sample
from spm_scan.studies.demo import demo_sample

TARGET = 5_000_000
CC = ControllerConfig(gains=Gains(k1_rad_s=25.5, k2_s_nm=0.06), speed_nm_s=1000.0, dt_s=1e-3)


def _bench_climb():  # the naive baselines live in bench_climb.py, beside this file
    spec = importlib.util.spec_from_file_location(
        "bench_climb", Path(__file__).with_name("bench_climb.py")
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--probes", type=int, default=256)
    ap.add_argument("--ticks", type=int, default=20_000)
    ap.add_argument("--single", type=int, default=8, help="climbs of the run_scan loop")
    a = ap.parse_args()
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]
    _, surf = load_sample(demo_sample())
    plant = fit_travel(PlantConfig.realistic(), surf.bounds_nm)
    rng = np.random.default_rng(0)
    starts = [
        (9555.8 + rng.uniform(-100, 100), 4131.8 + rng.uniform(-100, 100)) for _ in range(a.probes)
    ]
    rules = StopRules(max_path_nm=a.ticks * 1.0, stop_on_lock=False)

    def make(k: int) -> tuple[ReactivePlanner, DirectStage]:
        cfg = ClimbConfig(start_nm=starts[k], heading_rad=float(k), controller=CC)
        return ReactivePlanner(cfg), DirectStage(
            surf, dt_s=CC.dt_s, config=plant, seed=k, start_nm=starts[k]
        )

    def batch(threads: int | None) -> tuple[float, float]:
        pairs = [make(k) for k in range(a.probes)]
        t, c = time.perf_counter(), time.process_time()
        res = run_climbs([p for p, _ in pairs], [s for _, s in pairs], rules, threads=threads)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        n = sum(r.samples for r in res)
        assert n == a.probes * a.ticks, "every probe runs its whole budget"
        return n / wall, n / cpu

    # compile everything first (the engine's loops are compiled per surface kernel)
    warm = [make(k) for k in range(4)]
    run_climbs(
        [p for p, _ in warm],
        [s for _, s in warm],
        StopRules(max_path_nm=20_000.0, stop_on_lock=False),
    )
    warm = [make(k) for k in range(4)]
    run_climbs(
        [p for p, _ in warm],
        [s for _, s in warm],
        StopRules(max_path_nm=2_000.0),
        threads=len(cores),
    )
    run_scan(*make(0), StopRules(max_path_nm=2_000.0), step_nm=1.0)

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cores[0]})
    set_num_threads(1)
    one, one_cpu = batch(None)
    t = time.perf_counter()
    total = sum(run_scan(*make(k), rules, step_nm=1.0).samples for k in range(a.single))
    single = total / (time.perf_counter() - t)
    bc = _bench_climb()
    naive_mc = bc.naive(20_000, "map_coordinates")
    naive_ev = bc.naive(20_000, "ev")
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, set(cores))
    set_num_threads(min(len(cores), numba_config.NUMBA_NUM_THREADS))
    many, _ = batch(len(cores))
    # what the stages' own noise generators cost inside the batch figure (one core)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cores[0]})
    fresh = [make(k)[1] for k in range(a.probes)]
    c = time.process_time()
    for st in fresh:
        st.noise.take(a.ticks)
    noise_cpu = time.process_time() - c

    print(
        f"{a.probes} probes x {a.ticks:,} ticks, realistic plant, lock detection on, bundled image"
    )
    print(
        f"batch engine, 1 core:              {one:12,.0f} probe-ticks/s  ({one / TARGET:.2f}x the 5,000,000 target; "
        f"{one_cpu:,.0f} per CPU-second)"
    )
    print(
        f"  of which the stages' noise draws (DirectStage's NoiseStream, "
        f"{sum(st.noise.drawn for st in fresh) / (a.probes * a.ticks):.2f} rows drawn per tick): "
        f"{noise_cpu:.2f} CPU-s of {a.probes * a.ticks / one_cpu:.2f} CPU-s"
    )
    print(
        f"batch engine, {len(cores)} cores (prange):     {many:12,.0f} probe-ticks/s  ({many / one:.2f}x one core)"
    )
    print(
        f"single climbs, run_scan+DirectStage: {single:12,.0f} ticks/s  ({a.single} climbs one after another)"
    )
    print(f"naive per-tick loop, map_coordinates:{naive_mc:12,.0f} ticks/s")
    print(f"naive per-tick loop, RectBivariateSpline.ev:{naive_ev:8,.0f} ticks/s")
    print(f"batch (1 core) / single run_scan loop:   {one / single:8.2f}x  (target 20x)")
    print(f"batch (1 core) / naive map_coordinates:  {one / naive_mc:8.1f}x")
    print(f"batch (1 core) / naive RectBivariateSpline: {one / naive_ev:5.1f}x")


if __name__ == "__main__":
    main()
