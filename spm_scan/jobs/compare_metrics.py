"""What ``compare`` measures of each run, arrays in and numbers out: where a raster puts the
extremum (:func:`raster_extremum` on :func:`raster_image`), the raster path at the climb's
error (:func:`equal_error_path`), the reconstruction of the neighbourhood
(:func:`neighbourhood_metrics`) and the Cramer-Rao bounds of a run's own samples
(:func:`sample_bounds`).  The true surface is used for evaluation only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from reconstruction.bounds import quadratic_crb_nm, translation_crb_nm
from reconstruction.grid import GridSpec, reconstruct
from reconstruction.localisation import fit_quadratic_extremum, subpixel_peak
from reconstruction.metrics import compare_maps
from spm_scan.base.rows import COL_X_NM, COL_X_SET_NM, COL_Y_NM, COL_Y_SET_NM, COL_Z_NM
from spm_scan.base.units import pixel_to_xy, xy_to_pixel
from spm_scan.sample.surface import Surface
from spm_scan.sample.truth import Extremum

__all__ = [
    "CRB_RADIUS_PX",
    "equal_error_path",
    "neighbourhood_metrics",
    "raster_extremum",
    "raster_image",
    "raster_lines_for_path",
    "sample_bounds",
]


class PathError(Protocol):
    """A run's path and error (a :class:`~spm_scan.jobs.compare.RunResult`)."""

    @property
    def path_nm(self) -> float: ...

    @property
    def error_nm(self) -> float: ...


def raster_lines_for_path(width_nm: float, path_nm: float) -> int:
    """Line count whose raster path over a square of side ``width_nm`` is closest to ``path_nm``."""
    best, best_d = 2, math.inf
    for n in range(2, 4097):
        p = n * width_nm + (n - 1) * (width_nm + width_nm / n)
        d = abs(p - path_nm)
        if d < best_d:
            best, best_d = n, d
        if p > path_nm:
            break
    return best


