"""What a climb's lock is worth to ``explore``: its top, and whether it is a feature already
found (step 5 of :mod:`spm_scan.engine.explore`).

A lock is a feature when its prominence -- the climb's own top height (:func:`climb_top_nm`)
above the key saddle the survey map gives that peak -- is at least ``H``; a lock within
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
from spm_scan.base.rows import COL_X_SET_NM, COL_Y_SET_NM, COL_Z_NM

__all__ = ["Feature", "climb_top_nm", "merge_radius_nm", "same_feature"]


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
