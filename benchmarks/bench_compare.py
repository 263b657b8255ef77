"""``spm-scan compare``'s pipeline with its runs on the batch engine and one run_scan each.

    python benchmarks/bench_compare.py [--prominence-nm 20] [--repeat 3]

Builds the sample and configuration exactly as ``spm-scan compare pto-particles
--prominence-nm 20`` does, runs the comparison once to compile everything, then times
:func:`spm_scan.jobs.compare.compare_sample` with ``batch=True`` (the climbs and the atom
trackers of every feature, and each feature's rasters, through
:func:`spm_scan.engine.swarm.run_climbs` with row capture: the CLI's path) and ``batch=False``
(one ``run_scan`` per run), alternating, ``--repeat`` times each, and the climbs alone
(:func:`spm_scan.jobs.compare.run_feature_climbs`) both ways.  Prints the best and median wall
and CPU times (the machine may be shared: CPU time is what the run used) and checks that
both paths give the same per-feature errors.  First, in a fresh process per path, it times
the first call of the climbs (what a one-image ``spm-scan compare`` pays to compile them).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from dataclasses import replace

from instruments.sim import scanner_for
from spm_scan.cli import build_parser
from spm_scan.cli.options import sample_spec
from spm_scan.cli.studies import compare_config
from spm_scan.jobs.climb import resolved_climb
from spm_scan.jobs.compare import (
    climb_setup,
    compare_sample,
    run_feature_climbs,
    simulated_seeds,
    target_prominence_nm,
)
from spm_scan.sample.spec import load_sample
from spm_scan.sample.truth import prominent_extrema


def _timed(fn):  # type: ignore[no-untyped-def]
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


def _first_call(prominence_nm: float, batch: bool) -> str:
    """Time the first (compiling) call of the climbs in this process; the report line."""
    _, cfg, surface, setups = _setups(prominence_nm)
    _, wall, cpu = _timed(lambda: run_feature_climbs(setups, surface, cfg, batch=batch))
    name = "batch engine" if batch else "run_scan each"
    return f"  climbs, first call (compiles) {name:14s} {wall:6.2f} s wall, {cpu:6.2f} s CPU"


def _setups(prominence_nm: float):  # type: ignore[no-untyped-def]
    """The CLI's sample, configuration, surface and climb setups (as compare_sample)."""
    cli = build_parser().parse_args(
        ["compare", "pto-particles", "--prominence-nm", str(prominence_nm), "--out", "x.h5"]
    )
    spec, cfg = sample_spec(cli), compare_config(cli)
    topo, surface = load_sample(spec)
    if cfg.plant is None:  # --plant auto, resolved as compare_sample resolves it
        cfg = replace(cfg, plant=scanner_for(topo))
    cfg = replace(
        cfg, climb=resolved_climb(cfg.climb, float(topo.pixel_size_nm), cfg.effective_plant)
    )
    truths = prominent_extrema(
        topo, surface, prominence_nm=target_prominence_nm(topo, cfg), border_px=cfg.border_px
    )
    seeds = simulated_seeds(truths, cfg, topo.pixel_size_nm)
    setups = [
        climb_setup(k, t, s, topo, surface, cfg)
        for k, (t, s) in enumerate(zip(truths, seeds, strict=True))
    ]
    return spec, cfg, surface, setups


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prominence-nm", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--first-call", choices=("batch", "runscan"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.first_call:
        print(_first_call(a.prominence_nm, a.first_call == "batch"))
        return
    cold = [
        subprocess.run(
            [sys.executable, __file__, "--prominence-nm", str(a.prominence_nm), "--first-call", m],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.rstrip()
        for m in ("batch", "runscan")
    ]
    cli = build_parser().parse_args(
        ["compare", "pto-particles", "--prominence-nm", str(a.prominence_nm), "--out", "x.h5"]
    )
    spec, cfg = sample_spec(cli), compare_config(cli)
    compare_sample(spec, cfg)  # compile the batch path
    compare_sample(spec, cfg, batch=False)  # and the run_scan path
    times: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
    results = {}
    for _ in range(a.repeat):
        for batch in (True, False):
            cmp, wall, cpu = _timed(lambda b=batch: compare_sample(spec, cfg, batch=b))
            times[batch].append((wall, cpu))
            results[batch] = [(f.nonraster.error_nm, f.raster.error_nm) for f in cmp.features]
    assert results[True] == results[False], "both paths give the same per-feature errors"
    # the climbs alone, as compare_sample sets them up
    _, cfg, surface, setups = _setups(a.prominence_nm)
    climbs: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
    for _ in range(a.repeat):
        for batch in (True, False):
            runs, wall, cpu = _timed(
                lambda b=batch: run_feature_climbs(setups, surface, cfg, batch=b)
            )
            climbs[batch].append((wall, cpu))
    ticks = sum(r.samples for r in runs)
    print(
        f"compare pto-particles --prominence-nm {a.prominence_nm:g}: {len(results[True])} "
        f"features, {a.repeat} runs each way, compilation excluded"
    )
    for label, tab in (("whole compare", times), (f"climbs only ({ticks:,} ticks)", climbs)):
        for batch in (True, False):
            w = [x for x, _ in tab[batch]]
            c = [y for _, y in tab[batch]]
            name = "batch engine" if batch else "run_scan each"
            print(
                f"  {label:28s} {name:14s} wall best {min(w):6.2f} s median "
                f"{statistics.median(w):6.2f} s; CPU best {min(c):6.2f} s median "
                f"{statistics.median(c):6.2f} s"
            )
        ratio = min(y for _, y in tab[False]) / min(y for _, y in tab[True])
        print(f"  {label:28s} run_scan / batch (best CPU): {ratio:.2f}x")
    print("\n".join(cold))


if __name__ == "__main__":
    main()
