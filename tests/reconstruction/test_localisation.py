"""Tests of reconstruction.localisation: circle fit, quadratic extremum, sub-pixel peak.

Statistical checks use fixed seeds and coverage bands wide enough to be deterministic
(200 trials: a calibrated 2-sigma interval covers ~95 %, the band is [0.8, 1.0]).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from reconstruction.localisation import fit_circle, fit_quadratic_extremum, subpixel_peak


def circle_points(rng, n, centre, radius, noise, arc=(0.0, 2 * math.pi)):
    t = rng.uniform(arc[0], arc[1], n)
    x = centre[0] + radius * np.cos(t) + rng.normal(0, noise, n)
    y = centre[1] + radius * np.sin(t) + rng.normal(0, noise, n)
    return x, y


# --------------------------------------------------------------------------------------
# fit_circle
# --------------------------------------------------------------------------------------
def test_fit_circle_exact_points() -> None:
    rng = np.random.default_rng(0)
    x, y = circle_points(rng, 25, (12.3, -4.5), 7.5, 0.0)
    f = fit_circle(x, y)
    assert f.ok and f.n == 25
    assert f.x_nm == pytest.approx(12.3, abs=1e-9)
    assert f.y_nm == pytest.approx(-4.5, abs=1e-9)
    assert f.radius_nm == pytest.approx(7.5, abs=1e-9)
    assert f.rms_nm < 1e-9 and f.stderr_nm < 1e-9


def test_fit_circle_three_points_define_the_circle() -> None:
    t = np.array([0.1, 2.0, 4.0])
    f = fit_circle(3.0 + 2.0 * np.cos(t), -1.0 + 2.0 * np.sin(t))
    assert f.ok and f.n == 3
    assert (f.x_nm, f.y_nm, f.radius_nm) == pytest.approx((3.0, -1.0, 2.0), abs=1e-9)


def test_fit_circle_far_from_the_origin() -> None:
    # the fit centres the data: a small orbit 1e5 nm from the origin is still exact
    rng = np.random.default_rng(1)
    x, y = circle_points(rng, 40, (1.0e5, -2.5e5), 0.8, 0.0)
    f = fit_circle(x, y)
    assert f.ok
    assert (f.x_nm, f.y_nm, f.radius_nm) == pytest.approx((1.0e5, -2.5e5, 0.8), abs=1e-7)


def test_fit_circle_noisy_full_circle() -> None:
    rng = np.random.default_rng(2)
    noise, n = 0.05, 60
    x, y = circle_points(rng, n, (12.3, -4.5), 7.5, noise)
    f = fit_circle(x, y)
    assert f.ok and f.n == n
    assert abs(f.x_nm - 12.3) < 4 * f.stderr_nm
    assert abs(f.y_nm - -4.5) < 4 * f.stderr_nm
    assert abs(f.radius_nm - 7.5) < 5 * noise / math.sqrt(n)
    # the radial residual of isotropic noise has the noise's standard deviation
    assert f.rms_nm == pytest.approx(noise, rel=0.3)
    # the stderr of a full, evenly covered circle is ~ noise * sqrt(2 / n)
    assert f.stderr_nm == pytest.approx(noise * math.sqrt(2 / n), rel=0.35)


def test_fit_circle_noisy_quarter_arc() -> None:
    rng = np.random.default_rng(3)
    noise = 0.02
    x, y = circle_points(rng, 50, (-3.0, 8.0), 5.0, noise, arc=(0.3, 0.3 + math.pi / 2))
    f = fit_circle(x, y)
    assert f.ok
    err = math.hypot(f.x_nm + 3.0, f.y_nm - 8.0)
    assert abs(f.x_nm + 3.0) < 4 * f.stderr_nm
    assert abs(f.y_nm - 8.0) < 4 * f.stderr_nm
    assert err < 5 * f.stderr_nm
    assert abs(f.radius_nm - 5.0) < 0.1
    # an arc constrains the centre less than the full circle with the same points
    xf, yf = circle_points(np.random.default_rng(3), 50, (-3.0, 8.0), 5.0, noise)
    assert fit_circle(xf, yf).stderr_nm < f.stderr_nm


def test_fit_circle_stderr_is_calibrated_per_axis() -> None:
    noise, n, trials = 0.1, 40, 200
    hits_x = hits_y = 0
    ex, ey, se = [], [], []
    for seed in range(trials):
        rng = np.random.default_rng(1000 + seed)
        x, y = circle_points(rng, n, (5.0, 2.0), 3.0, noise)
        f = fit_circle(x, y)
        assert f.ok and f.stderr_nm > 0
        hits_x += abs(f.x_nm - 5.0) < 2 * f.stderr_nm
        hits_y += abs(f.y_nm - 2.0) < 2 * f.stderr_nm
        ex.append(f.x_nm - 5.0)
        ey.append(f.y_nm - 2.0)
        se.append(f.stderr_nm)
    assert 0.8 <= hits_x / trials <= 1.0
    assert 0.8 <= hits_y / trials <= 1.0
    # the stated stderr matches the actual per-axis scatter (neither too small nor too large)
    rms_se = math.sqrt(np.mean(np.square(se)))
    assert 0.75 < np.std(ex) / rms_se < 1.33
    assert 0.75 < np.std(ey) / rms_se < 1.33


@pytest.mark.parametrize("n", [5, 12, 60])
def test_fit_circle_is_the_geometric_least_squares_optimum(n) -> None:
    # reference: scipy's geometric fit; optimality: J^T r = 0 at the returned circle;
    # stderr: cov = s^2 (J^T J)^-1 with s^2 = SSR / (n - 3), isotropic mean of the centre's
    from scipy.optimize import least_squares

    rng = np.random.default_rng(40 + n)
    x, y = circle_points(rng, n, (1.0, -2.0), 4.0, 0.2, arc=(0.0, 4.0))
    f = fit_circle(x, y)
    assert f.ok

    def res(p):
        return np.hypot(x - p[0], y - p[1]) - p[2]

    def jac(p):
        d = np.hypot(x - p[0], y - p[1])
        return np.column_stack([-(x - p[0]) / d, -(y - p[1]) / d, -np.ones(n)])

    sol = least_squares(res, x0=[0.5, -1.5, 3.5], jac=jac, method="lm", xtol=1e-15, ftol=1e-15)
    p = np.array([f.x_nm, f.y_nm, f.radius_nm])
    assert tuple(p) == pytest.approx(tuple(sol.x), abs=1e-5)
    r, j = res(p), jac(p)
    assert float(r @ r) <= float(res(sol.x) @ res(sol.x)) * (1 + 1e-12)
    np.testing.assert_allclose(j.T @ r, 0.0, atol=1e-10)
    cov = float(r @ r) / (n - 3) * np.linalg.inv(j.T @ j)
    assert f.stderr_nm == pytest.approx(math.sqrt(0.5 * (cov[0, 0] + cov[1, 1])), rel=1e-8)
    assert f.rms_nm == pytest.approx(math.sqrt(float(r @ r) / n), rel=1e-10)


@pytest.mark.parametrize("n", [0, 1, 2])
def test_fit_circle_too_few_points(n) -> None:
    f = fit_circle(np.arange(n, dtype=float), np.arange(n, dtype=float) ** 2)
    assert not f.ok
    assert f.n == n
    assert all(math.isnan(v) for v in (f.x_nm, f.y_nm, f.radius_nm, f.rms_nm, f.stderr_nm))


def test_fit_circle_accepts_lists() -> None:
    t = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    f = fit_circle(list(1 + np.cos(t)), list(2 + np.sin(t)))
    assert f.ok and (f.x_nm, f.y_nm, f.radius_nm) == pytest.approx((1.0, 2.0, 1.0), abs=1e-12)


# --------------------------------------------------------------------------------------
# fit_quadratic_extremum
# --------------------------------------------------------------------------------------
def quadratic(x, y, c):
    return c[0] + c[1] * x + c[2] * y + c[3] * x * x + c[4] * x * y + c[5] * y * y


def stationary_point(c):
    h = np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
    return -np.linalg.solve(h, np.array([c[1], c[2]]))


@pytest.mark.parametrize(
    ("c", "kind"),
    [
        ((3.0, 0.4, -0.2, -1.0, 0.3, -2.0), "max"),
        ((-1.0, -0.5, 0.7, 0.8, -0.2, 1.5), "min"),
        ((0.5, 0.1, 0.2, 1.0, 0.5, -1.0), "saddle"),
        ((0.0, 1.0, 1.0, -0.1, 0.0, -0.1), "max"),  # stationary point outside the samples
    ],
)
def test_fit_quadratic_exact(c, kind) -> None:
    rng = np.random.default_rng(4)
    x0, y0 = 500.0, -120.0  # offset: exercises the centring
    x = x0 + rng.uniform(-3, 3, 30)
    y = y0 + rng.uniform(-3, 3, 30)
    z = quadratic(x - x0, y - y0, c)
    f = fit_quadratic_extremum(x, y, z)
    p = stationary_point(c)
    assert f.ok and f.kind == kind and f.n == 30
    assert f.x_nm == pytest.approx(x0 + p[0], abs=1e-9)
    assert f.y_nm == pytest.approx(y0 + p[1], abs=1e-9)
    assert f.z_nm == pytest.approx(quadratic(p[0], p[1], c), abs=1e-9)
    assert f.rms_nm < 1e-10
    assert f.stderr_nm < 1e-8
    assert 1 <= f.condition < 1e8


def test_fit_quadratic_random_exact() -> None:
    rng = np.random.default_rng(5)
    for _ in range(50):
        c = rng.normal(size=6)
        x = rng.uniform(-2, 2, 20)
        y = rng.uniform(-2, 2, 20)
        f = fit_quadratic_extremum(x, y, quadratic(x, y, c))
        h = np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
        eig = np.linalg.eigvalsh(h)
        if min(abs(eig)) < 1e-2:
            continue
        p = stationary_point(c)
        tol = 1e-9 * max(1.0, float(np.abs(p).max()))
        assert f.ok
        assert (f.x_nm, f.y_nm) == pytest.approx((p[0], p[1]), abs=tol)
        expected = "max" if eig.max() < 0 else ("min" if eig.min() > 0 else "saddle")
        assert f.kind == expected


def test_fit_quadratic_noisy_within_stderr() -> None:
    rng = np.random.default_rng(6)
    c = (2.0, 0.3, -0.4, -1.0, 0.2, -1.2)
    p = stationary_point(c)
    x = rng.uniform(-1.5, 1.5, 80)
    y = rng.uniform(-1.5, 1.5, 80)
    z = quadratic(x, y, c) + rng.normal(0, 0.01, 80)
    f = fit_quadratic_extremum(x, y, z)
    assert f.ok and f.kind == "max"
    assert abs(f.x_nm - p[0]) < 4 * f.stderr_nm
    assert abs(f.y_nm - p[1]) < 4 * f.stderr_nm
    assert f.rms_nm == pytest.approx(0.01, rel=0.3)
    assert 0 < f.stderr_nm < 0.05


@pytest.mark.parametrize(
    "c",
    [
        (2.0, 0.3, -0.4, -1.0, 0.2, -1.2),  # stationary point near the samples' centre
        (2.0, 1.2, -0.9, -1.0, 0.2, -1.2),  # off-centre: the Hessian's uncertainty matters
    ],
)
def test_fit_quadratic_stderr_is_calibrated_per_axis(c) -> None:
    p = stationary_point(c)
    trials = 200
    hits_x = hits_y = 0
    ex, ey, se = [], [], []
    for seed in range(trials):
        rng = np.random.default_rng(2000 + seed)
        x = rng.uniform(-1.5, 1.5, 50)
        y = rng.uniform(-1.5, 1.5, 50)
        z = quadratic(x, y, c) + rng.normal(0, 0.02, 50)
        f = fit_quadratic_extremum(x, y, z)
        assert f.ok
        hits_x += abs(f.x_nm - p[0]) < 2 * f.stderr_nm
        hits_y += abs(f.y_nm - p[1]) < 2 * f.stderr_nm
        ex.append(f.x_nm - p[0])
        ey.append(f.y_nm - p[1])
        se.append(f.stderr_nm)
    assert 0.8 <= hits_x / trials <= 1.0
    assert 0.8 <= hits_y / trials <= 1.0
    # the position's scatter matches the stated stderr (per axis, within the axes' spread)
    rms_se = math.sqrt(np.mean(np.square(se)))
    assert 0.6 < np.std(ex) / rms_se < 1.5
    assert 0.6 < np.std(ey) / rms_se < 1.5


def test_fit_quadratic_points_on_a_circle_are_degenerate() -> None:
    # x^2 + y^2 = R^2 on every sample: the constant and the x^2, y^2 columns are dependent
    rng = np.random.default_rng(7)
    t = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    x, y = 4.0 + 3 * np.cos(t), -2.0 + 3 * np.sin(t)
    f = fit_quadratic_extremum(x, y, rng.normal(size=30))
    assert not f.ok
    assert f.condition > 1e8
    assert math.isnan(f.x_nm) and math.isnan(f.y_nm) and f.kind == "none"


def test_fit_quadratic_too_few_points() -> None:
    rng = np.random.default_rng(8)
    x, y = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
    f = fit_quadratic_extremum(x, y, -(x**2) - y**2)  # exact, but 6 points < 7
    assert not f.ok and f.n == 6 and math.isnan(f.x_nm)


def test_fit_quadratic_singular_hessian() -> None:
    # a parabolic cylinder z = x^2 + y has no stationary point
    rng = np.random.default_rng(9)
    x, y = rng.uniform(-1, 1, 30), rng.uniform(-1, 1, 30)
    f = fit_quadratic_extremum(x, y, x**2 + y)
    assert not f.ok and math.isnan(f.x_nm)


def test_fit_quadratic_max_condition_is_honoured() -> None:
    rng = np.random.default_rng(10)
    x, y = rng.uniform(-1, 1, 30), rng.uniform(-1, 1, 30)
    z = -(x**2) - y**2
    assert fit_quadratic_extremum(x, y, z).ok
    f = fit_quadratic_extremum(x, y, z, max_condition=1.0)
    assert not f.ok and f.condition >= 1.0


def test_fit_quadratic_is_invariant_to_shifting_and_scaling_xy() -> None:
    rng = np.random.default_rng(11)
    c = (1.0, 0.2, -0.3, -0.7, 0.1, -0.9)
    u, v = rng.uniform(-1, 1, 40), rng.uniform(-1, 1, 40)
    z = quadratic(u, v, c)
    p = stationary_point(c)
    for s, (ox, oy) in ((1e-3, (0.0, 0.0)), (1.0, (7.0, -3.0)), (1e4, (1e6, 2e6))):
        f = fit_quadratic_extremum(ox + s * u, oy + s * v, z)
        assert f.ok and f.kind == "max"
        assert (f.x_nm, f.y_nm) == pytest.approx((ox + s * p[0], oy + s * p[1]), abs=1e-8 * s)


def test_fit_quadratic_stderr_scales_with_xy() -> None:
    rng = np.random.default_rng(13)
    c = (1.0, 0.5, -0.3, -0.7, 0.1, -0.9)
    u, v = rng.uniform(-1, 1, 40), rng.uniform(-1, 1, 40)
    z = quadratic(u, v, c) + rng.normal(0, 0.01, 40)
    ref = fit_quadratic_extremum(u, v, z)
    assert ref.ok and ref.stderr_nm > 0
    for s in (1e-3, 25.0, 1e4):
        f = fit_quadratic_extremum(100.0 + s * u, -50.0 + s * v, z)
        assert f.stderr_nm == pytest.approx(s * ref.stderr_nm, rel=1e-6)
        assert f.x_nm == pytest.approx(100.0 + s * ref.x_nm, rel=1e-9, abs=1e-9 * s)
        assert f.z_nm == pytest.approx(ref.z_nm, rel=1e-9)
        assert f.rms_nm == pytest.approx(ref.rms_nm, rel=1e-6)


def test_fit_quadratic_is_invariant_to_scaling_z() -> None:
    rng = np.random.default_rng(12)
    c = np.array([1.0, 0.2, -0.3, -0.7, 0.1, -0.9])
    x, y = rng.uniform(-1, 1, 40), rng.uniform(-1, 1, 40)
    p = stationary_point(c)
    for lam in (1e6, 1.0, 1e-6, 1e-9):
        f = fit_quadratic_extremum(x, y, quadratic(x, y, lam * c))
        assert f.ok, lam
        assert (f.x_nm, f.y_nm) == pytest.approx(tuple(p), abs=1e-9)
        assert f.kind == "max"


# --------------------------------------------------------------------------------------
# subpixel_peak
# --------------------------------------------------------------------------------------
def gaussian_image(shape, centre, sigma=2.0, amplitude=1.0, offset=0.0):
    ii, jj = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    r2 = (ii - centre[0]) ** 2 + (jj - centre[1]) ** 2
    return offset + amplitude * np.exp(-r2 / (2 * sigma * sigma))


@pytest.mark.parametrize(
    ("centre", "sigma"),
    [
        ((10.3, 12.7), 2.0),
        ((7.0, 15.0), 2.0),
        ((11.45, 9.55), 1.5),
        ((8.62, 19.2), 3.0),
        ((12.2, 6.9), 1.0),
    ],
)
def test_subpixel_peak_of_a_sampled_gaussian(centre, sigma) -> None:
    img = gaussian_image((24, 28), centre, sigma)  # non-square: row/col must not swap
    r, c, ok = subpixel_peak(img)
    assert ok
    assert abs(r - centre[0]) < 0.05
    assert abs(c - centre[1]) < 0.05


def test_subpixel_peak_min_mode() -> None:
    img = gaussian_image((24, 28), (13.35, 8.8), 2.0, amplitude=-5.0, offset=10.0)
    r, c, ok = subpixel_peak(img, extremum="min")
    assert ok and abs(r - 13.35) < 0.05 and abs(c - 8.8) < 0.05
    # in max mode the same image has its maximum far away (on the border): not refined
    r2, c2, ok2 = subpixel_peak(img)
    assert not ok2
    assert r2 in (0.0, 23.0) or c2 in (0.0, 27.0)


def test_subpixel_peak_ignores_nans_away_from_the_peak() -> None:
    img = gaussian_image((24, 28), (10.3, 12.7), 2.0)
    ref = subpixel_peak(img)
    img[0:5, 0:5] = np.nan
    img[20, 25] = np.nan
    got = subpixel_peak(img)
    assert got[2] and got == pytest.approx(ref, abs=1e-12)


def test_subpixel_peak_nan_next_to_the_peak_is_not_refined() -> None:
    img = gaussian_image((24, 28), (10.3, 12.7), 2.0)
    img[11, 13] = np.nan
    r, c, ok = subpixel_peak(img)
    assert not ok
    assert (r, c) == (10.0, 13.0)  # the integer argmax among the finite pixels


def test_subpixel_peak_all_nan() -> None:
    r, c, ok = subpixel_peak(np.full((5, 6), np.nan))
    assert not ok and math.isnan(r) and math.isnan(c)


@pytest.mark.parametrize(
    "centre", [(0.2, 10.0), (23.0, 10.0), (10.0, 0.0), (10.0, 27.4), (0.0, 0.0)]
)
def test_subpixel_peak_on_the_border_is_not_refined(centre) -> None:
    img = gaussian_image((24, 28), centre, 2.0)
    r, c, ok = subpixel_peak(img)
    assert not ok
    assert (r, c) == (float(round(centre[0])), float(round(centre[1])))


def test_subpixel_peak_mask() -> None:
    img = gaussian_image((24, 28), (10.3, 12.7), 2.0) + gaussian_image(
        (24, 28), (18.6, 5.4), 2.0, 0.5
    )
    mask = np.ones(img.shape, bool)
    mask[5:16, 8:18] = False  # hide the main peak
    r, c, ok = subpixel_peak(img, mask=mask)
    assert ok and abs(r - 18.6) < 0.05 and abs(c - 5.4) < 0.05


def test_subpixel_peak_rejects_bad_extremum() -> None:
    with pytest.raises(ValueError, match="extremum"):
        subpixel_peak(np.zeros((5, 5)), extremum="saddle")
