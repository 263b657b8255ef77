"""``explore``'s drift: the reference feature's locks over time and the drift they give (step
6 of :mod:`spm_scan.engine.explore`).

The first feature is the reference; it is re-locked at intervals and at the end.  The drift
velocity (with its standard errors) is the line through the reference's positions over time
(:func:`spm_scan.engine.tracking.fit_drift`); it predicts where a point seen earlier is now
(:meth:`ReferenceDrift.predict`) and, at the end, brings every feature's position back to the
run's start, ``t = 0`` (:meth:`ReferenceDrift.corrected`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from spm_scan.engine.explore_features import Feature
from spm_scan.engine.tracking import fit_drift

__all__ = ["ReferenceDrift", "fit_reference_drift"]

#: one lock of the reference: ``(t_s, x_nm, y_nm, uncertainty_nm)``
Lock = tuple[float, float, float, float]


def fit_reference_drift(locks: Sequence[Lock]) -> tuple[float, float, float, float]:
    """``(vx, vy, se_vx, se_vy)``, nm/s, of the line through the reference's locks (all nan
    with fewer than two).  With two locks the line has no residuals: the standard errors come
    from the two locks' uncertainties over the time between them."""
    ref = np.array(locks)
    if ref.shape[0] < 2:
        return (math.nan,) * 4
    est = fit_drift(ref[:, 0], ref[:, 1], ref[:, 2])
    sx, sy = est.vx_se_nm_s, est.vy_se_nm_s
    if not (math.isfinite(sx) and math.isfinite(sy)):  # two locks: from their uncertainties
        span = float(ref[-1, 0] - ref[0, 0])
        se = math.hypot(ref[0, 3], ref[-1, 3]) / span if span > 0 else math.nan
        sx = sy = se
    return (est.vx_nm_s, est.vy_nm_s, sx, sy)


class ReferenceDrift:
    """The reference's locks so far (:attr:`locks`) and the drift fitted to them
    (:attr:`velocity`: ``(vx, vy, se_vx, se_vy)``, nm/s, nan until two locks)."""

    def __init__(self) -> None:
        self.locks: list[Lock] = []
        self.velocity: tuple[float, float, float, float] = (math.nan,) * 4

    def add(self, t_s: float, x_nm: float, y_nm: float, uncertainty_nm: float) -> None:
        """One more lock of the reference; the drift is fitted again."""
        self.locks.append((t_s, x_nm, y_nm, uncertainty_nm))
        self.velocity = fit_reference_drift(self.locks)

    def predict(self, x: float, y: float, t_from: float, t_to: float) -> tuple[float, float]:
        """Where the point ``(x, y)`` seen at ``t_from`` is at ``t_to`` (unmoved without a
        measured drift), nm."""
        vx, vy = self.velocity[0], self.velocity[1]
        if not (math.isfinite(vx) and math.isfinite(vy)):
            return x, y
        return x + vx * (t_to - t_from), y + vy * (t_to - t_from)

    def corrected(self, features: Sequence[Feature]) -> dict[str, np.ndarray]:
        """Every feature's position brought back to ``t = 0`` with the drift measured so far
        (unchanged where no drift was measured), and its uncertainty with the correction's:
        arrays ``x_nm, y_nm, uncertainty_nm`` and ``corrected`` (bool), shape (n,)."""
        vx, vy, sx, sy = self.velocity
        f = features
        t = np.array([q.t_s for q in f])
        x = np.array([q.x_nm for q in f])
        y = np.array([q.y_nm for q in f])
        u = np.array([q.uncertainty_nm for q in f])
        if not (math.isfinite(vx) and math.isfinite(vy)) or not f:
            return {"x_nm": x, "y_nm": y, "uncertainty_nm": u, "corrected": np.zeros(len(f), bool)}
        se = math.sqrt(0.5 * (sx * sx + sy * sy)) if math.isfinite(sx + sy) else 0.0
        return {
            "x_nm": x - vx * t,
            "y_nm": y - vy * t,
            "uncertainty_nm": np.sqrt(u * u + (se * t) ** 2),
            "corrected": np.ones(len(f), bool),
        }

    def summary(self, reference_feature: int) -> dict[str, Any]:
        """The drift measured on the reference (``/entry/explore/drift``)."""
        vx, vy, sx, sy = self.velocity
        ref = np.array(self.locks) if self.locks else np.zeros((0, 4))
        return {
            "vx_nm_s": vx,
            "vy_nm_s": vy,
            "vx_se_nm_s": sx,
            "vy_se_nm_s": sy,
            "reference_feature": reference_feature,
            "reference_locks": int(ref.shape[0]),
            "span_s": float(ref[-1, 0] - ref[0, 0]) if ref.shape[0] > 1 else 0.0,
            "corrected": int(math.isfinite(vx) and math.isfinite(vy)),
            "model": "linear: p(t) = p(0) + v t on the reference's locks; positions at t = 0",
        }
