"""The lock: is the tip orbiting an extremum, and where is it?  (Ours; derived in docs/climb.md.)

Near an extremum law (11) settles into an orbit of radius ``r0 = V / K1`` (Corollary 1).
A closed, stable orbit is not evidence of an extremum: on a flat patch or a level ridge the
tip circles just as well.  The lock here needs the extremum itself, tested against the noise
the instrument measured:

1. **candidate** (compiled, per loop; :mod:`spm_scan.engine.ticks`): the centre of each whole
   loop (the mean of the set-points over one turn of the heading) moved less than
   ``candidate_tolerance * r`` in each of the last two loops;
2. **extremum test**: the orbit shrinks to ``r0 / shrink`` (K1 times ``shrink``, K2 divided by
   it, so the heading jitter ``K1 K2 sigma_z`` stays) for ``test_loops`` loops; a full local
   quadratic fitted to the heights of the small loops, the last two big ones and the climb's
   earlier heights within ``fit_radius_factor * r0`` of the candidate's centre (two radii
   make the Hessian's trace identifiable) must have a curvature of the right sign with
   ``z_crit`` standard errors to spare (``lambda_max + z_crit se < 0`` for a maximum) and its
   stationary point within ``within * r0`` of the orbit centre.  Otherwise the orbit returns
   to ``r0`` and the climb goes on;
3. **estimate**: the small orbit is kept for ``skip_loops`` loops (it settles) and then
   ``estimate_loops`` loops whose set-points are averaged: the small-orbit centre ``E1``.  An
   asymmetric top shifts an orbit's centre by an amount that grows as ``r^2``; when the big and
   small orbit centres differ by more than ``richardson_sigmas`` of their predicted standard
   errors, the two-radius (Richardson) centre ``E2 = (f^2 E1 - B) / (f^2 - 1)`` removes that
   ``r^2`` term, and is reported instead.  A local quadratic over the samples within
   ``fit_radius_factor * r0`` (``E3``) is recorded as a second opinion.

Positions are the set-points the controller commanded (column ``x_set_nm``, ``y_set_nm``):
they are exact, while the stage's position sensors carry their own noise.  With the
statistical test a false lock needs a ``z_crit``-sigma fluctuation of the fitted curvature:
at ``z_crit = 5`` about 3e-7 per test.
"""

from __future__ import annotations

import math
from dataclasses import asdict, astuple, dataclass
from typing import Any

import numpy as np
from numba import njit

from reconstruction.localisation import QuadraticFit, fit_quadratic_extremum
from spm_scan.base.compiled import NO_REFCOUNTS
from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.base.rows import COL_HEADING_RAD, COL_T_S, COL_X_SET_NM, COL_Y_SET_NM, COL_Z_NM
from spm_scan.control.design import FINE_RESIDUAL, FINE_SHRINK, FINE_Z, LOCK_SHRINK

__all__ = [
    "BIAS_CALIBRATION",
    "CURVATURE_LEAK",
    "FLATNESS_SHARE",
    "HISTORY_COLUMNS",
    "LEVEL_SHARE",
    "LEVEL_SIGMAS",
    "SMALL_ORBIT_BIAS_POWER",
    "TEST_COLUMNS",
    "UNCERTAINTY_COVERAGE",
    "ExtremumTest",
    "History",
    "LockConfig",
    "LockResult",
    "big_centre_weight",
    "estimate_extremum",
    "extremum_test",
    "flatness_length",
    "history_push",
    "level_length",
    "lock_test_columns",
    "lock_uncertainty",
    "loop_starts",
    "orbit_se",
    "small_orbit_bias",
]

