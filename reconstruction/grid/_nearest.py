"""``nearest``: the height of the nearest sample (``griddata(method="nearest")``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from reconstruction.grid._gridspec import GridSpec
from reconstruction.grid._samples import (
    _MIN_SAMPLES,
    _hull_mask,
    _image_from,
    _max_gap,
    _near_mask,
    _samples,
)
from reconstruction.threads import one_blas_thread

__all__ = ["reconstruct_nearest"]


@one_blas_thread
def reconstruct_nearest(
    x_nm: Any, y_nm: Any, z_nm: Any, grid: GridSpec, *, max_gap_nm: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Height of the nearest sample (``griddata(method="nearest")``).

    Parameters
    ----------
    x_nm, y_nm, z_nm : array_like, shape (n,)
        Sample positions and heights, nm.
    grid : GridSpec
        Output grid.
    max_gap_nm : float, optional
        A pixel is valid within this distance of a sample (default 3 pixels; inf: no limit)
        and inside the samples' convex hull.

    Returns
    -------
    image_nm : ndarray, shape (ny, nx)
        Heights, nm; NaN where not valid.
    valid_mask : ndarray of bool, shape (ny, nx)
    """
    x, y, z = _samples(x_nm, y_nm, z_nm, _MIN_SAMPLES["nearest"], "nearest")
    gap = _max_gap(max_gap_nm, grid)
    pts = np.column_stack([x, y])
    near, idx = _near_mask(cKDTree(pts), grid, gap)
    valid = near & _hull_mask(pts, grid)
    return _image_from(z[idx[valid]], valid), valid
