"""``kriging``: Gaussian-process regression around the least-squares plane, its covariance fitted
by maximum likelihood (:func:`fit_kriging`), merged cells and local neighbourhoods."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize
from scipy.linalg import LinAlgError as ScipyLinAlgError
from scipy.linalg import cholesky, solve_triangular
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
from reconstruction.grid._samples import (
    _MIN_SAMPLES,
    _integer,
    _max_gap,
    _near_mask,
    _plane,
    _samples,
)
from reconstruction.threads import one_blas_thread
from spm_scan.base.errors import ConfigError, check_positive

__all__ = ["KRIGING_KERNELS", "KrigingParams", "fit_kriging", "reconstruct_kriging"]

logger = logging.getLogger("reconstruction.grid")  # the public face's name, as before the split

KRIGING_KERNELS: tuple[str, ...] = ("matern52", "matern32", "gaussian")
"""Covariance families accepted by :func:`fit_kriging` (Matern nu = 5/2, 3/2; squared exp.)."""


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
    max_length_scale_nm: float | None = None,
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
    max_length_scale_nm : float, optional
        A family whose fitted length scale is longer is fitted again with the length fixed at
        this: a map that must resolve features of this size may not be smoother.  Where the
        features are sparse, a subsample of a few hundred samples can hold almost none of
        them, and the likelihood then fits the ground between them (``explore`` on 80 small
        particles over 320 px: one subsample in four gave a length of 14 nm and no
        candidates, where the particles are 3 nm wide).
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
    max_l = (
        None
        if max_length_scale_nm is None
        else check_positive("max_length_scale_nm", max_length_scale_nm)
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
    if max_l is not None and fixed_l is None:
        fits = [
            _fit_kernel(prm.kernel, dist, resid[sel], extent, max_l, fixed_noise)
            if prm.length_scale_nm > max_l
            else (prm, value)
            for prm, value in fits
        ]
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
    max_length_scale_nm: float | None = None,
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
    max_length_scale_nm : float, optional
        The fitted length scale's ceiling (:func:`fit_kriging`).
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
        params = fit_kriging(
            x, y, z, kernel=kernel, n_fit=n_fit, max_length_scale_nm=max_length_scale_nm, rng=rng
        )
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