TWO_PI = 2.0 * math.pi
#: a second opinion this many combined uncertainties away raises the lock's uncertainty
SECOND_OPINION_SIGMAS = 3.0
#: the bias share's scale, calibrated so that |error| <= 2 uncertainties in >= 90 % of locks on
#: the development set (the robustness benchmark's synthetic cells and the bundled images):
#: 0.944 of 4,500 cell locks at 1.25, 0.89 at 1 (the flatness and level terms leave the cells
#: almost unchanged), 0.980 of 1,324 on the bundled images; docs/climb.md, section 5
BIAS_CALIBRATION = 1.25
#: the share of the weak axis's flatness length (:func:`flatness_length`) counted as bias,
#: before ``BIAS_CALIBRATION``.  0.1 was chosen when the estimate had one orbit (0.05 then left
#: the development strands at 0.02 nm/px at 0.91); with the finer estimate orbit and the big
#: residual at its weight in the estimate (:func:`big_centre_weight`), of 0.1 and 0.05 on the
#: development set (the synthetic cells, the bundled images, the strand and shape fields), 0.05
#: keeps them at 0.93-0.97 within two uncertainties and brings the median uncertainty over the
#: error's spread 2.1-2.6 -> 1.9-2.2; docs/climb.md, section 5
FLATNESS_SHARE = 0.05
#: where the small orbit's centre (E1) is reported, its bias is bounded from its gap to the big
#: orbit's centre as if the bias grew with the orbit's radius to this power
#: (:func:`small_orbit_bias`): 2 is the two-radius correction's own assumption (a quadratic
#: top: a third of the gap at a shrink of 2), 1 a cusp's (the whole gap).  On the Lorentzian
#: cells the big orbit's centre sits 2-3.5x as far off as the small one's (a power of 1-1.8);
#: of 2, 1.5, 1.25 and 1, tried on the development set (the synthetic cells, the bundled
#: images, the strand and shape fields), 1.5 brings the cells 0.931 -> 0.964 within two
#: uncertainties (the Lorentzian 0.78 -> 0.89) at 2.1 -> 2.5x the error's spread, 1 to 0.978
#: at 2.9x; docs/climb.md, section 5
SMALL_ORBIT_BIAS_POWER = 1.5
#: the weak curvature of the local quadratic significant by fewer than this many standard errors:
#: the top is level along it within the fit's reach (:func:`level_length`)
LEVEL_SIGMAS = 3.0
#: the share of :func:`level_length` counted as bias, before ``BIAS_CALIBRATION``: 0.25, 0.5, 1
#: at 3, 5, 10 standard errors were tried on the development fields; 0.5 at 3 brings the shape
#: fields' flat-capped ridges from 0.94 to 0.98 and leaves every other field's median
#: uncertainty within 1.25x (docs/climb.md, section 5)
LEVEL_SHARE = 0.5
#: the share of locks within two uncertainties of the truth, as the robustness benchmark
#: measured it (``python benchmarks/bench_robustness.py --real``: the synthetic cells, the
#: bundled images and 7 images from outside the repository together, 0.961 of 7,033 locks:
#: 0.964, 0.972 and 0.936, after the recalibration of docs/climb.md section 5; recorded in
#: /entry/lock)
UNCERTAINTY_COVERAGE = 0.96
#: the weak principal curvature must also exceed this share of the strong one.  The fit places
#: each height at its set-point, and a scanner lags by different amounts on the big and the
#: small orbit, so a little of a ridge's cross curvature leaks into the level direction along
#: it: 1e-3 to 7e-3 of it on the level ridge at 0.1 % noise (matched instrument), where at 5
#: standard errors it passed for a maximum in 25 of 1,000 climbs.  A top 7x longer than wide
#: (curvature ratio 1/50) is still one; a ridge is not (docs/climb.md, section 3)
CURVATURE_LEAK = 0.02

# history columns kept for the lock (a ring buffer), taken from the ROW layout
HISTORY_COLUMNS = ("t_s", "x_set_nm", "y_set_nm", "z_nm", "heading_rad")
H_T, H_X, H_Y, H_Z, H_HEADING = 0, 1, 2, 3, 4


