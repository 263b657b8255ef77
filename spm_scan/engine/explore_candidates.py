"""``explore``'s candidates: the survey's samples gridded into a map, the map's peaks, and the
ones worth a climb (:func:`find_candidates`, step 3 of :mod:`spm_scan.engine.explore`).

A peak is a candidate when it is interior, its prominence clears the asked fraction of ``H``
and the margin the map's noise could fake (:func:`spm_scan.control.survey.candidate_floor_nm`,
from the map's standard error where it is below one sample's measured noise, else that noise).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from reconstruction.features import MapPeaks, map_peaks, refine_peak
from reconstruction.grid import GridSpec, reconstruct, reconstruct_kriging
from spm_scan.base.units import pixel_to_xy
from spm_scan.control.survey import SurveyDesign, candidate_floor_nm, default_prominence_nm

__all__ = ["MAX_CANDIDATES", "Candidates", "find_candidates", "key_saddle"]

log = logging.getLogger(__name__)

#: most candidates climbed (the most prominent first); the rest are recorded, not climbed
MAX_CANDIDATES = 2000


@dataclass(frozen=True, kw_only=True)
class Candidates:
    """What the survey's samples say: the map, all its peaks, and the candidates among them.

    Attributes
    ----------
    image_nm, valid : ndarray, shape (ny, nx)
        The survey gridded (``grid``) and the pixels it supports.
    grid : GridSpec
        The map's grid (``design.grid_pixel_nm``).
    peaks : MapPeaks
        Every local extremum of the map with its prominence.
    peak_xy : ndarray, shape (n, 2)
        The peaks' pixel centres, nm.
    peak_t : ndarray, shape (n,)
        When the survey passed nearest to each peak, s.
    floor_nm : ndarray, shape (n,)
        The prominence the map's noise could fake at each peak.
    selected : ndarray of int
        Indices into ``peaks`` of the candidates, most prominent first.
    x_nm, y_nm, height_nm : ndarray
        The candidates, placed to sub-pixel on the map.
    min_prominence_nm : float
        ``H`` (given, or from the survey's height range).
    """

    image_nm: np.ndarray
    valid: np.ndarray
    grid: GridSpec
    peaks: MapPeaks
    peak_xy: np.ndarray
    peak_t: np.ndarray
    floor_nm: np.ndarray
    selected: np.ndarray
    x_nm: np.ndarray
    y_nm: np.ndarray
    height_nm: np.ndarray
    min_prominence_nm: float


def find_candidates(
    samples: np.ndarray,
    design: SurveyDesign,
    *,
    min_prominence_nm: float | None,
    extremum: str = "max",
    method: str = "kriging",
    seed: int = 0,
) -> Candidates:
    """The survey's candidates (module docstring, step 3).

    Parameters
    ----------
    samples : ndarray, shape (n, 4)
        ``(x_nm, y_nm, z_nm, t_s)`` of the survey's readings (measured positions).
    design : SurveyDesign
        Its region, grid pixel, spacing, noise and candidate threshold.
    min_prominence_nm : float or None
        ``H`` (None: :func:`~spm_scan.control.survey.default_prominence_nm` of the heights).
    extremum, method, seed
        ``max`` or ``min``; the gridding (:data:`reconstruction.grid.METHODS`; kriging gives
        the map's own standard error for the noise margin, the others the probe's noise);
        the kriging fit's subsample.
    """
    x, y, z, t = (np.asarray(samples[:, k], float) for k in range(4))
    h = float(min_prominence_nm) if min_prominence_nm is not None else default_prominence_nm(z)
    x0, y0, x1, y1 = design.region_nm
    g = design.grid_pixel_nm
    grid = GridSpec(
        x0_nm=x0,
        y0_nm=y0,
        pixel_size_nm=g,
        nx=max(3, math.ceil((x1 - x0) / g)),
        ny=max(3, math.ceil((y1 - y0) / g)),
    )
    if method == "kriging":
        img, valid, std = reconstruct_kriging(  # type: ignore[misc]
            x,
            y,
            z,
            grid,
            max_gap_nm=design.spacing_nm,
            max_length_scale_nm=design.feature_size_nm,  # the map resolves what is asked for
            return_std=True,
            rng=seed,
        )
    else:
        img, valid = reconstruct(x, y, z, grid, method, max_gap_nm=design.spacing_nm)
        std = np.full(img.shape, design.noise_nm)
    # the noise's share of the map's error: at most one sample's noise.  Kriging's posterior
    # standard deviation also holds the map's ignorance between the lines (up to the field's
    # own spread), which no noise can fake a peak with, and which made the threshold hang on
    # the fitted covariance (a grating: 476-671 candidates over four fit subsamples)
    std = np.minimum(np.where(np.isfinite(std), std, design.noise_nm), design.noise_nm)
    pk = map_peaks(img, valid, kind=extremum)
    floor = candidate_floor_nm(std[pk.row, pk.col], std[pk.saddle_row, pk.saddle_col])
    px_, py_ = pixel_to_xy(pk.row.astype(float), pk.col.astype(float), g, grid.origin_nm)
    peak_xy = np.column_stack([np.asarray(px_, float), np.asarray(py_, float)])
    peak_t = t[cKDTree(np.column_stack([x, y])).query(peak_xy)[1]] if len(pk) else np.zeros(0)
    sel = np.flatnonzero(
        pk.interior
        & (pk.prominence_nm >= design.candidate_fraction * h)
        & (pk.prominence_nm >= floor)
    )
    if sel.size > MAX_CANDIDATES:
        log.warning(
            "explore: %d candidates; climbing the %d most prominent", sel.size, MAX_CANDIDATES
        )
        sel = sel[:MAX_CANDIDATES]
    refined = [refine_peak(img, int(pk.row[k]), int(pk.col[k]), kind=extremum) for k in sel]
    cx, cy = pixel_to_xy(
        np.array([r[0] for r in refined], float), np.array([r[1] for r in refined], float),
        g, grid.origin_nm,
    )  # fmt: skip
    return Candidates(
        image_nm=img,
        valid=valid,
        grid=grid,
        peaks=pk,
        peak_xy=peak_xy,
        peak_t=peak_t,
        floor_nm=floor,
        selected=sel,
        x_nm=np.asarray(cx, float).reshape(-1),
        y_nm=np.asarray(cy, float).reshape(-1),
        height_nm=np.array([r[2] for r in refined], float),
        min_prominence_nm=h,
    )


def key_saddle(
    candidates: Mapping[str, np.ndarray],
    x_nm: float,
    y_nm: float,
    t_s: float,
    velocity_nm_s: tuple[float, float],
) -> tuple[float, int]:
    """The key saddle of the candidate nearest to ``(x, y)`` at time ``t``: ``(saddle_nm,
    candidate)`` (``(nan, -1)`` without candidates).

    The candidates are moved by the drift ``velocity_nm_s`` (``(vx, vy)``, nm/s; not moved
    where it is not finite) from when the survey saw them (``t_seen_s``).  Only candidates: a
    map's wrinkle next to a top (a local maximum with no prominence) must not lend the top its
    saddle.
    """
    if not candidates or candidates["x_nm"].size == 0:
        return math.nan, -1
    cx, cy, ts = candidates["x_nm"], candidates["y_nm"], candidates["t_seen_s"]
    vx, vy = velocity_nm_s
    if math.isfinite(vx) and math.isfinite(vy):
        cx, cy = cx + vx * (t_s - ts), cy + vy * (t_s - ts)
    k = int(np.argmin(np.hypot(cx - x_nm, cy - y_nm)))
    return float(candidates["saddle_nm"][k]), k
