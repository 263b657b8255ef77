"""The estimate's finer orbit: r0 / 3 where the extremum test says the top's shape, not the
noise, limits the estimate (docs/climb.md, section 6).  The climbs here keep the climbing orbit
r0 (``curving_orbit_scale=1``: the skewed top's ascent paths curve, and the curving orbit would
scale every orbit by 0.75; tests/spm_scan/engine/test_curving_orbit.py)."""

from __future__ import annotations

import math

import numpy as np

from spm_scan.control.design import ORBIT_MIN_DAC_STEPS, orbit_drawable
from spm_scan.engine.lock import LockConfig
from spm_scan.jobs.climb import ClimbSettings
from spm_scan.sample.surface import RadialSurface, image_surface
from spm_scan.sample.synthetic import feature_image
from spm_scan.sample.truth import steepest_ascent
from tests.spm_scan.engine.test_basin import CC, R0, _climb


def _skewed_top() -> tuple[object, tuple[float, float]]:
    skew = image_surface(feature_image("skew", pixel_size_nm=R0, seed=1))
    x0, x1, y0, y1 = skew.bounds_nm
    return skew, steepest_ascent(skew, 0.5 * (x0 + x1), 0.5 * (y0 + y1), step_nm=0.01)


def test_an_asymmetric_top_is_estimated_on_the_finer_orbit_and_closer():
    """A skewed top at 0.05 % noise: its quadratic leaves 6x the noise, the estimate moves to
    r0 / 3 with 26 loops, and lands closer to the top than the r0 / 2 orbit does from the same
    seeds (fine_shrink 1: as before)."""
    skew, top = _skewed_top()
    errs: dict[float, list[float]] = {1.5: [], 1.0: []}
    for fine in errs:
        for seed in range(6):
            a = 1.0 + 2.4 * seed
            start = (top[0] + 2.5 * math.cos(a), top[1] + 2.5 * math.sin(a))
            pl, res, _ = _climb(
                skew,
                start,
                noise=5e-4,
                seed=seed,
                heading=a,
                lock=LockConfig(fine_shrink=fine),
                curving_orbit_scale=1.0,
            )
            lk = res.lock
            assert res.stop == "lock" and lk is not None
            assert pl.tests[-1][1].residual_nm > LockConfig().fine_residual * 5e-4
            assert math.isclose(lk.orbit_radius_nm, R0 / 2.0 / fine)
            errs[fine].append(math.hypot(lk.x_nm - top[0], lk.y_nm - top[1]))
    assert np.median(errs[1.5]) < 0.8 * np.median(errs[1.0]), errs


def test_a_round_top_at_the_noise_keeps_the_test_orbit():
    """A Gaussian top at 1 % noise: its quadratic leaves only the noise (the noise limits the
    estimate, and a smaller orbit would only raise its share): the estimate stays on r0 / 2."""
    g = RadialSurface("gaussian", amplitude_nm=1.0, width_nm=4.0 * R0, half_width_nm=100.0)
    for seed in range(3):
        pl, res, _ = _climb(g, (3.0, 0.0), noise=0.01, seed=seed, curving_orbit_scale=1.0)
        assert res.stop == "lock"
        assert pl.tests[-1][1].residual_nm < LockConfig().fine_residual * 0.01
        assert math.isclose(res.lock.orbit_radius_nm, R0 / 2.0)
        assert res.lock.loops == LockConfig().estimate_loops


def test_no_finer_orbit_the_instrument_cannot_draw():
    """A DAC whose step allows the r0 / 2 orbit (4 steps) but not r0 / 3: the estimate stays."""
    skew, top = _skewed_top()
    lsb = R0 / 2.0 / ORBIT_MIN_DAC_STEPS  # r0 / 2 is exactly 4 steps, r0 / 3 fewer
    _, res, _ = _climb(
        skew, (top[0] + 2.5, top[1]), noise=5e-4, dac_lsb_nm=lsb, curving_orbit_scale=1.0
    )
    assert res.stop == "lock" and math.isclose(res.lock.orbit_radius_nm, R0 / 2.0)
    _, res, _ = _climb(skew, (top[0] + 2.5, top[1]), noise=5e-4, curving_orbit_scale=1.0)
    assert math.isclose(res.lock.orbit_radius_nm, R0 / 3.0)


def test_orbit_drawable_names_each_limit():
    v, dt = CC.speed_nm_s, CC.dt_s
    assert orbit_drawable(1.0, speed_nm_s=v, dt_s=dt)
    assert not orbit_drawable(0.0, speed_nm_s=v, dt_s=dt)
    assert not orbit_drawable(1.0, speed_nm_s=v, dt_s=dt, dac_lsb_nm=0.3)  # 3.3 steps
    assert orbit_drawable(1.0, speed_nm_s=v, dt_s=dt, dac_lsb_nm=0.25)
    assert not orbit_drawable(2 * v * dt * 0.99, speed_nm_s=v, dt_s=dt)  # > 0.5 rad per tick
    # a 1 nm orbit at 25 nm/s turns at 4 Hz: 5 % of a resonance above 80 Hz
    assert orbit_drawable(1.0, speed_nm_s=v, dt_s=dt, stage_f0_hz=81.0)
    assert not orbit_drawable(1.0, speed_nm_s=v, dt_s=dt, stage_f0_hz=79.0)
    assert not orbit_drawable(1.0, speed_nm_s=v, dt_s=dt, z_bandwidth_hz=79.0)


def test_a_given_refine_is_the_estimate_orbit_exactly():
    """``--refine F``: the test and the estimate on r0 / F, no finer orbit; the default: r0 / 2
    and the finer orbit where it applies."""
    assert ClimbSettings().lock_config() == LockConfig()
    lk = ClimbSettings(refine=3.0).lock_config()
    assert lk.shrink == 3.0 and lk.fine_shrink == 1.0
    assert ClimbSettings(refine=3.0).test_shrink == 3.0 and ClimbSettings().test_shrink == 2.0


def test_the_second_opinion_reaches_as_far_as_the_finer_orbit_needs():
    """On the skewed top the local quadratic over 1.5 r0 is biased by the top's asymmetry
    (0.11 nm off at 0.05 % noise) and, disagreeing with the finer orbit's estimate, used to raise
    the uncertainty to that gap (50x the error); fitted within r0 it sees the top at the finer
    orbit's scale: the uncertainty still covers every error, at < 15x it."""
    skew, top = _skewed_top()
    errs, sigmas = [], []
    for seed in range(6):
        a = 1.0 + 2.4 * seed
        start = (top[0] + 2.5 * math.cos(a), top[1] + 2.5 * math.sin(a))
        _, res, _ = _climb(skew, start, noise=5e-4, seed=seed, heading=a, curving_orbit_scale=1.0)
        lk = res.lock
        assert res.stop == "lock" and math.isclose(lk.orbit_radius_nm, R0 / 3.0)
        errs.append(math.hypot(lk.x_nm - top[0], lk.y_nm - top[1]))
        sigmas.append(lk.uncertainty_nm)
    assert all(e <= 2.0 * s for e, s in zip(errs, sigmas, strict=True))
    assert np.median(sigmas) < 15.0 * np.median(errs), (errs, sigmas)
