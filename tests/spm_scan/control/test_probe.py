"""The probe's readings (spm_scan/control/probe.py): the test loop's second harmonic measures the
Hessian's anisotropic part, and from it the turn of the steepest-ascent path through the seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spm_scan.control.probe import TURN_Z, measure_probe


def _loop(hxx, hxy, hyy, g=(0.3, 0.1), *, r=1.0, n=251, noise=0.0, seed=0):
    """A dwell and one test loop of radius ``r`` around the origin on a quadratic field."""
    rng = np.random.default_rng(seed)
    t = np.arange(64) * 1e-3
    zd = rng.normal(0.0, noise, t.size) if noise else np.full(t.size, 1e-12) * np.arange(64)
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    x, y = r * np.cos(a), r * np.sin(a)
    z = g[0] * x + g[1] * y + 0.5 * (hxx * x * x + 2 * hxy * x * y + hyy * y * y)
    return measure_probe(t, zd, x, y, z + (rng.normal(0.0, noise, n) if noise else 0.0))


def test_the_second_harmonic_is_the_hessians_anisotropic_part():
    pm = _loop(-0.8, 0.25, -0.2)
    assert pm.hessian_d_per_nm == pytest.approx(-0.3, abs=1e-9)  # (Hxx - Hyy) / 2
    assert pm.hessian_e_per_nm == pytest.approx(0.25, abs=1e-9)  # Hxy
    # the slope's own fit is untouched by it (the harmonics are orthogonal on a whole loop)
    assert pm.slope == pytest.approx(math.hypot(0.3, 0.1), rel=1e-9)


@pytest.mark.parametrize("hxy", [0.2, -0.2])
def test_the_ascent_paths_turn_is_n_h_ghat_and_its_sign_says_the_side(hxy):
    """Along x with Hxy > 0 the slope's y-component grows as the path goes on: it curves left."""
    g = (0.5, 0.0)
    pm = _loop(-0.4, hxy, -0.4, g)
    # n = (0, 1), g_hat = (1, 0): n^T H g_hat = Hxy; kappa = Hxy / |g|
    assert pm.path_turn_per_nm == pytest.approx(hxy, abs=1e-9)
    assert pm.path_curvature_per_nm == pytest.approx(hxy / 0.5, abs=1e-8)
    assert pm.path_turn_side == (1 if hxy > 0 else -1)
    # the same path traced by steepest ascent curves to the same side
    p, v = np.zeros(2), np.array(g)
    for _ in range(200):
        grad = np.array(g) + np.array([[-0.4, hxy], [hxy, -0.4]]) @ p
        p = p + 1e-3 * grad / np.linalg.norm(grad)
    assert np.sign(p[1]) == np.sign(hxy) and np.sign(v[0] * grad[1] - v[1] * grad[0]) == np.sign(
        hxy
    )


def test_an_isotropic_top_gives_no_turn_and_noise_no_significant_one():
    pm = _loop(-0.5, 0.0, -0.5)
    assert pm.path_turn_per_nm == pytest.approx(0.0, abs=1e-9)
    assert pm.path_turn_side == 0
    # noise alone: the turn stays within TURN_Z standard errors in most loops
    sides = [_loop(-0.5, 0.0, -0.5, noise=0.01, seed=s) for s in range(40)]
    assert sum(p.path_turn_side != 0 for p in sides) <= 4
    zs = np.array([p.path_turn_per_nm / p.path_turn_se_per_nm for p in sides])
    assert 0.6 < np.std(zs) < 1.5  # its standard error is the noise's
    # a turn well above the noise is significant
    strong = _loop(-0.5, 0.05, -0.5, noise=0.01)
    assert strong.path_turn_per_nm / strong.path_turn_se_per_nm > TURN_Z
    assert strong.to_dict()["path_turn_side"] == 1
