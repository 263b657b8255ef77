"""Scattered height samples -> a regular height map with a validity mask.

A non-raster scan leaves height samples ``z_nm`` at scattered measured positions
``(x_nm, y_nm)``: dense along curved tracks (climbs, orbits around extrema), empty between them.
:func:`reconstruct` rebuilds the map on a :class:`GridSpec` and says, per pixel, whether the
value is supported by data (``valid_mask``); outside it the image holds NaN.  Pixel ``(i, j)``
has its centre at ``x = x0 + (j + 0.5) px``, ``y = y0 + (i + 0.5) px``
(:func:`spm_scan.base.units.pixel_to_xy`).

Methods (:data:`METHODS`; each is also a function ``reconstruct_<method>``):

``nearest``, ``linear``, ``cubic``
    scipy's ``griddata`` interpolators (nearest sample; piecewise linear and Clough-Tocher
    cubic on the Delaunay triangulation).  Valid: inside the samples' convex hull *and* within
    ``max_gap_nm`` of a sample.
``rbf``
    Local thin-plate spline with a degree-1 polynomial (the system of
    ``scipy.interpolate.RBFInterpolator(kernel="thin_plate_spline", degree=1)``) on the
    ``neighbors`` nearest samples (after merging the samples of each pixel), with optional
    ``smoothing``.  scipy's per-pixel ``neighbors=`` mode costs ~70 us per pixel (18 s for
    512 x 512) and fails on straight tracks (singular systems); here pixels are grouped
    in quadtree blocks small enough that a block's neighbourhood contains every pixel's own
    near samples (block half-diagonal <= half the neighbourhood radius), and the blocks'
    systems are solved in batched LAPACK calls.  With all samples in one neighbourhood the
    result equals ``RBFInterpolator`` to rounding (tested).
``biharmonic``
    Samples binned per pixel (mean), empty pixels filled by
    ``skimage.restoration.inpaint_biharmonic``.  Valid: within ``max_gap_nm`` of a sample.
    Its sparse LU solve dominates: about 2 x the time of ``linear`` at 1e5 samples / 512^2.
``kriging``
    Gaussian-process regression: simple kriging of the residuals from the least-squares
    plane, with a Gaussian, Matern 5/2 or Matern 3/2 covariance whose variance, length scale
    and noise are fitted by maximum likelihood on a subsample of 300 (:func:`fit_kriging`;
    ``kernel="auto"`` keeps the family of highest likelihood).  It scales to 1e5 samples by
    merging samples into cells of ``length_scale / 12`` (mean position and height; the
    cell's noise variance is divided by its count, and the error of the merge, from the
    kernel's expansion at 0, is added to it) and by local neighbourhoods: the 128 nearest
    cells of each quadtree block of pixels.  It can return the posterior standard deviation
    (:func:`reconstruct_kriging` with ``return_std=True``).

Why kriging is the method for tracks.  The other methods have a fixed notion of smoothness
and none of noise: ``linear``/``cubic`` stretch long thin Delaunay triangles between tracks
and Clough-Tocher's gradient estimates amplify noise; ``rbf``'s 50 nearest samples come from
one stretch of the nearest track (a nearly 1-D neighbourhood, extrapolated sideways);
``biharmonic`` first snaps samples to pixel centres; and all of them reproduce the noise.
Kriging estimates from the data how far heights stay correlated and how much of the scatter
is noise, weights every sample accordingly (averaging the noise along a track) and reverts to
the trend where the data say nothing.  Measured with ``python
benchmarks/bench_reconstruction.py --accuracy``: three scenes of 12 Gaussian bumps (sd 13-31
nm, +-5 nm) on a tilt, 128 x 128 px of 1 nm, each sampled every 0.25 nm along 2 spirals, 3
circles and 3 lines (4,204 samples on average), noise sd 0.05 nm; mean RMSE in nm against the
true surface over the pixels valid for every method:

==================  ==============  ===============
method              max_gap 3 px    max_gap 12 px
==================  ==============  ===============
nearest             0.156           0.385
linear              0.104           0.227
cubic               0.257           0.626
rbf                 0.041           0.121
biharmonic          0.083           0.163
kriging (auto)      0.0098          0.030
kriging (Matern52)  0.014           0.030
constant baseline   2.51            2.66
==================  ==============  ===============

(28 % and 50 % of the pixels are valid.)  ``auto`` picks the Gaussian kernel here, the shape
of the bumps; forced to Matern 5/2, a prior that does not match, kriging is as good at 12 px.
Without noise the margin narrows but stays: on the tracks of
``tests/reconstruction/test_grid.py`` (max_gap 8 px, 53 % valid) kriging scores 0.047 nm
against 0.120 for the best other method (cubic; rbf 0.121), and 0.035 against 0.120 with
noise sd 0.02 nm.

The valid mask.  "Within ``max_gap_nm`` of a sample" (default 3 px) is the same rule for
every method (the triangulation methods also need the convex hull), so methods are compared
on nearly the same pixels.  For tracks the right value is a
property of the scan, not of the method: the midline between two tracks ``g`` apart is valid
only if ``max_gap_nm >= g / 2``, and the centre of an orbit of radius ``r`` (often the very
extremum the scan was after) only if ``max_gap_nm >= r``.  Pass a value fitted to the scan's
geometry when comparing scans, and report coverage (:func:`reconstruction.metrics.coverage`).
"""

