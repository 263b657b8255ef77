"""Peaks of a gridded height map and their prominence (arrays in, arrays out).

``spm-scan explore`` grids its survey's samples (:mod:`reconstruction.grid`) and asks which
maxima of that map are features worth climbing to.  A map of noisy, sparse samples has many
local maxima; what separates a feature from a wrinkle is its **prominence** (the 2-D
topographic prominence, or *dynamic*): how far one must descend from a maximum before the
ground rises to a higher maximum.  :func:`map_peaks` computes it exactly for every local
maximum of a map in one pass over its pixels sorted from the highest down (union-find: each
pixel joins the components of its already visited 8-neighbours; where two components meet,
the one with the lower peak ends there, and its prominence is its peak's height minus the
meeting pixel's, the *saddle*).  The highest peak of each connected valid region is given
its height above the lowest pixel of that region (as :func:`spm_scan.sample.truth.dynamics`
does on the image).  Invalid pixels (NaN, or ``valid`` False) are not ground: a region
between tracks that the map does not trust separates nothing and joins nothing.  This is the
textbook definition on the map alone: what lies beyond the map's edge is not guessed (a rule
that ended the highest peak where its component first reached the edge, tried for level
ridges running off the map, cost real images their tallest grain: docs/explore.md).

:func:`way_to_higher_ground` is the map's way from a peak over its key saddle to the nearest
higher peak, along the crest (what ``explore`` walks to measure the saddle itself).

:func:`refine_peak` places a peak to sub-pixel by a quadratic fit over its 3 x 3
neighbourhood (:func:`reconstruction.localisation.fit_quadratic_extremum`).

Minima are the maxima of ``-image`` (``kind="min"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.ndimage import maximum_filter
from skimage.graph import MCP_Geometric
from skimage.measure import approximate_polygon

from reconstruction.localisation import fit_quadratic_extremum
from spm_scan.base.errors import ConfigError

__all__ = [
    "MapPeaks",
    "map_peaks",
    "refine_peak",
    "way_to_higher_ground",
]


@dataclass(frozen=True, kw_only=True)
class MapPeaks:
    """Every local maximum (or minimum) of a map, with its prominence; arrays of shape ``(n,)``.

    Attributes
    ----------
    row, col : ndarray of int
        The peak's pixel.
    height_nm : ndarray
        The map's height there, nm (for minima: the height itself, not its negative).
    prominence_nm : ndarray
        Its dynamic, nm (>= 0).
    saddle_nm : ndarray
        The height of its key saddle (where its component met higher ground), nm; for the
        highest peak of a region, the region's lowest height (lowest for maxima, highest
        for minima).
    saddle_row, saddle_col : ndarray of int
        Where that saddle (or that lowest pixel) is.
    interior : ndarray of bool
        False when the peak's pixel is on the grid's edge or next to an invalid pixel: the
        map cannot say whether the ground rises beyond it.
    """

    row: np.ndarray
    col: np.ndarray
    height_nm: np.ndarray
    prominence_nm: np.ndarray
    saddle_nm: np.ndarray
    saddle_row: np.ndarray
    saddle_col: np.ndarray
    interior: np.ndarray

    def __len__(self) -> int:
        return int(self.row.size)


@njit(cache=True)
def _find(parent: np.ndarray, i: int) -> int:
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:  # path compression
        nxt = parent[i]
        parent[i] = root
        i = nxt
    return root


@njit(cache=True)
def _flood(
    h: np.ndarray, ok: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Union-find from the top: per peak found, ``(peak pixel, saddle height, saddle pixel,
    region minimum, region minimum's pixel)`` (flat indices; saddle NaN and -1 for a region's
    highest peak)."""
    ny, nx = h.shape
    n = ny * nx
    flat = h.ravel()
    okf = ok.ravel()
    order = np.argsort(-np.where(okf, flat, -np.inf), kind="mergesort")
    parent = np.full(n, -1, np.int64)
    peak = np.full(n, -1, np.int64)  # root -> its highest pixel
    low = np.full(n, np.inf)  # root -> its lowest pixel's height so far
    low_at = np.full(n, -1, np.int64)
    slot = np.full(n, -1, np.int64)  # root -> index of its peak in ``peaks``
    peaks = np.empty(n, np.int64)
    saddles = np.empty(n, np.float64)
    saddle_at = np.empty(n, np.int64)
    owner_root = np.empty(n, np.int64)
    m = 0
    roots = np.empty(8, np.int64)
    for t in range(n):
        p = order[t]
        if not okf[p]:
            break
        i, j = p // nx, p % nx
        k = 0
        for di in range(-1, 2):
            for dj in range(-1, 2):
                if di == 0 and dj == 0:
                    continue
                a, b = i + di, j + dj
                if a < 0 or b < 0 or a >= ny or b >= nx:
                    continue
                q = a * nx + b
                if parent[q] < 0:
                    continue
                r = _find(parent, q)
                seen = False
                for u in range(k):
                    if roots[u] == r:
                        seen = True
                if not seen:
                    roots[k] = r
                    k += 1
        if k == 0:  # a new local maximum
            parent[p] = p
            peak[p] = p
            low[p] = flat[p]
            low_at[p] = p
            slot[p] = m
            peaks[m] = p
            saddles[m] = np.nan
            saddle_at[m] = -1
            owner_root[m] = p
            m += 1
            continue
        # the component with the highest peak absorbs the others; they end here
        best = roots[0]
        for u in range(1, k):
            if flat[peak[roots[u]]] > flat[peak[best]]:
                best = roots[u]
        parent[p] = best
        if flat[p] < low[best]:
            low[best], low_at[best] = flat[p], p
        for u in range(k):
            r = roots[u]
            if r == best:
                continue
            saddles[slot[r]] = flat[p]  # the lower peak ends at this pixel: its saddle
            saddle_at[slot[r]] = p
            parent[r] = best
            if low[r] < low[best]:
                low[best], low_at[best] = low[r], low_at[r]
    region_low = np.empty(m)
    region_low_at = np.empty(m, np.int64)
    for s in range(m):
        root = _find(parent, owner_root[s])
        region_low[s], region_low_at[s] = low[root], low_at[root]
    return peaks[:m], saddles[:m], saddle_at[:m], region_low, region_low_at


