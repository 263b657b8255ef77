"""``spm-scan demo``: the whole pipeline on the bundled real image.

The bundled image is an Asylum Cypher AFM map of a PbTiO3 film with isolated particles
(``datasets/pto_110_virgin.gsf``, MIT licence, see ``datasets/PROVENANCE.md``), scanned as
the file holds it (no preparation).  The demo

1. climbs to the most prominent particles from seeds three pixels away -- over the CAN
   driver and a simulated stage node with realistic piezo physics on a python-can
   ``virtual`` bus -- and records each climb to HDF5;
2. reconstructs the first climb's samples into a map (NeXus HDF5 and Gwyddion GSF);
3. compares the climb with atom tracking and rasters on every particle (``spm-scan
   compare``: matched-path rasters, a sweep of line counts, the Cramer-Rao bound of each run)
   and writes ``report.h5`` and the figures;
4. prints the comparison table.

The controller sees only what the instrument measures; the ground truth (the maxima of the
continuous surface) is used for the evaluation only.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from instruments.factory import StageConfig
from instruments.sim import PlantConfig
from spm_scan.base.rows import COL_X_NM, COL_Y_NM
from spm_scan.jobs.common import prepare_sample
from spm_scan.jobs.compare import CompareConfig, compare_sample
from spm_scan.jobs.reconstruct import ReconstructJob, run_reconstruct_job
from spm_scan.jobs.scan import ScanJob, run_scan_job
from spm_scan.reports.compare import format_table, write_figures, write_report
from spm_scan.sample.registry import dataset_path
from spm_scan.sample.spec import SampleSpec
from spm_scan.sample.truth import prominent_extrema

__all__ = [
    "DEMO_SAMPLE",
    "demo_sample",
    "run_demo",
]

DEMO_SAMPLE = "pto_110_virgin.gsf"
DEMO_FEATURES = 6
DEMO_PROMINENCE_NM = 20.0
SEED_OFFSET_PX = 3.0


def demo_sample() -> SampleSpec:
    """The bundled image as its file holds it (the file is the sample: no levelling, no
    smoothing; the image is already levelled)."""
    return SampleSpec(path=str(dataset_path(DEMO_SAMPLE)))


def run_demo(
    out_dir: str | Path,
    *,
    overwrite: bool = True,
    features: int = DEMO_FEATURES,
    compare: bool = True,
) -> list[str]:
    """Run the demo into ``out_dir``; return the lines of its printed report."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec = demo_sample()
    ps = prepare_sample(spec)  # read once: every climb and the comparison scan it
    topo, surface = ps.topography, ps.surface
    px = topo.pixel_size_nm
    truth = prominent_extrema(topo, surface, prominence_nm=DEMO_PROMINENCE_NM, border_px=8)[
        :features
    ]
    plant = PlantConfig.realistic()
    stage = StageConfig(kind="can", interface="virtual", plant=plant)
    lines = [
        f"sample  {DEMO_SAMPLE}: {topo.shape[0]}x{topo.shape[1]} px, {px:.4g} nm/px, "
        f"{len(truth)} most prominent maxima (dynamic >= {DEMO_PROMINENCE_NM:g} nm)",
        f"stage   CanStage over python-can 'virtual' <-> SimulatedStageNode (lock-step); plant: "
        f"f0 {plant.f0_hz:g} Hz, zeta {plant.damping_ratio:g}, {plant.dac_bits}-bit DAC, "
        f"sensor noise {plant.sensor_noise_nm:g} nm, height noise {plant.height_noise_nm:g} nm, "
        f"z bandwidth {plant.z_bandwidth_hz:g} Hz",
        "",
        "1. climbs (HDF5 records)",
        f"{'#':>2} {'truth x,y (nm)':>20} {'lock x,y (nm)':>20} {'error nm':>9} {'error px':>9} "
        f"{'+- nm':>7} {'path nm':>9}  file",
    ]
    runs = []
    for k, t in enumerate(truth):
        ang = 2.399963 * k  # golden angle: seeds on all sides
        start = (
            t.x_nm + SEED_OFFSET_PX * px * math.cos(ang),
            t.y_nm + SEED_OFFSET_PX * px * math.sin(ang),
        )
        path = out / f"climb_{k + 1:02d}.h5"
        job = ScanJob(
            sample=spec,
            start_nm=start,
            heading_rad=ang + 2.0,
            seed=k,
            stage=stage,
            out=str(path),
            overwrite=overwrite,
        )
        result, mem = run_scan_job(job, keep_rows=True, prepared=ps)
        runs.append((t, start, result, mem.rows if mem is not None else np.empty((0, 8))))
        lk = result.lock
        if lk is None:
            lines.append(
                f"{k + 1:>2} {t.x_nm:>9.1f},{t.y_nm:<10.1f} {'no lock':>20} {'':>9} {'':>9} {'':>7} "
                f"{result.path_nm:>9.0f}  {path.name} ({result.reason})"
            )
            continue
        err = math.hypot(lk.x_nm - t.x_nm, lk.y_nm - t.y_nm)
        lines.append(
            f"{k + 1:>2} {t.x_nm:>9.1f},{t.y_nm:<10.1f} {lk.x_nm:>9.1f},{lk.y_nm:<10.1f} {err:>9.2f} "
            f"{err / px:>9.3f} {lk.uncertainty_nm:>7.2f} {lk.path_to_lock_nm:>9.0f}  {path.name}"
        )
    errs = [math.hypot(r.lock.x_nm - t.x_nm, r.lock.y_nm - t.y_nm) for t, _, r, _ in runs if r.lock]
    if errs:
        lines.append(
            f"locked {len(errs)}/{len(runs)}; median error {np.median(errs):.2f} nm = "
            f"{np.median(errs) / px:.3f} px"
        )
    fig = out / "climbs.png"
    _figure(topo, runs, fig)
    lines.append(f"figure  {fig}")
    d = run_reconstruct_job(
        ReconstructJob(
            scan=str(out / "climb_01.h5"),
            method="kriging",
            out=str(out / "climb_01_map.h5"),
            gsf=str(out / "climb_01_map.gsf"),
            overwrite=overwrite,
        )
    )
    lines += [
        "",
        f"2. reconstruction of climb 1 (kriging, pixel {d['pixel_size_nm']:.3g} nm = "
        f"{d['pixel_size_from']})",
        f"map     {d['shape'][0]}x{d['shape'][1]} px, {100 * d['coverage']:.0f}% valid -> {', '.join(d['files'])}",
    ]
    if compare:
        cmp = compare_sample(ps, CompareConfig(features=features, prominence_nm=DEMO_PROMINENCE_NM))
        report = write_report(cmp, out / "report.h5", overwrite=overwrite)
        figs = write_figures(cmp, out)
        lines += [
            "",
            "3. non-raster versus raster (same instrument, same prior: feature within 4 px of its seed)",
        ]
        lines += format_table(cmp)
        lines.append(f"report  {report}")
        lines += [f"figure  {p}" for p in figs]
    return lines