from __future__ import annotations

import inspect
import logging
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize
from scipy.interpolate import CloughTocher2DInterpolator, LinearNDInterpolator
from scipy.linalg import LinAlgError as ScipyLinAlgError
from scipy.linalg import cholesky, solve_triangular
from scipy.spatial import ConvexHull, Delaunay, QhullError, cKDTree
from skimage.restoration import inpaint_biharmonic

from reconstruction.threads import one_blas_thread
from spm_scan.base.errors import ConfigError, check_finite, check_positive
from spm_scan.base.units import pixel_to_xy, xy_to_pixel

__all__ = [
    "DEFAULT_MAX_GAP_PX",
    "KRIGING_KERNELS",
    "METHODS",
    "GridSpec",
    "KrigingParams",
    "distance_to_samples",
    "fit_kriging",
    "reconstruct",
    "reconstruct_biharmonic",
    "reconstruct_cubic",
    "reconstruct_kriging",
    "reconstruct_linear",
    "reconstruct_nearest",
    "reconstruct_rbf",
]

logger = logging.getLogger(__name__)

METHODS: tuple[str, ...] = ("nearest", "linear", "cubic", "rbf", "biharmonic", "kriging")
"""Names accepted by :func:`reconstruct`."""

DEFAULT_MAX_GAP_PX = 3.0
"""Default ``max_gap_nm`` in pixels: a pixel is valid within this distance of a sample."""

KRIGING_KERNELS: tuple[str, ...] = ("matern52", "matern32", "gaussian")
"""Covariance families accepted by :func:`fit_kriging` (Matern nu = 5/2, 3/2; squared exp.)."""

_MIN_SAMPLES = {"nearest": 3, "linear": 3, "cubic": 4, "rbf": 3, "biharmonic": 3, "kriging": 3}


