"""The look of every figure spm-scan draws: colour maps, labels, the "no data" mark, and
images in Gwyddion's view.

Figures are made with matplotlib's object API (:class:`matplotlib.figure.Figure`), never
through ``pyplot``: the caller's backend and global settings are left as they are.

Images in Gwyddion's view.  Every reader puts the image in Gwyddion's frame (row 0 at the
top, ``y`` growing down the rows; docs/readers.md, "Coordinates"), and :func:`show_image`
draws it that way: row 0 at the top and the ``y`` axis pointing down, so an image, a path over
it and the coordinates read off the axes look as they do in Gwyddion.  :func:`view` sets the
limits of a spatial axes in the same orientation.

No data.  Pixels without data (a map's invalid pixels, the region a scan never reached) are
drawn in :data:`NO_DATA`, a mid grey that none of the colour maps below takes (afmhot runs
from black through red and yellow to white, RdBu through blue and red), hatched, with a
legend entry (:func:`no_data_legend`): never white, the top of afmhot.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.colors import Colormap
    from matplotlib.figure import Figure
    from matplotlib.image import AxesImage

__all__ = [
    "HEIGHT_CMAP",
    "NO_DATA",
    "NO_DATA_HATCH",
    "SIGNED_CMAP",
    "X_LABEL",
    "Y_LABEL",
    "colormap",
    "height_label",
    "new_figure",
    "no_data_legend",
    "show_image",
    "view",
]

HEIGHT_CMAP = "afmhot"
"""Heights (images, maps, the surface under a path)."""
SIGNED_CMAP = "RdBu_r"
"""Signed differences (reconstruction minus truth), drawn with symmetric limits."""
MAGNITUDE_CMAP = "gray"
"""Magnitudes that are not heights (the paper's |grad S| map)."""
METRIC_CMAPS = {"rate": "viridis", "error": "magma_r", "path": "cividis_r"}
"""A sweep's heat maps: lock rate, error, path."""

NO_DATA = (0.55, 0.55, 0.55)
"""The colour of a pixel without data: a grey no colour map here takes."""
NO_DATA_HATCH = "////"

X_LABEL = "x (nm)"
Y_LABEL = "y (nm)"

TIP = "tab:cyan"
"""The tip's path."""
SEED = "tab:blue"
LOCK = "magenta"
TRUTH = "lime"
FONT_SMALL = 7
FONT_TITLE = 9


def height_label(unit: str = "nm") -> str:
    """The colour bar's label of a height image (``height (nm)``; a non-length channel's own
    unit, e.g. ``height (Hz)``)."""
    return f"height ({unit})"


def new_figure(width_in: float, height_in: float, *, dpi: int = 110) -> Figure:
    """A figure whose layout keeps every label inside it (constrained layout)."""
    from matplotlib.figure import Figure

    return Figure(figsize=(width_in, height_in), dpi=dpi, layout="constrained")


def colormap(name: str) -> Colormap:
    """The named colour map with :data:`NO_DATA` for NaN pixels."""
    import matplotlib

    return matplotlib.colormaps[name].with_extremes(bad=NO_DATA)


def view(ax: Axes, x0: float, x1: float, y0: float, y1: float) -> None:
    """Show ``x0..x1``, ``y0..y1`` (nm) in Gwyddion's orientation: y pointing down, equal
    scales."""
    ax.set_xlim(x0, x1)
    ax.set_ylim(y1, y0)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(X_LABEL)
    ax.set_ylabel(Y_LABEL)


def show_image(
    ax: Axes,
    image: np.ndarray,
    extent_nm: Sequence[float],
    *,
    cmap: str = HEIGHT_CMAP,
    vmin: float | None = None,
    vmax: float | None = None,
    valid: np.ndarray | None = None,
    interpolation: str = "nearest",
    hatch: bool = True,
) -> AxesImage:
    """Draw an image in Gwyddion's view: row 0 at the top, y pointing down.

    Parameters
    ----------
    ax : Axes
    image : ndarray, shape (ny, nx)
        Row 0 at the smallest y (the project's frame); NaN where there is no data.
    extent_nm : (x0, x1, y0, y1)
        The image's edges, nm (``Topography.extent_nm``).
    cmap, vmin, vmax
        Colour map name and limits.
    valid : ndarray of bool, shape (ny, nx), optional
        Pixels holding data; the others are drawn as "no data" (:data:`NO_DATA`, hatched),
        as are NaN pixels.
    hatch : bool
        Hatch the "no data" pixels (the grey alone when False: a live view's sparse grid).

    Returns
    -------
    AxesImage
        For a colour bar.
    """
    x0, x1, y0, y1 = (float(v) for v in extent_nm)
    img = np.asarray(image, dtype=np.float64)
    missing = ~np.isfinite(img)
    if valid is not None:
        missing |= ~np.asarray(valid, dtype=bool)
        img = np.where(missing, np.nan, img)
    im = ax.imshow(
        img,
        origin="upper",
        extent=(x0, x1, y1, y0),
        cmap=colormap(cmap),
        vmin=vmin,
        vmax=vmax,
        interpolation=interpolation,
    )
    if hatch and missing.any() and missing.size <= HATCH_MAX_PIXELS:
        _hatch(ax, missing, (x0, x1, y0, y1))
    view(ax, x0, x1, y0, y1)
    return im


HATCH_MAX_PIXELS = 512 * 512
"""Larger images get the grey alone (hatching follows every pixel's edges: 4 points each)."""


def _hatch(ax: Axes, missing: np.ndarray, extent: tuple[float, float, float, float]) -> None:
    """Hatch the pixels of ``missing`` along their edges (a contour of the mask sampled just
    inside each pixel's edges, so it follows them)."""
    x0, x1, y0, y1 = extent
    ny, nx = missing.shape

    def inside_edges(a: float, b: float, n: int) -> np.ndarray:
        edges = np.linspace(a, b, n + 1)
        eps = 1e-3 * (b - a) / n
        return np.column_stack((edges[:-1] + eps, edges[1:] - eps)).ravel()

    ax.contourf(
        inside_edges(x0, x1, nx),
        inside_edges(y0, y1, ny),
        np.kron(missing.astype(float), np.ones((2, 2))),
        levels=[0.5, 1.5],
        colors="none",
        hatches=[NO_DATA_HATCH],
    )


def no_data_legend(ax: Axes, *, needed: bool = True, **legend: Any) -> None:
    """``ax``'s legend, with a "no data" entry (grey, hatched) when ``needed`` (the panel has
    pixels without data)."""
    from matplotlib.patches import Patch

    handles, labels = ax.get_legend_handles_labels()
    if needed:
        handles.append(
            Patch(facecolor=NO_DATA, hatch=NO_DATA_HATCH, edgecolor="0.3", label="no data")
        )
        labels.append("no data")
    if not handles:
        return
    legend.setdefault("fontsize", FONT_SMALL)
    ax.legend(handles, labels, **legend)
