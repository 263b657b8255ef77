"""The batch's dataset summary: ``summary.csv``, ``summary.h5`` and ``summary.png``.

From the images' ``result.json`` dicts (:mod:`spm_scan.studies.batch`): one row per feature
(:data:`FEATURE_COLUMNS`), per-image aggregates, the overall aggregate, failures.  The HDF5
layout is written by :func:`spm_scan.records.report.write_batch_summary`; ``inspect`` and
``plot`` draw :func:`summary_plot` from it again.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from spm_scan.base.files import atomic_path
from spm_scan.records.report import write_batch_summary

__all__ = [
    "FEATURE_COLUMNS",
    "SUMMARY_NAMES",
    "feature_rows",
    "summary_names",
    "summary_plot",
    "write_summary",
]

SUMMARY_NAMES = ("summary.csv", "summary.h5", "summary.png")
"""The dataset summary's files in ``--out`` (``summary.png`` only with figures)."""


def summary_names(*, figures: bool = True) -> tuple[str, ...]:
    """The summary files a batch writes into its folder."""
    return SUMMARY_NAMES if figures else SUMMARY_NAMES[:2]


FEATURE_COLUMNS = (
    "image",
    "feature",
    "truth_x_nm",
    "truth_y_nm",
    "prominence_nm",
    "pixel_size_nm",
    "nonraster_error_nm",
    "nonraster_error_px",
    "nonraster_path_nm",
    "nonraster_locked",
    "raster_error_nm",
    "raster_error_px",
    "raster_path_nm",
    "raster_lines",
    "raster_path_for_equal_error_nm",
    "censored",
    "path_ratio",
    "nonraster_rmse_nm",
    "raster_rmse_nm",
    "atom_error_nm",
    "atom_error_px",
    "atom_path_nm",
    "atom_locked",
    "nonraster_error_over_bound",
    "atom_error_over_bound",
)