# --------------------------------------------------------------------------------------
# the grid
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class GridSpec:
    """A regular grid of ``ny`` rows by ``nx`` columns of square pixels.

    Pixel ``(i, j)`` has its centre at ``x = x0_nm + (j + 0.5) * pixel_size_nm``,
    ``y = y0_nm + (i + 0.5) * pixel_size_nm``; ``(x0_nm, y0_nm)`` is the outer corner of pixel
    ``(0, 0)``.

    Attributes
    ----------
    x0_nm, y0_nm : float
        Grid origin (outer pixel corner), nm.
    pixel_size_nm : float
        Pixel pitch, nm (> 0).
    nx, ny : int
        Columns and rows (>= 1).
    """

    x0_nm: float
    y0_nm: float
    pixel_size_nm: float
    nx: int
    ny: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "x0_nm", check_finite("x0_nm", self.x0_nm))
        object.__setattr__(self, "y0_nm", check_finite("y0_nm", self.y0_nm))
        object.__setattr__(
            self, "pixel_size_nm", check_positive("pixel_size_nm", self.pixel_size_nm)
        )
        for name in ("nx", "ny"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise ConfigError(f"{name}: expected an integer >= 1, got {value!r}")
            object.__setattr__(self, name, int(value))

    @classmethod
    def covering(
        cls, x_nm: Any, y_nm: Any, pixel_size_nm: float, *, margin_nm: float = 0.0
    ) -> GridSpec:
        """The smallest grid of ``pixel_size_nm`` whose pixels cover the points plus a margin.

        Parameters
        ----------
        x_nm, y_nm : array_like, shape (n,)
            Point coordinates, nm (finite).
        pixel_size_nm : float
            Pixel pitch, nm.
        margin_nm : float
            Extra border on every side, nm (>= 0).
        """
        px = check_positive("pixel_size_nm", pixel_size_nm)
        margin = check_positive("margin_nm", margin_nm, allow_zero=True)
        x = np.asarray(x_nm, dtype=float).ravel()
        y = np.asarray(y_nm, dtype=float).ravel()
        if x.size == 0 or x.size != y.size or not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise ConfigError("x_nm, y_nm: expected non-empty finite arrays of equal length")
        x0, y0 = float(x.min()) - margin, float(y.min()) - margin
        nx = max(1, math.ceil((float(x.max()) + margin - x0) / px))
        ny = max(1, math.ceil((float(y.max()) + margin - y0) / px))
        return cls(x0_nm=x0, y0_nm=y0, pixel_size_nm=px, nx=nx, ny=ny)

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)``."""
        return (self.ny, self.nx)

    @property
    def origin_nm(self) -> tuple[float, float]:
        """``(x0_nm, y0_nm)``."""
        return (self.x0_nm, self.y0_nm)

    @property
    def extent_nm(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the pixel edges, nm.

        This is matplotlib's ``extent`` for ``imshow(image, origin="lower")``.
        """
        px = self.pixel_size_nm
        return (self.x0_nm, self.x0_nm + self.nx * px, self.y0_nm, self.y0_nm + self.ny * px)

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Meshgrids ``(X, Y)`` of the pixel centres, each shape ``(ny, nx)``, nm."""
        rows, cols = np.mgrid[0 : self.ny, 0 : self.nx]
        x, y = pixel_to_xy(rows, cols, self.pixel_size_nm, self.origin_nm)
        return np.asarray(x, dtype=float), np.asarray(y, dtype=float)

    def _centres_of(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Centres of the given pixels, shape ``(n, 2)``, nm."""
        x, y = pixel_to_xy(rows, cols, self.pixel_size_nm, self.origin_nm)
        return np.column_stack([np.asarray(x, dtype=float), np.asarray(y, dtype=float)])


# --------------------------------------------------------------------------------------
# input validation and shared geometry
# --------------------------------------------------------------------------------------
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


def _delaunay(points: np.ndarray) -> Delaunay:
    try:
        return Delaunay(points)
    except QhullError:
        raise ConfigError(
            "samples: the positions are collinear or coincident; a triangulation needs samples "
            "spread in two dimensions"
        ) from None


