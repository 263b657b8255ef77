"""Figures of a contour job: the traced polyline over the surface, the level error along it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spm_scan.base.errors import ConfigError
from spm_scan.base.rows import COL_X_NM, COL_Y_NM, COL_Z_NM
from spm_scan.jobs.contour import ContourReport

FIGURE_NAMES = ("contour.png", "level_error.png")
"""The files :func:`contour_figures` writes into its folder."""


def contour_figures(folder: str | Path, report: ContourReport, *, title: str) -> list[str]:
    """Two PNGs: the traced contour over the surface (with the truth), and the level error
    along the path since following began (the path the measured positions trace: the probe's
    dwell at the seed repeats one set-point, so a step taken from the set-points was zero).

    ``report`` must come from a job run with ``keep_rows=True``.
    """
    from spm_scan.reports import style

    if report.rows is None or report.surface is None:
        raise ConfigError("contour figures: the report holds no rows (run the job with keep_rows)")
    rows, surface, contour, truth = report.rows, report.surface, report.contour, report.truth
    px = report.pixel_size_nm
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    x, y = rows[:, COL_X_NM], rows[:, COL_Y_NM]
    span = max(float(np.ptp(x)), float(np.ptp(y)))
    mx = max(10.0 * px, 0.5 * (0.4 * span - float(np.ptp(x))))  # never thinner than 40 %
    my = max(10.0 * px, 0.5 * (0.4 * span - float(np.ptp(y))))
    bx0, bx1, by0, by1 = surface.bounds_nm
    reg = (
        max(bx0, x.min() - mx),
        min(bx1, x.max() + mx),
        max(by0, y.min() - my),
        min(by1, y.max() + my),
    )
    gx, gy = surface.grid(0.25 * px, reg)
    z = surface.height_nm(gx, gy)
    fig = style.new_figure(7, 6)
    ax = fig.subplots()
    im = style.show_image(ax, z, reg)
    fig.colorbar(im, ax=ax, label=style.height_label(), shrink=0.85)
    f = contour.follow_row
    ax.plot(x[: f + 1], y[: f + 1], color=style.TIP, lw=0.6, label="climb, approach, probe")
    ax.plot(x[f:], y[f:], color="tab:blue", lw=0.6, label="following the contour")
    if truth is not None:
        xs, ys = truth.x_nm, truth.y_nm
        if truth.closed:
            xs, ys = np.append(xs, xs[0]), np.append(ys, ys[0])
        ax.plot(xs, ys, "--", color=style.TRUTH, lw=1.0, label="surface contour (find_contours)")
    if contour.x_nm.size:
        xs, ys = contour.x_nm, contour.y_nm
        if contour.closed:
            xs, ys = np.append(xs, xs[0]), np.append(ys, ys[0])
        ax.plot(xs, ys, "--", color=style.LOCK, lw=1.0, label="reported contour")
    ax.plot(x[0], y[0], "o", color=style.SEED, ms=4, label="seed")
    state = "closed" if contour.closed else "open"
    ax.set_title(
        f"{title}: level {contour.level_nm:.4g} nm, {state}, L = {contour.length_nm:.4g} nm"
        + (f", A = {contour.area_nm2:.4g} nm$^2$" if contour.closed else ""),
        fontsize=style.FONT_TITLE,
    )
    ax.legend(fontsize=style.FONT_SMALL, loc="best")
    p1 = folder / FIGURE_NAMES[0]
    fig.savefig(p1, dpi=120)
    fig = style.new_figure(7, 3)
    ax = fig.subplots()
    a, b = contour.loop_rows
    s = path_length_nm(x, y)
    s = s - s[min(f, s.size - 1)] if s.size else s
    ax.plot(s[f:], rows[f:, COL_Z_NM] - contour.level_nm, lw=0.5, color="tab:blue")
    if 0 <= a < b <= s.size:
        ax.axvspan(s[a], s[b - 1], color="0.9", label="the loop")
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_xlabel("path since following began (nm)")
    ax.set_ylabel("z - c (nm)")
    ax.set_title(
        f"level error: rms {contour.level_error_rms_nm:.3g} nm over the loop",
        fontsize=style.FONT_TITLE,
    )
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=style.FONT_SMALL)
    p2 = folder / FIGURE_NAMES[1]
    fig.savefig(p2, dpi=120)
    return [str(p1), str(p2)]


def path_length_nm(x_nm: np.ndarray, y_nm: np.ndarray) -> np.ndarray:
    """Path length from the first sample to each, nm, along the measured positions; shape
    ``(n,)``."""
    if not x_nm.size:
        return np.empty(0)
    return np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x_nm), np.diff(y_nm)))))
