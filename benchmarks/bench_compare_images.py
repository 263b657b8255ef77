"""``spm-scan compare`` on every bundled image with maxima, at height noise given as a fraction
of each image's height range: the climb against atom tracking and the raster at equal path,
and each against the Cramer-Rao bound at its own samples.

Usage::

    python benchmarks/bench_compare_images.py                       # 0.2 % and 1 %, 4 features
    python benchmarks/bench_compare_images.py --noise-pct 0.2 --features 8 --jobs 2

Runs the real CLI (one process per image and noise level, ``--json``) with the defaults a user
gets (``--plant auto``, no preparation, designed gains); prints one row per run, measured.
The noise is the probe's RMS height noise, ``--noise-nm`` = fraction x (max - min) of the
file's heights.  ``ncafm-lattice`` (a frequency-shift image with no isolated maximum) is left
out: compare reports it as having no target.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from spm_scan.sample.spec import SampleSpec, read_sample

IMAGES = (
    "pto-particles",
    "chip",
    "bipm-grating",
    "ibw-grains",
    "sxm-grains",
    "stm-lattice",
    "spiepy-vacancies",
)


def z_range_nm(name: str) -> float:
    h = np.asarray(read_sample(SampleSpec(path=name)).height_nm, float)
    return float(np.nanmax(h) - np.nanmin(h))


def run(name: str, noise_nm: float, features: int, folder: Path) -> tuple[dict, float]:
    out = folder / f"{name}-{noise_nm:.6g}.h5"
    cmd = [
        sys.executable,
        "-m",
        "spm_scan.cli",
        "compare",
        name,
        "--features",
        str(features),
        "--noise-nm",
        f"{noise_nm:.6g}",
        "--out",
        str(out),
        "--json",
    ]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr else "?"}, wall
    # --json prints NaN (a median over no locked feature) as null: NaN again here
    nan = {k: math.nan if v is None else v for k, v in json.loads(proc.stdout)["aggregate"].items()}
    return nan, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--noise-pct", type=float, nargs="+", default=[0.2, 1.0])
    ap.add_argument("--features", type=int, default=4)
    ap.add_argument("--images", nargs="+", default=list(IMAGES))
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    ranges = {n: z_range_nm(n) for n in a.images}
    print(
        "image              noise  locked  climb px (err/CRB)  atom px (err/CRB)  "
        "raster px (err/CRB)  raster path for climb error  climb path px"
    )
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(a.jobs) as pool:
        jobs = [
            (n, pct, pool.submit(run, n, pct / 100 * ranges[n], a.features, Path(tmp)))
            for pct in a.noise_pct
            for n in a.images
        ]
        for name, pct, fut in jobs:
            agg, wall = fut.result()
            if "error" in agg:
                print(f"{name:<18} {pct:4.1f} %  failed: {agg['error']}  ({wall:.0f} s)")
                continue
            px = agg["nonraster_error_nm_median"] / agg["nonraster_error_px_median"]
            ratio = agg["path_ratio_at_equal_error_median"]
            print(
                f"{name:<18} {pct:4.1f} %  {agg['locked']}/{agg['features']} "
                f"(atom {agg['atom_locked']})  "
                f"{agg['nonraster_error_px_median']:.4f} ({agg['nonraster_error_over_bound_median']:.1f})  "
                f"{agg['atom_error_px_median']:.4f} ({agg['atom_error_over_bound_median']:.1f})  "
                f"{agg['raster_error_px_median']:.4f} ({agg['raster_error_over_bound_median']:.1f})  "
                f"{ratio:.2f}x ({agg['censored']} censored)  "
                f"{agg['nonraster_path_nm_median'] / px:.0f}   ({wall:.0f} s)",
                flush=True,
            )


if __name__ == "__main__":
    main()