def feature_rows(results: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per feature over all finished images."""
    rows = []
    for r in results:
        if r.get("status") != "done":
            continue
        for k, f in enumerate(r.get("features", [])):
            atom = f.get("atom_tracking") or {}
            rows.append(
                {
                    "image": r["name"],
                    "feature": k + 1,
                    "truth_x_nm": f["truth_x_nm"],
                    "truth_y_nm": f["truth_y_nm"],
                    "prominence_nm": f["prominence_nm"],
                    "pixel_size_nm": r["pixel_size_nm"],
                    "nonraster_error_nm": f["nonraster"]["error_nm"],
                    "nonraster_error_px": f["nonraster"]["error_px"],
                    "nonraster_path_nm": f["nonraster"]["path_nm"],
                    "nonraster_locked": int(f["nonraster"]["locked"]),
                    "raster_error_nm": f["raster"]["error_nm"],
                    "raster_error_px": f["raster"]["error_px"],
                    "raster_path_nm": f["raster"]["path_nm"],
                    "raster_lines": f["raster"]["lines"],
                    "raster_path_for_equal_error_nm": f["raster_path_for_equal_error_nm"],
                    "censored": int(f["raster_path_for_equal_error_censored"]),
                    "path_ratio": f["path_ratio_at_equal_error"],
                    "nonraster_rmse_nm": f["reconstruction_nonraster"].get("rmse", math.nan),
                    "raster_rmse_nm": f["reconstruction_raster"].get("rmse", math.nan),
                    "atom_error_nm": atom.get("error_nm", math.nan),
                    "atom_error_px": atom.get("error_px", math.nan),
                    "atom_path_nm": atom.get("path_nm", math.nan),
                    "atom_locked": int(atom.get("locked", False)),
                    "nonraster_error_over_bound": f["nonraster"].get("error_over_bound", math.nan),
                    "atom_error_over_bound": atom.get("error_over_bound", math.nan),
                }
            )
    return rows


def _agg(rows: list[dict[str, Any]]) -> dict[str, float]:
    out: dict[str, float] = {"features": float(len(rows))}
    if not rows:
        return out
    for k in (
        "nonraster_error_px",
        "raster_error_px",
        "nonraster_error_nm",
        "raster_error_nm",
        "path_ratio",
        "nonraster_path_nm",
        "atom_error_px",
        "atom_path_nm",
        "nonraster_error_over_bound",
        "atom_error_over_bound",
    ):
        a = np.array([r[k] for r in rows], float)
        out[f"{k}_median"] = float(np.nanmedian(a))
        out[f"{k}_p90"] = float(np.nanpercentile(a, 90))
    out["locked"] = float(sum(r["nonraster_locked"] for r in rows))
    out["atom_locked"] = float(sum(r["atom_locked"] for r in rows))
    out["censored"] = float(sum(r["censored"] for r in rows))
    return out


def write_summary(
    results: tuple[dict[str, Any], ...], out: Path, *, figures: bool = True
) -> list[Path]:
    """``summary.csv``, ``summary.h5`` and (with ``figures``) ``summary.png`` (atomic writes)."""
    rows = feature_rows(results)
    csv_path = out / SUMMARY_NAMES[0]
    with atomic_path(csv_path, what="the batch summary") as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(FEATURE_COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow(r)

    h5_path = out / SUMMARY_NAMES[1]
    images = []
    for r in results:
        attrs: dict[str, Any] = {
            "status": r.get("status", ""),
            "path": r.get("path", ""),
            "seconds": float(r.get("seconds", math.nan)),
        }
        if r.get("error"):
            attrs["error"] = r["error"]
        attrs.update(_agg([x for x in rows if x["image"] == r["name"]]))
        images.append((r["name"], attrs))
    write_batch_summary(
        h5_path,
        columns={col: [r[col] for r in rows] for col in FEATURE_COLUMNS},
        images=images,
        aggregate={
            **_agg(rows),
            "images": len(results),
            "images_failed": sum(r.get("status") != "done" for r in results),
        },
        text_columns=("image",),
    )

    if not figures:
        return [csv_path, h5_path]
    png = out / SUMMARY_NAMES[2]
    _summary_figure(rows, results, png)
    return [csv_path, h5_path, png]


def _summary_figure(
    rows: list[dict[str, Any]], results: tuple[dict[str, Any], ...], path: Path
) -> None:
    fig = summary_plot(rows, results)
    with atomic_path(path, what="the summary figure") as tmp:
        fig.savefig(tmp, format="png")


def summary_plot(rows: list[dict[str, Any]], results: tuple[dict[str, Any], ...]) -> Any:
    """The summary figure (a matplotlib Figure): non-raster against raster error per feature,
    the path ratios' histogram.  ``rows``: :func:`feature_rows`; ``results``: each image's
    ``name`` and ``status``."""
    from matplotlib import colormaps

    from spm_scan.reports import style

    fig = style.new_figure(12, 4.8)
    axes = fig.subplots(1, 2)
    names = [r["name"] for r in results if r.get("status") == "done"]
    ax = axes[0]
    for k, name in enumerate(names):
        sel = [r for r in rows if r["image"] == name]
        ax.scatter(
            [r["nonraster_error_px"] for r in sel],
            [r["raster_error_px"] for r in sel],
            s=18,
            label=name,
            color=colormaps["tab10"](k % 10),
        )
    lim = [1e-4, 10]
    ax.plot(lim, lim, "k:", lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("non-raster localisation error (px)")
    ax.set_ylabel("raster error at the same path (px)")
    ax.set_title("per feature: above the diagonal, non-raster wins", fontsize=style.FONT_TITLE)
    ax.legend(fontsize=style.FONT_SMALL)
    ax = axes[1]
    ratios = np.array([r["path_ratio"] for r in rows], float)
    if ratios.size:
        ax.hist(np.log10(np.clip(ratios, 1e-2, 1e4)), bins=20, color="tab:blue")
    ax.axvline(0.0, color="k", ls=":", lw=1, label="equal path (1x)")
    ax.axvline(1.0, color="tab:red", ls="--", lw=1, label="10x")
    ax.legend(fontsize=style.FONT_SMALL)
    ax.set_xlabel("log10(raster path for equal error / non-raster path)")
    ax.set_ylabel("features")
    failed = [r["name"] for r in results if r.get("status") != "done"]
    ax.set_title(
        f"{len(rows)} features on {len(names)} images"
        + (f"; failed: {', '.join(failed)}" if failed else ""),
        fontsize=style.FONT_TITLE,
    )
    return fig
