"""Sweep output: the heat-map figure and the printed table of ``SWEEP.h5``.

Layout of ``SWEEP.h5`` (stable paths; the writer, the reader and the recovery are
:mod:`spm_scan.records.sweep`):

``/entry`` (NXentry, default ``lock_rate``)
    ``program_name``, ``run_uid``, ``start_time``, ``end_time``, ``exit_status`` (success,
    abort, fail; absent while running or after a kill), ``reason``, ``config_json`` (the
    whole sweep configuration, the targets, the budget), ``sample`` (NXsample: source,
    sha256, pixel size, ...).
``/entry/sweep`` (NXcollection)
    ``params`` (the swept names, in grid order), ``grid/<name>`` (each name's values),
    ``climbs_planned``, ``points_planned``, the totals ``n_climbs``, ``ticks``, ``seconds``,
    ``resumed``; ``climbs`` (one column per quantity, one row per climb; see
    :data:`spm_scan.jobs.sweep.CLIMB_COLUMNS`) and ``points`` (one row per grid point: the
    parameter values, lock rate with Wilson interval, median / p90 error with bootstrap
    interval, median path to lock, ...), each with ``n_committed``: rows below it are on disk.
``/entry/lock_rate`` (NXdata)
    The lock rate over the grid (axes: the swept names; NaN until a point's last climb is
    in): the file's NeXus default plot.

Columns are chunked, gzip-compressed and resizable; the file is written under its name from
the first climb on, one commit per batch of climbs (SWMR), so a killed sweep keeps every
committed batch and ``spm-scan sweep ... --resume`` continues it.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from spm_scan.base.files import atomic_path
from spm_scan.reports import style

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "format_sweep_table",
    "sweep_figure",
    "sweep_plot",
]


# --------------------------------------------------------------------------------------
# figure and table
# --------------------------------------------------------------------------------------
_LABELS = {
    "k1_rad_s": "K1 (rad/s)",
    "k2_s_nm": "K2 (s/nm)",
    "k1_scale": "K1 / designed K1",
    "k2_scale": "K2 / designed K2",
    "noise_nm": "height noise (nm RMS)",
    "speed_nm_s": "tip speed (nm/s)",
    "tau_s": "estimator tau (s)",
}

_METRICS = (
    ("lock_rate", "lock rate", style.METRIC_CMAPS["rate"], "{:.2f}"),
    (
        "error_px_median",
        "median error of locked climbs (px)",
        style.METRIC_CMAPS["error"],
        "{:.3g}",
    ),
    ("path_to_lock_nm_median", "median path to lock (um)", style.METRIC_CMAPS["path"], "{:.3g}"),
)


def _label(name: str) -> str:
    return _LABELS.get(name, name)


def _tick(v: float) -> str:
    return f"{v:.3g}"


def _heat(
    ax: Any,
    fig: Any,
    pts: dict[str, np.ndarray],
    sel: np.ndarray,
    names: list[str],
    grid: dict[str, np.ndarray],
    metric: str,
    title: str,
    cmap: str,
    fmt: str,
) -> None:
    a, b = names
    from matplotlib.patches import Rectangle

    va, vb = grid[a], grid[b]
    img = np.full((va.size, vb.size), np.nan)
    bad = np.zeros_like(img, dtype=bool)
    counts: dict[tuple[int, int], str] = {}
    for i in np.flatnonzero(sel):
        r = int(np.flatnonzero(va == pts[a][i])[0])
        c = int(np.flatnonzero(vb == pts[b][i])[0])
        v = pts[metric][i]
        img[r, c] = v / 1000.0 if metric.endswith("_nm_median") else v
        bad[r, c] = pts["theorem1_ok_fraction"][i] < 0.5
        counts[r, c] = f"{int(pts['locked'][i])}/{int(pts['climbs'][i])}"
    kw = {"vmin": 0.0, "vmax": 1.0} if metric == "lock_rate" else {}
    # a parameter grid, not an image of the sample: the first value at the bottom; a point
    # without a locked climb has no value: the "no data" grey
    im = ax.imshow(img, origin="lower", cmap=style.colormap(cmap), aspect="auto", **kw)
    fig.colorbar(im, ax=ax, shrink=0.85)
    finite = img[np.isfinite(img)]
    mid = 0.5 * (finite.min() + finite.max()) if finite.size else 0.0
    for r in range(img.shape[0]):
        for c in range(img.shape[1]):
            txt = "no lock" if not np.isfinite(img[r, c]) else fmt.format(img[r, c])
            if metric == "lock_rate" and (r, c) in counts:
                txt += "\n" + counts[r, c]
            dark = np.isfinite(img[r, c]) and (img[r, c] > mid) == cmap.endswith("_r")
            ax.text(
                c, r, txt, ha="center", va="center", fontsize=9, color="white" if dark else "black"
            )
            if bad[r, c]:
                ax.add_patch(
                    Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, ec="red", lw=1.5, ls="--")
                )
    ax.set_xticks(range(vb.size), [_tick(v) for v in vb], fontsize=9)
    ax.set_yticks(range(va.size), [_tick(v) for v in va], fontsize=9)
    ax.set_xlabel(_label(b))
    ax.set_ylabel(_label(a))
    ax.set_title(title, fontsize=9)


def _lines(axes: Any, pts: dict[str, np.ndarray], name: str) -> None:
    x = pts[name]
    order = np.argsort(x)
    x = x[order]
    specs = (
        ("lock_rate", "lock_rate_lo", "lock_rate_hi", 1.0, "lock rate (Wilson 95 %)"),
        (
            "error_px_median",
            "error_px_median_lo",
            "error_px_median_hi",
            1.0,
            "median error, locked (px; bootstrap 95 %)",
        ),
        (
            "path_to_lock_nm_median",
            "path_to_lock_nm_median_lo",
            "path_to_lock_nm_median_hi",
            1e-3,
            "median path to lock (um; bootstrap 95 %)",
        ),
    )
    for ax, (m, lo, hi, k, title) in zip(axes, specs, strict=True):
        y = pts[m][order] * k
        ax.plot(x, y, "o-", color="tab:blue")
        ax.fill_between(x, pts[lo][order] * k, pts[hi][order] * k, alpha=0.25)
        if m == "error_px_median":
            ax.plot(
                x, pts["error_px_p90"][order], "s--", color="tab:orange", label="90th percentile"
            )
            ax.legend(fontsize=7)
        bad = pts["theorem1_ok_fraction"][order] < 0.5
        if bad.any():
            ax.plot(x[bad], y[bad], "x", color="red", ms=9, label="gains violate Theorem 1")
            ax.legend(fontsize=7)
        if m == "lock_rate":
            ax.set_ylim(-0.03, 1.03)
        if x.size > 1 and x[0] > 0 and x[-1] / x[0] >= 10:
            ax.set_xscale("log")
        ax.set_xlabel(_label(name))
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)


def sweep_figure(data: dict[str, Any], path: str | Path, *, title: str = "") -> Path | None:
    """:func:`sweep_plot` written to ``path`` (PNG, atomically); None when it draws nothing."""
    fig = sweep_plot(data, title=title)
    if fig is None:
        return None
    out = Path(path)
    with atomic_path(out, what="the sweep figure") as tmp:
        fig.savefig(tmp, format="png")
    return out


def sweep_plot(data: dict[str, Any], *, title: str = "") -> Figure | None:
    """Heat maps (two swept names), lines with intervals (one), histograms (none), from
    :func:`spm_scan.records.sweep.read_sweep`'s dict.

    More than two names: one row of heat maps per combination of the others' values (at
    most 6 rows); beyond that no figure is drawn and None is returned.
    """
    names: list[str] = list(data["params"])
    pts: dict[str, np.ndarray] = data["points"]
    grid: dict[str, np.ndarray] = data["grid"]
    if len(names) == 0:
        c = data["climbs"]
        fig = style.new_figure(10, 3.8)
        axes = fig.subplots(1, 2)
        locked = c["locked"].astype(bool)
        err = c["error_px"][locked]
        if err.size:
            axes[0].hist(np.log10(np.clip(err, 1e-4, None)), bins=30, color="tab:blue")
        axes[0].set_xlabel("log10(localisation error, px), locked climbs")
        axes[0].set_ylabel("climbs")
        ptl = c["path_to_lock_nm"][locked] / 1000.0
        if ptl.size:
            axes[1].hist(ptl, bins=30, color="tab:green")
        axes[1].set_xlabel("path to lock (um)")
        r = pts["lock_rate"][0]
        fig.suptitle(
            f"{title}: designed gains, {int(pts['locked'][0])}/{int(pts['climbs'][0])} locked "
            f"({r:.2f}, 95 % {pts['lock_rate_lo'][0]:.2f}-{pts['lock_rate_hi'][0]:.2f})",
            fontsize=10,
        )
    elif len(names) == 1:
        fig = style.new_figure(14, 4)
        axes = fig.subplots(1, 3)
        _lines(axes, pts, names[0])
        fig.suptitle(title, fontsize=10)
    else:
        extra = names[2:]
        combos = sorted({tuple(pts[n][i] for n in extra) for i in range(pts["point"].size)})
        if len(combos) > 6:
            return None
        fig = style.new_figure(15, 4.2 * len(combos))
        axes = fig.subplots(len(combos), 3, squeeze=False)
        for row, combo in zip(axes, combos, strict=True):
            sel = np.ones(pts["point"].size, bool)
            for n, v in zip(extra, combo, strict=True):
                sel &= pts[n] == v
            where = ", ".join(f"{_label(n)} = {v:.3g}" for n, v in zip(extra, combo, strict=True))
            for ax, (m, t, cmap, fmt) in zip(row, _METRICS, strict=True):
                _heat(
                    ax,
                    fig,
                    pts,
                    sel,
                    names[:2],
                    grid,
                    m,
                    t + (f"\n{where}" if where else ""),
                    cmap,
                    fmt,
                )
        fig.suptitle(
            f"{title}   (dashed red: the gains violate Theorem 1 for most seeds)", fontsize=10
        )
    return fig


def format_sweep_table(points: dict[str, np.ndarray], names: list[str]) -> list[str]:
    """The printed table: one line per grid point."""
    head = "".join(f"{n:>12}" for n in names)
    lines = [
        f"{head}{'locked':>10} {'rate [95 %]':>17} {'err px':>8} {'[95 %]':>15} "
        f"{'p90 px':>8} {'path um':>8} {'T1 ok':>6}"
    ]
    for i in range(points["point"].size):
        vals = "".join(f"{points[n][i]:>12.4g}" for n in names)
        lines.append(
            f"{vals}{int(points['locked'][i]):>5}/{int(points['climbs'][i]):<4} "
            f"{points['lock_rate'][i]:>5.2f} [{points['lock_rate_lo'][i]:.2f}-{points['lock_rate_hi'][i]:.2f}] "
            f"{points['error_px_median'][i]:>8.3f} "
            f"[{points['error_px_median_lo'][i]:>6.3f}-{points['error_px_median_hi'][i]:<6.3f}] "
            f"{points['error_px_p90'][i]:>8.3f} {points['path_to_lock_nm_median'][i] / 1000:>8.2f} "
            f"{points['theorem1_ok_fraction'][i]:>6.2f}"
        )
    return lines
