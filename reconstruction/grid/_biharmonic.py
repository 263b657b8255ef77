"""``biharmonic``: samples binned per pixel, the empty pixels inpainted
(``skimage.restoration.inpaint_biharmonic``)."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from skimage.restoration import inpaint_biharmonic

from reconstruction.grid._gridspec import GridSpec
from reconstruction.grid._samples import _MIN_SAMPLES, _max_gap, _near_mask, _samples
from reconstruction.threads import one_blas_thread
from spm_scan.base.units import xy_to_pixel

__all__ = ["reconstruct_biharmonic"]

logger = logging.getLogger("reconstruction.grid")  # the public face's name, as before the split


@one_blas_thread
def reconstruct_biharmonic(
    x_nm: Any, y_nm: Any, z_nm: Any, grid: GridSpec, *, max_gap_nm: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Bin samples per pixel (mean), inpaint the empty pixels with biharmonic equations.

    A binned pixel holds the mean height of the samples that fall in it, attributed to its
    centre (an error of up to half a pixel times the slope); samples outside the grid are not
    binned.  Only the bounding box of the valid pixels (plus 4 px) is inpainted.  As in
    ``skimage.restoration.inpaint_biharmonic``, filled values are clipped to the range of the
    binned ones.

    Parameters and returns as :func:`reconstruct_rbf` (without ``neighbors``, ``smoothing``).
    """
    x, y, z = _samples(x_nm, y_nm, z_nm, _MIN_SAMPLES["biharmonic"], "biharmonic")
    gap = _max_gap(max_gap_nm, grid)
    valid, _ = _near_mask(cKDTree(np.column_stack([x, y])), grid, gap)
    row, col = xy_to_pixel(x, y, grid.pixel_size_nm, grid.origin_nm)
    i = np.rint(row).astype(np.int64)
    j = np.rint(col).astype(np.int64)
    inside = (i >= 0) & (i < grid.ny) & (j >= 0) & (j < grid.nx)
    lin = i[inside] * grid.nx + j[inside]
    count = np.bincount(lin, minlength=grid.nx * grid.ny).reshape(grid.shape)
    total = np.bincount(lin, weights=z[inside], minlength=grid.nx * grid.ny).reshape(grid.shape)
    known = count > 0
    if not known.any():
        logger.warning("biharmonic: no sample falls inside the grid; nothing is valid")
        return np.full(grid.shape, np.nan), np.zeros(grid.shape, dtype=bool)
    img = np.zeros(grid.shape)
    img[known] = total[known] / count[known]
    region = valid | known
    rr, cc = np.nonzero(region)
    pad = 4
    sl = (
        slice(max(int(rr.min()) - pad, 0), min(int(rr.max()) + pad + 1, grid.ny)),
        slice(max(int(cc.min()) - pad, 0), min(int(cc.max()) + pad + 1, grid.nx)),
    )
    sub_known = known[sl]
    if (~sub_known).any():
        img[sl] = inpaint_biharmonic(img[sl], ~sub_known, split_into_regions=True)
    valid = valid & np.isfinite(img)
    img[~valid] = np.nan
    return img, valid
