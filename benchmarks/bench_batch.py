"""Wall time of ``spm-scan batch`` over the bundled real images with 1 and 2 worker processes.

    python benchmarks/bench_batch.py [--features 4]

Prints each run's seconds and the speed-up ratio (jobs 2 / jobs 1); the results of both runs
are compared for equality (they must be identical: every job is seeded by its configuration).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

from spm_scan.jobs.compare import CompareConfig
from spm_scan.sample.levelling import Preprocessing
from spm_scan.sample.registry import list_datasets
from spm_scan.studies.batch import BatchJob, expand_inputs, run_batch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--features", type=int, default=4)
    args = ap.parse_args()
    names = [e.name for e in list_datasets() if "maxima" in e.features]
    items = expand_inputs(names)
    cfg = CompareConfig(features=args.features)
    pre = Preprocessing()  # the CLI default: the file is the sample
    jobs = [
        BatchJob(
            name=n,
            path=p,
            channel=c,
            pixel_size_nm=px,
            preprocessing=pre,
            compare=cfg,
            figures=False,
        )
        for n, p, c, px in items
    ]
    print(
        f"{len(jobs)} images: {', '.join(names)}; {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}"
    )
    runs = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            res = run_batch(jobs, d, workers=workers)
            runs[workers] = (
                time.perf_counter() - t,
                [{k: v for k, v in r.items() if k != "seconds"} for r in res.results],
            )
        print(f"--jobs {workers}: {runs[workers][0]:7.1f} s ({len(res.failed)} failed)")
    same = json.dumps(runs[1][1], sort_keys=True) == json.dumps(runs[2][1], sort_keys=True)
    if not same:  # name what differs (the first few leaves)
        a, b = _leaves("", runs[1][1]), _leaves("", runs[2][1])
        for k in [k for k in a if a[k] != b.get(k)][:5]:
            print(f"  differs: {k}: {a[k]!r} vs {b.get(k)!r}")
    print(f"speed-up jobs 2 / jobs 1: {runs[1][0] / runs[2][0]:.2f}x; identical results: {same}")


def _leaves(path: str, value: object) -> dict[str, object]:
    """Every leaf of a JSON-like value by its path."""
    out: dict[str, object] = {}
    if isinstance(value, dict):
        for k, v in value.items():
            out.update(_leaves(f"{path}/{k}", v))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out.update(_leaves(f"{path}[{i}]", v))
    else:
        out[path] = value
    return out


if __name__ == "__main__":
    main()
