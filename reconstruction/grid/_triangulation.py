"""``linear`` and ``cubic``: interpolation on the samples' Delaunay triangulation (scipy's
``LinearNDInterpolator`` and Clough-Tocher ``CloughTocher2DInterpolator``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.interpolate import CloughTocher2DInterpolator, LinearNDInterpolator
from scipy.spatial import Delaunay, QhullError, cKDTree

from reconstruction.grid._gridspec import GridSpec
from reconstruction.grid._samples import (
    _MIN_SAMPLES,
    _hull_mask,
    _image_from,
    _max_gap,
    _near_mask,
    _plane,
    _samples,
)
from reconstruction.threads import one_blas_thread
from spm_scan.base.errors import ConfigError

__all__ = ["reconstruct_cubic", "reconstruct_linear"]


def _delaunay(points: np.ndarray) -> Delaunay:
    try:
        return Delaunay(points)
    except QhullError:
        raise ConfigError(
            "samples: the positions are collinear or coincident; a triangulation needs samples "
            "spread in two dimensions"
        ) from None


def _triangulated(
    method: str,
    x_nm: Any,
    y_nm: Any,
    z_nm: Any,
    grid: GridSpec,
    max_gap_nm: float | None,
    make: Callable[[Delaunay, np.ndarray], Any],
) -> tuple[np.ndarray, np.ndarray]:
    x, y, z = _samples(x_nm, y_nm, z_nm, _MIN_SAMPLES[method], method)
    gap = _max_gap(max_gap_nm, grid)
    pts = np.column_stack([x, y])
    valid, _ = _near_mask(cKDTree(pts), grid, gap)
    valid &= _hull_mask(pts, grid)
    tri = _delaunay(pts)
    rows, cols = np.nonzero(valid)
    p = grid._centres_of(rows, cols)
    # Both interpolants reproduce planes; interpolating the residual from the least-squares
    # plane makes that exact to rounding (Clough-Tocher's gradient iteration stops at a
    # relative tolerance: 3e-7 nm off a plane of 10 nm), otherwise the result is the same.
    plane = _plane(x, y, z)
    values = np.asarray(make(tri, z - plane(x, y))(p), dtype=float).ravel() + plane(
        p[:, 0], p[:, 1]
    )
    ok = np.isfinite(values)  # pixel centres exactly on the hull may fall outside by rounding
    valid[rows[~ok], cols[~ok]] = False
    return _image_from(values[ok], valid), valid


@one_blas_thread
def reconstruct_linear(
    x_nm: Any, y_nm: Any, z_nm: Any, grid: GridSpec, *, max_gap_nm: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-linear interpolation on the Delaunay triangulation (``griddata "linear"``).

    Parameters and returns as :func:`reconstruct_nearest`.
    """
    return _triangulated("linear", x_nm, y_nm, z_nm, grid, max_gap_nm, LinearNDInterpolator)


@one_blas_thread
def reconstruct_cubic(
    x_nm: Any, y_nm: Any, z_nm: Any, grid: GridSpec, *, max_gap_nm: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Clough-Tocher C1 cubic interpolation on the Delaunay triangulation (``griddata "cubic"``).

    Parameters and returns as :func:`reconstruct_nearest`; needs at least 4 samples.
    """
    return _triangulated(
        "cubic",
        x_nm,
        y_nm,
        z_nm,
        grid,
        max_gap_nm,
        lambda tri, z: CloughTocher2DInterpolator(tri, z),
    )