@dataclass(frozen=True, kw_only=True)
class LockConfig:
    """The lock's test and estimate (ours; see the module docstring).

    Attributes
    ----------
    candidate_tolerance : float
        A loop centre moved less than this fraction of the orbit radius in each of the last
        two loops: test for an extremum.
    shrink : float
        The test orbit is ``r0 / shrink``, and the estimate's unless ``fine_shrink`` applies.
    fine_shrink, fine_z, fine_residual : float
        Where the test's curvature is significant by at least ``fine_z`` standard errors and
        its quadratic leaves a residual of at least ``fine_residual`` times the measured noise
        (the top departs from a quadratic at the orbit's scale), the estimate's orbit is
        ``r0 / (shrink * fine_shrink)``, with ``fine_shrink`` times the estimate loops (the
        same path): a top's asymmetry moves an orbit's centre as ``r^2``, and there it limits
        the estimate more than the noise does (docs/climb.md, section 6).  ``fine_shrink`` 1:
        never.  Not where the instrument cannot draw the smaller orbit
        (:func:`~spm_scan.control.design.orbit_drawable`).
    test_loops : int
        Loops of the small orbit before the extremum test.
    z_crit : float
        Standard errors by which the fitted curvature must have the extremum's sign.
    within : float
        The fitted stationary point must lie within ``within * r0`` of the orbit centre.
    skip_loops, estimate_loops : int
        Loops of the small orbit skipped (settling) and then averaged for the estimate.
    richardson_sigmas : float
        Big and small orbit centres differing by more than this many standard errors: report
        the two-radius centre.
    fit_radius_factor : float
        The extremum test also fits the climb's earlier samples within this many ``r0`` of the
        candidate's centre; the second-opinion quadratic the samples within this many ``r0`` of
        the estimate.
    settle_loops : int
        After the skipped loops the estimate waits for a settled orbit (its centre moved less
        than ``candidate_tolerance * r`` in each of two loops), at most this many more loops
        (0: it averages right after the skipped loops).
    """

    candidate_tolerance: float = 0.1
    shrink: float = LOCK_SHRINK
    fine_shrink: float = FINE_SHRINK
    fine_z: float = FINE_Z
    fine_residual: float = FINE_RESIDUAL
    test_loops: int = 2
    z_crit: float = 5.0
    within: float = 1.0
    skip_loops: int = 3
    estimate_loops: int = 17
    richardson_sigmas: float = 3.0
    fit_radius_factor: float = 1.5
    settle_loops: int = 50

    def __post_init__(self) -> None:
        for name in (
            "candidate_tolerance",
            "z_crit",
            "within",
            "richardson_sigmas",
            "fit_radius_factor",
            "fine_z",
            "fine_residual",
        ):
            check_positive(f"lock {name}", getattr(self, name))
        if not (math.isfinite(self.shrink) and 1.0 < self.shrink <= 8.0):
            raise ConfigError(f"lock shrink: expected a factor in (1, 8], got {self.shrink!r}")
        if not (math.isfinite(self.fine_shrink) and 1.0 <= self.fine_shrink <= 4.0):
            raise ConfigError(
                f"lock fine_shrink: expected a factor in [1, 4], got {self.fine_shrink!r}"
            )
        for name, lo in (
            ("test_loops", 1),
            ("skip_loops", 0),
            ("estimate_loops", 1),
            ("settle_loops", 0),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= 10**4:
                raise ConfigError(f"lock {name}: expected an integer in [{lo}, 10000], got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def fine_loops(self) -> int:
        """The estimate's loops on the finer orbit: as many times more as it is smaller."""
        return max(1, round(self.estimate_loops * self.fine_shrink))


@dataclass(frozen=True, kw_only=True)
class ExtremumTest:
    """One extremum test: the local quadratic and its verdict."""

    passed: bool
    curvature_per_nm: float  # lambda_max (maximum) or lambda_min (minimum) of the Hessian
    curvature_se_per_nm: float
    z_score: float  # how many standard errors the curvature has the extremum's sign
    stationary_offset_nm: float  # fitted stationary point from the orbit centre
    mean_curvature_per_nm: float  # |tr H| / 2
    samples: int
    reason: str
    # the other principal curvature's z-score (of the extremum's sign): large while the test's
    # own is inconclusive means a ridge (a maximum across, level along), not a broad top
    cross_z_score: float = math.nan
    # the fit's residual rms: the measured noise, and the top's departure from a quadratic
    residual_nm: float = math.nan

    def document(self, t_s: float) -> dict[str, Any]:
        """The ``test`` event of a planner: this test at ``t_s`` (one row of ``/entry/lock_tests``,
        :data:`TEST_COLUMNS`)."""
        return {
            "t_s": float(t_s),
            "passed": np.uint8(self.passed),
            "curvature_per_nm": self.curvature_per_nm,
            "curvature_se_per_nm": self.curvature_se_per_nm,
            "z_score": self.z_score,
            "cross_z_score": self.cross_z_score,
            "stationary_offset_nm": self.stationary_offset_nm,
            "samples": int(self.samples),
            "residual_nm": self.residual_nm,
        }


#: the columns of ``/entry/lock_tests``: one row per ``test`` event
TEST_COLUMNS = (
    "t_s",
    "passed",
    "curvature_per_nm",
    "curvature_se_per_nm",
    "z_score",
    "cross_z_score",
    "stationary_offset_nm",
    "samples",
    "residual_nm",
)


def lock_test_columns(tests: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """``test`` event documents as the columns of ``/entry/lock_tests``."""
    return {k: np.array([t[k] for t in tests]) for k in TEST_COLUMNS}


def extremum_test(
    x_nm: np.ndarray,
    y_nm: np.ndarray,
    z_nm: np.ndarray,
    *,
    centre_nm: tuple[float, float],
    noise_nm: float,
    extremum: str,
    z_crit: float,
    within_nm: float,
) -> ExtremumTest:
    """Is there an extremum inside the orbit?  A full local quadratic fitted to the samples
    (set-points and heights) with the measured noise as the floor of its residuals."""
    fit = fit_quadratic_extremum(x_nm, y_nm, z_nm, noise_nm=noise_nm)
    nan = math.nan
    if not fit.ok:
        return ExtremumTest(
            passed=False, curvature_per_nm=nan, curvature_se_per_nm=nan, z_score=nan,
            stationary_offset_nm=nan, mean_curvature_per_nm=nan, samples=fit.n,
            reason=f"the local quadratic could not be fitted ({fit.n} samples)",
        )  # fmt: skip
    z, other, se, other_se = _weak_and_strong(fit, extremum)
    lam = -z if extremum == "max" else z  # the weak principal curvature as fitted
    score = z / se if se > 0 else (math.inf if z > 0 else -math.inf)
    cross = other / other_se if other_se > 0 else (math.inf if other > 0 else -math.inf)
    off = math.hypot(fit.x_nm - centre_nm[0], fit.y_nm - centre_nm[1])
    if not score > z_crit:
        reason = f"curvature {lam:.3g} +- {se:.2g} /nm: {score:.2f} sigma, not a {extremum}imum"
    elif not z > CURVATURE_LEAK * abs(other):
        reason = (
            f"curvature {lam:.3g} /nm is less than {CURVATURE_LEAK:g} of the cross curvature "
            f"{-other if extremum == 'max' else other:.3g} /nm: a ridge, not a {extremum}imum"
        )
    elif not off < within_nm:
        reason = f"the fitted {extremum}imum lies {off:.3g} nm from the orbit centre"
    else:
        reason = ""
    return ExtremumTest(
        passed=not reason,
        curvature_per_nm=lam,
        curvature_se_per_nm=se,
        z_score=score,
        stationary_offset_nm=off,
        mean_curvature_per_nm=fit.mean_curvature_per_nm,
        samples=fit.n,
        reason=reason,
        cross_z_score=cross,
        residual_nm=fit.rms_nm,
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class LockResult:
    """Where the locked orbit says the extremum is (lengths nm, times s).

    ``x_nm, y_nm`` is the reported estimate (``estimator``: ``orbit`` = E1, ``two-radius`` = E2,
    or ``track`` for drift tracking); ``uncertainty_nm`` its predicted per-axis standard error
    from the measured noise and curvature (NaN when not predicted).
    """

    x_nm: float
    y_nm: float
    uncertainty_nm: float
    estimator: str
    orbit_radius_nm: float
    t_lock_s: float
    path_to_lock_nm: float
    loops: int
    orbit_x_nm: float = math.nan
    orbit_y_nm: float = math.nan
    two_radius_x_nm: float = math.nan
    two_radius_y_nm: float = math.nan
    quadratic_x_nm: float = math.nan
    quadratic_y_nm: float = math.nan
    curvature_per_nm: float = math.nan
    curvature_z: float = math.nan
    noise_nm: float = math.nan
    noise_uncertainty_nm: float = math.nan
    bias_nm: float = math.nan
    settle_drift_nm: float = math.nan
    big_x_nm: float = math.nan
    big_y_nm: float = math.nan
    big_residual_nm: float = math.nan
    big_centre_weight: float = math.nan
    quadratic_se_nm: float = math.nan
    flatness_nm: float = math.nan
    level_nm: float = math.nan
    height_nm: float = math.nan
    prominence_nm: float = math.nan
    rise_nm: float = math.nan

    def __eq__(self, other: object) -> bool:
        """Equal field by field, a NaN equal to a NaN (two runs that agree to the bit)."""
        if not isinstance(other, LockResult):
            return NotImplemented
        return all(
            a == b or (isinstance(a, float) and isinstance(b, float) and a != a and b != b)
            for a, b in zip(astuple(self), astuple(other), strict=True)
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def repeat_uncertainty_nm(self) -> float:
        """The share of :attr:`uncertainty_nm` that differs from one lock of the same top to the
        next, nm: the noise's and the settling's (:func:`lock_uncertainty`'s settle drift and
        big-orbit residual at its weight in the estimate, at its calibration).  The rest -- the
        model's bias at this top's shape: how far the asymmetry correction moved the estimate, a
        disagreeing second opinion -- is the same on every lock of the top and cancels in the
        difference between two of them (explore's drift: relocks of one top over time).  ``uncertainty_nm`` when
        the noise's share was not predicted."""
        se = self.noise_uncertainty_nm
        if not math.isfinite(se):
            return self.uncertainty_nm
        w = self.big_centre_weight if math.isfinite(self.big_centre_weight) else 1.0
        parts = [BIAS_CALIBRATION * v for v in (self.settle_drift_nm, w * self.big_residual_nm)]
        return math.sqrt(se * se + sum(v * v for v in parts if math.isfinite(v)))

    def to_dict(self) -> dict[str, Any]:
        """The fields as numbers (``/entry/lock``): ``estimator`` as ``two_radius_used`` (0/1)."""
        d = asdict(self)
        d["two_radius_used"] = float(d.pop("estimator") == "two-radius")
        d["uncertainty_coverage"] = UNCERTAINTY_COVERAGE
        return d


def big_centre_weight(shrink: float) -> float:
    """How much of the big orbit's centre the two-radius estimate carries (ours): E2 = (s^2 E1 -
    B) / (s^2 - 1) for an estimate orbit ``shrink`` = s times smaller, so that a shift of the big
    centre B moves E2 by 1 / (s^2 - 1) of it (1/3 at s = 2, 1/8 at s = 3) and E1 not at all."""
    return 1.0 / (shrink * shrink - 1.0)


def small_orbit_bias(
    small_centre_nm: tuple[float, float], big_centre_nm: tuple[float, float], shrink: float
) -> float:
    """A bound on the bias of the small orbit's centre E1, nm, from its distance to the big
    orbit's centre B (ours): a bias growing as ``r^p`` puts E1 ``|E1 - B| / (s^p - 1)`` from the
    extremum for an estimate orbit ``shrink`` = s times smaller, with ``p`` =
    :data:`SMALL_ORBIT_BIAS_POWER` (the two-radius correction assumes 2).  NaN where either
    centre is unknown."""
    d = math.hypot(small_centre_nm[0] - big_centre_nm[0], small_centre_nm[1] - big_centre_nm[1])
    return d / (shrink**SMALL_ORBIT_BIAS_POWER - 1.0)


def estimate_extremum(
    small_centre_nm: tuple[float, float],
    small_samples: int,
    big_centre_nm: tuple[float, float],
    *,
    noise_nm: float,
    curvature_per_nm: float,
    r0_nm: float,
    shrink: float,
    big_samples: int,
    richardson_sigmas: float,
    big_residual_nm: float = 0.0,
) -> tuple[float, float, float, str, tuple[float, float], tuple[float, float]]:
    """E1 (the small orbit's centre, over ``small_samples`` set-points) and E2 from it and the
    big orbit's centre; the reported one, its predicted per-axis standard error and its name.

    E2 is taken when the two centres differ by more than ``richardson_sigmas`` of their
    predicted standard errors and by more than three times ``big_residual_nm``, how far the big
    orbit's centre may still have been moving (its convergence was not complete: a gap that
    size is the climb's, not the top's asymmetry).  Returns ``(x, y, se, estimator, e1, e2)``.
    """
    e1 = (float(small_centre_nm[0]), float(small_centre_nm[1]))
    f2 = shrink * shrink
    e2 = (
        (f2 * e1[0] - big_centre_nm[0]) / (f2 - 1.0),
        (f2 * e1[1] - big_centre_nm[1]) / (f2 - 1.0),
    )
    se1 = orbit_se(noise_nm, curvature_per_nm, r0_nm / shrink, small_samples)
    se0 = orbit_se(noise_nm, curvature_per_nm, r0_nm, big_samples)
    gap = math.hypot(e1[0] - big_centre_nm[0], e1[1] - big_centre_nm[1])
    if (
        math.isfinite(se0 + se1)
        and gap > richardson_sigmas * math.sqrt(2.0) * math.hypot(se0, se1)
        and gap > 3.0 * big_residual_nm
    ):
        se2 = math.hypot(f2 * se1, se0) / (f2 - 1.0)
        return e2[0], e2[1], se2, "two-radius", e1, e2
    return e1[0], e1[1], se1, "orbit", e1, e2


def flatness_length(fit: QuadraticFit, *, noise_nm: float, extremum: str, cap_nm: float) -> float:
    """How far along the top's weak principal axis its extremum is undetermined, nm (ours).

    On an elongated top (a ridge-like cap, a lobe, a bead on a strand) the position along the
    weak axis rests on a small curvature, and every orbit estimate (E1, E2, E3) shares the error
    the top's departure from a quadratic makes there: the residual of the local quadratic beyond
    the measured noise (and what the noise leaves by chance), ``excess``, is a height that the
    weak curvature ``k_w`` cannot place better than ``sqrt(2 excess / k_w)`` (the distance over
    which the quadratic drops by it).
    Weighted by ``1 - k_w / k_s`` (0 on a round top, whose orbit estimates see the asymmetry
    themselves, 1 on a ridge) and at most ``cap_nm`` (the big orbit's radius: the fit's reach),
    which it is when the weak curvature does not have the extremum's sign.  ``0`` when the fit
    failed (then the second opinion is not counted either).
    """
    if not fit.ok:
        return 0.0
    weak, strong, _, _ = _weak_and_strong(fit, extremum)
    if not (math.isfinite(weak) and math.isfinite(strong)):
        return 0.0
    if not weak > 0.0:
        return float(cap_nm)
    noise = noise_nm if math.isfinite(noise_nm) else 0.0
    # the residual a right model leaves by chance: (n - 6) / n of the noise's variance, give or
    # take sqrt(2 / n) of it; two of those are allowed before a residual counts as the top's
    n = max(fit.n, 7)
    chance = noise * noise * ((n - 6) / n + 2.0 * math.sqrt(2.0 / n))
    excess = math.sqrt(max(fit.rms_nm * fit.rms_nm - chance, 0.0))
    length = math.sqrt(2.0 * excess / weak) * min(max(1.0 - weak / strong, 0.0), 1.0)
    return float(min(length, cap_nm))


def _weak_and_strong(fit: QuadraticFit, extremum: str) -> tuple[float, float, float, float]:
    """The fit's weak and strong principal curvatures with the extremum's sign (positive at an
    extremum of that kind), and their standard errors: ``(weak, strong, weak_se, strong_se)``."""
    if extremum == "max":
        return (
            -fit.lambda_max_per_nm, -fit.lambda_min_per_nm,
            fit.lambda_max_se_per_nm, fit.lambda_min_se_per_nm,
        )  # fmt: skip
    return (
        fit.lambda_min_per_nm, fit.lambda_max_per_nm,
        fit.lambda_min_se_per_nm, fit.lambda_max_se_per_nm,
    )  # fmt: skip


def level_length(fit: QuadraticFit, *, extremum: str, cap_nm: float) -> float:
    """How far along the top's weak principal axis it is level within the fit's reach, nm (ours).

    A weak curvature significant by fewer than ``LEVEL_SIGMAS`` standard errors (a flat-capped
    ridge, a plateau whose highest point is a small sub-top) does not place the extremum along
    that axis anywhere inside the fit: ``cap_nm`` (the big orbit's radius) at no significance,
    falling linearly to 0 at ``LEVEL_SIGMAS``.  ``0`` when the fit failed.
    """
    if not fit.ok:
        return 0.0
    weak, _, se, _ = _weak_and_strong(fit, extremum)
    if not math.isfinite(weak):
        return 0.0
    if not weak > 0.0:
        return float(cap_nm)
    z = weak / se if se > 0.0 else math.inf
    return float(cap_nm * min(max(1.0 - z / LEVEL_SIGMAS, 0.0), 1.0))


def lock_uncertainty(
    noise_se_nm: float,
    reported_nm: tuple[float, float],
    orbit_estimates_nm: tuple[tuple[float, float], ...],
    *,
    settle_drift_nm: float = math.nan,
    big_residual_nm: float = math.nan,
    big_weight: float = 1.0,
    small_bias_nm: float = math.nan,
    flatness_nm: float = math.nan,
    level_nm: float = math.nan,
    second_opinion_nm: tuple[float, float] = (math.nan, math.nan),
    second_opinion_se_nm: float = math.nan,
) -> tuple[float, float]:
    """The lock's per-axis standard uncertainty and its bias share, nm (ours, docs/climb.md).

    The noise share ``noise_se_nm`` counts the measured noise only; the error of a lock on a
    real top is mostly the bias of the estimator's model at the orbit's scale (an asymmetric
    top, an elongated one, an orbit still settling).  Its share adds, in quadrature: the largest
    distance from the reported estimate to the orbit estimates (the small orbit's centre and the
    two-radius centre: how far the asymmetry correction had to move it), or where the small
    orbit's centre is reported, ``small_bias_nm`` if larger (:func:`small_orbit_bias`: the
    correction assumes a bias growing as ``r^2``, and on a cusp it grows slower), the drift of the
    averaged orbit between its first and second halves, how far the big orbit's centre may
    still have been moving at its weight in the estimate (``big_weight``,
    :func:`big_centre_weight`: a big centre still moving moves E2 by that share of it, E1 not
    at all), ``FLATNESS_SHARE`` of the weak axis's flatness length
    (:func:`flatness_length`: the bias the orbit estimates share along an elongated top) and
    ``LEVEL_SHARE`` of its level length (:func:`level_length`: a weak curvature too small to
    place the extremum along it).  A
    second opinion (the local quadratic) that disagrees with the estimate by more than
    ``SECOND_OPINION_SIGMAS`` of both their uncertainties is evidence of a bias none of these
    measured, and the uncertainty is raised to cover it.  Calibrated on the robustness
    benchmark (``benchmarks/bench_robustness.py``: the share of locks within two uncertainties
    of the truth, :data:`UNCERTAINTY_COVERAGE`).
    """
    rx, ry = reported_nm
    gaps = [
        math.hypot(rx - cx, ry - cy)
        for cx, cy in orbit_estimates_nm
        if math.isfinite(cx) and math.isfinite(cy)
    ]
    if math.isfinite(small_bias_nm):
        gaps.append(small_bias_nm)
    terms = [max([0.0, *gaps])]
    terms += [v for v in (settle_drift_nm, big_weight * big_residual_nm) if math.isfinite(v)]
    if math.isfinite(flatness_nm):
        terms.append(FLATNESS_SHARE * flatness_nm)
    if math.isfinite(level_nm):
        terms.append(LEVEL_SHARE * level_nm)
    bias = BIAS_CALIBRATION * math.sqrt(sum(t * t for t in terms))
    se = noise_se_nm if math.isfinite(noise_se_nm) else 0.0
    sigma = math.hypot(se, bias)
    qx, qy = second_opinion_nm
    if math.isfinite(qx) and math.isfinite(qy):
        gap = math.hypot(rx - qx, ry - qy)
        q = second_opinion_se_nm if math.isfinite(second_opinion_se_nm) else 0.0
        if gap > SECOND_OPINION_SIGMAS * math.hypot(sigma, q) and gap > sigma:
            bias = math.sqrt(max(gap * gap - se * se, bias * bias))
            sigma = math.hypot(se, bias)
    return sigma, bias


def orbit_se(noise_nm: float, h: float, r: float, n: int) -> float:
    """Per-axis standard error of an orbit's centre over ``n`` samples on a circle of radius
    ``r`` on a top of curvature ``h`` (the noise's share, docs/climb.md)."""
    if not (h > 0 and r > 0 and n > 0):
        return math.inf
    return noise_nm * math.sqrt(2.0 / n) / (h * r)


def second_opinion(
    x_nm: np.ndarray, y_nm: np.ndarray, z_nm: np.ndarray, *, noise_nm: float
) -> QuadraticFit:
    """E3: the stationary point of a local quadratic over the samples near the estimate."""
    return fit_quadratic_extremum(x_nm, y_nm, z_nm, noise_nm=noise_nm)


# --------------------------------------------------------------------------------------
# the history the lock looks back on: a ring buffer of the last rows
# --------------------------------------------------------------------------------------
@njit(cache=True, **NO_REFCOUNTS)  # arrays are the caller's
def history_push(ring: np.ndarray, meta: np.ndarray, row: np.ndarray) -> None:
    """Append one row (``ROW`` layout) to a ring-buffer history.

    ``ring`` has shape ``(capacity, 5)`` (:data:`HISTORY_COLUMNS`); ``meta = [next slot,
    rows held]`` (int64).  Once full, the oldest row is overwritten.
    """
    i = meta[0]
    ring[i, H_T] = row[COL_T_S]
    ring[i, H_X] = row[COL_X_SET_NM]
    ring[i, H_Y] = row[COL_Y_SET_NM]
    ring[i, H_Z] = row[COL_Z_NM]
    ring[i, H_HEADING] = row[COL_HEADING_RAD]
    cap = ring.shape[0]
    meta[0] = i + 1 if i + 1 < cap else 0
    if meta[1] < cap:
        meta[1] += 1


@njit(cache=True)
def _push_block(ring: np.ndarray, meta: np.ndarray, rows: np.ndarray) -> None:
    for k in range(rows.shape[0]):
        history_push(ring, meta, rows[k])


class History:
    """The last ``capacity`` rows of a climb (:data:`HISTORY_COLUMNS`), by their row index.

    Written by :meth:`push` or, in the batch engine, by the compiled loop itself
    (:func:`history_push` on :attr:`ring` and :attr:`meta`); :attr:`rows_pushed` counts every row
    of the climb, so that :meth:`since` can return the rows from a given row index on.
    """

    def __init__(self, capacity: int) -> None:
        self.ring = np.empty((max(int(capacity), 16), len(HISTORY_COLUMNS)))
        self.meta = np.zeros(2, dtype=np.int64)  # next slot, rows held

    @property
    def capacity(self) -> int:
        return int(self.ring.shape[0])

    def push(self, rows: np.ndarray) -> None:
        if rows.shape[0]:
            _push_block(self.ring, self.meta, np.ascontiguousarray(rows, dtype=float))

    def last(self, n: int) -> np.ndarray:
        """The last ``n`` rows held (fewer if fewer are held), oldest first; a copy."""
        pos, count = int(self.meta[0]), int(self.meta[1])
        n = min(int(n), count)
        if n <= 0:
            return self.ring[:0].copy()
        start = (pos - n) % self.capacity
        if start + n <= self.capacity:
            return self.ring[start : start + n].copy()
        return np.concatenate([self.ring[start:], self.ring[: (start + n) - self.capacity]])


def loop_starts(heading_rad: np.ndarray, loops: int) -> np.ndarray | None:
    """Indices where each of the last ``loops`` whole loops starts, oldest first.

    Loop ``m`` (counted back from the end) starts at the last index before which the
    heading was still ``2 pi m`` below its final value.  Returns None if there are fewer
    than ``loops`` whole loops.
    """
    h = np.asarray(heading_rad, dtype=float)
    n = h.shape[0]
    if n < 2:
        return None
    out = np.empty(loops, dtype=np.int64)
    j = n - 1
    h_end = h[-1]
    for m in range(1, loops + 1):
        thr = h_end - TWO_PI * m
        while h[j] > thr:
            if j == 0:
                return None
            j -= 1
        out[loops - m] = j
    return out
