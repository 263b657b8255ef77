"""Peak memory of long climbs written to HDF5: bounded by a page of samples, not by length.

Runs, each in a fresh process, a direct climb of N ticks (no stop on lock) on the bundled
image with the HDF5 writer, and prints the process's peak resident memory (ru_maxrss) for
two lengths, with their ratio (1.0 means independent of length).  Target: < 200 MB.

    python benchmarks/bench_memory.py [--ticks 1000000 10000000]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = """
import json, resource, sys, tempfile, time
from pathlib import Path
def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
# the scan path only (what ``spm-scan scan`` needs): no compare, report or figure code
from instruments.direct import DirectStage
from instruments.sim import PlantConfig
from spm_scan.control.laws import ControllerConfig, Gains
from spm_scan.jobs.scan import SampleSpec
from spm_scan.sample.spec import load_sample
from spm_scan.sample.levelling import Preprocessing
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.records.scan import ScanWriter
from spm_scan.sample.registry import dataset_path
from spm_scan.engine.runner import StopRules, run_scan
heavy = sorted({m.split(".")[0] for m in sys.modules} & {"matplotlib", "skimage", "dask", "sklearn", "pandas"})
n = int(sys.argv[1])
# the demo's sample and preprocessing (spm_scan.studies.demo.demo_sample, without importing the demo)
spec = SampleSpec(path=str(dataset_path("pto_110_virgin.gsf")),
                  preprocessing=Preprocessing(plane=True, align_rows="median", smooth_sigma_px=1.0))
_, surf = load_sample(spec)
imported = peak_mb()  # interpreter, numpy/scipy/numba/h5py, the image and its surface
cc = ControllerConfig(gains=Gains(k1_rad_s=25.5, k2_s_nm=0.06), speed_nm_s=1000.0, dt_s=1e-3)
def scan(ticks, out):
    w = ScanWriter(out, config={}, instrument={}, sample={}, controller={})
    return run_scan(ReactivePlanner(ClimbConfig(start_nm=(9655.8, 4131.8), controller=cc)),
                    DirectStage(surf, dt_s=cc.dt_s, config=PlantConfig.realistic(), seed=0),
                    StopRules(max_path_nm=ticks * 1.0, stop_on_lock=False), step_nm=1.0, sinks=(w,))
with tempfile.TemporaryDirectory() as d:
    scan(5000, Path(d) / "warm.h5")  # compiles the tick loop (LLVM's memory is not the scan's)
    base = peak_mb()
    out = Path(d) / "long.h5"
    t = time.perf_counter()
    res = scan(n, out)
    el = time.perf_counter() - t
    peak = peak_mb()
    size = out.stat().st_size
    import h5py
    with h5py.File(out, "r", swmr=True) as f:  # not read_scan: it loads every column
        rows = int(f["entry/samples/n_committed"][()])
print(json.dumps({"ticks": res.samples, "rows_on_disk": rows, "seconds": el, "file_mb": size / 2**20,
                  "peak_rss_mb": peak, "baseline_rss_mb": base, "imported_rss_mb": imported,
                  "heavy_imports": heavy}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, nargs="+", default=[1_000_000, 10_000_000])
    args = ap.parse_args()
    results = []
    for n in args.ticks:
        r = subprocess.run([sys.executable, "-c", CHILD, str(n)], capture_output=True, text=True)
        if r.returncode:
            sys.exit(f"the {n}-tick child failed:\n{r.stderr}")
        d = json.loads(r.stdout.strip().splitlines()[-1])
        results.append(d)
        print(
            f"{d['ticks']:>11,} ticks: peak RSS {d['peak_rss_mb']:7.1f} MB (target < 200), "
            f"{d['peak_rss_mb'] - d['baseline_rss_mb']:+.1f} MB over the "
            f"{d['baseline_rss_mb']:.1f} MB before the scan ({d['imported_rss_mb']:.1f} MB after the "
            f"imports and the image, the rest compiled code); file {d['file_mb']:7.1f} MB, "
            f"{d['rows_on_disk']:,} rows on disk, {d['seconds']:.1f} s"
        )
        if d["heavy_imports"]:
            print(
                f"    report-side libraries imported on the scan path: {', '.join(d['heavy_imports'])}"
            )
    if len(results) >= 2:
        a, b = results[0], results[-1]
        print(
            f"length x{b['ticks'] / a['ticks']:.0f} -> peak memory x{b['peak_rss_mb'] / a['peak_rss_mb']:.2f}"
        )


if __name__ == "__main__":
    main()
