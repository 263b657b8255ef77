"""Probe-ticks per second of the batch engine against the single-climb loop.

    python benchmarks/bench_swarm.py [--probes 256] [--ticks 20000]

Both run the same climbs (bundled image, realistic plant, no stop on lock, so every probe
runs the full budget): the batch engine (:func:`spm_scan.swarm.run_climbs`) in one pass,
and ``run_scan`` one climb after another.  Targets: >= 5,000,000 probe-ticks/s on one core
and >= 20x the single-climb loop.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from instruments.direct import DirectStage
from instruments.factory import fit_travel
from instruments.sim import PlantConfig
from spm_scan.control import ControllerConfig, Gains
from spm_scan.demo import demo_sample
from spm_scan.jobs import load_sample
from spm_scan.planners import ClimbConfig, ReactivePlanner
from spm_scan.runner import StopRules, run_scan
from spm_scan.swarm import run_climbs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--probes", type=int, default=256)
    ap.add_argument("--ticks", type=int, default=20_000)
    a = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    _, surf = load_sample(demo_sample())
    plant = fit_travel(PlantConfig.realistic(), surf.bounds_nm)
    rng = np.random.default_rng(0)
    cc = ControllerConfig(gains=Gains(k1_rad_s=25.5, k2_s_nm=0.06), speed_nm_s=1000.0, dt_s=1e-3)
    starts = [
        (9555.8 + rng.uniform(-100, 100), 4131.8 + rng.uniform(-100, 100)) for _ in range(a.probes)
    ]
    rules = StopRules(max_path_nm=a.ticks * 1.0, stop_on_lock=False)

    def make(k: int) -> tuple[ReactivePlanner, DirectStage]:
        cfg = ClimbConfig(start_nm=starts[k], heading_rad=float(k), controller=cc)
        return ReactivePlanner(cfg), DirectStage(
            surf, dt_s=cc.dt_s, config=plant, seed=k, start_nm=starts[k]
        )

    run_climbs(
        *map(list, zip(*[make(k) for k in range(2)], strict=True)), StopRules(max_path_nm=500.0)
    )  # compile
    pairs = [make(k) for k in range(a.probes)]
    t = time.perf_counter()
    res = run_climbs([p for p, _ in pairs], [s for _, s in pairs], rules)
    batch = sum(r.samples for r in res) / (time.perf_counter() - t)
    n_single = max(4, a.probes // 16)
    t = time.perf_counter()
    total = 0
    for k in range(n_single):
        p, s = make(k)
        total += run_scan(p, s, rules, step_nm=1.0).samples
    single = total / (time.perf_counter() - t)
    print(
        f"batch engine, {a.probes} probes x {a.ticks} ticks: {batch:12,.0f} probe-ticks/s "
        f"({batch / 5e6:.2f}x the 5,000,000 target)"
    )
    print(f"single-climb run_scan loop ({n_single} climbs):      {single:12,.0f} ticks/s")
    print(f"batch / single: {batch / single:.2f}x (target 20x)")


if __name__ == "__main__":
    main()
