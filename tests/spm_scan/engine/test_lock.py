"""The lock's pieces: the loop finder, the history, the extremum test, the estimate."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from spm_scan.base.errors import ConfigError
from spm_scan.engine.lock import (
    History,
    LockConfig,
    estimate_extremum,
    extremum_test,
    loop_starts,
)


def _loop_starts_reference(h: np.ndarray, loops: int) -> np.ndarray | None:
    """The definition, written with numpy: loop m starts at the last index with h <= h_end - 2 pi m."""
    if h.size < 2:
        return None
    out = []
    for m in range(loops, 0, -1):
        hit = np.flatnonzero(h <= h[-1] - 2.0 * math.pi * m)
        if hit.size == 0:
            return None
        out.append(int(hit[-1]))
    return np.asarray(out)


@pytest.mark.parametrize("seed", range(6))
def test_loop_starts_matches_its_definition(seed) -> None:
    rng = np.random.default_rng(seed)
    # a wandering heading: mostly turning, sometimes back, sometimes straight
    h = np.cumsum(rng.normal(0.03, 0.08, 3000))
    for loops in (1, 2, 3, 5):
        got, ref = loop_starts(h, loops), _loop_starts_reference(h, loops)
        assert (got is None) == (ref is None)
        if ref is not None:
            np.testing.assert_array_equal(got, ref)


def test_loop_starts_too_few_loops() -> None:
    assert loop_starts(np.linspace(0.0, 3.0 * math.pi, 100), 2) is None
    assert loop_starts(np.array([0.0]), 1) is None


def test_history_keeps_the_last_rows_in_order() -> None:
    hist = History(1000)
    rows = np.arange((1000 + 1234) * 8, dtype=float).reshape(-1, 8)
    for k in range(0, rows.shape[0], 97):
        hist.push(rows[k : k + 97])
    last = hist.last(700)
    # columns t_s, x_set, y_set, z, heading of the last 700 rows, oldest first
    np.testing.assert_array_equal(last, rows[-700:][:, [0, 1, 2, 5, 6]])
    assert hist.last(5000).shape[0] == 1000  # no more than held


def _orbit_samples(field, centre, radii, n_per, noise, rng):
    x, y = [], []
    for r in radii:
        a = np.linspace(0, 2 * math.pi, n_per, endpoint=False)
        x.append(centre[0] + r * np.cos(a))
        y.append(centre[1] + r * np.sin(a))
    x, y = np.concatenate(x), np.concatenate(y)
    return x, y, field(x, y) + rng.normal(0.0, noise, x.size)


FIELDS = {
    "peak": lambda x, y: 5.0 * np.exp(-((x - 0.3) ** 2 + (y + 0.2) ** 2) / (2 * 25.0)),
    "flat": lambda x, y: np.zeros_like(x),
    "tilt": lambda x, y: 0.05 * x + 0.03 * y,
    "ridge": lambda x, y: 5.0 * np.exp(-(y**2) / (2 * 25.0)),
    "saddle": lambda x, y: 0.02 * (x**2 - y**2),
}


@pytest.mark.parametrize("name", list(FIELDS))
def test_extremum_test_finds_peaks_and_only_peaks(name) -> None:
    """Over 200 noisy draws each: every peak passes, no field without a maximum does."""
    rng = np.random.default_rng(3)
    passed = 0
    for _ in range(200):
        x, y, z = _orbit_samples(FIELDS[name], (0.0, 0.0), (2.0, 1.0), 250, 0.025, rng)
        t = extremum_test(
            x, y, z, centre_nm=(0.0, 0.0), noise_nm=0.025, extremum="max", z_crit=5.0,
            within_nm=2.0,
        )  # fmt: skip
        passed += t.passed
        if name == "peak":
            assert t.curvature_per_nm < 0 and t.z_score > 5, t
    assert passed == (200 if name == "peak" else 0)


def test_extremum_test_for_a_minimum() -> None:
    rng = np.random.default_rng(4)
    x, y, z = _orbit_samples(
        lambda x, y: -FIELDS["peak"](x, y), (0.0, 0.0), (2.0, 1.0), 250, 0.02, rng
    )
    kw = {"centre_nm": (0.0, 0.0), "noise_nm": 0.02, "z_crit": 5.0, "within_nm": 2.0}
    assert extremum_test(x, y, z, extremum="min", **kw).passed
    assert not extremum_test(x, y, z, extremum="max", **kw).passed


def test_a_ridge_whose_level_direction_reads_a_trace_of_curvature_is_no_maximum() -> None:
    """At very low noise a ridge's along-ridge curvature leaked from its cross curvature (1/200 of
    it here, as the scanner's lag puts it) is many standard errors below zero: still a ridge.  A
    top ten times flatter along than across is a maximum."""
    rng = np.random.default_rng(6)
    kw = {"centre_nm": (0.0, 0.0), "noise_nm": 1e-4, "z_crit": 5.0, "within_nm": 2.0}
    for along, is_max in ((1.0 / 200, False), (1.0 / 10, True)):
        field = lambda x, y, a=along: 5.0 * np.exp(-(y**2 + a * x**2) / (2 * 25.0))  # noqa: E731
        x, y, z = _orbit_samples(field, (0.0, 0.0), (2.0, 1.0), 250, 1e-4, rng)
        t = extremum_test(x, y, z, extremum="max", **kw)
        assert t.z_score > 5 and t.passed == is_max, t
        if not is_max:
            assert "a ridge" in t.reason


def test_extremum_test_needs_the_extremum_inside_the_orbit() -> None:
    rng = np.random.default_rng(5)
    x, y, z = _orbit_samples(FIELDS["peak"], (3.5, 0.0), (1.0, 0.5), 250, 0.001, rng)
    t = extremum_test(
        x, y, z, centre_nm=(3.5, 0.0), noise_nm=0.001, extremum="max", z_crit=5.0, within_nm=2.0
    )
    assert not t.passed and "lies" in t.reason


def test_the_estimate_takes_the_two_radius_centre_only_when_the_orbits_disagree() -> None:
    kw = {
        "noise_nm": 0.01,
        "curvature_per_nm": 0.2,
        "r0_nm": 2.0,
        "shrink": 2.0,
        "big_samples": 1000,
        "richardson_sigmas": 3.0,
    }
    # orbit centres 1e-4 nm apart: statistically the same: the small orbit's centre
    x, y, se, which, e1, _ = estimate_extremum((1.0, 2.0), 4000, (1.0001, 2.0), **kw)
    assert which == "orbit" and (x, y) == e1 == (1.0, 2.0)
    assert se == pytest.approx(0.01 * math.sqrt(2 / 4000) / (0.2 * 1.0))
    # 0.3 nm apart (an r^2 bias): Richardson, E2 = (4 E1 - B) / 3
    x, y, se, which, e1, _e2 = estimate_extremum((1.0, 2.0), 4000, (1.3, 2.0), **kw)
    assert which == "two-radius" and x == pytest.approx(0.9) and y == pytest.approx(2.0)


def test_lock_config_refuses_bad_values() -> None:
    with pytest.raises(ConfigError, match="shrink"):
        LockConfig(shrink=1.0)
    with pytest.raises(ConfigError, match="estimate_loops"):
        LockConfig(estimate_loops=0)
    with pytest.raises(ConfigError, match="z_crit"):
        LockConfig(z_crit=-1.0)


def test_the_repeatable_share_leaves_out_the_bias_of_the_tops_shape() -> None:
    from spm_scan.engine.lock import BIAS_CALIBRATION, LockResult, lock_uncertainty

    se, settle, resid = 0.01, 0.02, 0.0
    gap = 0.3  # the asymmetry correction moved the estimate by 0.3 nm: the top's shape
    sigma, bias = lock_uncertainty(
        se, (0.0, 0.0), ((gap, 0.0), (0.0, 0.0)), settle_drift_nm=settle, big_residual_nm=resid
    )

    def lock(u: float, **shares: float) -> LockResult:
        return LockResult(
            x_nm=0.0, y_nm=0.0, uncertainty_nm=u, estimator="two-radius", orbit_radius_nm=1.0,
            t_lock_s=1.0, path_to_lock_nm=1.0, loops=4, **shares,
        )  # fmt: skip

    lk = lock(sigma, noise_uncertainty_nm=se, bias_nm=bias, settle_drift_nm=settle,
              big_residual_nm=resid)  # fmt: skip
    # the noise's and the settling's share, not the shape's 0.3 nm
    assert lk.repeat_uncertainty_nm == pytest.approx(math.hypot(se, BIAS_CALIBRATION * settle))
    assert lk.repeat_uncertainty_nm < 0.1 * lk.uncertainty_nm
    # without a predicted noise share: the whole uncertainty
    assert lock(0.5).repeat_uncertainty_nm == 0.5


@pytest.mark.parametrize("shrink", [2.0, 3.0])
def test_the_big_orbits_residual_counts_at_its_weight_in_the_estimate(shrink: float) -> None:
    from spm_scan.engine.lock import (
        BIAS_CALIBRATION,
        LockResult,
        big_centre_weight,
        lock_uncertainty,
    )

    w = big_centre_weight(shrink)
    # the derivation: a big centre moved by d moves the two-radius estimate by w d, E1 not at all
    kw = dict(noise_nm=0.0, curvature_per_nm=0.1, r0_nm=4.0, shrink=shrink, big_samples=100,
              richardson_sigmas=2.0)  # fmt: skip
    a = estimate_extremum((0.3, 0.0), 100, (1.0, 0.0), **kw)
    b = estimate_extremum((0.3, 0.0), 100, (1.0 + 0.2, 0.0), **kw)
    assert a[3] == b[3] == "two-radius"
    assert abs(b[0] - a[0]) == pytest.approx(w * 0.2)
    assert a[4] == b[4]  # E1
    # the uncertainty counts the residual at that weight, and so does its repeatable share
    resid = 0.4
    sigma, bias = lock_uncertainty(
        0.0, (0.0, 0.0), ((0.0, 0.0),), big_residual_nm=resid, big_weight=w
    )
    assert bias == pytest.approx(BIAS_CALIBRATION * w * resid)
    lk = LockResult(
        x_nm=0.0, y_nm=0.0, uncertainty_nm=sigma, estimator="orbit", orbit_radius_nm=1.0,
        t_lock_s=1.0, path_to_lock_nm=1.0, loops=4, noise_uncertainty_nm=0.0, bias_nm=bias,
        big_residual_nm=resid, big_centre_weight=w,
    )  # fmt: skip
    assert lk.repeat_uncertainty_nm == pytest.approx(BIAS_CALIBRATION * w * resid)


def test_a_reported_small_orbit_counts_its_bias_as_if_it_grew_slower_than_r_squared() -> None:
    from spm_scan.engine.lock import (
        BIAS_CALIBRATION,
        SMALL_ORBIT_BIAS_POWER,
        lock_uncertainty,
        small_orbit_bias,
    )

    e1, big, s = (0.1, 0.0), (0.8, 0.0), 2.0
    b = small_orbit_bias(e1, big, s)
    assert b == pytest.approx(0.7 / (s**SMALL_ORBIT_BIAS_POWER - 1.0))
    # between the two-radius correction's own r^2 (a third of the gap) and a cusp's r (all of it)
    assert 0.7 / 3.0 < b < 0.7
    e2 = ((s * s * e1[0] - big[0]) / (s * s - 1.0), 0.0)
    # reported E1: the larger of its gap to E2 and the bound counts; a bound below the gap, not
    _, bias = lock_uncertainty(0.0, e1, (e1, e2), small_bias_nm=b)
    assert bias == pytest.approx(BIAS_CALIBRATION * b)
    _, bias = lock_uncertainty(0.0, e1, (e1, e2), small_bias_nm=0.01)
    assert bias == pytest.approx(BIAS_CALIBRATION * abs(e1[0] - e2[0]))


def _top_samples(weak: float, strong: float, *, cubic: float = 0.0, noise: float = 0.0, seed=0):
    """Heights of a top (curvatures ``weak`` along x, ``strong`` along y, nm/nm^2) sampled on
    two orbits and a disc around it, with a cubic skew along the weak axis and noise."""
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(0.0, 1.0, 600)) * 1.5
    a = rng.uniform(0.0, 2.0 * math.pi, 600)
    x, y = r * np.cos(a), r * np.sin(a)
    z = -0.5 * weak * x**2 - 0.5 * strong * y**2 + cubic * x**3 + rng.normal(0.0, noise, x.size)
    return x, y, z


def test_the_flatness_length_is_nil_on_a_round_quadratic_top_and_grows_along_a_skewed_ridge() -> (
    None
):
    from reconstruction.localisation import fit_quadratic_extremum
    from spm_scan.engine.lock import flatness_length

    def flat(weak: float, strong: float, cubic: float, noise: float = 0.01) -> float:
        x, y, z = _top_samples(weak, strong, cubic=cubic, noise=noise)
        fit = fit_quadratic_extremum(x, y, z, noise_nm=noise)
        return flatness_length(fit, noise_nm=noise, extremum="max", cap_nm=1.0)

    # a quadratic top leaves the noise only: nothing to add, round or elongated
    assert flat(1.0, 1.0, 0.0) < 0.05
    assert flat(0.1, 1.0, 0.0) < 0.1
    # a skewed round top: its orbit estimates see the asymmetry themselves (weight 1 - kw/ks = 0)
    assert flat(1.0, 1.0, 0.1) < 0.05
    # a skewed elongated top: the weak axis is undetermined over sqrt(2 excess / kw), more so as
    # the weak curvature falls
    long, longer = flat(0.2, 1.0, 0.05), flat(0.05, 1.0, 0.05)
    assert 0.1 < long < longer
    # level or curving the wrong way along the weak axis: the fit's reach, the cap
    assert flat(-0.05, 1.0, 0.05) == 1.0
    # a minimum: the same as the maximum of the negated heights
    x, y, z = _top_samples(0.2, 1.0, cubic=0.05, noise=0.01)
    fmin = fit_quadratic_extremum(x, y, -z, noise_nm=0.01)
    assert flatness_length(fmin, noise_nm=0.01, extremum="min", cap_nm=1.0) == pytest.approx(long)


def test_the_flatness_length_widens_the_bias_share_by_its_calibrated_share() -> None:
    from spm_scan.engine.lock import BIAS_CALIBRATION, FLATNESS_SHARE, lock_uncertainty

    se, gap, flat = 0.01, 0.05, 0.8
    _, without = lock_uncertainty(se, (0.0, 0.0), ((gap, 0.0),))
    sigma, bias = lock_uncertainty(se, (0.0, 0.0), ((gap, 0.0),), flatness_nm=flat)
    assert without == pytest.approx(BIAS_CALIBRATION * gap)
    assert bias == pytest.approx(BIAS_CALIBRATION * math.hypot(gap, FLATNESS_SHARE * flat))
    assert sigma == pytest.approx(math.hypot(se, bias))


def test_the_level_length_is_the_fits_reach_where_the_weak_curvature_is_not_significant() -> None:
    from reconstruction.localisation import fit_quadratic_extremum
    from spm_scan.engine.lock import LEVEL_SHARE, level_length, lock_uncertainty

    def level(weak: float, noise: float = 0.01, extremum: str = "max") -> float:
        x, y, z = _top_samples(weak, 1.0, noise=noise)
        z = z if extremum == "max" else -z
        fit = fit_quadratic_extremum(x, y, z, noise_nm=noise)
        return level_length(fit, extremum=extremum, cap_nm=1.0)

    assert level(0.2) == 0.0  # a weak curvature many standard errors from 0: placed
    assert level(0.2, extremum="min") == 0.0
    assert level(-0.01) == 1.0  # curving the wrong way along it: anywhere in the fit
    # a weak curvature of 0.005 /nm: placed at 0.001 nm of noise (30 standard errors), not at
    # 0.01 nm (1.2 in this draw): in between, the less the more significant
    assert level(0.005, noise=0.001) == 0.0
    assert 0.0 < level(0.005, noise=0.01) < 1.0
    # counted at its share, in quadrature with the rest of the bias
    _, bias = lock_uncertainty(0.0, (0.0, 0.0), ((0.0, 0.0),), level_nm=0.6)
    assert bias == pytest.approx(1.25 * LEVEL_SHARE * 0.6)


def _centres(*xy: tuple[float, float]) -> np.ndarray:
    """A climb state whose last three loop centres are ``xy`` (newest first)."""
    from spm_scan.engine.ticks import C_CX0, C_CX1, C_CX2, C_CY0, C_CY1, C_CY2

    cs = np.zeros(1 + max(C_CX0, C_CX1, C_CX2, C_CY0, C_CY1, C_CY2))
    for (cx, cy), (ix, iy) in zip(
        xy, ((C_CX0, C_CY0), (C_CX1, C_CY1), (C_CX2, C_CY2)), strict=True
    ):
        cs[ix], cs[iy] = cx, cy
    return cs


def test_a_centre_carried_steadily_is_a_candidate_a_converging_one_is_not() -> None:
    from spm_scan.engine.ticks import _steady

    # a top the sample carries 0.19 nm per loop: the same move each loop
    assert _steady(_centres((0.38, 0.0), (0.19, 0.0), (0.0, 0.0)), 0.75, 0.15)
    assert _steady(_centres((0.39, 0.01), (0.2, 0.0), (0.0, 0.0)), 0.75, 0.15)
    # faster than the unscaled tolerance: still climbing
    assert not _steady(_centres((1.6, 0.0), (0.8, 0.0), (0.0, 0.0)), 0.75, 0.15)
    # converging: each move shorter (0.6 of the one before)
    assert not _steady(_centres((0.48, 0.0), (0.3, 0.0), (0.0, 0.0)), 0.75, 0.15)
    # the noise's wander: moves of the same size in other directions
    assert not _steady(_centres((0.2, 0.2), (0.2, 0.0), (0.0, 0.0)), 0.75, 0.15)


def test_a_narrow_bead_on_a_ridge_locks_while_the_sample_drifts(tmp_path: Path) -> None:
    # a bead (sigma 1.2 px) on a strand (a ridge, sigma 1.5 px), 5 nm/px, the sample drifting
    # 0.5 nm/s: the orbit round the bead meets the flanks' slope, the approach scales its
    # candidate tolerance down with K2, and the drift alone moved the centre by more than that
    # each loop (2 of these 8 seeds never locked; explore's climbs keep r0)
    from dataclasses import replace

    import spm_scan
    from instruments.sim import scanner_for

    px, n = 5.0, 64
    y, x = np.mgrid[0:n, 0:n].astype(float)
    z = 25.0 * np.exp(-0.5 * ((x - y) / math.sqrt(2.0) / 1.5) ** 2)
    z += 12.0 * np.exp(-0.5 * ((x - 32) ** 2 + (y - 32) ** 2) / 1.2**2)
    s = spm_scan.load_sample(z, pixel_size_nm=px)
    plant = replace(scanner_for(s.topography), height_noise_nm=0.13, drift_nm_s=(0.4, -0.3))
    top = (32.5 * px, 32.5 * px)  # pixel centres at (i + 1/2) px
    errs = []
    for k, a in enumerate(np.linspace(0.0, 2.0 * math.pi, 8, endpoint=False)):
        start = (top[0] + 3 * px * math.cos(a), top[1] + 3 * px * math.sin(a))
        r = spm_scan.scan(
            s, start, out=tmp_path / f"b{k}.h5", plant=plant, curving_orbit_scale=1.0,
            max_path_nm=2000.0, seed=k + 1,
        )  # fmt: skip
        assert r.lock is not None, f"seed {k + 1}: no lock"
        t = r.lock["t_lock_s"]
        errs.append(
            math.hypot(r.lock["x_nm"] - top[0] - 0.4 * t, r.lock["y_nm"] - top[1] + 0.3 * t)
        )
    assert max(errs) < 0.25 * px  # where the bead was at the lock