def raster_image(rows: np.ndarray, grid: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """The raster image an instrument makes: the mean of the samples in each pixel (NaN: none)."""
    r, c = xy_to_pixel(
        rows[:, COL_X_NM], rows[:, COL_Y_NM], grid.pixel_size_nm, (grid.x0_nm, grid.y0_nm)
    )
    i, j = np.rint(r).astype(int), np.rint(c).astype(int)
    inside = (i >= 0) & (i < grid.ny) & (j >= 0) & (j < grid.nx)
    lin = i[inside] * grid.nx + j[inside]
    count = np.bincount(lin, minlength=grid.nx * grid.ny).reshape(grid.ny, grid.nx)
    total = np.bincount(lin, weights=rows[inside, COL_Z_NM], minlength=grid.nx * grid.ny).reshape(
        grid.ny, grid.nx
    )
    valid = count > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(valid, total / np.maximum(count, 1), np.nan), valid


def raster_extremum(
    rows: np.ndarray,
    region: tuple[float, float, float, float],
    lines: int,
    kind: str,
    fit_radius_nm: float,
) -> tuple[float, float, bool, tuple[np.ndarray, np.ndarray, GridSpec]]:
    """Where a raster of ``lines`` lines over ``region`` puts the extremum (``kind``: max, min):
    the raster image's argmax (:func:`raster_image`, pixel = line spacing) refined by a local
    quadratic fit to the raw samples within ``max(fit_radius_nm, 1.5 spacings)`` of it -- the
    paraboloid an analyst fits to the top of a peak; the 3x3 grid refinement
    (:func:`~reconstruction.localisation.subpixel_peak`) where the fit fails.  Returns
    ``(x_nm, y_nm, ok, (image, valid, grid))``."""
    x0, y0, x1, y1 = region
    h = (y1 - y0) / lines
    grid = GridSpec(x0_nm=x0, y0_nm=y0, pixel_size_nm=h, nx=max(1, round((x1 - x0) / h)), ny=lines)
    img, valid = raster_image(rows, grid)
    r, c, ok = subpixel_peak(img, extremum=kind)
    x, y = pixel_to_xy(r, c, h, (x0, y0))
    rad = max(fit_radius_nm, 1.5 * h)
    near = np.hypot(rows[:, COL_X_NM] - x, rows[:, COL_Y_NM] - y) <= rad
    fit = fit_quadratic_extremum(rows[near, COL_X_NM], rows[near, COL_Y_NM], rows[near, COL_Z_NM])
    if fit.ok and fit.kind == kind and math.hypot(fit.x_nm - x, fit.y_nm - y) <= rad:
        x, y, ok = fit.x_nm, fit.y_nm, True
    return float(x), float(y), bool(ok), (img, valid, grid)


def equal_error_path(sweep: Sequence[PathError], target_error_nm: float) -> tuple[float, bool]:
    """Raster path reaching ``target_error_nm``, log-log interpolated on the sweep; ``(path, censored)``."""
    pts = sorted(sweep, key=lambda r: r.path_nm)
    for k, r in enumerate(pts):
        if r.error_nm <= target_error_nm:
            if k == 0:
                return r.path_nm, False
            a = pts[k - 1]
            if a.error_nm <= 0 or r.error_nm <= 0 or a.error_nm == r.error_nm:
                return r.path_nm, False
            t = (math.log(target_error_nm) - math.log(a.error_nm)) / (
                math.log(r.error_nm) - math.log(a.error_nm)
            )
            t = min(max(t, 0.0), 1.0)
            return math.exp(
                math.log(a.path_nm) + t * (math.log(r.path_nm) - math.log(a.path_nm))
            ), False
    return pts[-1].path_nm, True


def neighbourhood_metrics(
    rows: np.ndarray,
    surface: Surface,
    truth: Extremum,
    pixel_size_nm: float,
    radius_nm: float,
    method: str,
) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """Reconstruction of the samples around the truth, scored on the disc of ``radius_nm``."""
    half = radius_nm + pixel_size_nm
    n = max(4, math.ceil(2 * half / pixel_size_nm))
    x0 = truth.x_nm - 0.5 * n * pixel_size_nm
    y0 = truth.y_nm - 0.5 * n * pixel_size_nm
    grid = GridSpec(x0_nm=x0, y0_nm=y0, pixel_size_nm=pixel_size_nm, nx=n, ny=n)
    gx, gy = grid.centres()
    true_map = surface.height_nm(gx, gy)
    roi = (np.hypot(gx - truth.x_nm, gy - truth.y_nm) <= radius_nm) & np.isfinite(true_map)
    near = (
        np.hypot(rows[:, COL_X_NM] - truth.x_nm, rows[:, COL_Y_NM] - truth.y_nm)
        <= half + 4 * pixel_size_nm
    )
    sel = rows[near]
    if sel.shape[0] < 8:
        return {"rmse": math.nan, "coverage": 0.0}, {}
    img, valid = reconstruct(
        sel[:, COL_X_NM], sel[:, COL_Y_NM], sel[:, COL_Z_NM], grid, method, max_gap_nm=pixel_size_nm
    )
    m = compare_maps(img, true_map, roi, valid)
    return m, {
        "image_nm": img,
        "valid": valid,
        "truth_nm": true_map,
        "roi": roi,
        "x0_nm": np.array(x0),
        "y0_nm": np.array(y0),
        "pixel_size_nm": np.array(pixel_size_nm),
    }


#: the local-quadratic Cramer-Rao bound uses the samples within this many image pixels of the
#: extremum (the climb's orbits are 1 and 0.5 px: within 1.5 px is its whole estimate)
CRB_RADIUS_PX = 1.5


#: a measured noise below this fraction of the heights' magnitude is the arithmetic's, not the
#: instrument's (an ideal stage's readings differ by rounding): the bound is then not defined
NOISE_RESOLUTION = 1e-12


def _height_scale_nm(rows: np.ndarray) -> float:
    """The magnitude of a run's heights (at least 1 nm), nm."""
    z = np.abs(rows[:, COL_Z_NM])
    z = z[np.isfinite(z)]
    return max(1.0, float(z.max())) if z.size else 1.0


def sample_bounds(
    rows: np.ndarray, surface: Surface, truth: Extremum, noise_nm: float, px: float
) -> tuple[float, float]:
    """The Cramer-Rao bounds of a run's own samples (``reconstruction.bounds``): the surface's
    shape known (translation) and the top only known to be locally quadratic, both for the
    measured noise at the commanded positions (evaluation only: the true surface is used).
    The quadratic bound is NaN where it is not finite or exceeds ``CRB_RADIUS_PX``: the samples
    within that radius do not locate a quadratic's top at all (a raster of 4-7 lines over the
    prior square has too few of them there), and an error over it would read as 0."""
    if rows.shape[0] == 0 or not noise_nm > NOISE_RESOLUTION * _height_scale_nm(rows):
        return math.nan, math.nan  # no noise measured (an ideal instrument): no bound
    x, y = rows[:, COL_X_SET_NM], rows[:, COL_Y_SET_NM]
    d = surface.derivatives(x, y)
    ok = np.isfinite(d[1]) & np.isfinite(d[2])
    t = translation_crb_nm(d[1][ok], d[2][ok], noise_nm)
    h = surface.derivatives(np.array([truth.x_nm]), np.array([truth.y_nm]))[:, 0]
    hess = np.array([[h[3], h[4]], [h[4], h[5]]])
    q = quadratic_crb_nm(
        x, y, extremum_nm=(truth.x_nm, truth.y_nm), hessian_per_nm=hess, noise_nm=noise_nm,
        radius_nm=CRB_RADIUS_PX * px,
    )  # fmt: skip
    if not (math.isfinite(q) and q <= CRB_RADIUS_PX * px):
        q = math.nan
    return t, q
