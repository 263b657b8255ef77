"""What every method shares: validated samples, the valid mask, the least-squares plane.

The valid-mask rule (within ``max_gap_nm`` of a sample; the triangulation methods also need the
convex hull) is the package docstring's.
"""

from __future__ import annotations

import logging
import math
import numbers
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from reconstruction.grid._gridspec import GridSpec
from spm_scan.base.errors import ConfigError

__all__ = ["DEFAULT_MAX_GAP_PX", "distance_to_samples"]

logger = logging.getLogger("reconstruction.grid")  # the public face's name, as before the split

DEFAULT_MAX_GAP_PX = 3.0
"""Default ``max_gap_nm`` in pixels: a pixel is valid within this distance of a sample."""

_MIN_SAMPLES = {"nearest": 3, "linear": 3, "cubic": 4, "rbf": 3, "biharmonic": 3, "kriging": 3}


def _as_1d(name: str, value: Any) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{name}: expected a 1-D array of numbers, got {type(value).__name__}"
        ) from None
    if arr.ndim != 1:
        raise ConfigError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    return arr


def _samples(
    x_nm: Any, y_nm: Any, z_nm: Any, min_samples: int, method: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated samples: 1-D, equal length, finite; non-finite z dropped; duplicates merged.

    Samples at exactly the same position are replaced by one sample holding their mean
    height (an interpolating method could not honour two heights at one point).
    """
    x = _as_1d("x_nm", x_nm)
    y = _as_1d("y_nm", y_nm)
    z = _as_1d("z_nm", z_nm)
    if not (x.size == y.size == z.size):
        raise ConfigError(
            f"x_nm, y_nm, z_nm: expected equal lengths, got {x.size}, {y.size}, {z.size}"
        )
    for name, arr in (("x_nm", x), ("y_nm", y)):
        bad = ~np.isfinite(arr)
        if bad.any():
            raise ConfigError(
                f"{name}: expected finite positions, got {int(bad.sum())} non-finite value(s) "
                f"(first at index {int(np.flatnonzero(bad)[0])})"
            )
    keep = np.isfinite(z)
    if not keep.all():
        logger.warning(
            "reconstruction: dropped %d of %d samples with non-finite z_nm",
            int((~keep).sum()),
            z.size,
        )
        x, y, z = x[keep], y[keep], z[keep]
    if x.size:
        xy, inverse, counts = np.unique(
            np.column_stack([x, y]), axis=0, return_inverse=True, return_counts=True
        )
        if xy.shape[0] < x.size:
            logger.info(
                "reconstruction: merged %d samples at repeated positions into their mean",
                x.size - xy.shape[0],
            )
            inverse = inverse.ravel()
            z = np.bincount(inverse, weights=z, minlength=xy.shape[0]) / counts
            x, y = xy[:, 0].copy(), xy[:, 1].copy()
    if x.size < min_samples:
        raise ConfigError(
            f"samples: method {method!r} needs at least {min_samples} samples with finite "
            f"z_nm, got {x.size}"
        )
    return x, y, z


def _max_gap(max_gap_nm: float | None, grid: GridSpec) -> float:
    if max_gap_nm is None:
        return DEFAULT_MAX_GAP_PX * grid.pixel_size_nm
    try:
        value = float(max_gap_nm)
    except (TypeError, ValueError):
        raise ConfigError(f"max_gap_nm: expected a number > 0, got {max_gap_nm!r}") from None
    if not value > 0:  # also rejects NaN; inf means "no distance limit"
        raise ConfigError(f"max_gap_nm: expected a number > 0 (inf allowed), got {max_gap_nm!r}")
    return value


def _integer(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ConfigError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return int(value)


def distance_to_samples(x_nm: Any, y_nm: Any, grid: GridSpec) -> np.ndarray:
    """Distance from every pixel centre to the nearest sample.

    Parameters
    ----------
    x_nm, y_nm : array_like, shape (n,)
        Sample positions, nm (finite).
    grid : GridSpec
        The pixels.

    Returns
    -------
    ndarray, shape (ny, nx)
        Distance in nm.
    """
    x = _as_1d("x_nm", x_nm)
    y = _as_1d("y_nm", y_nm)
    if x.size != y.size or x.size == 0 or not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ConfigError("x_nm, y_nm: expected non-empty finite arrays of equal length")
    tree = cKDTree(np.column_stack([x, y]))
    gx, gy = grid.centres()
    d, _ = tree.query(np.column_stack([gx.ravel(), gy.ravel()]), workers=-1)
    return d.reshape(grid.shape)


def _near_mask(tree: cKDTree, grid: GridSpec, max_gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels within ``max_gap`` nm of a sample, and each pixel's nearest sample index.

    Returns ``(mask (ny, nx) bool, nearest (ny, nx) int)``; ``nearest`` is ``n`` (the tree
    size) where the mask is False.
    """
    gx, gy = grid.centres()
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    bound = max_gap * (1.0 + 1e-12) if math.isfinite(max_gap) else np.inf
    d, idx = tree.query(pts, distance_upper_bound=bound, workers=-1)
    mask = np.isfinite(d)
    return mask.reshape(grid.shape), idx.reshape(grid.shape)


def _hull_mask(points: np.ndarray, grid: GridSpec) -> np.ndarray:
    """Pixel centres inside (or on) the convex hull of the points, shape ``(ny, nx)``."""
    try:
        hull = ConvexHull(points)
    except QhullError:
        raise ConfigError(
            "samples: the positions are collinear or coincident; a triangulation needs samples "
            "spread in two dimensions"
        ) from None
    gx, gy = grid.centres()
    scale = float(np.ptp(points, axis=0).max())
    tol = 1e-9 * scale
    inside = np.ones(grid.shape, dtype=bool)
    for a, b, c in hull.equations:  # outward normals: a x + b y + c <= 0 inside
        inside &= a * gx + b * gy + c <= tol
    return inside


def _image_from(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    img = np.full(mask.shape, np.nan)
    img[mask] = values
    return img


def _plane(
    x: np.ndarray, y: np.ndarray, z: np.ndarray
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Least-squares plane through the samples, as a function of ``(x_nm, y_nm)``."""
    xc, yc = float(x.mean()), float(y.mean())
    s = max(float(np.ptp(x)), float(np.ptp(y)), 1e-300)
    a = np.column_stack([np.ones_like(x), (x - xc) / s, (y - yc) / s])
    c = np.linalg.lstsq(a, z, rcond=None)[0]

    def plane(px: np.ndarray, py: np.ndarray) -> np.ndarray:
        return c[0] + c[1] * (px - xc) / s + c[2] * (py - yc) / s

    return plane
