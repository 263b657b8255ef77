"""Local neighbourhoods shared by pixel blocks (``rbf`` and ``kriging``): the quadtree of blocks,
chunks of pixels, samples merged per cell, batched distances and solves."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from reconstruction.grid._gridspec import GridSpec


@dataclass(frozen=True)
class _Blocks:
    """Pixels grouped in blocks that share one neighbourhood of ``k`` samples.

    ``centres`` (nb, 2) nm; ``neighbours`` (nb, k) sample indices; ``rows``, ``cols``,
    ``block`` (npix,) the valid pixels sorted by block.
    """

    centres: np.ndarray
    neighbours: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    block: np.ndarray


def _plan_blocks(
    grid: GridSpec, valid: np.ndarray, tree: cKDTree, k: int, *, fraction: float = 0.5
) -> _Blocks:
    """Quadtree of pixel blocks, each small against its neighbourhood of ``k`` samples.

    A block (of the valid pixels in a square of side 64, 32, ..., 1 px) is accepted when the
    half-diagonal of its pixels' bounding box is at most ``fraction`` times the distance to
    the ``k``-th nearest sample of its centre; then every pixel of the block finds all samples
    within ``(1 - fraction)`` of that radius in the shared neighbourhood.  Otherwise the block
    is split in four.
    """
    px = grid.pixel_size_nm
    todo = valid.copy()
    size = 64
    centres, neighbours, rows_out, cols_out, block_out = [], [], [], [], []
    n_blocks = 0
    while todo.any():
        rows, cols = np.nonzero(todo)
        nbj = -(-grid.nx // size)
        key = (rows // size) * nbj + cols // size
        order = np.argsort(key, kind="stable")
        rows, cols, key = rows[order], cols[order], key[order]
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        r0 = np.minimum.reduceat(rows, starts)
        r1 = np.maximum.reduceat(rows, starts)
        c0 = np.minimum.reduceat(cols, starts)
        c1 = np.maximum.reduceat(cols, starts)
        ctr = grid._centres_of(0.5 * (r0 + r1), 0.5 * (c0 + c1))
        half_diag = 0.5 * px * np.hypot(r1 - r0, c1 - c0)
        dist, idx = tree.query(ctr, k=k, workers=-1)
        dist = dist.reshape(len(ctr), k)
        idx = idx.reshape(len(ctr), k)
        accept = (half_diag <= fraction * dist[:, -1]) | (size == 1)
        counts = np.diff(np.r_[starts, rows.size])
        take = np.repeat(accept, counts)
        block_ids = np.repeat(np.cumsum(accept) - 1 + n_blocks, counts)
        centres.append(ctr[accept])
        neighbours.append(idx[accept])
        rows_out.append(rows[take])
        cols_out.append(cols[take])
        block_out.append(block_ids[take])
        n_blocks += int(accept.sum())
        todo[rows[take], cols[take]] = False
        size //= 2
    if not centres:
        empty = np.zeros(0, dtype=np.intp)
        return _Blocks(np.zeros((0, 2)), np.zeros((0, k), dtype=np.intp), empty, empty, empty)
    return _Blocks(
        np.concatenate(centres),
        np.concatenate(neighbours),
        np.concatenate(rows_out),
        np.concatenate(cols_out),
        np.concatenate(block_out),
    )


_CHUNK_PIXELS = 8192  # pixels per batched step (bounds temporary memory, keeps it in cache)


def _pixel_chunks(block: np.ndarray, n_blocks: int, max_pixels: int) -> list[tuple[slice, slice]]:
    """Slices of (sorted) pixels and of their blocks, about ``max_pixels`` pixels each."""
    bounds = np.searchsorted(block, np.arange(n_blocks + 1))
    out = []
    b = 0
    while b < n_blocks:
        e = int(np.searchsorted(bounds, bounds[b] + max_pixels, side="right")) - 1
        e = min(max(e, b + 1), n_blocks)
        out.append((slice(int(bounds[b]), int(bounds[e])), slice(b, e)))
        b = e
    return out


def _merge_cells(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, cell_nm: float, origin_nm: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Merge the samples of each square cell of side ``cell_nm`` (corner at ``origin_nm``).

    Returns
    -------
    points : ndarray, shape (m, 2)
        Mean position per occupied cell, nm (a lone sample keeps its position exactly).
    z : ndarray, shape (m,)
        Mean height, nm.
    count : ndarray, shape (m,)
        Samples merged.
    spread2 : ndarray, shape (m,)
        Mean squared distance of the cell's samples from their mean position, nm**2.
    """
    fx = np.floor((x - origin_nm[0]) / cell_nm)
    fy = np.floor((y - origin_nm[1]) / cell_nm)
    ix = (fx - fx.min()).astype(np.int64)
    iy = (fy - fy.min()).astype(np.int64)
    _, first, inv, count = np.unique(
        iy * (int(ix.max()) + 1) + ix, return_index=True, return_inverse=True, return_counts=True
    )
    inv = inv.ravel()
    m = count.size
    if m == x.size:  # one sample per cell: nothing to merge
        return np.column_stack([x, y]), z.copy(), np.ones(m), np.zeros(m)
    # offsets from the cell corner keep the means and the spread free of cancellation
    cx = origin_nm[0] + fx * cell_nm
    cy = origin_nm[1] + fy * cell_nm
    ox = x - cx
    oy = y - cy
    mx = np.bincount(inv, weights=ox, minlength=m) / count
    my = np.bincount(inv, weights=oy, minlength=m) / count
    m2 = np.bincount(inv, weights=ox * ox + oy * oy, minlength=m) / count
    spread2 = np.maximum(m2 - mx * mx - my * my, 0.0)
    mz = np.bincount(inv, weights=z, minlength=m) / count
    pts = np.column_stack([cx[first] + mx, cy[first] + my])
    lone = count == 1
    pts[lone] = np.column_stack([x[first[lone]], y[first[lone]]])  # exact, no round-off
    spread2[lone] = 0.0
    return pts, mz, count.astype(float), spread2


def _pairwise_sq(loc: np.ndarray) -> np.ndarray:
    """Squared distances within each neighbourhood: ``(b, k, 2)`` -> ``(b, k, k)``, nm**2."""
    lx = np.ascontiguousarray(loc[..., 0])
    ly = np.ascontiguousarray(loc[..., 1])
    d2 = lx[:, :, None] - lx[:, None, :]
    dy = ly[:, :, None] - ly[:, None, :]
    d2 *= d2
    dy *= dy
    d2 += dy
    return d2


def _to_neighbours_sq(p: np.ndarray, loc: np.ndarray) -> np.ndarray:
    """Squared distances from points ``(q, 2)`` to their neighbourhoods ``(q, k, 2)``."""
    d2 = p[:, 0, None] - loc[..., 0]
    dy = p[:, 1, None] - loc[..., 1]
    d2 *= d2
    dy *= dy
    d2 += dy
    return d2


def _solve_batched(lhs: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``solve(lhs, rhs)`` over a stack; singular systems fall back to least squares."""
    try:
        return np.linalg.solve(lhs, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        out = np.empty_like(rhs)
        for b in range(lhs.shape[0]):
            try:
                out[b] = np.linalg.solve(lhs[b], rhs[b])
            except np.linalg.LinAlgError:
                out[b] = np.linalg.lstsq(lhs[b], rhs[b], rcond=None)[0]
        return out
