"""Comparison reports: ``report.h5`` (NeXus), PNG figures and the printed table.

What ``report.h5`` holds is decided here; how it lies in HDF5 (its stable paths) is
:mod:`spm_scan.records.report`'s.  The file is written to a temporary name and renamed, so a
report is either whole or absent.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from spm_scan.base.rows import COL_X_NM, COL_Y_NM
from spm_scan.jobs.compare import Comparison, FeatureResult, config_dict
from spm_scan.records.maps import _extent
from spm_scan.records.report import RunEntry, write_comparison_report
from spm_scan.reports import style

__all__ = [
    "FIGURE_NAMES",
    "feature_table",
    "format_table",
    "write_figures",
    "write_report",
]


FIGURE_NAMES = ("trajectories.png", "reconstructions.png", "error_vs_path.png")
"""The files :func:`write_figures` writes into its folder."""


def feature_table(cmp: Comparison) -> dict[str, np.ndarray]:
    """The per-feature table as columns."""
    px = cmp.pixel_size_nm
    rows: dict[str, list[float]] = {}

    def put(k: str, v: float) -> None:
        rows.setdefault(k, []).append(float(v))

    for f in cmp.features:
        put("truth_x_nm", f.truth.x_nm)
        put("truth_y_nm", f.truth.y_nm)
        put("prominence_nm", f.truth.prominence_nm)
        put("seed_x_nm", f.seed_nm[0])
        put("seed_y_nm", f.seed_nm[1])
        for name, r in (("nonraster", f.nonraster), ("raster", f.raster), ("atom", f.atom)):
            put(f"{name}_x_nm", r.x_nm)
            put(f"{name}_y_nm", r.y_nm)
            put(f"{name}_error_nm", r.error_nm)
            put(f"{name}_error_px", r.error_nm / px)
            put(f"{name}_path_nm", r.path_nm)
            put(f"{name}_samples", r.samples)
            put(f"{name}_time_s", r.time_s)
            put(f"{name}_crb_translation_nm", r.crb_translation_nm)
            put(f"{name}_crb_quadratic_nm", r.crb_quadratic_nm)
            put(f"{name}_error_over_bound", r.error_over_bound)
            if name == "atom":
                continue
            for m in ("rmse", "mae", "psnr", "ssim", "coverage"):
                put(
                    f"{name}_{m}" + ("_nm" if m in ("rmse", "mae") else ""),
                    r.reconstruction.get(m, math.nan),
                )
        put("nonraster_locked", f.nonraster.ok)
        put("atom_locked", f.atom.ok)
        put("nonraster_uncertainty_nm", f.nonraster.uncertainty_nm)
        put("raster_lines", f.raster.lines)
        put("raster_path_for_equal_error_nm", f.raster_path_for_equal_error_nm)
        put("raster_path_for_equal_error_censored", f.censored)
        put("path_ratio_at_equal_error", f.path_ratio)
    return {k: np.asarray(v) for k, v in rows.items()}


def _run_entry(feat: FeatureResult, which: str) -> RunEntry:
    """A method's run on a feature, as ``report.h5`` holds it (``/feature_NN_<which>``)."""
    run = {"nonraster": feat.nonraster, "raster": feat.raster, "atom": feat.atom}[which]
    keys = ("x_nm", "y_nm", "error_nm", "path_nm", "uncertainty_nm")
    attrs: dict[str, Any] = {k: float(getattr(run, k)) for k in keys}
    attrs.update(
        crb_translation_nm=run.crb_translation_nm,
        crb_quadratic_nm=run.crb_quadratic_nm,
        locked=bool(run.ok),
        samples=run.samples,
        lines=run.lines,
        method=run.method,
        truth_x_nm=feat.truth.x_nm,
        truth_y_nm=feat.truth.y_nm,
    )
    return RunEntry(
        name=f"feature_{feat.index + 1:02d}_{which}",
        attrs=attrs,
        rows=feat.rows[which],
        image=feat.maps.get(which) or None,
        metrics=run.reconstruction,
    )


