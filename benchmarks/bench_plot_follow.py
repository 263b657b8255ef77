"""The cost of one ``spm-scan plot --follow`` frame against the length of the record.

A record grows to N rows (a synthetic spiral written by the real ``ScanWriter``); at each N a
follow frame reads the 1,000 rows just added (``RecordTail``), adds them to the bounded
summaries (``RecordView``), draws the live figure and replaces the PNG.  Beside it, the frame
a naive follower would make: read the whole record (``read_scan``) and draw every sample.
Prints the best of ``--repeat`` frames at each N and the ratio to the smallest N (1.0 = the
cost does not grow with the record).

    python benchmarks/bench_plot_follow.py [--rows 1000 10000 100000 1000000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from spm_scan.base.files import atomic_path
from spm_scan.base.rows import ROW
from spm_scan.records.scan import ScanWriter, read_scan
from spm_scan.records.tail import RecordTail
from spm_scan.reports.plots import RecordView
from spm_scan.reports.style import new_figure


def _rows(a: int, b: int) -> np.ndarray:
    k = np.arange(a, b, dtype=float)
    rows = np.zeros((k.size, len(ROW)))
    r = 50.0 + 2e-4 * k
    rows[:, 0] = 1e-3 * k
    rows[:, 1] = rows[:, 3] = r * np.cos(1e-2 * k)
    rows[:, 2] = rows[:, 4] = r * np.sin(1e-2 * k)
    rows[:, 5] = 10.0 * np.exp(-((r - 60.0) ** 2) / 200.0) + np.sin(1e-3 * k)
    return rows


def _save(fig: object, out: Path) -> None:
    with atomic_path(out, overwrite=True, what="the figure") as tmp:
        fig.savefig(tmp, format="png")  # type: ignore[attr-defined]


def _naive_frame(path: Path, out: Path) -> None:
    rec = read_scan(path)
    c = rec.columns
    fig = new_figure(11.5, 5.0)
    left, right = fig.subplots(1, 2)
    left.plot(c["x_nm"], c["y_nm"], lw=0.5)
    right.plot(c["t_s"], c["z_nm"], lw=0.5)
    _save(fig, out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, nargs="+", default=[1_000, 10_000, 100_000, 1_000_000])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--naive-up-to", type=int, default=1_000_000)
    a = ap.parse_args()
    step = 1_000
    with tempfile.TemporaryDirectory() as d:
        path, png = Path(d) / "r.h5", Path(d) / "r.png"
        w = ScanWriter(path, config={}, instrument={}, sample={}, controller={})
        w.append(_rows(0, step))
        w.flush()
        tail = RecordTail(path)
        view = RecordView("scan", title="synthetic", pixel_size_nm=10.0)
        fig = new_figure(11.5, 5.0)
        written = step
        first: tuple[float, float] | None = None
        print(f"{'rows':>10} {'follow frame ms':>16} {'x':>6} {'naive frame ms':>15} {'x':>6}")
        for n in sorted(a.rows):
            if n > written:
                for s in range(written, n - step, 100_000):
                    w.append(_rows(s, min(s + 100_000, n - step)))
                w.flush()
                blocks, _ = tail.poll()  # catch up (not timed: a follower was there all along)
                for b in blocks:
                    view.add(b)
                written = n - step
            best = best_naive = np.inf
            for _ in range(a.repeat):
                w.append(_rows(written, written + step))
                w.flush()
                written += step
                t0 = time.perf_counter()
                blocks, state = tail.poll()
                for b in blocks:
                    view.add(b)
                view.draw(fig, state, live=True)
                _save(fig, png)
                best = min(best, time.perf_counter() - t0)
                if n <= a.naive_up_to:
                    t0 = time.perf_counter()
                    _naive_frame(path, png)
                    best_naive = min(best_naive, time.perf_counter() - t0)
            if first is None:
                first = (best, best_naive)
            naive = (
                f"{1e3 * best_naive:>15.0f} {best_naive / first[1]:>6.2f}"
                if np.isfinite(best_naive)
                else f"{'-':>15} {'-':>6}"
            )
            print(f"{view.rows:>10,} {1e3 * best:>16.0f} {best / first[0]:>6.2f} {naive}")
        tail.close()
        w.close("success")


if __name__ == "__main__":
    main()
