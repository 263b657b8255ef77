"""The figures of a scan record, drawn from bounded summaries of its rows.

A record can hold 10^7 rows and grow while it is drawn (``spm-scan plot --follow``), so no
figure here keeps or draws every row.  :class:`RecordView` takes the rows block by block
(:class:`spm_scan.records.tail.RecordTail`) into three summaries whose size does not grow with
the rows:

* :class:`HeightGrid`: the mean measured height on a grid of at most ``n x n`` bins covering
  every sample so far (its span doubles, 2 x 2 bins merged, when a sample falls outside): the
  image the instrument has measured;
* :class:`PathSample`: every k-th sample of the path, k doubling whenever the points would
  exceed their cap (a uniform thinning of the whole path), and the last samples at full
  resolution;
* :class:`Envelope`: a signal against time (or path length) as the min and max of buckets of
  equal sample counts, merged pairwise when there are too many.

Each frame of a live plot reads only the rows committed since the previous one and draws the
summaries: its cost is bounded by their caps, not by the record's length.  The same view,
fed the whole record, draws the finished record with what only the end knows (the lock, a
track's drift, a contour's polyline).

Images are in Gwyddion's view (:mod:`spm_scan.reports.style`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from spm_scan.base.rows import COL_T_S, COL_X_NM, COL_Y_NM, COL_Z_NM
from spm_scan.reports import style

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from spm_scan.records.tail import TailState
    from spm_scan.sample.topography import Topography

__all__ = [
    "Envelope",
    "HeightGrid",
    "PathSample",
    "RecordView",
    "map_figure",
    "path_figure",
    "sample_figure",
]


class HeightGrid:
    """Mean height on at most ``n x n`` square bins covering every sample added.

    Parameters
    ----------
    n : int
        Bins per side (even).
    bin_nm : float
        The first bins' size, nm (the span doubles as the samples spread).
    origin_nm : (x0, y0), optional
        The grid's corner, fixed: samples outside go to the nearest edge bin, the grid never
        grows (a raster's region; default: centred on the first samples, growing).
    """

    def __init__(
        self, n: int = 256, *, bin_nm: float = 1.0, origin_nm: tuple[float, float] | None = None
    ) -> None:
        self.n = int(n) + int(n) % 2
        self.fixed = origin_nm is not None
        self.bin_nm = float(bin_nm)
        self.x0: float | None = None if origin_nm is None else float(origin_nm[0])
        self.y0 = 0.0 if origin_nm is None else float(origin_nm[1])
        self.sum = np.zeros((self.n, self.n))
        self.count = np.zeros((self.n, self.n))

    @property
    def extent_nm(self) -> tuple[float, float, float, float]:
        """``(x0, x1, y0, y1)`` of the grid."""
        x0 = 0.0 if self.x0 is None else self.x0
        span = self.n * self.bin_nm
        return (x0, x0 + span, self.y0, self.y0 + span)

    def add(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> None:
        """Add samples (positions and heights, nm; non-finite ones are skipped)."""
        ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
        x, y, z = x[ok], y[ok], z[ok]
        if not x.size:
            return
        if self.x0 is None:  # centred on the first samples
            half = 0.5 * self.n * self.bin_nm
            self.x0 = 0.5 * float(x.min() + x.max()) - half
            self.y0 = 0.5 * float(y.min() + y.max()) - half
        while not self.fixed:
            x0, x1, y0, y1 = self.extent_nm
            left, right = bool((x < x0).any()), bool((x >= x1).any())
            down, up = bool((y < y0).any()), bool((y >= y1).any())
            if not (left or right or down or up):
                break
            self._grow(left and not right, down and not up)
        ix = ((x - self.x0) / self.bin_nm).astype(np.int64)
        iy = ((y - self.y0) / self.bin_nm).astype(np.int64)
        np.clip(ix, 0, self.n - 1, out=ix)
        np.clip(iy, 0, self.n - 1, out=iy)
        flat = iy * self.n + ix
        self.sum.ravel()[:] += np.bincount(flat, weights=z, minlength=self.n * self.n)
        self.count.ravel()[:] += np.bincount(flat, minlength=self.n * self.n)

    def _grow(self, toward_low_x: bool, toward_low_y: bool) -> None:
        """Double the span: the old grid becomes one quadrant, its bins merged 2 x 2."""
        assert self.x0 is not None
        n, half = self.n, self.n // 2
        ox = half if toward_low_x else 0  # where the old grid lands, in new bins
        oy = half if toward_low_y else 0
        new_sum, new_count = np.zeros((n, n)), np.zeros((n, n))
        for grid, new in ((self.sum, new_sum), (self.count, new_count)):
            merged = grid.reshape(half, 2, half, 2).sum(axis=(1, 3))
            new[oy : oy + half, ox : ox + half] = merged
        self.sum, self.count = new_sum, new_count
        self.x0 -= ox * 2 * self.bin_nm
        self.y0 -= oy * 2 * self.bin_nm
        self.bin_nm *= 2.0

    def image(self) -> np.ndarray:
        """Mean height per bin, shape (n, n), row 0 at the smallest y; NaN where unvisited."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.count > 0, self.sum / np.maximum(self.count, 1), np.nan)


class PathSample:
    """Every k-th sample of a path (k doubling to stay within ``cap`` points), plus the last
    ``recent`` samples at full resolution.

    Columns kept: the sample's index, x, y, z, t and the path length up to it.
    """

    def __init__(self, cap: int = 20_000, recent: int = 4_000) -> None:
        self.cap = int(cap)
        self.stride = 1
        self.seen = 0
        self.length_nm = 0.0
        self._last: tuple[float, float] | None = None
        self.kept = np.empty((0, 6))
        self.recent = np.empty((0, 6))
        self._recent_cap = int(recent)

    def add(self, rows: np.ndarray) -> None:
        """Add rows (ROW order)."""
        m = rows.shape[0]
        if not m:
            return
        x, y = rows[:, COL_X_NM], rows[:, COL_Y_NM]
        prev = self._last if self._last is not None else (float(x[0]), float(y[0]))
        steps = np.hypot(np.diff(x, prepend=prev[0]), np.diff(y, prepend=prev[1]))
        s = self.length_nm + np.cumsum(np.where(np.isfinite(steps), steps, 0.0))
        self.length_nm = float(s[-1])
        self._last = (float(x[-1]), float(y[-1]))
        idx = self.seen + np.arange(m)
        self.seen += m
        block = np.column_stack((idx, x, y, rows[:, COL_Z_NM], rows[:, COL_T_S], s)).astype(
            np.float64
        )
        self.recent = np.concatenate((self.recent, block[-self._recent_cap :]))[-self._recent_cap :]
        keep = block[idx % self.stride == 0]
        self.kept = np.concatenate((self.kept, keep))
        while self.kept.shape[0] > self.cap:
            self.stride *= 2
            self.kept = self.kept[self.kept[:, 0].astype(np.int64) % self.stride == 0]

    @property
    def points(self) -> int:
        """Points held (what a frame draws of the path)."""
        return int(self.kept.shape[0] + self.recent.shape[0])


class Envelope:
    """A signal's min and max over buckets of (about) equal sample counts, at most ``cap``
    buckets: when there would be more, neighbouring buckets are merged pairwise and the
    bucket size doubles."""

    def __init__(self, cap: int = 2_000) -> None:
        self.cap = max(2, int(cap))
        self.per = 1
        self.x = np.empty(0)
        self.lo = np.empty(0)
        self.hi = np.empty(0)
        self._pending = np.empty((0, 2))

    def add(self, x: np.ndarray, v: np.ndarray) -> None:
        """Add samples of the signal ``v`` at abscissae ``x`` (time or path length)."""
        ok = np.isfinite(x) & np.isfinite(v)
        data = np.concatenate((self._pending, np.column_stack((x[ok], v[ok]))))
        full = data.shape[0] // self.per * self.per
        if full:
            b = data[:full].reshape(-1, self.per, 2)
            self.x = np.concatenate((self.x, b[:, 0, 0]))
            self.lo = np.concatenate((self.lo, b[:, :, 1].min(axis=1)))
            self.hi = np.concatenate((self.hi, b[:, :, 1].max(axis=1)))
        self._pending = data[full:]
        while self.x.size > self.cap:
            n2 = self.x.size - self.x.size % 2  # an odd last bucket stays as it is
            self.x = np.concatenate((self.x[:n2:2], self.x[n2:]))
            self.lo = np.concatenate((np.minimum(self.lo[:n2:2], self.lo[1:n2:2]), self.lo[n2:]))
            self.hi = np.concatenate((np.maximum(self.hi[:n2:2], self.hi[1:n2:2]), self.hi[n2:]))
            self.per *= 2

    @property
    def points(self) -> int:
        """Points a frame draws (two per bucket)."""
        return int(2 * self.x.size)


@dataclass(frozen=True)
class Frame:
    """What one drawing cost: points drawn (grid bins, path points, envelope points)."""

    grid_bins: int
    path_points: int
    envelope_points: int

    @property
    def points(self) -> int:
        return self.grid_bins + self.path_points + self.envelope_points


class RecordView:
    """A scan record's figure, fed its rows block by block (bounded state).

    Parameters
    ----------
    kind : str
        ``scan``, ``track``, ``contour``, ``raster`` (what the record is).
    title : str
        The figure's title (the file's name).
    pixel_size_nm : float
        The sample's pixel (the first grid bins are an eighth of it).
    level_nm : float or None
        A contour's level (its right panel shows z - c).
    raster : ((x0, y0, x1, y1), lines), optional
        A raster's region and line count: its measured image is drawn on bins of the line
        spacing.
    """

    def __init__(
        self,
        kind: str,
        *,
        title: str,
        pixel_size_nm: float | None = None,
        level_nm: float | None = None,
        raster: tuple[tuple[float, float, float, float], int] | None = None,
        grid_bins: int = 200,
    ) -> None:
        self.kind = kind
        self.title = title
        px = pixel_size_nm if pixel_size_nm and math.isfinite(pixel_size_nm) else 8.0
        if raster is not None:  # the raster's own image: bins of its line spacing
            (x0, y0, x1, y1), lines = raster
            spacing = (y1 - y0) / max(lines, 1)
            n = min(512, math.ceil(max(x1 - x0, y1 - y0) / spacing))
            self.grid = HeightGrid(n, bin_nm=spacing, origin_nm=(x0, y0))
        else:
            self.grid = HeightGrid(grid_bins, bin_nm=px / 8.0)
        self.path = PathSample()
        self.z_t = Envelope()
        self.level_nm = level_nm
        self.rows = 0
        self.seed: tuple[float, float] | None = None

    def add(self, block: np.ndarray) -> None:
        """Add rows (ROW order)."""
        if not block.shape[0]:
            return
        if self.seed is None:
            self.seed = (float(block[0, COL_X_NM]), float(block[0, COL_Y_NM]))
        self.rows += block.shape[0]
        self.grid.add(block[:, COL_X_NM], block[:, COL_Y_NM], block[:, COL_Z_NM])
        self.path.add(block)
        self.z_t.add(block[:, COL_T_S], block[:, COL_Z_NM])

    # -- drawing ------------------------------------------------------------------------------

    def _region(self, pad_frac: float = 0.08) -> tuple[float, float, float, float]:
        pts = np.concatenate((self.path.kept, self.path.recent))
        if not pts.size:
            return self.grid.extent_nm
        x, y = pts[:, 1], pts[:, 2]
        ok = np.isfinite(x) & np.isfinite(y)
        if not ok.any():
            return self.grid.extent_nm
        x0, x1, y0, y1 = x[ok].min(), x[ok].max(), y[ok].min(), y[ok].max()
        side = max(x1 - x0, y1 - y0, 4.0 * self.grid.bin_nm)
        pad = pad_frac * side
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        h = 0.5 * side + pad
        return (cx - h, cx + h, cy - h, cy + h)

    def draw(
        self,
        fig: Figure,
        state: TailState | None = None,
        *,
        live: bool = False,
        sample: Topography | None = None,
        note: str = "",
    ) -> Frame:
        """Draw the figure into ``fig`` (cleared first); what it drew.

        ``live``: the measured image and the latest path (a frame of ``--follow``); else the
        whole path over ``sample`` (when given; else over the measured image) with what the
        end of the record holds (``state``: lock, extras).
        """
        fig.clear()
        left, right = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.1, 1]})
        region = self._region()
        extras = state.extras if state is not None else {}
        lock = state.lock if state is not None else None
        raster = self.kind == "raster"
        if sample is not None and not live and not raster:
            im = style.show_image(left, sample.height_nm, sample.extent_nm)
            unit = (
                "nm"
                if sample.metadata.get("height_is_length", True)
                else str(sample.metadata.get("z_units_in_file", ""))
            )
            fig.colorbar(im, ax=left, label=style.height_label(unit), shrink=0.85)
            bins, no_data = int(sample.height_nm.size), False
        else:
            img = self.grid.image()
            im = style.show_image(left, img, self.grid.extent_nm, hatch=not live)
            fig.colorbar(im, ax=left, label="measured " + style.height_label(), shrink=0.85)
            bins, no_data = int(img.size), bool(np.isnan(img).any())
        path = self.path.recent if live else self.path.kept
        if raster and not live:
            path = path[:0]  # the image is the picture: the lines would cover it
            region = self.grid.extent_nm
        follow = int(extras.get("contour", {}).get("follow_first_row", -1))
        if self.kind == "contour" and follow >= 0 and not live:
            before = path[:, 0] <= follow
            left.plot(path[before, 1], path[before, 2], color=style.TIP, lw=0.6,
                      label="climb, approach, probe")  # fmt: skip
            left.plot(path[~before, 1], path[~before, 2], color="tab:blue", lw=0.6,
                      label="following the contour")  # fmt: skip
        elif path.size:
            left.plot(path[:, 1], path[:, 2], color=style.TIP, lw=0.6,
                      label="tip (latest)" if live else "tip (measured)")  # fmt: skip
        if self.seed is not None:
            left.plot(*self.seed, "o", color=style.SEED, ms=5, label="seed")
        if live and self.path.recent.size:
            left.plot(self.path.recent[-1, 1], self.path.recent[-1, 2], "o", mfc="none",
                      mec="white", ms=8, mew=1.5, label="tip now")  # fmt: skip
        self._extras(left, extras)
        if lock is not None:
            u = lock.get("uncertainty_nm", math.nan)
            lx, ly = lock.get("x_nm", math.nan), lock.get("y_nm", math.nan)  # a damaged record
            left.plot(lx, ly, "x", color=style.LOCK, ms=10, mew=2,
                      label=f"lock ({lx:.1f}, {ly:.1f}) nm +- {u:.2g}")  # fmt: skip
        style.view(left, *region)
        style.no_data_legend(left, needed=no_data, loc="lower left")
        env = self._right(right, extras, lock, live)
        status = (
            "being written"
            if state is None or state.writer == "live"
            else (state.exit_status or "no exit status (writer gone)")
        )
        fig.suptitle(
            f"{self.title}: {self.kind}, {self.rows:,} samples, {status}"
            + (f"\n{note}" if note else ""),
            fontsize=style.FONT_TITLE,
        )
        return Frame(bins, int(path.shape[0]), env)

    def _extras(self, ax: Axes, extras: dict[str, dict[str, Any]]) -> None:
        contour = extras.get("contour", {})
        if "x_nm" in contour and np.size(contour["x_nm"]):
            xs, ys = np.asarray(contour["x_nm"]), np.asarray(contour["y_nm"])
            if contour.get("closed"):
                xs, ys = np.append(xs, xs[0]), np.append(ys, ys[0])
            ax.plot(xs, ys, "--", color=style.LOCK, lw=1.0,
                    label=f"reported contour at {contour.get('level_nm', math.nan):.4g} nm")  # fmt: skip
        track = extras.get("track", {})
        if "pos_x_nm" in track and np.size(track["pos_x_nm"]):
            ax.plot(track["pos_x_nm"], track["pos_y_nm"], ".-", color="tab:orange", ms=4,
                    lw=0.8, label="tracked centre")  # fmt: skip
        features = extras.get("features", {})  # explore's table
        if "x_nm" in features and np.size(features["x_nm"]):
            ax.plot(features["x_nm"], features["y_nm"], "o", mfc="none", mec=style.LOCK, ms=9,
                    mew=1.2, label=f"features ({np.size(features['x_nm'])})")  # fmt: skip

    def _right(
        self, ax: Axes, extras: dict[str, dict[str, Any]], lock: dict[str, float] | None, live: bool
    ) -> int:
        track = extras.get("track", {})
        if not live and "pos_t_s" in track and np.size(track["pos_t_s"]):
            t = np.asarray(track["pos_t_s"])
            for name, colour in (("vx", "tab:red"), ("vy", "tab:blue")):
                v = np.asarray(track[f"{name}_nm_s"])
                se = np.asarray(track[f"{name}_se_nm_s"])
                ax.plot(t, v, "o-", color=colour, ms=3, label=f"drift {name[1]}")
                ax.fill_between(t, v - 2 * se, v + 2 * se, color=colour, alpha=0.2)
            ax.axhline(0.0, color="0.5", lw=0.6)
            ax.set_xlabel("t (s)")
            ax.set_ylabel("drift estimate (nm/s), +- 2 s.e.")
            ax.set_title("drift measured by the tracker", fontsize=style.FONT_TITLE)
            ax.legend(fontsize=style.FONT_SMALL)
            return 2 * t.size
        contour = extras.get("contour", {})
        level = contour.get("level_nm", self.level_nm)
        follow = int(contour.get("follow_first_row", -1))
        if not live and follow >= 0 and level is not None:
            # the level error along the path since following began (not against the tick:
            # the probe's dwell has identical set-points, which gave a blank figure)
            p = self.path.kept[self.path.kept[:, 0] >= follow]
            s0 = p[0, 5] if p.size else 0.0
            ax.plot(p[:, 5] - s0, p[:, 3] - level, lw=0.5, color="tab:blue")
            a, b = int(contour.get("loop_first_row", -1)), int(contour.get("loop_end_row", -1))
            if 0 <= a < b:
                span = p[(p[:, 0] >= a) & (p[:, 0] < b), 5] - s0
                if span.size:
                    ax.axvspan(span[0], span[-1], color="0.9", label="the loop")
            ax.axhline(0.0, color="0.5", lw=0.6)
            ax.set_xlabel("path since following began (nm)")
            ax.set_ylabel("z - c (nm)")
            rms = contour.get("level_error_rms_nm", math.nan)
            ax.set_title(f"level error: rms {rms:.3g} nm over the loop", fontsize=style.FONT_TITLE)
            ax.legend(fontsize=style.FONT_SMALL)
            return int(p.shape[0])
        e = self.z_t
        if e.x.size:
            ax.fill_between(e.x, e.lo, e.hi, color="tab:blue", lw=0.6, alpha=0.8, step="post")
        if level is not None:
            ax.axhline(level, color=style.LOCK, lw=0.8, ls="--", label=f"level {level:.4g} nm")
        if lock is not None and math.isfinite(lock.get("t_lock_s", math.nan)):
            ax.axvline(lock["t_lock_s"], color=style.LOCK, lw=0.8, label="lock")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("height under the tip (nm)")
        per = f"min-max of {e.per} samples" if e.per > 1 else "every sample"
        ax.set_title(f"measured height ({per})", fontsize=style.FONT_TITLE)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=style.FONT_SMALL)
        return e.points