def write_report(cmp: Comparison, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write ``report.h5`` (layout: :mod:`spm_scan.records.report`); returns its path."""
    md = dict(cmp.topography.metadata)
    feats = [(fe.index + 1, r) for fe in cmp.features for r in fe.sweep]
    return write_comparison_report(
        path,
        config=config_dict(cmp.config),
        source=str(md.get("source", cmp.sample.path)),
        sha256=str(md.get("sha256", "")),
        pixel_size_nm=cmp.pixel_size_nm,
        processing=list(md.get("processing", [])),
        features=feature_table(cmp),
        feature_numbers=np.array([fe.index + 1 for fe in cmp.features], dtype=np.int64),
        aggregate=cmp.aggregate(),
        sweep={
            "feature": np.array([k for k, _ in feats], dtype=np.int64),
            "lines": np.array([r.lines for _, r in feats], dtype=np.int64),
            "path_nm": np.array([r.path_nm for _, r in feats]),
            "error_nm": np.array([r.error_nm for _, r in feats]),
        },
        runs=[_run_entry(fe, w) for fe in cmp.features for w in ("nonraster", "raster", "atom")],
        overwrite=overwrite,
    )


def format_table(cmp: Comparison) -> list[str]:
    """The printed table: per feature, then the aggregate."""
    px = cmp.pixel_size_nm
    lines = [
        f"{'#':>2} {'truth x,y (nm)':>19} | {'climb error':>16} {'path nm':>7} {'/CRB':>5} | "
        f"{'atom tracking':>16} {'path nm':>7} | {'raster err':>9} {'lines':>5} {'path':>7} | "
        f"{'raster path @ equal err':>23} {'ratio':>6}",
    ]
    for f in cmp.features:
        eq = f"{'>' if f.censored else ''}{f.raster_path_for_equal_error_nm:,.0f} nm"
        a = f.atom
        lines.append(
            f"{f.index + 1:>2} {f.truth.x_nm:>9.1f},{f.truth.y_nm:<9.1f} | "
            f"{f.nonraster.error_nm:>6.2f} nm {f.nonraster.error_nm / px:>5.3f}px"
            f"{'' if f.nonraster.ok else '!'}{f.nonraster.path_nm:>7,.0f} "
            f"{f.nonraster.error_over_bound:>5.1f} | "
            f"{a.error_nm:>6.2f} nm {a.error_nm / px:>5.3f}px{'' if a.ok else '!'}{a.path_nm:>7,.0f} | "
            f"{f.raster.error_nm:>6.2f} nm {f.raster.lines:>5d} {f.raster.path_nm:>7,.0f} | {eq:>23} "
            f"{('>' if f.censored else '') + format(f.path_ratio, '.1f'):>6}"
        )
    ag = cmp.aggregate()
    lines.append("(! = did not lock; the error is then from where the tip ended)")
    lines.append(
        f"median: climb {ag['nonraster_error_nm_median']:.2f} nm = {ag['nonraster_error_px_median']:.3f} px "
        f"(p90 {ag['nonraster_error_nm_p90']:.2f} nm) over {ag['nonraster_path_nm_median']:,.0f} nm of path, "
        f"{int(ag['locked'])}/{int(ag['features'])} locked; "
        f"atom tracking {ag['atom_error_nm_median']:.2f} nm = {ag['atom_error_px_median']:.3f} px "
        f"(p90 {ag['atom_error_nm_p90']:.2f} nm) over {ag['atom_path_nm_median']:,.0f} nm, "
        f"{int(ag['atom_locked'])}/{int(ag['features'])} locked; "
        f"raster at the climb's path {ag['raster_error_nm_median']:.2f} nm = {ag['raster_error_px_median']:.3f} px "
        f"(p90 {ag['raster_error_nm_p90']:.2f} nm)"
    )
    if math.isfinite(ag["nonraster_error_over_bound_median"]):
        lines.append(
            f"error over the Cramer-Rao bound of each run's own samples (local quadratic top, "
            f"measured noise): climb {ag['nonraster_error_over_bound_median']:.1f}, atom tracking "
            f"{ag['atom_error_over_bound_median']:.1f}, raster "
            f"{ag['raster_error_over_bound_median']:.1f} (median; 1 = efficient)"
        )
    else:
        lines.append(
            "error over the Cramer-Rao bound: none (the probe measured no height noise: "
            "without noise the bound is 0 and every error is bias)"
        )
    lines.append(
        f"raster path for the climb's error: median {ag['path_ratio_at_equal_error_median']:.1f}x "
        f"(p90 {ag['path_ratio_at_equal_error_p90']:.1f}x) the climb's path; {int(ag['censored'])} of "
        f"{int(ag['features'])} features never reached it within the sweep (ratio is then a lower bound)"
    )
    return lines


def _map_panels(
    name: str, title: str, m: dict[str, Any], lim: tuple[float, float]
) -> list[tuple[str, np.ndarray, str, tuple[float, float] | None]]:
    """A method's reconstruction and its error inside the disc, NaN where the map has no
    valid pixel ("no data"), as (title, image, colour map, limits)."""
    inside = m["roi"] & m["valid"]
    return [
        (title, np.where(inside, m["image_nm"], np.nan), style.HEIGHT_CMAP, lim),
        (
            f"{name} error",
            np.where(inside, m["image_nm"] - m["truth_nm"], np.nan),
            style.SIGNED_CMAP,
            None,
        ),
    ]


def write_figures(cmp: Comparison, out_dir: str | Path) -> list[Path]:
    """Trajectories, reconstructions and error-versus-path figures; returns their paths."""
    from matplotlib import colormaps

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    topo = cmp.topography
    px = cmp.pixel_size_nm
    x0, x1, y0, y1 = topo.extent_nm
    paths = []

    # 1. trajectories over the map, one panel per feature
    n = len(cmp.features)
    cols = min(3, n)
    rows_ = math.ceil(n / cols)
    fig = style.new_figure(4.6 * cols, 4.2 * rows_ + 0.4)
    axes = fig.subplots(rows_, cols, squeeze=False)
    for ax in axes.flat[n:]:
        ax.axis("off")
    for ax, f in zip(axes.flat, cmp.features, strict=False):
        half = (cmp.config.seed_radius_px + 1.5) * px
        im = style.show_image(ax, topo.height_nm, (x0, x1, y0, y1))
        r = f.rows["raster"]
        ax.plot(
            r[:, COL_X_NM],
            r[:, COL_Y_NM],
            color="white",
            lw=0.4,
            alpha=0.7,
            label=f"raster, {f.raster.lines} lines",
        )
        at = f.rows["atom"]
        ax.plot(at[:, COL_X_NM], at[:, COL_Y_NM], color="orange", lw=0.7, label="atom tracking")
        nr = f.rows["nonraster"]
        ax.plot(nr[:, COL_X_NM], nr[:, COL_Y_NM], color="cyan", lw=0.7, label="climb")
        ax.plot(*f.seed_nm, "o", color=style.SEED, ms=5, label="seed")
        ax.plot(
            f.truth.x_nm, f.truth.y_nm, "+", color=style.TRUTH, ms=12, mew=2, label="true maximum"
        )
        ax.plot(
            f.nonraster.x_nm,
            f.nonraster.y_nm,
            "x",
            color=style.LOCK,
            ms=9,
            mew=2,
            label="climb estimate",
        )
        ax.plot(f.atom.x_nm, f.atom.y_nm, "x", color="orange", ms=9, mew=2, label="atom estimate")
        ax.plot(
            f.raster.x_nm, f.raster.y_nm, "x", color="yellow", ms=9, mew=2, label="raster estimate"
        )
        style.view(
            ax, f.truth.x_nm - half, f.truth.x_nm + half, f.truth.y_nm - half, f.truth.y_nm + half
        )
        ax.set_title(
            f"feature {f.index + 1}: errors climb {f.nonraster.error_nm:.2g}, atom "
            f"{f.atom.error_nm:.2g}, raster {f.raster.error_nm:.2g} nm\n"
            f"at {f.nonraster.path_nm:,.0f} / {f.atom.path_nm:,.0f} / {f.raster.path_nm:,.0f} nm "
            "of path",
            fontsize=style.FONT_TITLE,
        )
        fig.colorbar(im, ax=ax, label=style.height_label(), shrink=0.8)
    axes.flat[0].legend(loc="lower left", fontsize=6)
    fig.suptitle(
        "climbs (cyan), atom tracking (orange) and raster scans of the climb's path length (white)"
    )
    p = out / FIGURE_NAMES[0]
    fig.savefig(p)
    paths.append(p)

    # 2. reconstructions of the neighbourhood: truth, non-raster, raster and their errors
    shown = [f for f in cmp.features if f.maps.get("nonraster") and f.maps.get("raster")][:3]
    if shown:
        fig = style.new_figure(19, 3.6 * len(shown) + 0.5, dpi=100)
        axes = fig.subplots(len(shown), 5, squeeze=False)
        for row, f in zip(axes, shown, strict=True):
            m_nr, m_r = f.maps["nonraster"], f.maps["raster"]
            truth = np.where(m_nr["roi"], m_nr["truth_nm"], np.nan)
            ext = _extent(m_nr)
            lo, hi = np.nanmin(truth), np.nanmax(truth)
            nr_rmse = f.nonraster.reconstruction.get("rmse", math.nan)
            r_rmse = f.raster.reconstruction.get("rmse", math.nan)
            panels = [
                ("truth (continuous surface)", truth, "afmhot", (lo, hi)),
                *_map_panels("non-raster", f"non-raster, RMSE {nr_rmse:.2f} nm", m_nr, (lo, hi)),
                *_map_panels(
                    "raster",
                    f"raster ({f.raster.lines} lines), RMSE {r_rmse:.2f} nm",
                    m_r,
                    (lo, hi),
                ),
            ]
            err_lim = max(
                np.nanmax(np.abs(panels[2][1])) if np.isfinite(panels[2][1]).any() else 1.0,
                np.nanmax(np.abs(panels[4][1])) if np.isfinite(panels[4][1]).any() else 1.0,
            )
            for ax, (title, img, cmap, lim) in zip(row, panels, strict=True):
                vmin, vmax = lim if lim is not None else (-err_lim, err_lim)
                im = style.show_image(ax, img, ext, cmap=cmap, vmin=vmin, vmax=vmax)
                ax.set_title(f"#{f.index + 1} {title}", fontsize=style.FONT_TITLE)
                fig.colorbar(
                    im,
                    ax=ax,
                    label=style.height_label() if lim is not None else "error (nm)",
                    shrink=0.85,
                )
            style.no_data_legend(row[0], loc="lower left")
        fig.suptitle(
            f"neighbourhood reconstructions ({cmp.config.reconstruction_method}), disc of "
            f"{cmp.config.roi_radius_px:g} px around each maximum; grey, hatched: no data "
            "(outside the disc, or no sample within reach)"
        )
        p = out / FIGURE_NAMES[1]
        fig.savefig(p)
        paths.append(p)

    # 3. error versus path length (the legend beside the axes: one entry per feature and method)
    legend_cols = 1 + n // 12
    fig = style.new_figure(7.5 + 2.2 * legend_cols, 5.5)
    ax = fig.subplots()
    colours = colormaps["tab10"](np.arange(max(n, 1)) % 10)
    for c, f in zip(colours, cmp.features, strict=False):
        sw = sorted(f.sweep, key=lambda r: r.path_nm)
        ax.plot(
            [r.path_nm for r in sw],
            [max(r.error_nm, 1e-3) for r in sw],
            "-o",
            color=c,
            ms=3,
            lw=1,
            alpha=0.8,
            label=f"#{f.index + 1} raster sweep",
        )
        ax.plot(
            f.nonraster.path_nm,
            max(f.nonraster.error_nm, 1e-3),
            "*",
            color=c,
            ms=14,
            mec="k",
            label=f"#{f.index + 1} climb",
        )
        ax.plot(
            f.atom.path_nm,
            max(f.atom.error_nm, 1e-3),
            "^",
            color=c,
            ms=8,
            mec="k",
            mfc="none" if not f.atom.ok else c,
            label=f"#{f.index + 1} atom tracking",
        )
    ax.axhline(0.1 * px, color="grey", ls=":", lw=1)
    ax.text(
        min(f.nonraster.path_nm for f in cmp.features) * 0.6,
        0.1 * px * 1.1,
        "0.1 px",
        color="grey",
        fontsize=8,
    )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("path length (nm) = time x tip speed")
    ax.set_ylabel("localisation error (nm)")
    ax.set_title(
        "localisation error versus path: raster sweeps (lines), climbs (stars),\n"
        "atom tracking (triangles; hollow = no lock)"
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6, ncol=legend_cols, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    p = out / FIGURE_NAMES[2]
    fig.savefig(p)
    paths.append(p)
    return paths
