"""Figures of a contour job: the traced polyline over the surface, the level error along it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spm_scan.base.errors import ConfigError
from spm_scan.base.rows import COL_X_NM, COL_X_SET_NM, COL_Y_NM, COL_Y_SET_NM, COL_Z_NM
from spm_scan.jobs.contour import ContourReport

FIGURE_NAMES = ("contour.png", "level_error.png")
"""The files :func:`contour_figures` writes into its folder."""


def contour_figures(folder: str | Path, report: ContourReport, *, title: str) -> list[str]:
    """Two PNGs: the traced contour over the surface (with the truth), and the level error.

    ``report`` must come from a job run with ``keep_rows=True``.
    """
    from matplotlib.figure import Figure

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
    fig = Figure(figsize=(7, 6))
    ax = fig.subplots()
    im = ax.imshow(z, origin="lower", extent=reg, cmap="afmhot", interpolation="nearest")
    fig.colorbar(im, ax=ax, label="height / nm")
    f = contour.follow_row
    ax.plot(x[: f + 1], y[: f + 1], color="c", lw=0.6, label="climb / approach / probe")
    ax.plot(x[f:], y[f:], color="b", lw=0.6, label="following")
    if truth is not None:
        xs, ys = truth.x_nm, truth.y_nm
        if truth.closed:
            xs, ys = np.append(xs, xs[0]), np.append(ys, ys[0])
        ax.plot(xs, ys, "--", color="lime", lw=1.0, label="surface contour (find_contours)")
    if contour.x_nm.size:
        xs, ys = contour.x_nm, contour.y_nm
        if contour.closed:
            xs, ys = np.append(xs, xs[0]), np.append(ys, ys[0])
        ax.plot(xs, ys, color="m", lw=1.2, label="reported contour")
    ax.plot(x[0], y[0], "wo", ms=4)
    state = "closed" if contour.closed else "open"
    ax.set_title(
        f"{title}: level {contour.level_nm:.4g} nm, {state}, L = {contour.length_nm:.4g} nm"
        + (f", A = {contour.area_nm2:.4g} nm$^2$" if contour.closed else ""),
        fontsize=9,
    )
    ax.set_xlabel("x / nm")
    ax.set_ylabel("y / nm")
    ax.legend(fontsize=7, loc="best")
    p1 = folder / FIGURE_NAMES[0]
    fig.savefig(p1, dpi=120)
    fig = Figure(figsize=(7, 3))
    ax = fig.subplots()
    a, b = contour.loop_rows
    s = (np.arange(rows.shape[0]) - f) * float(
        np.hypot(*np.diff(rows[:2, COL_X_SET_NM : COL_Y_SET_NM + 1], axis=0)[0])
    )
    ax.plot(s[f:], rows[f:, COL_Z_NM] - contour.level_nm, lw=0.5)
    ax.axvspan(s[a] if a < len(s) else 0, s[b - 1] if b else 0, color="0.9", label="loop")
    ax.set_xlabel("path since following began / nm")
    ax.set_ylabel("z - c / nm")
    ax.set_title(f"level error: rms {contour.level_error_rms_nm:.3g} nm over the loop", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    p2 = folder / FIGURE_NAMES[1]
    fig.savefig(p2, dpi=120)
    return [str(p1), str(p2)]