def sample_figure(topo: Topography, *, title: str = "", ax: Axes | None = None) -> Figure:
    """A topography in Gwyddion's view, its height colour bar; into ``ax`` when given."""
    if ax is None:
        fig = style.new_figure(5.6, 4.8)
        ax = fig.subplots()
    else:
        fig = ax.get_figure()  # type: ignore[assignment]
    unit = (
        "nm"
        if topo.metadata.get("height_is_length", True)
        else str(topo.metadata.get("z_units_in_file", ""))
    )
    im = style.show_image(ax, topo.height_nm, topo.extent_nm)
    fig.colorbar(im, ax=ax, label=style.height_label(unit), shrink=0.85)
    if title:
        ax.set_title(title, fontsize=style.FONT_TITLE)
    return fig


def path_figure(
    x_nm: np.ndarray,
    y_nm: np.ndarray,
    lock: dict[str, float] | None,
    *,
    sample: Topography | None = None,
    title: str = "",
    ax: Axes | None = None,
) -> Figure:
    """The tip's path (over the sample's image when given, around the path), the seed and the
    lock, each in the legend; into ``ax`` when given."""
    if ax is None:
        fig = style.new_figure(5.6, 4.8)
        ax = fig.subplots()
    else:
        fig = ax.get_figure()  # type: ignore[assignment]
    x, y = np.asarray(x_nm), np.asarray(y_nm)
    if sample is not None:
        im = style.show_image(ax, sample.height_nm, sample.extent_nm)
        fig.colorbar(im, ax=ax, label=style.height_label(), shrink=0.85)
    ax.plot(x, y, color=style.TIP, lw=0.8, label="tip path")
    if x.size:
        ax.plot(x[0], y[0], "o", color=style.SEED, label="seed")
    if lock is not None:
        u = lock.get("uncertainty_nm", math.nan)
        ax.plot(lock.get("x_nm", math.nan), lock.get("y_nm", math.nan), "x", color=style.LOCK,
                ms=10, mew=2, label=f"lock +- {u:.2g} nm")  # fmt: skip
    if x.size:
        span = max(float(np.ptp(x)), float(np.ptp(y)), 1e-9)
        pad = max(5.0 * sample.pixel_size_nm if sample is not None else 0.0, 0.1 * span)
        cx, cy, h = 0.5 * (x.min() + x.max()), 0.5 * (y.min() + y.max()), 0.5 * span + pad
        style.view(ax, cx - h, cx + h, cy - h, cy + h)
    else:
        ax.set_xlabel(style.X_LABEL)
        ax.set_ylabel(style.Y_LABEL)
    if title:
        ax.set_title(title, fontsize=style.FONT_TITLE)
    ax.legend(loc="best", fontsize=style.FONT_SMALL)
    return fig


def map_figure(
    image_nm: np.ndarray,
    valid: np.ndarray,
    extent_nm: tuple[float, float, float, float],
    *,
    title: str = "",
    ax: Axes | None = None,
) -> Figure:
    """A reconstructed map, its pixels without data "no data" (grey, hatched, in the legend);
    into ``ax`` when given."""
    if ax is None:
        fig = style.new_figure(6.4, 5.4)
        ax = fig.subplots()
    else:
        fig = ax.get_figure()  # type: ignore[assignment]
    im = style.show_image(ax, image_nm, extent_nm, valid=valid)
    fig.colorbar(im, ax=ax, label=style.height_label(), shrink=0.85)
    style.no_data_legend(ax, needed=not bool(np.asarray(valid).all()), loc="lower left")
    if title:
        ax.set_title(title, fontsize=style.FONT_TITLE)
    return fig
