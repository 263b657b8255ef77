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

__all__ = [
    "MAX_PATH_POINTS",
    "explore_figure",
    "format_features",
    "recorded_column",
    "recorded_group",
    "recorded_number",
    "write_figure",
]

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


def _array(v: Any) -> np.ndarray:
    a = np.asarray(v.decode() if isinstance(v, bytes) else v)
    return a if a.dtype.kind in "iufb" else np.asarray(math.nan)


def recorded_number(v: Any) -> float:
    """One recorded number as a float; NaN for what is not one (a field a damaged or edited
    record lacks, or holds as text or as an array: said and drawn as nan, as a lock's)."""
    a = _array(v) if v is not None else np.asarray(math.nan)
    return float(a.reshape(())) if a.size == 1 else math.nan


def recorded_column(v: Any, n: int | None = None) -> np.ndarray:
    """A recorded column as a 1-D float array, ``n`` long when given; NaN throughout where it
    is not one (missing, text, not 1-D, another length)."""
    a = _array(v) if v is not None else np.zeros(0)
    a = np.atleast_1d(a).astype(float) if a.ndim <= 1 else np.zeros(0)
    if n is not None and a.size != n:
        return np.full(n, math.nan)
    return a


def _first(v: Any) -> float:
    """The first value of a recorded column (a survey pass's), NaN without one."""
    a = recorded_column(v)
    return float(a[0]) if a.size else math.nan


def recorded_group(g: Any, name: str) -> dict[str, Any]:
    """The recorded group ``name`` of ``g`` (a record's extras) as a dict; empty where it is
    missing or is not a group (a damaged record)."""
    v = g.get(name, {}) if isinstance(g, dict) else {}
    return v if isinstance(v, dict) else {}


def explore_figure(rec: ScanRecord, *, title: str = "", ax: Axes | None = None) -> Figure:
    """One panel: the survey map (heights), the tip's path (the survey thin, the travels and
    climbs coloured), the route through the candidates, the features found (numbered circles)
    and the dropped candidates (crosses), over the explored region; into ``ax`` when given."""
    ex = recorded_group(rec.extras, "explore")
    feats = recorded_group(rec.extras, "features")
    cols = rec.columns
    if ax is None:
        fig = style.new_figure(7.4, 6.4)
        ax = fig.subplots()
    else:
        fig = ax.get_figure()  # type: ignore[assignment]
    no_data = False
    m = recorded_group(ex, "map")
    img = _array(m.get("image_nm", math.nan)).astype(float)
    px, x0, y0 = (recorded_number(m.get(k)) for k in ("pixel_size_nm", "x0_nm", "y0_nm"))
    valid = np.asarray(m.get("valid", np.isfinite(img)))
    if img.ndim == 2 and valid.shape == img.shape and all(math.isfinite(v) for v in (px, x0, y0)):
        valid = valid.astype(bool)
        extent = (x0, x0 + img.shape[1] * px, y0, y0 + img.shape[0] * px)
        im = style.show_image(ax, img, extent, valid=valid)
        fig.colorbar(im, ax=ax, label="survey map: " + style.height_label(), shrink=0.8)
        no_data = bool((~valid).any())
    seg = recorded_group(ex, "segments")
    x, y = cols["x_nm"], cols["y_nm"]
    drift = recorded_group(ex, "drift")
    vx, vy = recorded_number(drift.get("vx_nm_s")), recorded_number(drift.get("vy_nm_s"))
    fed = math.isfinite(recorded_number(drift.get("feed_forward_from_s")))
    if fed and math.isfinite(vx) and math.isfinite(vy):
        # the drift was fed forward: the map and the candidates are the sample's at t = 0, and
        # so is the path drawn (moved back by the drift measured)
        x, y = x - vx * cols["t_s"], y - vy * cols["t_s"]
    step = max(1, math.ceil(x.size / MAX_PATH_POINTS))
    drawn: set[str] = set()
    kinds = [_str(k) for k in np.atleast_1d(seg.get("kind", []))]
    starts = recorded_column(seg.get("row_start"), len(kinds))
    ends = recorded_column(seg.get("row_end"), len(kinds))
    if kinds and not (np.isfinite(starts).all() and np.isfinite(ends).all()):
        kinds, starts, ends = ["survey"], np.zeros(1), np.full(1, float(x.size))  # one path
    for kind, a0, b0 in zip(kinds, starts, ends, strict=True):
        a, b = int(a0), min(int(b0), x.size)
        if b <= a:
            continue
        label = kind if kind not in drawn else None
        drawn.add(kind)
        ax.plot(x[a:b:step], y[a:b:step], color=_COLOURS.get(kind, "k"),
                lw=0.3 if kind == "survey" else 0.7, label=label)  # fmt: skip
    cand = recorded_group(ex, "candidates")
    cx_all = recorded_column(cand.get("x_nm"))
    cy_all = recorded_column(cand.get("y_nm"), cx_all.size)
    if cx_all.size:
        route = recorded_column(cand.get("route_order"), cx_all.size)
        order = np.argsort(route) if np.isfinite(route).all() else np.arange(cx_all.size)
        ax.plot(cx_all[order], cy_all[order], "--", color=style.TRUTH, lw=0.8, label="route")
        ax.plot(cx_all[order], cy_all[order], "+", color=style.TRUTH, ms=6)
    climbs = recorded_group(ex, "climbs")
    outcome = [_str(o) for o in np.atleast_1d(climbs.get("outcome", []))]
    which = recorded_column(climbs.get("candidate"), len(outcome))
    dropped = [
        int(c)
        for c, o in zip(which, outcome, strict=True)
        if o == "dropped" and math.isfinite(c) and 0 <= int(c) < cx_all.size
    ]
    if dropped:
        ax.plot(cx_all[dropped], cy_all[dropped], "x", color="red", ms=8, mew=1.5,
                label=f"dropped ({len(dropped)})")  # fmt: skip
    fx = recorded_column(feats.get("x_nm"))
    fy = recorded_column(feats.get("y_nm"), fx.size)
    if fx.size:
        ax.plot(fx, fy, "o", mfc="none", mec=style.LOCK, ms=10, mew=1.5,
                label=f"features ({fx.size})")  # fmt: skip
        for k, (a, b) in enumerate(zip(fx, fy, strict=True)):
            if math.isfinite(a) and math.isfinite(b):
                ax.annotate(str(k), (a, b), xytext=(5, -9), textcoords="offset points",
                            color=style.LOCK, fontsize=style.FONT_SMALL)  # fmt: skip
    design = recorded_group(ex, "design")
    region = [_first(design.get(k)) for k in ("x0_nm", "x1_nm", "y0_nm", "y1_nm")]
    if all(math.isfinite(v) for v in region) and region[0] < region[1] and region[2] < region[3]:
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
