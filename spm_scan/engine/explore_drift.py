"""``explore``'s drift: the reference feature's locks over time and the drift they give (step
6 of :mod:`spm_scan.engine.explore`).

The first feature is the reference; it is re-locked at intervals and at the end.  The drift
velocity (with its standard errors) is the line through the reference's positions over time
(:func:`spm_scan.engine.tracking.fit_drift`); it predicts where a point seen earlier is now
(:meth:`ReferenceDrift.predict`) and, at the end, brings every feature's position back to the
run's start, ``t = 0`` (:meth:`ReferenceDrift.corrected`) -- when the drift is significant:
its chi-square, ``(vx / se_vx)^2 + (vy / se_vy)^2``, at least ``DRIFT_CHI2`` (2 degrees of
freedom, 95 %).  A correction by a drift the locks cannot tell from zero moves every feature by
``t`` times noise: on a grating from outside the repository, 680 features over 2,600 s, by
0.04 px at the end, as much as the locks' own error.  Uncorrected, a feature's uncertainty
still counts the drift that may be there, ``t sqrt(v^2 + se^2)``.  Nor is anything corrected
by a line whose three or more locks scatter about it by more than their repeatability allows
(:func:`drift_line_consistent`): the locks are then of more than one top (a re-lock that ended
on a neighbour 1.6 px away read as a drift and moved every feature of an nc-AFM image by 2-4
px), or the motion is not a line.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.stats import chi2 as chi2_dist

from spm_scan.engine.explore_features import Feature
from spm_scan.engine.tracking import fit_drift

__all__ = [
    "ANCHOR_MAX_FLATNESS_PER_R0",
    "CONFIRM_MIN_SHARE",
    "CONFIRM_PER_SIZE",
    "CONFIRM_TOLERANCE",
    "DRIFT_CHI2",
    "DRIFT_LINE_P",
    "MAX_CONFIRMS",
    "DriftConfirmation",
    "ReferenceDrift",
    "anchor_refusal",
    "drift_confirmed",
    "drift_line_consistent",
    "drift_moved",
    "drift_significant",
    "extrapolation_se",
    "fit_reference_drift",
    "reference_lock",
]

#: the drift is corrected when its chi-square (2 degrees of freedom) reaches the 95 % point
DRIFT_CHI2 = 5.991
#: the locks are not on one line when their scatter about it (in units of their repeatability)
#: is as large as this chance or less allows
DRIFT_LINE_P = 1e-3

#: the anchor's top must be placed along both axes: level nowhere and flat (the lock's
#: ``flatness_nm``) by at most this many climbing orbits; a scan-line streak's top (JPK, from
#: outside the repository: 0.4-0.6 r0) slid along the streak from re-lock to re-lock, which
#: read as a drift
ANCHOR_MAX_FLATNESS_PER_R0 = 0.25

#: a later lock confirms a drift when it lies within this share of the motion the drift
#: predicted for it (a velocity read from the locks' biases predicts a motion the top does not
#: make: the lock is the whole motion from where it was predicted)
CONFIRM_TOLERANCE = 0.5
#: a drift told from zero waits for the re-lock due when it predicts a motion of this many D
#: since it was told (the top still well inside its basin if the drift was the locks' biases).
#: Three locks over seconds read a drift from their biases on a grating from outside the
#: repository that had none
CONFIRM_PER_SIZE = 0.25
#: a re-lock earlier than that (a pass's end) gives a verdict when the drift predicts at least
#: this share of that motion for it, else it is a lock like any other
CONFIRM_MIN_SHARE = 0.5
#: drifts not confirmed before none is fed forward in the run
MAX_CONFIRMS = 2

#: one lock of the reference: ``(t_s, x_nm, y_nm, uncertainty_nm, repeat_nm)``
Lock = tuple[float, float, float, float, float]
#: its fields' names
LOCK_KEYS = ("t_s", "x_nm", "y_nm", "uncertainty_nm", "repeat_nm")


def reference_lock(summary: Mapping[str, Any]) -> Lock:
    """A lock's summary (explore's, with at least :data:`LOCK_KEYS`) as a :data:`Lock`."""
    t, x, y, u, r = (float(summary[k]) for k in LOCK_KEYS)
    return (t, x, y, u, r)


def _slope_se(t: np.ndarray, u: np.ndarray) -> float:
    """Per-axis standard error of the slope of positions uncertain by ``u`` at times ``t``,
    ``1 / sqrt(sum (t_i - t_w)^2 / u_i^2)`` (``t_w`` their weighted mean time); NaN without
    finite positive ``u`` or a spread of times."""
    if not (np.all(np.isfinite(u)) and np.all(u > 0)):
        return math.nan
    w = 1.0 / (u * u)
    spread = float(np.sum(w * (t - np.sum(w * t) / np.sum(w)) ** 2))
    return 1.0 / math.sqrt(spread) if spread > 0 else math.nan


def fit_reference_drift(locks: Sequence[Lock]) -> tuple[float, float, float, float]:
    """``(vx, vy, se_vx, se_vy)``, nm/s, of the line through the reference's locks (all nan
    with fewer than two).  Each standard error is the larger of the fit's own (from its
    residuals; none with two locks) and the one the locks' repeatability gives the slope,
    ``1 / sqrt(sum (t_i - t_w)^2 / r_i^2)`` (``t_w`` their weighted mean time): four locks
    that happen to lie on a line would otherwise claim a drift far below what each lock
    can tell.  ``r_i`` is the share of a lock's uncertainty that differs from one lock of the
    top to the next (``repeat_nm``: the noise's and the settling's); the model's bias at the
    top's shape is the same on every lock of it and does not move the line's slope.  (On
    pto-particles four locks of the reference scattered by 0.05-0.1 nm against 2.7 nm of
    uncertainty each, which had made the drift's standard error 0.037 nm/s and every
    feature's uncertainty 3-6 nm.)  That holds where the top is well defined; where it is not
    (a broad minimum: two locks 6.5 nm apart against 1 nm of repeatability) only the scatter of
    three or more locks about their line shows it, so with two locks ``r_i`` is their whole
    uncertainty."""
    ref = np.array(locks)
    if ref.shape[0] < 2:
        return (math.nan,) * 4
    est = fit_drift(ref[:, 0], ref[:, 1], ref[:, 2])
    se_u = _slope_se(ref[:, 0], ref[:, 4] if ref.shape[0] >= 3 else ref[:, 3])
    sx, sy = (
        float(np.nanmax([s, se_u])) if math.isfinite(s) or math.isfinite(se_u) else math.nan
        for s in (est.vx_se_nm_s, est.vy_se_nm_s)
    )
    return (est.vx_nm_s, est.vy_nm_s, sx, sy)


def anchor_refusal(level_nm: float, flatness_nm: float, r0_nm: float) -> str:
    """Why a lock's top cannot be the anchor, the drift's reference ('' when it can): its
    position along its weak axis rests on nothing (a level length, or a flatness length above
    ``ANCHOR_MAX_FLATNESS_PER_R0`` of the climbing orbit ``r0_nm``;
    :func:`spm_scan.engine.lock.level_length`, :func:`~spm_scan.engine.lock.flatness_length`),
    so that locks of it slide along the axis and read as a drift."""
    most = ANCHOR_MAX_FLATNESS_PER_R0 * r0_nm
    if level_nm > 0.0 or flatness_nm > most:
        return (
            f"its top is not placed along its weak axis (level {level_nm:.3g} nm, flat "
            f"{flatness_nm:.3g} nm; at most {most:.3g} nm)"
        )
    return ""


def drift_moved(x: float, y: float, vx: float, vy: float, dt_s: float) -> tuple[float, float]:
    """Where the point ``(x, y)`` is ``dt_s`` later on a sample drifting at ``(vx, vy)``
    nm/s, nm."""
    return x + vx * dt_s, y + vy * dt_s


def drift_confirmed(motion_nm: float, miss_nm: float) -> bool:
    """Whether a lock confirms the drift that predicted where it would be: the drift moved the
    prediction ``motion_nm`` since the last lock, and the lock ended ``miss_nm`` from it, within
    ``CONFIRM_TOLERANCE`` of that motion.  Under a velocity that only the locks' biases made
    (no drift), the top stays where it was and the miss is the whole predicted motion."""
    return math.isfinite(miss_nm) and miss_nm <= CONFIRM_TOLERANCE * motion_nm


class DriftConfirmation:
    """A drift told from zero waiting for the re-lock that confirms it (docs/explore.md, step
    3): told at ``base`` ``(t_s, x_nm, y_nm, vx_nm_s, vy_nm_s)``, the lock it was told at and
    its velocity then; its re-lock due at ``due_s``; ``dwell``: the anchor is locked again and
    again until then; ``refused``: the drifts told so far that a re-lock did not confirm.  (A
    run's state, not a configuration.)"""

    def __init__(self) -> None:
        self.base: tuple[float, float, float, float, float] | None = None
        self.due_s = math.nan
        self.dwell = False
        self.refused = 0

    @property
    def waiting(self) -> bool:
        """A drift told waits for its confirmation."""
        return self.base is not None

    @property
    def exhausted(self) -> bool:
        """``MAX_CONFIRMS`` drifts were refused: none is waited for any more."""
        return self.refused >= MAX_CONFIRMS

    def tell(
        self, lock: Lock, vx_nm_s: float, vy_nm_s: float, *, size_nm: float, dwell_within_s: float
    ) -> None:
        """The drift ``(vx, vy)`` told from zero at ``lock``: its re-lock due when it predicts
        ``CONFIRM_PER_SIZE`` of ``size_nm`` (D) of motion, the anchor dwelling for it when
        that is within ``dwell_within_s`` and no drift was refused before."""
        t, x, y = lock[0], lock[1], lock[2]
        reach_s = CONFIRM_PER_SIZE * size_nm / math.hypot(vx_nm_s, vy_nm_s)
        self.base, self.due_s = (t, x, y, vx_nm_s, vy_nm_s), t + reach_s
        self.dwell = self.refused == 0 and reach_s <= dwell_within_s

    def end(self, *, refused: bool = False) -> None:
        """No drift waits any more (one more ``refused``)."""
        self.base, self.due_s, self.dwell = None, math.nan, False
        self.refused += int(refused)

    def verdict(
        self, t_s: float, x_nm: float, y_nm: float, *, size_nm: float
    ) -> tuple[bool | None, str]:
        """Whether a lock of the reference at ``(x, y)`` at ``t_s`` confirms the drift waiting
        (:func:`drift_confirmed`, against where the drift as told put it), and why; None (no
        verdict) when none waits, the anchor dwells until a later re-lock, or the drift
        predicts less than ``CONFIRM_MIN_SHARE`` of ``CONFIRM_PER_SIZE`` of ``size_nm`` of
        motion for it.  A refusal ends the wait."""
        if self.base is None or (self.dwell and t_s < self.due_s):
            return None, ""
        t, x, y, vx, vy = self.base
        dt = t_s - t
        motion = math.hypot(vx, vy) * dt
        if motion < CONFIRM_MIN_SHARE * CONFIRM_PER_SIZE * size_nm:
            return None, ""
        px, py = drift_moved(x, y, vx, vy, dt)
        miss = math.hypot(x_nm - px, y_nm - py)
        ok = drift_confirmed(motion, miss)
        if not ok:
            self.end(refused=True)
        word = "confirms" if ok else "does not confirm"
        return ok, f"{word} the drift: {miss:.4g} nm from where it predicted {motion:.4g} nm away"


def extrapolation_se(locks: Sequence[Lock], *, floor_nm: float = 0.0) -> float:
    """Per-axis standard error of the drift velocity for predicting where the reference is
    later, nm/s: from the locks' whole uncertainties, or the fit's when larger (inf with fewer
    than two locks).  Not from the repeatability alone, as the slope's own standard error
    (:func:`fit_reference_drift`): over the seconds between the anchor's locks a bias that
    differs from one lock to the next (the first came from elsewhere) is a velocity, and
    extrapolated over a survey, a distance.  Each lock counts at least ``floor_nm``."""
    ref = np.array(locks)
    if ref.shape[0] < 2:
        return math.inf
    se = _slope_se(ref[:, 0], np.maximum(ref[:, 3], floor_nm))
    if not math.isfinite(se):
        return math.inf
    _, _, sx, sy = fit_reference_drift(locks)
    return float(max([se, *(v for v in (sx, sy) if math.isfinite(v))]))


def drift_line_consistent(locks: Sequence[Lock]) -> bool:
    """Whether three or more locks of the reference lie on one line within their repeatability
    (``repeat_nm``): the chi-square of their residuals about the weighted line in x and in y,
    ``2 (n - 2)`` degrees of freedom, below its ``1 - DRIFT_LINE_P`` point.  True with fewer
    than three locks (no line to test) or without a repeatability."""
    ref = np.array(locks)
    if ref.shape[0] < 3:
        return True
    t, r = ref[:, 0], ref[:, 4]
    if not (np.all(np.isfinite(r)) and np.all(r > 0)):
        return True
    w = 1.0 / (r * r)
    line = fit_drift(t, ref[:, 1], ref[:, 2], weights=w)
    d = t - line.t_s
    rx = ref[:, 1] - (line.x_nm + line.vx_nm_s * d)
    ry = ref[:, 2] - (line.y_nm + line.vy_nm_s * d)
    total = float(np.sum(w * (rx * rx + ry * ry)))
    return total <= float(chi2_dist.ppf(1.0 - DRIFT_LINE_P, 2 * (ref.shape[0] - 2)))


def drift_significant(velocity: tuple[float, float, float, float]) -> bool:
    """The fitted drift ``(vx, vy, se_vx, se_vy)`` is distinguishable from zero: its chi-square
    reaches ``DRIFT_CHI2`` (a zero standard error with a nonzero drift: significant)."""
    vx, vy, sx, sy = velocity
    if not all(math.isfinite(v) for v in (vx, vy, sx, sy)):
        return False
    chi2 = sum((v / s) ** 2 if s > 0 else (math.inf if v else 0.0) for v, s in ((vx, sx), (vy, sy)))
    return chi2 >= DRIFT_CHI2


class ReferenceDrift:
    """The reference's locks so far (:attr:`locks`) and the drift fitted to them
    (:attr:`velocity`: ``(vx, vy, se_vx, se_vy)``, nm/s, nan until two locks)."""

    def __init__(self, floor_nm: float = 0.0) -> None:
        self.floor_nm = floor_nm  # the least whole uncertainty a lock counts with
        self.locks: list[Lock] = []
        self.velocity: tuple[float, float, float, float] = (math.nan,) * 4
        self.line_consistent = True  # drift_line_consistent(self.locks)

    def add(
        self, t_s: float, x_nm: float, y_nm: float, uncertainty_nm: float, repeat_nm: float
    ) -> None:
        """One more lock of the reference (``repeat_nm``: the share of its uncertainty that
        differs between locks of the top); the drift is fitted again."""
        self.locks.append((t_s, x_nm, y_nm, uncertainty_nm, repeat_nm))
        self.velocity = fit_reference_drift(self.locks)
        self.line_consistent = drift_line_consistent(self.locks)

    @property
    def significant(self) -> bool:
        """The drift is told from zero: significant (:func:`drift_significant`) and its locks
        on one line (:func:`drift_line_consistent`)."""
        return self.line_consistent and drift_significant(self.velocity)

    @property
    def extrapolation_se(self) -> float:
        """The drift's standard error for prediction (:func:`extrapolation_se`, each lock at
        least ``floor_nm``), nm/s."""
        return extrapolation_se(self.locks, floor_nm=self.floor_nm)

    @property
    def correctable(self) -> bool:
        """The drift is corrected for: :attr:`significant`, and significant against the locks'
        whole uncertainties too (:attr:`extrapolation_se`, each at least ``floor_nm``), not
        only against their repeatability: re-locks of one top from different sides differ by
        their biases, which over a long run read as a slow drift (a grating from outside the
        repository, 7 locks over 2,500 s: 0.0013 +- 0.00035 nm/s, every feature moved by up to
        0.06 px and the median error 0.019 -> 0.030 px)."""
        if not self.significant:
            return False
        se = self.extrapolation_se
        vx, vy = self.velocity[0], self.velocity[1]
        return drift_significant((vx, vy, se, se))

    def predict(self, x: float, y: float, t_from: float, t_to: float) -> tuple[float, float]:
        """Where the point ``(x, y)`` seen at ``t_from`` is at ``t_to`` (unmoved without a
        measured drift), nm."""
        vx, vy = self.velocity[0], self.velocity[1]
        if not (math.isfinite(vx) and math.isfinite(vy)):
            return x, y
        return drift_moved(x, y, vx, vy, t_to - t_from)

    def corrected(self, features: Sequence[Feature]) -> dict[str, np.ndarray]:
        """Every feature's position at ``t = 0``: brought back by the drift measured so far when
        it is :attr:`correctable`, else as locked; its uncertainty with the correction's,
        ``t se``, or with the drift left in, ``t sqrt(v^2 + se^2)``; arrays
        ``x_nm, y_nm, uncertainty_nm`` and ``corrected`` (bool), shape (n,).  Unchanged where
        no drift was measured."""
        vx, vy, sx, sy = self.velocity
        f = features
        t = np.array([q.t_s for q in f])
        x = np.array([q.x_nm for q in f])
        y = np.array([q.y_nm for q in f])
        u = np.array([q.uncertainty_nm for q in f])
        if not (math.isfinite(vx) and math.isfinite(vy)) or not f:
            return {"x_nm": x, "y_nm": y, "uncertainty_nm": u, "corrected": np.zeros(len(f), bool)}
        se = math.sqrt(0.5 * (sx * sx + sy * sy)) if math.isfinite(sx + sy) else 0.0
        if not self.correctable:
            left = math.sqrt(0.5 * (vx * vx + vy * vy) + se * se)
            return {
                "x_nm": x,
                "y_nm": y,
                "uncertainty_nm": np.sqrt(u * u + (left * t) ** 2),
                "corrected": np.zeros(len(f), bool),
            }
        return {
            "x_nm": x - vx * t,
            "y_nm": y - vy * t,
            "uncertainty_nm": np.sqrt(u * u + (se * t) ** 2),
            "corrected": np.ones(len(f), bool),
        }

    def summary(self, reference_feature: int) -> dict[str, Any]:
        """The drift measured on the reference (``/entry/explore/drift``)."""
        vx, vy, sx, sy = self.velocity
        ref = np.array(self.locks) if self.locks else np.zeros((0, 5))
        return {
            "vx_nm_s": vx,
            "vy_nm_s": vy,
            "vx_se_nm_s": sx,
            "vy_se_nm_s": sy,
            "reference_feature": reference_feature,
            "reference_locks": int(ref.shape[0]),
            "span_s": float(ref[-1, 0] - ref[0, 0]) if ref.shape[0] > 1 else 0.0,
            "corrected": int(self.correctable),
            "line_consistent": int(self.line_consistent),
            "model": "linear: p(t) = p(0) + v t on the reference's locks; positions at t = 0, "
            f"corrected when the drift's chi-square reaches {DRIFT_CHI2:g} (2 dof, 95 %) against "
            "its standard errors and against the locks' whole uncertainties (each at least "
            f"{self.floor_nm:.4g} nm), and the locks lie on the line within their repeatability "
            f"(p >= {DRIFT_LINE_P:g})",
        }