def _image_from(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    img = np.full(mask.shape, np.nan)
    img[mask] = values
    return img


# --------------------------------------------------------------------------------------
# griddata methods
# --------------------------------------------------------------------------------------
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


# --------------------------------------------------------------------------------------
# local neighbourhoods shared by pixel blocks
# --------------------------------------------------------------------------------------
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


# --------------------------------------------------------------------------------------
# thin-plate spline
# --------------------------------------------------------------------------------------
def _tps_sq(d2: np.ndarray) -> np.ndarray:
    """Thin-plate kernel ``r**2 log r = d2 log(d2) / 2`` of squared distances (0 at 0), nm."""
    out = np.zeros_like(d2)
    np.log(d2, out=out, where=d2 > 0)
    out *= d2
    out *= 0.5
    return out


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


# --------------------------------------------------------------------------------------
# biharmonic inpainting
# --------------------------------------------------------------------------------------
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


# --------------------------------------------------------------------------------------
# kriging
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class KrigingParams:
    """Covariance of the height field around its least-squares plane.

    ``cov(r) = variance_nm2 * rho(r / length_scale_nm)`` with ``rho`` the correlation of
    ``kernel``, plus white measurement noise of standard deviation ``noise_nm``.

    Attributes
    ----------
    kernel : str
        One of :data:`KRIGING_KERNELS`.
    variance_nm2 : float
        Signal variance, nm**2 (>= 0; 0: the field is the plane).
    length_scale_nm : float
        Correlation length, nm (> 0).
    noise_nm : float
        Measurement-noise standard deviation, nm (>= 0).
    """

    kernel: str = "matern52"
    variance_nm2: float
    length_scale_nm: float
    noise_nm: float

    def __post_init__(self) -> None:
        if self.kernel not in KRIGING_KERNELS:
            raise ConfigError(f"kernel: expected one of {KRIGING_KERNELS}, got {self.kernel!r}")
        object.__setattr__(
            self, "variance_nm2", check_positive("variance_nm2", self.variance_nm2, allow_zero=True)
        )
        object.__setattr__(
            self, "length_scale_nm", check_positive("length_scale_nm", self.length_scale_nm)
        )
        object.__setattr__(
            self, "noise_nm", check_positive("noise_nm", self.noise_nm, allow_zero=True)
        )


# Variance of (mean of f over a cell's samples) - f(their mean position), in units of the
# signal variance: kappa * (spread2 / length**2) ** power, from the kernel's expansion at 0
# (exact for samples spread uniformly along a line, the worst case; see reconstruct_kriging).
_MERGE_ERROR = {"gaussian": (0.75, 2.0), "matern52": (6.25, 2.0), "matern32": (2.7, 1.5)}


def _correlation(kernel: str, d: np.ndarray) -> np.ndarray:
    """Correlation at scaled distance ``d = r / length_scale``."""
    if kernel == "matern52":
        s = math.sqrt(5.0) * d
        return (1.0 + s + s * s / 3.0) * np.exp(-s)
    if kernel == "matern32":
        s = math.sqrt(3.0) * d
        return (1.0 + s) * np.exp(-s)
    return np.exp(-0.5 * d * d)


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


def _fit_subsample(pts: np.ndarray, n_fit: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of up to ``n_fit`` samples: half at random, half in clusters of 10 neighbours.

    The clusters resolve the short-range correlation (and so the noise) even where random
    thinning leaves the samples far apart; the random half resolves long lags.  The choice
    depends on positions only, so the likelihood on the subset is a valid likelihood.
    """
    n = pts.shape[0]
    if n <= n_fit:
        return np.arange(n)
    per = 10
    n_clusters = max(1, n_fit // (2 * per))
    centres = rng.choice(n, size=n_clusters, replace=False)
    _, clustered = cKDTree(pts).query(pts[centres], k=per)
    chosen = np.unique(np.asarray(clustered).ravel())
    rest = np.setdiff1d(np.arange(n), chosen)
    extra = rng.choice(rest, size=min(rest.size, n_fit - chosen.size), replace=False)
    return np.concatenate([chosen, extra])


def _fit_kernel(
    kernel: str,
    dist: np.ndarray,
    r: np.ndarray,
    extent: float,
    fixed_l: float | None,
    fixed_noise: float | None,
) -> tuple[KrigingParams, float]:
    """Maximum-likelihood covariance of one family on a subsample; returns it and its NLL.

    ``dist`` (n, n) pairwise distances, nm; ``r`` (n,) residual heights, nm.  With the noise
    free, the variance is profiled out and ``(log length, log noise/signal variance)`` are
    searched; with the noise fixed, ``(log length, log variance)``.  A coarse grid search is
    refined by Nelder-Mead.
    """
    n = r.size
    eye = np.eye(n)
    var_r = float(r @ r) / n

    def chol_of(c: np.ndarray) -> np.ndarray | None:
        try:
            return cholesky(c, lower=True, check_finite=False)
        except (ScipyLinAlgError, np.linalg.LinAlgError):
            return None

    def nll_profiled(log_l: float, log_tau: float) -> float:
        chol = chol_of(
            _correlation(kernel, dist / math.exp(log_l)) + (math.exp(log_tau) + 1e-10) * eye
        )
        if chol is None:
            return math.inf
        a = solve_triangular(chol, r, lower=True, check_finite=False)
        sig2 = max(float(a @ a) / n, 1e-300)
        return 0.5 * n * (math.log(sig2) + 1.0) + float(np.log(np.diag(chol)).sum())

    noise2 = 0.0 if fixed_noise is None else fixed_noise**2

    def nll_fixed_noise(log_l: float, log_s2: float) -> float:
        s2 = math.exp(log_s2)
        cov = s2 * _correlation(kernel, dist / math.exp(log_l))
        chol = chol_of(cov + (noise2 + 1e-10 * s2) * eye)
        if chol is None:
            return math.inf
        a = solve_triangular(chol, r, lower=True, check_finite=False)
        return 0.5 * float(a @ a) + float(np.log(np.diag(chol)).sum())

    positive = dist[dist > 0]
    l_lo = max(float(positive.min()) if positive.size else extent * 1e-3, extent * 1e-4)
    l_hi = max(2.0 * extent, l_lo * 10)
    objective: Callable[[float, float], float]
    if fixed_noise is None:
        objective = nll_profiled
        second = np.log(np.logspace(-6, 0, 4))
        second_bounds = (math.log(1e-8), math.log(1e2))
    else:
        objective = nll_fixed_noise
        second = np.log(var_r * np.logspace(-2, 1, 4))
        second_bounds = (math.log(var_r * 1e-6), math.log(var_r * 1e3))
    if fixed_l is None:
        first = np.log(np.geomspace(l_lo, l_hi, 10))
    else:
        first = np.array([math.log(fixed_l)])
    best = min(((objective(a, b), a, b) for a in first for b in second), key=lambda t: t[0])
    if not math.isfinite(best[0]):
        raise ConfigError("kriging: the likelihood could not be evaluated (degenerate samples)")
    if fixed_l is None:
        res = optimize.minimize(
            lambda t: objective(t[0], t[1]),
            x0=[best[1], best[2]],
            method="Nelder-Mead",
            bounds=[(math.log(l_lo), math.log(l_hi)), second_bounds],
            options={"xatol": 1e-2, "fatol": 1e-2, "maxfev": 150},
        )
        log_l, opt2, value = float(res.x[0]), float(res.x[1]), float(res.fun)
    else:
        res = optimize.minimize_scalar(
            lambda t: objective(first[0], t), bounds=second_bounds, method="bounded"
        )
        log_l, opt2, value = float(first[0]), float(res.x), float(res.fun)
    ell = fixed_l if fixed_l is not None else math.exp(log_l)
    if fixed_noise is None:
        tau = math.exp(opt2)
        chol = chol_of(_correlation(kernel, dist / ell) + (tau + 1e-10) * eye)
        a = solve_triangular(chol, r, lower=True, check_finite=False)
        s2 = float(a @ a) / n
        noise = math.sqrt(tau * s2)
    else:
        s2, noise = math.exp(opt2), math.sqrt(noise2)
    params = KrigingParams(kernel=kernel, variance_nm2=s2, length_scale_nm=ell, noise_nm=noise)
    return params, value


@one_blas_thread
def fit_kriging(
    x_nm: Any,
    y_nm: Any,
    z_nm: Any,
    *,
    kernel: str = "auto",
    n_fit: int = 300,
    length_scale_nm: float | None = None,
    noise_nm: float | None = None,
    rng: np.random.Generator | int = 0,
) -> KrigingParams:
    """Fit the covariance of the heights around their least-squares plane.

    Maximum likelihood on a subsample of ``n_fit`` samples (half at random, half in clusters
    of 10 nearest neighbours): variance, length scale and noise of one covariance family, or,
    with ``kernel="auto"``, of each of :data:`KRIGING_KERNELS`, keeping the family of highest
    likelihood (same number of parameters, same data: a fair comparison).

    Parameters
    ----------
    x_nm, y_nm, z_nm : array_like, shape (n,)
        Sample positions and heights, nm.
    kernel : str
        ``"auto"`` or one of :data:`KRIGING_KERNELS`.
    n_fit : int
        Samples used by the likelihood (cost ``n_fit**3`` per evaluation; >= 10).
    length_scale_nm, noise_nm : float, optional
        Fix these instead of fitting them.
    rng : numpy.random.Generator or int
        Random generator (or seed) for the subsample.

    Returns
    -------
    KrigingParams
    """
    if kernel != "auto" and kernel not in KRIGING_KERNELS:
        raise ConfigError(f"kernel: expected 'auto' or one of {KRIGING_KERNELS}, got {kernel!r}")
    n_fit = _integer("n_fit", n_fit, 10)
    fixed_l = (
        None if length_scale_nm is None else check_positive("length_scale_nm", length_scale_nm)
    )
    fixed_noise = (
        None if noise_nm is None else check_positive("noise_nm", noise_nm, allow_zero=True)
    )
    x, y, z = _samples(x_nm, y_nm, z_nm, _MIN_SAMPLES["kriging"], "kriging")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    resid = z - _plane(x, y, z)(x, y)
    pts = np.column_stack([x, y])
    extent = max(float(np.hypot(np.ptp(x), np.ptp(y))), 1e-300)
    kernels = KRIGING_KERNELS if kernel == "auto" else (kernel,)
    scale_z = max(float(np.abs(z).max()), float(np.ptp(z)), 1e-300)
    if float(np.abs(resid).max()) <= 1e-10 * scale_z:
        logger.info("kriging: the samples lie on a plane; the field is the plane")
        return KrigingParams(
            kernel=kernels[0],
            variance_nm2=0.0,
            length_scale_nm=fixed_l if fixed_l is not None else extent,
            noise_nm=fixed_noise if fixed_noise is not None else 0.0,
        )
    sel = _fit_subsample(pts, n_fit, gen)
    p = pts[sel]
    dist = np.sqrt(_pairwise_sq(p[None])[0])
    fits = [_fit_kernel(k, dist, resid[sel], extent, fixed_l, fixed_noise) for k in kernels]
    for params, value in fits:
        logger.debug(
            "kriging: %s: sd %.4g nm, length %.4g nm, noise %.4g nm, -log L %.6g",
            params.kernel,
            math.sqrt(params.variance_nm2),
            params.length_scale_nm,
            params.noise_nm,
            value,
        )
    params, _ = min(fits, key=lambda t: t[1])
    logger.info(
        "kriging: fitted %s on %d samples: sd %.4g nm, length %.4g nm, noise %.4g nm",
        params.kernel,
        sel.size,
        math.sqrt(params.variance_nm2),
        params.length_scale_nm,
        params.noise_nm,
    )
    return params


def _quadratic_forms(mats: np.ndarray, owner: np.ndarray, vecs: np.ndarray) -> np.ndarray:
    """``vecs[i] @ mats[owner[i]] @ vecs[i]`` for every row ``i`` (``owner`` sorted).

    Rows of one matrix are stacked into a padded batch so that each matrix is used by one
    batched ``matmul`` instead of being copied once per row.
    """
    nm = mats.shape[0]
    counts = np.bincount(owner, minlength=nm)
    pos = np.arange(owner.size) - np.repeat(np.cumsum(counts) - counts, counts)
    qmax = int(counts.max())
    if nm * qmax > 4 * owner.size:  # very uneven groups: padding would waste memory
        return np.einsum("qi,qij,qj->q", vecs, mats[owner], vecs)
    pad = np.zeros((nm, qmax, vecs.shape[1]))
    pad[owner, pos] = vecs
    forms = np.einsum("bqi,bqi->bq", pad @ mats, pad)
    return forms[owner, pos]


@one_blas_thread
def reconstruct_kriging(
    x_nm: Any,
    y_nm: Any,
    z_nm: Any,
    grid: GridSpec,
    *,
    max_gap_nm: float | None = None,
    params: KrigingParams | None = None,
    kernel: str = "auto",
    neighbors: int = 128,
    cells_per_length: float = 12.0,
    n_fit: int = 300,
    return_std: bool = False,
    rng: np.random.Generator | int = 0,
) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gaussian-process regression (simple kriging around the least-squares plane).

    The heights are the least-squares plane plus a zero-mean Gaussian field with covariance
    ``params`` plus white noise.  Samples are merged per cell of ``length_scale_nm /
    cells_per_length`` (grid-aligned): the cell holds the mean position and height, its
    noise variance is ``noise_nm**2 / count`` plus the variance of the merge error,
    ``kappa * variance * (spread**2 / length**2) ** p`` with ``spread**2`` the samples' mean
    squared distance from their mean and ``(kappa, p)`` from the kernel's expansion at 0
    (exact for samples spread evenly along a line).  Each quadtree block of pixels is then
    predicted from its ``neighbors`` nearest cells, all blocks' systems solved in batches.
    With every cell in one neighbourhood and no merging this is exact simple kriging (tested
    against the dense formulas).

    Parameters
    ----------
    x_nm, y_nm, z_nm : array_like, shape (n,)
        Sample positions and heights, nm.
    grid : GridSpec
        Output grid.
    max_gap_nm : float, optional
        A pixel is valid within this distance of a sample (default 3 pixels; inf: no limit).
    params : KrigingParams, optional
        Covariance; fitted by :func:`fit_kriging` (with ``kernel``, ``n_fit``, ``rng``) if
        not given.
    kernel : str
        Covariance family for the fit: ``"auto"`` (highest likelihood) or one of
        :data:`KRIGING_KERNELS`.
    neighbors : int
        Merged cells per local system (>= 3).
    cells_per_length : float
        Samples are merged in square cells of ``length_scale_nm / cells_per_length``.
    n_fit : int
        Subsample size of the likelihood fit.
    return_std : bool
        Also return the posterior standard deviation of the height (without noise), under
        the fitted model; it grows from about ``noise_nm / sqrt(count)`` on a track to
        ``sqrt(variance_nm2)`` far from data.
    rng : numpy.random.Generator or int
        Random generator (or seed) for the fit's subsample.

    Returns
    -------
    image_nm : ndarray, shape (ny, nx)
        Posterior mean height, nm; NaN where not valid.
    valid_mask : ndarray of bool, shape (ny, nx)
    std_nm : ndarray, shape (ny, nx)
        Only with ``return_std``: posterior standard deviation, nm; NaN where not valid.
    """
    x, y, z = _samples(x_nm, y_nm, z_nm, _MIN_SAMPLES["kriging"], "kriging")
    gap = _max_gap(max_gap_nm, grid)
    k_max = _integer("neighbors", neighbors, 3)
    cpl = check_positive("cells_per_length", cells_per_length)
    if params is None:
        params = fit_kriging(x, y, z, kernel=kernel, n_fit=n_fit, rng=rng)
    elif not isinstance(params, KrigingParams):
        raise ConfigError(f"params: expected a KrigingParams, got {type(params).__name__}")
    plane = _plane(x, y, z)
    valid, _ = _near_mask(cKDTree(np.column_stack([x, y])), grid, gap)
    rows, cols = np.nonzero(valid)
    img = np.full(grid.shape, np.nan)
    std_img = np.full(grid.shape, np.nan)
    s2 = params.variance_nm2
    if s2 == 0.0:
        p = grid._centres_of(rows, cols)
        img[rows, cols] = plane(p[:, 0], p[:, 1])
        std_img[rows, cols] = 0.0
        return (img, valid, std_img) if return_std else (img, valid)
    ell = params.length_scale_nm
    resid = z - plane(x, y)
    cells, rz, count, spread2 = _merge_cells(x, y, resid, ell / cpl, grid.origin_nm)
    k = min(k_max, cells.shape[0])
    kappa, power = _MERGE_ERROR[params.kernel]
    noise_var = (  # per merged cell: averaged noise + merging error + jitter
        params.noise_nm**2 / count + kappa * s2 * (spread2 / ell**2) ** power + 1e-10 * s2
    )
    tree = cKDTree(cells)
    blocks = _plan_blocks(grid, valid, tree, k)
    nb = blocks.centres.shape[0]
    out = np.empty(blocks.rows.size)
    out_var = np.empty(blocks.rows.size if return_std else 0)
    max_pixels = _CHUNK_PIXELS // 4 if return_std else _CHUNK_PIXELS
    for pix, blk in _pixel_chunks(blocks.block, nb, max_pixels):
        nbr = blocks.neighbours[blk]  # (b, k)
        loc = cells[nbr]  # (b, k, 2)
        cov = s2 * _correlation(params.kernel, np.sqrt(_pairwise_sq(loc)) / ell)
        cov[:, np.arange(k), np.arange(k)] += noise_var[nbr]
        b = blocks.block[pix] - blk.start
        p = grid._centres_of(blocks.rows[pix], blocks.cols[pix])  # (q, 2)
        kstar = s2 * _correlation(params.kernel, np.sqrt(_to_neighbours_sq(p, loc[b])) / ell)
        if return_std:
            inv = np.linalg.inv(cov)  # (b, k, k)
            alpha = np.einsum("bij,bj->bi", inv, rz[nbr])
            out_var[pix] = np.maximum(s2 - _quadratic_forms(inv, b, kstar), 0.0)
        else:
            alpha = _solve_batched(cov, rz[nbr])
        out[pix] = np.einsum("qk,qk->q", kstar, alpha[b])
    p = grid._centres_of(blocks.rows, blocks.cols)
    img[blocks.rows, blocks.cols] = out + plane(p[:, 0], p[:, 1])
    if return_std:
        std_img[blocks.rows, blocks.cols] = np.sqrt(out_var)
        return img, valid, std_img
    return img, valid


# --------------------------------------------------------------------------------------
# dispatch
# --------------------------------------------------------------------------------------
_FUNCTIONS: dict[str, Callable[..., Any]] = {
    "nearest": reconstruct_nearest,
    "linear": reconstruct_linear,
    "cubic": reconstruct_cubic,
    "rbf": reconstruct_rbf,
    "biharmonic": reconstruct_biharmonic,
    "kriging": reconstruct_kriging,
}


def _options_of(method: str) -> tuple[str, ...]:
    sig = inspect.signature(_FUNCTIONS[method])
    names = [p.name for p in sig.parameters.values() if p.kind is inspect.Parameter.KEYWORD_ONLY]
    return tuple(n for n in names if n != "return_std")


def reconstruct(
    x_nm: Any, y_nm: Any, z_nm: Any, grid: GridSpec, method: str, **options: Any
) -> tuple[np.ndarray, np.ndarray]:
    """Rebuild a height map from scattered samples.

    Parameters
    ----------
    x_nm, y_nm : array_like, shape (n,)
        Measured sample positions, nm (finite, else :class:`ConfigError`).
    z_nm : array_like, shape (n,)
        Measured heights, nm; samples with non-finite height are dropped (warning logged).
    grid : GridSpec
        Output grid.
    method : str
        One of :data:`METHODS`.
    **options
        Keyword options of ``reconstruct_<method>`` (e.g. ``max_gap_nm`` for all).  For the
        kriging standard deviation call :func:`reconstruct_kriging` with ``return_std=True``.

    Returns
    -------
    image_nm : ndarray of float64, shape (ny, nx)
        Heights, nm; NaN outside ``valid_mask``.
    valid_mask : ndarray of bool, shape (ny, nx)
        Pixels supported by data (see the module docstring).

    Raises
    ------
    ConfigError
        Unknown method or option, invalid samples or option values.
    """
    if not isinstance(grid, GridSpec):
        raise ConfigError(f"grid: expected a GridSpec, got {type(grid).__name__}")
    if method not in METHODS:
        raise ConfigError(f"method: expected one of {METHODS}, got {method!r}")
    if "return_std" in options:
        raise ConfigError(
            "return_std: reconstruct() returns (image_nm, valid_mask); call "
            "reconstruct_kriging(..., return_std=True) for the standard-deviation map"
        )
    allowed = _options_of(method)
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(
            f"options: method {method!r} accepts {allowed}, got unknown {tuple(unknown)}"
        )
    result = _FUNCTIONS[method](x_nm, y_nm, z_nm, grid, **options)
    return result[0], result[1]
