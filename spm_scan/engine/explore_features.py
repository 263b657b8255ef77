"""What a climb's lock is worth to ``explore``: its top, and whether it is a feature already
found (step 5 of :mod:`spm_scan.engine.explore`).

A lock is a feature when its prominence -- the climb's own top height (:func:`climb_top_nm`)
above the key saddle the survey map gives that peak -- is at least ``H``, and when a circle
round it finds higher ground (:func:`higher_ground`), its height above the lowest reading on
the straight way there (:func:`lowest_on_way_nm`: a col at or below the key saddle, so a bound
on the prominence) is at least ``H`` too; a lock within
:func:`merge_radius_nm` of a feature already found (moved by the drift to the lock's time) is
the same extremum (:func:`same_feature`: the climbs are merged).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from reconstruction.localisation import fit_quadratic_extremum
from spm_scan.base.rows import COL_X_NM, COL_X_SET_NM, COL_Y_NM, COL_Y_SET_NM, COL_Z_NM

__all__ = [
    "Feature",
    "climb_top_nm",
    "higher_ground",
    "lowest_on_way_nm",
    "merge_radius_nm",
    "most_extreme_near_nm",
    "same_feature",
    "way_bound_nm",
]


@dataclass
class Feature:
    """One feature found (a row of ``/entry/features``,
    :data:`spm_scan.engine.explore_tables.FEATURE_COLUMNS`: the lock's position at ``t_s``,
    nm, before any drift correction)."""

    x_nm: float
    y_nm: float
    uncertainty_nm: float
    height_nm: float
    prominence_nm: float
    saddle_nm: float
    curvature_per_nm: float
    lock_z: float
    t_s: float
    row_start: int
    row_end: int
    candidate: int
    climbs: int = 1


def merge_radius_nm(u1_nm: float, u2_nm: float, r0_nm: float, k: float) -> float:
    """Two locks closer than this are one extremum: ``max(k * max(u1, u2), r0)``.

    ``k`` standard errors of the larger estimate (the difference of two estimates of one point
    has a standard error of at most ``sqrt(2)`` times the larger one), and never less than the
    climbing orbit ``r0``: two maxima closer than the orbit that tests them are one to the
    climb (its lock test asks for the extremum within ``r0`` of the orbit's centre), and the
    lock's uncertainty counts the noise only, not the top's asymmetry (issue 22)."""
    return max(k * max(u1_nm, u2_nm), r0_nm)


def same_feature(
    lock: Mapping[str, Any],
    features: Sequence[Feature],
    predict: Callable[[float, float, float, float], tuple[float, float]],
    merge_sigmas: float,
) -> int:
    """The feature already found that this lock is (or -1): the first within
    :func:`merge_radius_nm` of the lock.

    Parameters
    ----------
    lock : mapping
        The lock's ``x_nm, y_nm, t_s, uncertainty_nm`` and its climb's orbit ``r0_nm``.
    features : sequence of Feature
        The features found so far.
    predict : callable
        ``predict(x_nm, y_nm, t_from_s, t_to_s) -> (x_nm, y_nm)``: where the drift has moved
        a point by then.
    merge_sigmas : float
        ``k`` of :func:`merge_radius_nm`.
    """
    for k, f in enumerate(features):
        x, y = predict(f.x_nm, f.y_nm, f.t_s, lock["t_s"])
        r = merge_radius_nm(lock["uncertainty_nm"], f.uncertainty_nm, lock["r0_nm"], merge_sigmas)
        if math.hypot(lock["x_nm"] - x, lock["y_nm"] - y) <= r:
            return k
    return -1


def climb_top_nm(rows: np.ndarray, x: float, y: float, r: float, extremum: str) -> float:
    """The top's height from a climb's own samples within ``r`` of the estimate ``(x, y)``:
    a local quadratic's value at its stationary point (the nearest extreme reading when the
    fit fails), nm; nan with fewer than 7 readings there.

    Parameters
    ----------
    rows : ndarray, shape (n, 8)
        The climb's rows (:mod:`spm_scan.base.rows`; the set-points and heights are used).
    x, y, r : float
        The lock's estimate and the radius around it, nm.
    extremum : str
        ``max`` or ``min``.
    """
    xs, ys, zs = rows[:, COL_X_SET_NM], rows[:, COL_Y_SET_NM], rows[:, COL_Z_NM]
    near = (np.hypot(xs - x, ys - y) <= r) & np.isfinite(zs)
    if near.sum() < 7:
        return math.nan
    fit = fit_quadratic_extremum(xs[near], ys[near], zs[near])
    if fit.ok and fit.kind == extremum and math.hypot(fit.x_nm - x, fit.y_nm - y) <= r:
        return float(fit.z_nm)
    return float(np.max(zs[near]) if extremum == "max" else np.min(zs[near]))


def higher_ground(
    rows: np.ndarray, x: float, y: float, rho: float, top_nm: float, margin_nm: float, extremum: str
) -> int:
    """The row of the highest reading on a circle of radius ``rho`` round a top ``(x, y)``
    when it stands more than ``margin_nm`` above the top's height ``top_nm``, else -1.

    Parameters
    ----------
    rows : ndarray, shape (n, 8)
        The circle's rows (:mod:`spm_scan.base.rows`; the way out to it, inside ``0.9 rho``,
        is not looked at).
    x, y, rho : float
        The top's estimate and the circle's radius, nm.
    top_nm, margin_nm : float
        The top's height, and by how much more a reading is higher ground (some noise sigmas).
    extremum : str
        ``max`` (higher) or ``min`` (deeper).
    """
    sign = 1.0 if extremum == "max" else -1.0
    z = np.where(np.isfinite(rows[:, COL_Z_NM]), sign * rows[:, COL_Z_NM], -np.inf)
    on = np.flatnonzero(np.hypot(rows[:, COL_X_NM] - x, rows[:, COL_Y_NM] - y) >= 0.9 * rho)
    if on.size == 0:
        return -1
    k = int(on[np.argmax(z[on])])
    return k if z[k] > sign * top_nm + margin_nm else -1


def lowest_on_way_nm(
    rows: np.ndarray, p: tuple[float, float], extremum: str, until_nm: float | None = None
) -> float:
    """The lowest reading (the highest for minima) on the way from ``p`` on: the rows after
    the set-point nearest to ``p`` (the way there from where the tip was comes before it),
    nm; NaN without a reading.  Any way from a top to higher ground passes at or below its
    key saddle, so ``top - lowest`` bounds the top's prominence from above.

    With ``until_nm`` only the readings before the first one beyond it (higher, for maxima)
    count, and NaN when none is: the way must reach higher ground for the bound to hold (a
    way the map drew, not one to a reading already higher)."""
    xs, ys = rows[:, COL_X_SET_NM], rows[:, COL_Y_SET_NM]
    k = int(np.argmin(np.hypot(xs - p[0], ys - p[1]))) if rows.shape[0] else 0
    z = rows[k:, COL_Z_NM]
    z = z[np.isfinite(z)]
    sign = 1.0 if extremum == "max" else -1.0
    if until_nm is not None:
        beyond = np.flatnonzero(sign * z > sign * until_nm)
        z = z[: beyond[0]] if beyond.size else z[:0]
    if z.size == 0:
        return math.nan
    return float(z.min() if extremum == "max" else z.max())


def way_bound_nm(
    rows: np.ndarray,
    p: tuple[float, float],
    top_nm: float,
    crown_nm: float,
    margin_nm: float,
    extremum: str,
) -> float:
    """What a walked way from the top ``p`` towards higher ground bounds the top's prominence
    by: its height ``top_nm`` above the lowest reading before the first one higher than the
    top by ``margin_nm`` -- and higher than the top's own readings within ``crown_nm`` of
    ``p`` by as much (a flat crown reads above its fitted top, and is not higher ground);
    NaN when the way never got there (it proves nothing), nm.  Deeper, for minima.

    Parameters
    ----------
    rows : ndarray, shape (n, 8)
        The walk's rows (:mod:`spm_scan.base.rows`), from the top on.
    p : (float, float)
        The top's estimate, nm.
    top_nm, crown_nm, margin_nm : float
        Its height; the radius of its crown; how much more is higher ground (noise sigmas).
    extremum : str
        ``max`` or ``min``.
    """
    sign = 1.0 if extremum == "max" else -1.0
    crown = most_extreme_near_nm(rows, p, crown_nm, extremum)
    level = top_nm if not math.isfinite(crown) else sign * max(sign * top_nm, sign * crown)
    low = lowest_on_way_nm(rows, p, extremum, until_nm=level + sign * margin_nm)
    return sign * (top_nm - low) if math.isfinite(low) else math.nan


def most_extreme_near_nm(
    rows: np.ndarray, p: tuple[float, float], r: float, extremum: str
) -> float:
    """The highest reading (the lowest for minima) whose set-point lies within ``r`` of ``p``,
    nm; NaN without one: what the top itself reads, so that a way's higher ground is not the
    top's own flat crown."""
    near = np.hypot(rows[:, COL_X_SET_NM] - p[0], rows[:, COL_Y_SET_NM] - p[1]) <= r
    z = rows[near, COL_Z_NM]
    z = z[np.isfinite(z)]
    if z.size == 0:
        return math.nan
    return float(z.max() if extremum == "max" else z.min())
