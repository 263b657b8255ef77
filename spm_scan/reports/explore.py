"""The figure of an ``explore`` record: the survey's map, the path, the route, the features.

Drawn from the record alone (what is on disk is what is shown): ``/entry/explore/map`` (the
survey gridded), the rows of each segment (``/entry/explore/segments``), the candidates in
route order, the features (drift-corrected positions, numbered) and the candidates whose climb
was dropped.  Matplotlib's object API only: the global backend is left alone.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from spm_scan.records.scan import ScanRecord

__all__ = ["explore_figure", "format_features"]


def _str(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def explore_figure(rec: ScanRecord, *, title: str = "") -> Figure:
    """One panel: the survey map (heights), the tip's path (survey thin, climbs and travel
    coloured), the route through the candidates, the features found (numbered circles) and
    the dropped candidates (crosses)."""
    from matplotlib.figure import Figure

    ex = rec.extras.get("explore", {})
    feats = rec.extras.get("features", {})
    cols = rec.columns
    fig = Figure(figsize=(7.2, 6.4))
    ax = fig.subplots()
    m = ex.get("map")
    if isinstance(m, dict) and "image_nm" in m:
        img = np.asarray(m["image_nm"], float)
        px = float(m["pixel_size_nm"])
        x0, y0 = float(m["x0_nm"]), float(m["y0_nm"])
        extent = (x0, x0 + img.shape[1] * px, y0, y0 + img.shape[0] * px)
        im = ax.imshow(img, origin="lower", extent=extent, cmap="afmhot", interpolation="nearest")
        fig.colorbar(im, ax=ax, label="survey map: height (nm)", shrink=0.8)
    seg = ex.get("segments", {})
    x, y = cols["x_nm"], cols["y_nm"]
    colours = {
        "probe": "w",
        "survey": "0.55",
        "travel": "tab:cyan",
        "climb": "tab:blue",
        "relock": "tab:purple",
    }
    drawn: set[str] = set()
    kinds = [_str(k) for k in seg.get("kind", [])]
    for kind, a, b in zip(kinds, seg.get("row_start", []), seg.get("row_end", []), strict=False):
        a, b = int(a), min(int(b), x.size)
        if b <= a:
            continue
        lw = 0.3 if kind == "survey" else 0.7
        label = kind if kind not in drawn else None
        drawn.add(kind)
        ax.plot(x[a:b], y[a:b], color=colours.get(kind, "k"), lw=lw, label=label)
    cand = ex.get("candidates", {})
    if len(cand.get("x_nm", [])):
        order = np.argsort(np.asarray(cand["route_order"]))
        cx, cy = np.asarray(cand["x_nm"])[order], np.asarray(cand["y_nm"])[order]
        ax.plot(cx, cy, "--", color="lime", lw=0.8, label="route")
        ax.plot(cx, cy, "+", color="lime", ms=6)
    climbs = ex.get("climbs", {})
    outcome = [_str(o) for o in climbs.get("outcome", [])]
    dropped = [
        int(c) for c, o in zip(climbs.get("candidate", []), outcome, strict=False) if o == "dropped"
    ]
    if dropped and len(cand.get("x_nm", [])):
        ax.plot(
            np.asarray(cand["x_nm"])[dropped],
            np.asarray(cand["y_nm"])[dropped],
            "x",
            color="red",
            ms=8,
            mew=1.5,
            label=f"dropped ({len(dropped)})",
        )
    fx, fy = np.asarray(feats.get("x_nm", [])), np.asarray(feats.get("y_nm", []))
    if fx.size:
        ax.plot(
            fx, fy, "o", mfc="none", mec="magenta", ms=10, mew=1.5, label=f"features ({fx.size})"
        )
        for k, (a, b) in enumerate(zip(fx, fy, strict=True)):
            ax.annotate(
                str(k),
                (a, b),
                xytext=(5, 5),
                textcoords="offset points",
                color="magenta",
                fontsize=7,
            )
    ax.set_xlabel("x (nm)")
    ax.set_ylabel("y (nm)")
    ax.set_aspect("equal", adjustable="box")
    design = ex.get("design", {})
    if len(design.get("x0_nm", [])):
        ax.set_xlim(float(design["x0_nm"][0]), float(design["x1_nm"][0]))
        ax.set_ylim(float(design["y0_nm"][0]), float(design["y1_nm"][0]))
    ax.set_title(title or f"explore: {fx.size} features, {rec.exit_status}")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.7)
    return fig


def write_figure(rec: ScanRecord, path: str | Path, *, title: str = "") -> Path:
    """:func:`explore_figure` saved as a PNG; its path."""
    fig = explore_figure(rec, title=title)
    out = Path(path)
    fig.savefig(out, dpi=130, bbox_inches="tight")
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