def map_peaks(
    image_nm: np.ndarray,
    valid: np.ndarray | None = None,
    *,
    kind: str = "max",
) -> MapPeaks:
    """Every local maximum (``kind="max"``) or minimum of a map, with its prominence.

    Parameters
    ----------
    image_nm : ndarray, shape (ny, nx)
        Heights, nm (NaN where unknown).
    valid : ndarray of bool, shape (ny, nx), optional
        Pixels the map trusts (default: the finite ones).
    kind : str
        ``max`` or ``min``.

    Returns
    -------
    MapPeaks
        Sorted by prominence, largest first.
    """
    if kind not in ("max", "min"):
        raise ConfigError(f"kind: expected 'max' or 'min', got {kind!r}")
    img = np.asarray(image_nm, dtype=np.float64)
    if img.ndim != 2 or img.size == 0:
        raise ConfigError(f"image_nm: expected a non-empty 2-D array, got shape {img.shape}")
    ok = np.isfinite(img)
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        if v.shape != img.shape:
            raise ConfigError(f"valid: expected shape {img.shape}, got {v.shape}")
        ok &= v
    sign = 1.0 if kind == "max" else -1.0
    h = np.where(ok, sign * img, 0.0)
    padded = np.pad(ok, 1, constant_values=False)
    edge = np.zeros_like(ok)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            edge |= ~padded[1 + di : padded.shape[0] - 1 + di, 1 + dj : padded.shape[1] - 1 + dj]
    edge &= ok
    flat_peaks, saddles, saddle_at, region_low, low_at = _flood(
        np.ascontiguousarray(h), np.ascontiguousarray(ok)
    )
    top = h.ravel()[flat_peaks]
    highest = np.isnan(saddles)
    base = np.where(highest, region_low, saddles)
    base_at = np.where(highest, low_at, saddle_at)
    prom = top - base
    nx = img.shape[1]
    rows, cols = flat_peaks // nx, flat_peaks % nx
    interior = ~edge.ravel()[flat_peaks]
    order = np.argsort(-prom, kind="stable")
    return MapPeaks(
        row=rows[order].astype(np.int64),
        col=cols[order].astype(np.int64),
        height_nm=sign * top[order],
        prominence_nm=prom[order],
        saddle_nm=sign * base[order],
        saddle_row=(base_at[order] // nx).astype(np.int64),
        saddle_col=(base_at[order] % nx).astype(np.int64),
        interior=interior[order],
    )


def refine_peak(
    image_nm: np.ndarray, row: int, col: int, *, kind: str = "max"
) -> tuple[float, float, float]:
    """Sub-pixel ``(row, col, height_nm)`` of the peak at pixel ``(row, col)``: the stationary
    point of a quadratic fitted over its 3 x 3 neighbourhood, kept when it is an extremum of
    the asked kind within the neighbourhood (else the pixel itself and its height)."""
    img = np.asarray(image_nm, dtype=np.float64)
    ny, nx = img.shape
    i, j = int(row), int(col)
    fallback = (float(i), float(j), float(img[i, j]))
    if i <= 0 or j <= 0 or i >= ny - 1 or j >= nx - 1:
        return fallback
    patch = img[i - 1 : i + 2, j - 1 : j + 2]
    if not np.isfinite(patch).all():
        return fallback
    jj, ii = np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0])
    fit = fit_quadratic_extremum(jj.ravel(), ii.ravel(), patch.ravel())
    if not fit.ok or fit.kind != kind or abs(fit.x_nm) > 1.0 or abs(fit.y_nm) > 1.0:
        return fallback
    if not math.isfinite(fit.z_nm):
        return fallback
    return float(i + fit.y_nm), float(j + fit.x_nm), float(fit.z_nm)


