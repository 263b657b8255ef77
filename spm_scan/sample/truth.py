"""Ground truth of a simulated sample: its prominent extrema.  For evaluation only.

The controller never calls this module: it is what reports and the demo compare the scans
against.  An extremum is *prominent* when its dynamic (the 2-D prominence: how far one must
descend from a maximum before reaching higher ground) is at least ``prominence_nm``; the
h-maxima transform (:func:`skimage.morphology.h_maxima`) finds exactly those.  Each one is
refined to sub-pixel on the continuous surface by Newton steps on the spline's analytic
gradient and Hessian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from skimage.morphology import h_maxima

from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.base.units import pixel_to_xy, xy_to_pixel
from spm_scan.sample.surface import Surface
from spm_scan.sample.topography import Topography

__all__ = [
    "Extremum",
    "basin_at",
    "basin_labels",
    "near_watershed",
    "prominent_extrema",
    "refine_extremum",
    "steepest_ascent",
    "steepest_ascents",
    "true_contour",
]


@dataclass(frozen=True, kw_only=True)
class Extremum:
    """A ground-truth extremum of a sample surface.

    Attributes
    ----------
    x_nm, y_nm : float
        Sub-pixel position on the continuous surface.
    z_nm : float
        Height there.
    prominence_nm : float
        Its dynamic (at least the threshold it was found with).
    kind : str
        ``max`` or ``min``.
    """

    x_nm: float
    y_nm: float
    z_nm: float
    prominence_nm: float
    kind: str


def refine_extremum(
    surface: Surface,
    x_nm: float,
    y_nm: float,
    *,
    kind: str = "max",
    max_step_nm: float | None = None,
    iterations: int = 50,
) -> tuple[float, float, bool]:
    """Newton refinement of a stationary point of the surface from ``(x, y)``.

    Steps are capped at ``max_step_nm`` (default: a tenth of the surface's span) and must
    keep the Hessian of the right sign; returns ``(x, y, converged)``.
    """
    x0, x1, y0, y1 = surface.bounds_nm
    cap = max_step_nm if max_step_nm is not None else 0.1 * max(x1 - x0, y1 - y0)
    sign = 1.0 if kind == "max" else -1.0
    x, y = float(x_nm), float(y_nm)
    for _ in range(iterations):
        d = surface.derivatives(np.array([x]), np.array([y]))[:, 0] * sign
        if not np.isfinite(d[0]):
            return x, y, False
        g = np.array([d[1], d[2]])
        h = np.array([[d[3], d[4]], [d[4], d[5]]])
        if np.linalg.eigvalsh(h).max() >= 0:  # not locally concave: gradient step instead
            step = g / (np.linalg.norm(h) + 1e-12)
        else:
            step = -np.linalg.solve(h, g)
        n = float(np.hypot(*step))
        if n > cap:
            step *= cap / n
        x, y = x + float(step[0]), y + float(step[1])
        if n < 1e-9 * max(1.0, cap):
            return x, y, True
    return x, y, False


def prominent_extrema(
    topo: Topography,
    surface: Surface,
    *,
    prominence_nm: float,
    kind: str = "max",
    border_px: int = 3,
) -> list[Extremum]:
    """Prominent extrema of a sample, refined on its continuous surface, most prominent first.

    Parameters
    ----------
    topo : Topography
        The (preprocessed) image the surface was built from.
    surface : Surface
        Its continuous surface.
    prominence_nm : float
        Minimum dynamic, nm (the threshold is part of what a report states).
    kind : str
        ``max`` or ``min``.
    border_px : int
        Extrema closer than this to the image border are left out (their basin is cut).
    """
    check_positive("prominence_nm", prominence_nm)
    if kind not in ("max", "min"):
        raise ConfigError(f"kind: expected 'max' or 'min', got {kind!r}")
    h = topo.height_nm if kind == "max" else -topo.height_nm
    labels, n = ndimage.label(h_maxima(h, prominence_nm))
    ny, nx = h.shape
    seeds = []
    for sl, lab in zip(ndimage.find_objects(labels), range(1, n + 1), strict=True):
        ii, jj = np.nonzero(labels[sl] == lab)
        k = int(np.argmax(h[sl][ii, jj]))
        seeds.append((int(ii[k]) + sl[0].start, int(jj[k]) + sl[1].start))
    dyn = dynamics(h, seeds)
    out: list[Extremum] = []
    for (i, j), prom in zip(seeds, dyn, strict=True):
        if min(i, j, ny - 1 - i, nx - 1 - j) < border_px:
            continue
        x0, y0 = pixel_to_xy(i, j, topo.pixel_size_nm, topo.origin_nm)
        x, y, ok = refine_extremum(
            surface, float(x0), float(y0), kind=kind, max_step_nm=topo.pixel_size_nm
        )
        if not ok or math.hypot(x - x0, y - y0) > 2 * topo.pixel_size_nm:
            continue
        z = float(surface.height_nm(np.array([x]), np.array([y]))[0])
        out.append(Extremum(x_nm=x, y_nm=y, z_nm=z, prominence_nm=float(prom), kind=kind))
    out.sort(key=lambda e: -e.prominence_nm)
    return out


def dynamics(h: np.ndarray, peaks: list[tuple[int, int]], levels: int = 256) -> np.ndarray:
    """Dynamic (2-D prominence) of each peak pixel, to ``range / levels`` resolution.

    Flooding from the top: at each level the superlevel set ``h >= level`` is labelled
    (8-connected, as :func:`skimage.morphology.h_maxima` finds the peaks: a diagonal ridge is
    one ridge); a peak's dynamic is its height minus the highest level at which its
    component also holds a higher peak.  The highest peak's dynamic is its height above the
    image minimum.
    """
    if not peaks:
        return np.zeros(0)
    z = np.array([h[i, j] for i, j in peaks])
    lo = float(h.min())
    dyn = z - lo
    open_ = np.ones(len(peaks), bool)
    rows = np.array([p[0] for p in peaks])
    cols = np.array([p[1] for p in peaks])
    for level in np.linspace(float(h.max()), lo, levels)[1:]:
        lab, _ = ndimage.label(h >= level, structure=np.ones((3, 3), bool))
        comp = lab[rows, cols]
        for k in np.flatnonzero(open_ & (comp > 0)):
            same = (comp == comp[k]) & (z > z[k])
            if same.any():
                dyn[k] = z[k] - level
                open_[k] = False
        if not open_[np.argsort(-z)[1:]].any():
            break
    return dyn


# --------------------------------------------------------------------------------------
# truth (evaluation only): which extremum's basin a point lies in
# --------------------------------------------------------------------------------------
def steepest_ascent(
    surface: Surface,
    x_nm: float,
    y_nm: float,
    *,
    step_nm: float,
    kind: str = "max",
    max_steps: int = 20_000,
) -> tuple[float, float]:
    """Where steepest ascent (descent for ``kind="min"``) on the continuous surface from
    ``(x, y)`` ends: steps of ``step_nm`` along the gradient, each accepted only if it climbs
    (else halved, down to a thousandth of ``step_nm``: along a ridge the gradient swings from
    side to side), then Newton (:func:`refine_extremum`) within a step of the end.  NaN if it
    leaves the surface."""
    ex, ey = steepest_ascents(
        surface, np.array([float(x_nm)]), np.array([float(y_nm)]), step_nm=step_nm, kind=kind,
        max_steps=max_steps,
    )  # fmt: skip
    x, y = float(ex[0]), float(ey[0])
    if not (math.isfinite(x) and math.isfinite(y)):
        return math.nan, math.nan
    rx, ry, ok = refine_extremum(surface, x, y, kind=kind, max_step_nm=step_nm)
    if ok and math.hypot(rx - x, ry - y) <= 2.0 * step_nm:
        return rx, ry
    return x, y


def basin_labels(topo: Topography, *, resolvable_nm: float, kind: str = "max") -> np.ndarray:
    """The basins of the extrema an instrument can tell apart, ``(ny, nx)`` int labels.

    An extremum whose dynamic is below ``resolvable_nm`` (a few times the height noise: two
    maxima whose saddle lies less than the noise below the lower cannot be told apart by any
    measurement at that noise) is merged into the basin it drains into: a watershed of the
    image from the h-maxima of that depth (:func:`skimage.morphology.h_maxima`).  Two points
    lie in the same basin when their labels are equal.
    """
    from skimage.segmentation import watershed

    check_positive("resolvable_nm", resolvable_nm)
    h = topo.height_nm if kind == "max" else -topo.height_nm
    markers, _ = ndimage.label(h_maxima(h, resolvable_nm))
    return np.asarray(watershed(-h, markers))


def basin_at(labels: np.ndarray, topo: Topography, x_nm: float, y_nm: float) -> int:
    """The basin label of the pixel holding ``(x, y)`` (-1 for a point off the image or NaN)."""
    if not (math.isfinite(x_nm) and math.isfinite(y_nm)):
        return -1
    i, j = xy_to_pixel(x_nm, y_nm, topo.pixel_size_nm, topo.origin_nm)
    i, j = int(np.rint(i)), int(np.rint(j))
    if not (0 <= i < labels.shape[0] and 0 <= j < labels.shape[1]):
        return -1
    return int(labels[i, j])


def steepest_ascents(
    surface: Surface,
    x_nm: np.ndarray,
    y_nm: np.ndarray,
    *,
    step_nm: float,
    kind: str = "max",
    max_steps: int = 20_000,
) -> tuple[np.ndarray, np.ndarray]:
    """The walk of :func:`steepest_ascent` from many starts at once (its accepted-or-halved
    steps, without its final Newton refinement: each ends within a step of its extremum, inside
    the pixels of its basin).  NaN where the ascent leaves the surface or its gradient is not
    finite."""
    sign = 1.0 if kind == "max" else -1.0
    x = np.array(x_nm, float).ravel()
    y = np.array(y_nm, float).ravel()
    d = surface.derivatives(x, y)[:3] * sign
    z, gx, gy = d[0].copy(), d[1].copy(), d[2].copy()
    h = np.full(x.shape, float(step_nm))
    active = np.isfinite(z)
    for _ in range(max_steps):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        n = np.hypot(gx[idx], gy[idx])
        bad = idx[~np.isfinite(n)]
        x[bad] = y[bad] = np.nan
        moving = n > 0
        active[idx[~moving]] = False
        idx, n = idx[moving], n[moving]
        xn = x[idx] + h[idx] * gx[idx] / n
        yn = y[idx] + h[idx] * gy[idx] / n
        inside = np.asarray(surface.contains(xn, yn), bool)
        off = idx[~inside]
        x[off] = y[off] = np.nan
        active[off] = False
        idx, xn, yn = idx[inside], xn[inside], yn[inside]
        if idx.size == 0:
            continue
        dn = surface.derivatives(xn, yn)[:3] * sign
        up = dn[0] > z[idx]
        u = idx[up]
        x[u], y[u], z[u], gx[u], gy[u] = xn[up], yn[up], dn[0, up], dn[1, up], dn[2, up]
        h[u] = np.minimum(2.0 * h[u], step_nm)
        down = idx[~up]
        h[down] *= 0.5
        active[down[h[down] < 1e-3 * step_nm]] = False
    return x, y


def near_watershed(
    surface: Surface,
    topo: Topography,
    labels: np.ndarray,
    x_nm: np.ndarray,
    y_nm: np.ndarray,
    *,
    radius_nm: float,
    directions: int = 16,
    kind: str = "max",
) -> np.ndarray:
    """Whether each point lies within ``radius_nm`` of its basin's watershed: a steepest ascent
    from one of ``directions`` points on the circle of that radius around it ends in another
    basin of ``labels`` (:func:`basin_labels`) than the ascent from the point itself."""
    check_positive("radius_nm", radius_nm)
    x = np.asarray(x_nm, float).ravel()
    y = np.asarray(y_nm, float).ravel()
    a = 2.0 * np.pi * np.arange(directions) / directions
    sx = np.concatenate([x[:, None], x[:, None] + radius_nm * np.cos(a)], axis=1)
    sy = np.concatenate([y[:, None], y[:, None] + radius_nm * np.sin(a)], axis=1)
    step = 0.05 * float(topo.pixel_size_nm)
    ex, ey = steepest_ascents(surface, sx, sy, step_nm=step, kind=kind)
    lab = np.array([basin_at(labels, topo, u, v) for u, v in zip(ex, ey, strict=True)])
    lab = lab.reshape(sx.shape)
    return np.asarray((lab[:, 1:] != lab[:, :1]).any(axis=1))


# --------------------------------------------------------------------------------------
# truth (evaluation only): the contour of the continuous surface
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class TrueContour:
    """A contour of the continuous surface (nm), from ``skimage.measure.find_contours``."""

    x_nm: np.ndarray
    y_nm: np.ndarray
    closed: bool
    grid_step_nm: float


def true_contour(
    surface: Surface,
    level_nm: float,
    x_nm: np.ndarray,
    y_nm: np.ndarray,
    *,
    step_nm: float,
    margin_nm: float,
) -> TrueContour | None:
    """The surface's contour at ``level_nm`` nearest to a traced polyline (None: none there).

    The surface is sampled every ``step_nm`` over the polyline's bounding box grown by
    ``margin_nm`` (clipped to the surface); ``find_contours`` runs on those samples and
    grid indices become nm with :func:`spm_scan.base.units.pixel_to_xy`; the contour with the
    smallest mean distance to the polyline is returned.
    """
    from scipy.spatial import cKDTree
    from skimage.measure import find_contours

    check_positive("step_nm", step_nm)
    bx0, bx1, by0, by1 = surface.bounds_nm
    x0 = max(bx0, float(np.min(x_nm)) - margin_nm)
    x1 = min(bx1, float(np.max(x_nm)) + margin_nm)
    y0 = max(by0, float(np.min(y_nm)) - margin_nm)
    y1 = min(by1, float(np.max(y_nm)) + margin_nm)
    gx, gy = surface.grid(step_nm, (x0, x1, y0, y1))
    z = surface.height_nm(gx, gy)
    if not np.isfinite(z).all() or z.shape[0] < 2 or z.shape[1] < 2:
        return None
    found = find_contours(z, level_nm)
    if not found:
        return None
    # grid (row, col) -> nm: grid point (0, 0) is at (x0, y0), i.e. pixel centres of a
    # raster of pixel size step_nm whose origin is half a step before it
    origin = (x0 - 0.5 * step_nm, y0 - 0.5 * step_nm)
    tree = cKDTree(np.column_stack([x_nm, y_nm]))
    best, best_d = None, math.inf
    for c in found:
        cx, cy = pixel_to_xy(c[:, 0], c[:, 1], step_nm, origin)
        d = float(tree.query(np.column_stack([cx, cy]))[0].mean())
        if d < best_d:
            best, best_d = (np.asarray(cx), np.asarray(cy), c), d
    assert best is not None
    cx, cy, c = best
    closed = bool(np.allclose(c[0], c[-1]))
    if closed:
        cx, cy = cx[:-1], cy[:-1]
    return TrueContour(x_nm=cx, y_nm=cy, closed=closed, grid_step_nm=step_nm)
