"""``rbf``: a local thin-plate spline with a degree-1 polynomial on quadtree pixel blocks (the
package docstring says why and how it differs from scipy's ``RBFInterpolator``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from reconstruction.grid._blocks import (
    _CHUNK_PIXELS,
    _merge_cells,
    _pairwise_sq,
    _pixel_chunks,
    _plan_blocks,
    _solve_batched,
    _to_neighbours_sq,
)
from reconstruction.grid._gridspec import GridSpec
from reconstruction.grid._samples import _MIN_SAMPLES, _integer, _max_gap, _near_mask, _samples
from reconstruction.threads import one_blas_thread
from spm_scan.base.errors import check_positive

__all__ = ["reconstruct_rbf"]


def _tps_sq(d2: np.ndarray) -> np.ndarray:
    """Thin-plate kernel ``r**2 log r = d2 log(d2) / 2`` of squared distances (0 at 0), nm."""
    out = np.zeros_like(d2)
    np.log(d2, out=out, where=d2 > 0)
    out *= d2
    out *= 0.5
    return out


_COLLINEAR = 1e-6  # minor/major spread below which a neighbourhood counts as a straight line


def _principal_axes(loc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scaled principal axes of each neighbourhood, and which ones are straight lines.

    Parameters
    ----------
    loc : ndarray, shape (b, k, 2)
        Neighbourhood positions, nm.

    Returns
    -------
    basis : ndarray, shape (b, 2, 2)
        Columns: unit major and minor axes divided by the largest spread, so that
        ``loc @ basis`` is O(1) (a rotation and scaling: the degree-1 polynomial space and
        the interpolant are unchanged, only the conditioning improves).
    flat : ndarray of bool, shape (b,)
        Minor spread below ``1e-6`` of the major one: the slope across is undetermined.
    """
    centred = loc - loc.mean(axis=1, keepdims=True)
    cov = np.einsum("bki,bkj->bij", centred, centred) / loc.shape[1]
    evals, evecs = np.linalg.eigh(cov)  # ascending
    major = np.sqrt(np.maximum(evals[:, 1], 0.0))
    minor = np.sqrt(np.maximum(evals[:, 0], 0.0))
    flat = minor <= _COLLINEAR * major
    radius = np.maximum(np.abs(loc).max(axis=(1, 2)), 1e-300)
    basis = evecs[:, :, ::-1] / radius[:, None, None]
    return basis, flat


@one_blas_thread
def reconstruct_rbf(
    x_nm: Any,
    y_nm: Any,
    z_nm: Any,
    grid: GridSpec,
    *,
    max_gap_nm: float | None = None,
    neighbors: int = 50,
    smoothing: float = 0.0,
    merge_nm: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Local thin-plate spline with a degree-1 polynomial.

    The interpolant of ``RBFInterpolator(kernel="thin_plate_spline", degree=1,
    smoothing=smoothing)`` through the ``neighbors`` nearest samples of each pixel block (see
    the module docstring), evaluated on valid pixels only.

    Samples sharing a cell of ``merge_nm`` (default: the pixels of ``grid``) are first merged
    into one at their mean position and height: along a densely sampled track the 50 nearest
    samples would otherwise span a few nm of one nearly straight curve, whose along-track
    curvature the spline turns into a spurious slope across the track (errors of the order
    of the bump heights 3 px off a spiral arc in the tests).  Lone samples are kept exactly,
    so data with at most one sample per pixel is interpolated exactly.  A neighbourhood whose
    samples are collinear (a straight track) has no slope across it: that coefficient is 0.

    Parameters
    ----------
    x_nm, y_nm, z_nm : array_like, shape (n,)
        Sample positions and heights, nm.
    grid : GridSpec
        Output grid.
    max_gap_nm : float, optional
        A pixel is valid within this distance of a sample (default 3 pixels; inf: no limit).
    neighbors : int
        Samples per local system (>= 3; capped at n).
    smoothing : float
        Added to the kernel matrix diagonal, nm**2 (0: interpolate exactly).
    merge_nm : float, optional
        Side of the merging cells (aligned with the grid), nm; default the pixel size, 0: no
        merging.

    Returns
    -------
    image_nm : ndarray, shape (ny, nx)
        Heights, nm; NaN where not valid.
    valid_mask : ndarray of bool, shape (ny, nx)
    """
    x, y, z = _samples(x_nm, y_nm, z_nm, _MIN_SAMPLES["rbf"], "rbf")
    gap = _max_gap(max_gap_nm, grid)
    k = min(_integer("neighbors", neighbors, 3), x.size)
    lam = check_positive("smoothing", smoothing, allow_zero=True)
    cell = (
        grid.pixel_size_nm
        if merge_nm is None
        else check_positive("merge_nm", merge_nm, allow_zero=True)
    )
    valid, _ = _near_mask(cKDTree(np.column_stack([x, y])), grid, gap)
    if cell > 0:
        pts, z, _, _ = _merge_cells(x, y, z, cell, grid.origin_nm)
    else:
        pts = np.column_stack([x, y])
    k = min(k, pts.shape[0])
    tree = cKDTree(pts)
    blocks = _plan_blocks(grid, valid, tree, k)
    nb = blocks.centres.shape[0]
    out = np.empty(blocks.rows.size)
    for pix, blk in _pixel_chunks(blocks.block, nb, _CHUNK_PIXELS):
        ctr = blocks.centres[blk]  # (b, 2)
        nbr = blocks.neighbours[blk]  # (b, k)
        loc = pts[nbr] - ctr[:, None, :]  # (b, k, 2) nm relative to block centre
        basis, flat = _principal_axes(loc)  # (b, 2, 2) scaled axes, (b,) collinear?
        m = loc.shape[0]
        lhs = np.zeros((m, k + 3, k + 3))
        lhs[:, :k, :k] = _tps_sq(_pairwise_sq(loc))
        lhs[:, np.arange(k), np.arange(k)] += lam
        poly = np.concatenate([np.ones((m, k, 1)), loc @ basis], axis=2)
        poly[flat, :, 2] = 0.0  # no slope across a straight track: fix that coefficient to 0
        lhs[:, :k, k:] = poly
        lhs[:, k:, :k] = poly.transpose(0, 2, 1)
        lhs[flat, k + 2, k + 2] = 1.0
        if k == 1:  # every sample merged into one cell: no slope at all, the map is its mean
            lhs[:, :k, k + 1 :] = lhs[:, k + 1 :, :k] = 0.0
            lhs[:, k + 1, k + 1] = lhs[:, k + 2, k + 2] = 1.0
        rhs = np.zeros((m, k + 3))
        rhs[:, :k] = z[nbr]
        coef = _solve_batched(lhs, rhs)
        b = blocks.block[pix] - blk.start
        p = grid._centres_of(blocks.rows[pix], blocks.cols[pix]) - ctr[b]  # (q, 2)
        ps = np.einsum("qi,qij->qj", p, basis[b])
        out[pix] = (
            np.einsum("qk,qk->q", _tps_sq(_to_neighbours_sq(p, loc[b])), coef[b, :k])
            + coef[b, k]
            + ps[:, 0] * coef[b, k + 1]
            + ps[:, 1] * coef[b, k + 2]
        )
    img = np.full(grid.shape, np.nan)
    img[blocks.rows, blocks.cols] = out
    return img, valid
