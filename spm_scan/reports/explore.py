"""The figure of an ``explore`` record: the survey's map, the path, the route, the features.

Drawn from the record alone (what is on disk is what is shown): ``/entry/explore/map`` (the
survey gridded; a record cut short before its close has none: the measured heights are not
drawn then), the rows of each segment (``/entry/explore/segments``; every k-th row of a long
record), the candidates in route order, the features (numbered; drift-corrected positions
once the run ended) and the candidates whose climb was dropped.  In the project's one look
(:mod:`spm_scan.reports.style`: Gwyddion's view, y pointing down, afmhot heights, pixels
without data grey and hatched).  Matplotlib's object API only: the global backend is left
alone.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from spm_scan.reports import style

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from spm_scan.records.scan import ScanRecord

__all__ = ["MAX_PATH_POINTS", "explore_figure", "format_features", "write_figure"]

MAX_PATH_POINTS = 200_000
"""Most path points drawn (a longer record draws every k-th row of each segment)."""

_COLOURS = {
    "probe": "white",
    "survey": "0.6",
    "travel": style.TIP,
    "climb": style.SEED,
    "relock": "tab:purple",
    "anchor": "tab:pink",
    "summit": "tab:orange",
}


def _str(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def explore_figure(rec: ScanRecord, *, title: str = "", ax: Axes | None = None) -> Figure:
    """One panel: the survey map (heights), the tip's path (the survey thin, the travels and
    climbs coloured), the route through the candidates, the features found (numbered circles)
    and the dropped candidates (crosses), over the explored region; into ``ax`` when given."""
    ex = rec.extras.get("explore", {})
    feats = rec.extras.get("features", {})
    cols = rec.columns
    if ax is None:
        fig = style.new_figure(7.4, 6.4)
        ax = fig.subplots()
    else:
        fig = ax.get_figure()  # type: ignore[assignment]
    no_data = False
    m = ex.get("map")
    if isinstance(m, dict) and "image_nm" in m:
        img = np.asarray(m["image_nm"], float)
        px = float(m["pixel_size_nm"])
        x0, y0 = float(m["x0_nm"]), float(m["y0_nm"])
        valid = np.asarray(m.get("valid", np.isfinite(img)), bool)
        extent = (x0, x0 + img.shape[1] * px, y0, y0 + img.shape[0] * px)
        im = style.show_image(ax, img, extent, valid=valid)
        fig.colorbar(im, ax=ax, label="survey map: " + style.height_label(), shrink=0.8)
        no_data = bool((~valid).any())
    seg = ex.get("segments", {})
    x, y = cols["x_nm"], cols["y_nm"]
    drift = ex.get("drift", {})
    if math.isfinite(float(drift.get("feed_forward_from_s", math.nan))):
        # the drift was fed forward: the map and the candidates are the sample's at t = 0, and
        # so is the path drawn (moved back by the drift measured)
        vx, vy = float(drift["vx_nm_s"]), float(drift["vy_nm_s"])
        x, y = x - vx * cols["t_s"], y - vy * cols["t_s"]
    step = max(1, math.ceil(x.size / MAX_PATH_POINTS))
    drawn: set[str] = set()
    kinds = [_str(k) for k in seg.get("kind", [])]
    for kind, a, b in zip(kinds, seg.get("row_start", []), seg.get("row_end", []), strict=False):
        a, b = int(a), min(int(b), x.size)
        if b <= a:
            continue
        label = kind if kind not in drawn else None
        drawn.add(kind)
        ax.plot(x[a:b:step], y[a:b:step], color=_COLOURS.get(kind, "k"),
                lw=0.3 if kind == "survey" else 0.7, label=label)  # fmt: skip
    cand = ex.get("candidates", {})
    cx_all, cy_all = np.asarray(cand.get("x_nm", [])), np.asarray(cand.get("y_nm", []))
    if cx_all.size:
        order = np.argsort(np.asarray(cand["route_order"]))
        ax.plot(cx_all[order], cy_all[order], "--", color=style.TRUTH, lw=0.8, label="route")
        ax.plot(cx_all[order], cy_all[order], "+", color=style.TRUTH, ms=6)
    climbs = ex.get("climbs", {})
    outcome = [_str(o) for o in climbs.get("outcome", [])]
    dropped = [
        int(c)
        for c, o in zip(climbs.get("candidate", []), outcome, strict=False)
        if o == "dropped" and 0 <= int(c) < cx_all.size
    ]
    if dropped:
        ax.plot(cx_all[dropped], cy_all[dropped], "x", color="red", ms=8, mew=1.5,
                label=f"dropped ({len(dropped)})")  # fmt: skip
    fx, fy = np.asarray(feats.get("x_nm", [])), np.asarray(feats.get("y_nm", []))
    if fx.size:
        ax.plot(fx, fy, "o", mfc="none", mec=style.LOCK, ms=10, mew=1.5,
                label=f"features ({fx.size})")  # fmt: skip
        for k, (a, b) in enumerate(zip(fx, fy, strict=True)):
            ax.annotate(str(k), (a, b), xytext=(5, -9), textcoords="offset points",
                        color=style.LOCK, fontsize=style.FONT_SMALL)  # fmt: skip
    design = ex.get("design", {})
    if len(design.get("x0_nm", [])):
        region = [float(design[k][0]) for k in ("x0_nm", "x1_nm", "y0_nm", "y1_nm")]
        style.view(ax, *region)
    else:
        style.view(ax, *_span(x, y))
    status = rec.exit_status or "no exit status (being written, or the writer was killed)"
    ax.set_title(title or f"explore: {fx.size} features, {status}", fontsize=style.FONT_TITLE)
    # below the map, in one row: over it the legend hides the features in a corner
    style.no_data_legend(
        ax,
        needed=no_data,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.09),
        ncol=4,
        facecolor="0.75",
        framealpha=1.0,  # grey: the probe's white line shows
    )
    return fig


def _span(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float]:
    ok = np.isfinite(x) & np.isfinite(y)
    if not ok.any():
        return (0.0, 1.0, 0.0, 1.0)
    return (float(x[ok].min()), float(x[ok].max()), float(y[ok].min()), float(y[ok].max()))


def write_figure(rec: ScanRecord, path: str | Path, *, title: str = "") -> Path:
    """:func:`explore_figure` saved as a PNG (replaced whole: a reader never sees half)."""
    from spm_scan.base.files import atomic_path

    fig = explore_figure(rec, title=title)
    out = Path(path)
    with atomic_path(out, what="the figure") as tmp:
        fig.savefig(tmp, format="png", dpi=130)
    return out


def format_features(features: list[dict[str, Any]]) -> list[str]:
    """The features as the command line prints them, one line each (a header first)."""
    lines = [f"{'#':>3} {'x_nm':>12} {'y_nm':>12} {'+-nm':>9} {'prominence_nm':>13} {'climbs':>6}"]
    for f in features:
        lines.append(
            f"{f['index']:>3} {f['x_nm']:>12.6g} {f['y_nm']:>12.6g} {f['uncertainty_nm']:>9.3g} "
            f"{f['prominence_nm']:>13.4g} {f['climbs']:>6}"
        )
    return lines
