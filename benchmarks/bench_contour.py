"""Isoline following (our law) on the bundled images: measured level error and contour errors.

Run: ``python benchmarks/bench_contour.py [--plant realistic|ideal] [--noise-nm S] [--tau-s T]
[--figures DIR]``

For each case it runs ``spm-scan contour ... --json`` (the command line itself) and
prints: closed or open, level error of the measured heights over the loop (rms, max), the
traced contour against ``skimage.measure.find_contours`` of the continuous surface (mean
distance, Hausdorff, length and area errors), the path and the simulated time, and the wall
time.  Particles of ``pto-particles`` at least 50 nm high are traced at 50 % of their height by climbing first
(``--fraction 0.5``, base and peak from the heights measured on the climb); one line edge of
``bipm-grating`` (``--level plane`` asked for) is traced at its mid height 0 nm (an open contour: it
leaves the image).  Nothing here is asserted; the numbers are what was measured.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from spm_scan.base.units import pixel_to_xy
from spm_scan.cli import main as cli
from spm_scan.sample.spec import SampleSpec, load_sample


def particle_seeds(min_peak_nm: float = 50.0) -> list[tuple[str, float, float]]:
    """Seeds at the foot of each ``pto-particles`` particle at least ``min_peak_nm`` high.

    From the image, as a user picks seeds on a preview: below each particle's top pixel
    (-y), the first pixel lower than 10 % of its height.  The climb then starts on the
    substrate's edge of the particle, so the measured base is near the substrate.
    """
    topo, _ = load_sample(SampleSpec(path="pto-particles"))
    h = topo.height_nm
    lab, n = ndimage.label(h > 20.0)
    out = []
    for k in range(1, n + 1):
        i, j = np.unravel_index(np.argmax(np.where(lab == k, h, -np.inf)), h.shape)
        if h[i, j] < min_peak_nm:
            continue
        ii = i
        while ii > 0 and h[ii, j] > 0.1 * h[i, j]:
            ii -= 1
        if ii <= 1:
            continue
        x, y = pixel_to_xy(ii, j, topo.pixel_size_nm, topo.origin_nm)
        px, py = pixel_to_xy(i, j, topo.pixel_size_nm, topo.origin_nm)
        out.append((f"pto particle ({px:.0f}, {py:.0f})", float(x), float(y)))
    return out


def synthetic(plant_name: str, tau_s: float) -> None:
    """Exact circles: contours of a Gaussian bump (a = 50 nm, w = 30 nm) at three levels."""
    from instruments.direct import DirectStage
    from instruments.sim import PlantConfig
    from spm_scan.control.isoline import ContourConfig, isoline_bandwidth_rad_s
    from spm_scan.engine.contour import ContourPlanner
    from spm_scan.engine.runner import MemorySink, StopRules, run_scan
    from spm_scan.sample.surface import RadialSurface

    a_nm, w_nm, v, dt = 50.0, 30.0, 200.0, 1e-3
    surf = RadialSurface("gaussian", amplitude_nm=a_nm, width_nm=w_nm, half_width_nm=200.0)
    from instruments.factory import fit_travel

    plant = PlantConfig.realistic() if plant_name == "realistic" else PlantConfig()
    plant = fit_travel(plant, surf.bounds_nm)  # the realistic stage travels 0..100 um
    print(f"Gaussian bump a = {a_nm:g} nm, w = {w_nm:g} nm, V = {v:g} nm/s, plant {plant_name}")
    print(
        f"{'level':>6s} {'r_true':>7s} {'rms':>6s} {'max':>6s} {'dr max':>7s} {'dL %':>6s} {'dA %':>6s} {'gap':>5s}"
    )
    for level in (10.0, 25.0, 40.0):
        r = w_nm * math.sqrt(2 * math.log(a_nm / level))
        cfg = ContourConfig(
            level_nm=level,
            bandwidth_rad_s=isoline_bandwidth_rad_s(v, 1.0 / r, dt, tau_s),
            approach_k1_rad_s=20.0,
            approach_k2_s_nm=0.05,
            speed_nm_s=v,
            dt_s=dt,
            estimator_tau_s=tau_s,
        )
        start = (r + 25.0, 0.0)
        planner = ContourPlanner(
            cfg, start_nm=start, heading_rad=2.0, close_radius_nm=2.0, polyline_step_nm=2.0,
            dac_lsb_nm=plant.dac_lsb_nm, dac_zero_nm=plant.travel_min_nm,
        )  # fmt: skip
        mem = MemorySink()
        stage = DirectStage(surf, dt_s=dt, config=plant, seed=3, start_nm=start)
        run_scan(
            planner,
            stage,
            StopRules(max_path_nm=5e4, stop_on_lock=False),
            step_nm=v * dt,
            sinks=(mem,),
        )
        c = planner.result()
        loop = mem.rows[c.loop_rows[0] : c.loop_rows[1]]
        dr = np.abs(np.hypot(loop[:, 3], loop[:, 4]) - r).max()
        print(
            f"{level:6.1f} {r:7.3f} {c.level_error_rms_nm:6.3f} {c.level_error_max_nm:6.3f} {dr:7.3f} "
            f"{100 * (c.length_nm / (2 * math.pi * r) - 1):6.3f} {100 * (c.area_nm2 / (math.pi * r * r) - 1):6.3f} "
            f"{c.closure_gap_nm:5.2f}"
        )
    print()


def run(argv: list[str]) -> dict:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli([*argv, "--json"])
    if rc != 0:
        raise RuntimeError(f"exit {rc}")
    # --json prints NaN (an open contour's area, a missing error) as null: NaN again here
    return json.loads(buf.getvalue(), object_hook=_null_as_nan)


def _null_as_nan(d: dict) -> dict:
    return {k: math.nan if v is None else v for k, v in d.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", choices=["realistic", "ideal"], default="realistic")
    ap.add_argument("--noise-nm", type=float, help="height noise, nm (default: the plant's)")
    ap.add_argument("--tau-s", type=float, default=0.0, help="dS/dt low-pass, s")
    ap.add_argument("--figures", help="folder for each case's figures")
    a = ap.parse_args()
    synthetic(a.plant, a.tau_s)
    cases = [
        (name, ["pto-particles", "--start", f"{x:.1f}", f"{y:.1f}", "--fraction", "0.5"])
        for name, x, y in particle_seeds()
    ]
    cases += [
        ("pto rim at 50 nm", ["pto-particles", "--start", "9549", "3900", "--level-nm", "50"]),
        # levelled on request (the file is the sample otherwise: its heights sit at ~17 um)
        (
            "bipm-grating line edge",
            ["bipm-grating", "--level", "plane", "--start", "1000", "2500", "--level-nm", "0"],
        ),
    ]
    extra = ["--plant", a.plant, "--tau-s", str(a.tau_s)]
    if a.noise_nm is not None:
        extra += ["--noise-nm", str(a.noise_nm)]
    print(f"plant: {a.plant}, noise: {a.noise_nm or 'the plant default'}, tau_s: {a.tau_s}")
    print(
        f"{'case':28s} {'state':6s} {'level':>7s} {'rms':>6s} {'max':>6s} {'dmean':>6s} "
        f"{'haus':>6s} {'dL %':>6s} {'dA %':>6s} {'d_eq':>7s} {'path':>8s} {'t_sim':>6s} {'wall':>5s}"
    )
    print(" " * 36 + "(nm)   (nm)   (nm)   (nm)   (nm)                  (nm)     (nm)    (s)   (s)")
    rms, dA, dL = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, args) in enumerate(cases):
            argv = ["contour", *args, *extra, "--out", str(Path(tmp) / f"c{k}.h5")]
            if a.figures:
                argv += ["--figures", str(Path(a.figures) / f"case{k}")]
            t0 = time.perf_counter()
            try:
                d = run(argv)
            except Exception as exc:  # report and go on: a benchmark prints what happened
                print(f"{name:28s} failed: {exc}")
                continue
            wall = time.perf_counter() - t0
            c, e = d["contour"], d["errors_vs_surface"]
            pct = {
                key: 100 * e[key] if key in e else math.nan
                for key in ("length_error", "area_error")
            }
            print(
                f"{name:28s} {'closed' if c['closed'] else 'open':6s} {c['level_nm']:7.2f} "
                f"{c['level_error_rms_nm']:6.3f} {c['level_error_max_nm']:6.3f} "
                f"{e.get('mean_distance_nm', math.nan):6.3f} {e.get('hausdorff_nm', math.nan):6.2f} "
                f"{pct['length_error']:6.2f} {pct['area_error']:6.2f} "
                f"{c['equivalent_diameter_nm']:7.1f} {d['scan']['path_nm']:8.0f} "
                f"{d['scan']['time_s']:6.2f} {wall:5.1f}"
            )
            if c["closed"]:
                rms.append(c["level_error_rms_nm"])
                dA.append(abs(pct["area_error"]))
                dL.append(abs(pct["length_error"]))
    if rms:
        print(
            f"closed loops: {len(rms)}; median level rms {np.median(rms):.3f} nm; "
            f"median |area error| {np.median(dA):.2f} %, max {np.max(dA):.2f} %; "
            f"median |length error| {np.median(dL):.2f} %, max {np.max(dL):.2f} %"
        )


if __name__ == "__main__":
    main()