#: how much a pixel's depth below the peak (as a share of the peak's prominence, squared)
#: weighs against its length in :func:`way_to_higher_ground`: the way keeps to the crest
CREST_WEIGHT = 10.0


def way_to_higher_ground(
    image_nm: np.ndarray,
    valid: np.ndarray | None,
    row: int,
    col: int,
    saddle_nm: float,
    *,
    kind: str = "max",
    above_nm: float | None = None,
    tolerance_px: float = 0.5,
) -> np.ndarray:
    """The map's way from the peak at pixel ``(row, col)`` over its key saddle, along the crest,
    to the nearest higher peak's top: vertices ``(row, col)``, shape ``(m, 2)`` (empty when no
    higher peak is reachable without going below ``saddle_nm``: the highest peak of its
    region).

    The way is a least-cost path (:class:`skimage.graph.MCP_Geometric`) through the pixels at
    or above the saddle, each costing its length times ``1 + CREST_WEIGHT * d**2``, ``d`` its
    depth below the peak over the peak's prominence (0 at or above the peak), so that it
    keeps to high ground where the map's crest is wider than a pixel; it ends on the higher
    peak's own pixel, not where the ground first rises above the peak (a map under-reads
    narrow tops: the walk must reach ground that is higher when measured); simplified to within
    ``tolerance_px`` (:func:`skimage.measure.approximate_polygon`).  Any way from a top to
    higher ground passes at or below the top's key saddle, so the lowest height *measured*
    along it bounds the top's prominence from above, whatever the map's own saddle says.

    Parameters
    ----------
    image_nm, valid
        The map (NaN where unknown) and the pixels it trusts (None: the finite ones).
    row, col : int
        The peak's pixel.
    saddle_nm : float
        Its key saddle's height on the map, nm (:attr:`MapPeaks.saddle_nm`).
    kind : str
        ``max`` (higher ground) or ``min`` (deeper).
    above_nm : float, optional
        Only peaks higher than this too (deeper, for minima), nm: the top's height as
        measured, where the map under-reads it.
    tolerance_px : float
        The simplified way's largest departure from the pixel path.
    """
    if kind not in ("max", "min"):
        raise ConfigError(f"kind: expected 'max' or 'min', got {kind!r}")
    img = np.asarray(image_nm, dtype=np.float64)
    sign = 1.0 if kind == "max" else -1.0
    ok = np.isfinite(img) if valid is None else (np.asarray(valid, bool) & np.isfinite(img))
    h = np.where(ok, sign * img, -np.inf)
    i, j = int(row), int(col)
    top, low = float(h[i, j]), sign * float(saddle_nm)
    if not (math.isfinite(top) and math.isfinite(low)) or top <= low:
        return np.zeros((0, 2))
    depth = np.clip((top - h) / (top - low), 0.0, None)
    cost = np.where(ok & (h >= low), 1.0 + CREST_WEIGHT * depth**2, np.inf)
    level = top if above_nm is None else max(top, sign * float(above_nm))
    higher = np.argwhere((h > level) & (h >= maximum_filter(h, size=3, mode="nearest")))
    if higher.shape[0] == 0:
        return np.zeros((0, 2))
    mcp = MCP_Geometric(cost, fully_connected=True)
    cum, _ = mcp.find_costs([(i, j)], ends=[tuple(e) for e in higher], find_all_ends=False)
    reach = cum[higher[:, 0], higher[:, 1]]
    if not np.isfinite(reach).any():
        return np.zeros((0, 2))
    end = higher[int(np.argmin(reach))]
    path = np.asarray(mcp.traceback((int(end[0]), int(end[1]))), dtype=np.float64)
    return np.asarray(approximate_polygon(path, tolerance=tolerance_px), dtype=np.float64)