def _figure(topo: Any, runs: list[Any], path: Path) -> None:
    from spm_scan.reports import style

    x0, x1, y0, y1 = topo.extent_nm
    fig = style.new_figure(12, 5.6, dpi=120)
    axes = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.15, 1]})
    ax = axes[0]
    im = style.show_image(ax, topo.height_nm, (x0, x1, y0, y1))
    fig.colorbar(im, ax=ax, label=style.height_label(), shrink=0.85)
    for k, (t, _, _, rows) in enumerate(runs):
        ax.plot(rows[:, COL_X_NM], rows[:, COL_Y_NM], lw=0.6, color=style.TIP)
        ax.annotate(
            str(k + 1),
            (t.x_nm, t.y_nm),
            xytext=(6, 6),
            textcoords="offset points",
            color="white",
            fontsize=8,
        )
    ax.set_title("climbs over the image, as its file holds it", fontsize=style.FONT_TITLE)
    ax = axes[1]
    t, start, result, rows = runs[0]
    half = 6 * topo.pixel_size_nm
    im = style.show_image(ax, topo.height_nm, (x0, x1, y0, y1))
    ax.plot(rows[:, COL_X_NM], rows[:, COL_Y_NM], lw=0.7, color=style.TIP, label="tip (measured)")
    ax.plot(*start, "o", color=style.SEED, label="seed")
    ax.plot(t.x_nm, t.y_nm, "+", color=style.TRUTH, ms=12, mew=2, label="true maximum")
    if result.lock is not None:
        ax.plot(
            result.lock.x_nm,
            result.lock.y_nm,
            "x",
            color=style.LOCK,
            ms=10,
            mew=2,
            label="lock estimate",
        )
    style.view(ax, t.x_nm - half, t.x_nm + half, t.y_nm - half, t.y_nm + half)
    ax.set_title("feature 1: climb and orbit (12 px window)", fontsize=style.FONT_TITLE)
    ax.legend(loc="lower left", fontsize=8)
    fig.colorbar(im, ax=ax, label=style.height_label(), shrink=0.85)
    fig.savefig(path)
