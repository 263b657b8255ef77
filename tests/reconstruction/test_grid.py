"""Tests of reconstruction.grid: scattered samples -> height map + valid mask."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator

from reconstruction.grid import (
    METHODS,
    GridSpec,
    KrigingParams,
    distance_to_samples,
    fit_kriging,
    reconstruct,
    reconstruct_kriging,
    reconstruct_rbf,
)
from reconstruction.metrics import rmse
from spm_scan.base.errors import ConfigError
from spm_scan.base.units import pixel_to_xy

GRID = GridSpec(x0_nm=0.0, y0_nm=0.0, pixel_size_nm=1.0, nx=48, ny=48)

_CX = np.array([12.0, 30.0, 38.0, 20.0, 8.0])
_CY = np.array([14.0, 10.0, 34.0, 36.0, 40.0])
_W = np.array([7.0, 9.0, 8.0, 10.0, 6.0])
_A = np.array([3.0, -2.0, 2.5, 1.5, -1.0])


def bumps(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Smooth test surface (nm): a tilt plus five Gaussian bumps of width 6-10 nm."""
    z = 0.05 * x - 0.03 * y
    for k in range(_A.size):
        z = z + _A[k] * np.exp(-((x - _CX[k]) ** 2 + (y - _CY[k]) ** 2) / (2.0 * _W[k] ** 2))
    return z


def _resample(p: np.ndarray, step: float) -> np.ndarray:
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
    u = np.arange(0.0, s[-1], step)
    return np.column_stack([np.interp(u, s, p[:, 0]), np.interp(u, s, p[:, 1])])


def tracks(step: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Sparse curved tracks over the 48 nm square: a spiral, a circle and a line."""
    t = np.arange(0.0, 4.0 * np.pi, 0.01)
    r = 2.0 + 1.6 * t
    spiral = np.column_stack([24.0 + r * np.cos(t), 24.0 + r * np.sin(t)])
    t = np.arange(0.0, 2.0 * np.pi, 0.01)
    circle = np.column_stack([14.0 + 7.0 * np.cos(t), 34.0 + 7.0 * np.sin(t)])
    line = np.column_stack([np.linspace(2.0, 46.0, 200), np.linspace(44.0, 4.0, 200)])
    p = np.concatenate([_resample(q, step) for q in (spiral, circle, line)])
    p = p[(p >= 0.0).all(axis=1) & (p <= 48.0).all(axis=1)]
    return p[:, 0], p[:, 1]


def random_points(n: int = 600, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0.0, 48.0, (2, n))
    return x, y


@pytest.fixture(scope="module")
def truth() -> np.ndarray:
    gx, gy = GRID.centres()
    return bumps(gx, gy)


# --------------------------------------------------------------------------------------
# GridSpec
# --------------------------------------------------------------------------------------
def test_gridspec_centres_follow_the_pixel_convention() -> None:
    g = GridSpec(x0_nm=10.0, y0_nm=-5.0, pixel_size_nm=2.0, nx=3, ny=2)
    gx, gy = g.centres()
    assert gx.shape == gy.shape == (2, 3) == g.shape
    assert gx[0, 0] == 11.0 and gy[0, 0] == -4.0  # x0 + 0.5 px, y0 + 0.5 px
    assert gx[1, 2] == 15.0 and gy[1, 2] == -2.0
    rx, ry = pixel_to_xy(np.arange(2)[:, None], np.arange(3)[None, :], 2.0, (10.0, -5.0))
    np.testing.assert_array_equal(gx, np.broadcast_to(rx, (2, 3)))
    np.testing.assert_array_equal(gy, np.broadcast_to(ry, (2, 3)))
    assert g.extent_nm == (10.0, 16.0, -5.0, -1.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("nx", 0),
        ("ny", -3),
        ("nx", 2.5),
        ("ny", True),
        ("pixel_size_nm", 0.0),
        ("pixel_size_nm", -1.0),
        ("pixel_size_nm", float("nan")),
        ("x0_nm", float("inf")),
        ("y0_nm", "a"),
    ],
)
def test_gridspec_rejects_bad_fields_naming_them(field: str, value: object) -> None:
    kwargs = {"x0_nm": 0.0, "y0_nm": 0.0, "pixel_size_nm": 1.0, "nx": 4, "ny": 4, field: value}
    with pytest.raises(ConfigError, match=field):
        GridSpec(**kwargs)


def test_gridspec_is_frozen_and_keyword_only() -> None:
    with pytest.raises(TypeError):
        GridSpec(0.0, 0.0, 1.0, 4, 4)  # type: ignore[misc]
    with pytest.raises(AttributeError):
        GRID.nx = 3  # type: ignore[misc]


def test_covering_grid_contains_all_points() -> None:
    x, y = random_points(50)
    g = GridSpec.covering(x, y, 0.5, margin_nm=1.0)
    x0, x1, y0, y1 = g.extent_nm
    assert x0 <= x.min() - 1.0 + 1e-12 and x1 >= x.max() + 1.0
    assert y0 <= y.min() - 1.0 + 1e-12 and y1 >= y.max() + 1.0
    assert g.pixel_size_nm == 0.5


# --------------------------------------------------------------------------------------
# accuracy
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("layout", ["random", "tracks"])
def test_every_method_beats_the_constant_baseline(
    method: str, layout: str, truth: np.ndarray
) -> None:
    x, y = random_points() if layout == "random" else tracks()
    z = bumps(x, y) + np.random.default_rng(2).normal(0.0, 0.02, x.size)
    img, valid = reconstruct(x, y, z, GRID, method)
    assert img.shape == valid.shape == GRID.shape
    assert img.dtype == np.float64 and valid.dtype == bool
    assert valid.mean() > (0.9 if layout == "random" else 0.35)
    baseline = rmse(np.full(GRID.shape, z.mean()), truth, valid)
    factor = 8.0 if layout == "random" else 5.0
    assert rmse(img, truth, valid) < baseline / factor


@pytest.mark.parametrize("method", METHODS)
def test_image_is_nan_exactly_outside_the_valid_mask(method: str) -> None:
    x, y = tracks()
    img, valid = reconstruct(x, y, bumps(x, y), GRID, method)
    np.testing.assert_array_equal(np.isfinite(img), valid)


@pytest.mark.parametrize("method", ["nearest", "linear", "cubic", "rbf", "biharmonic"])
def test_interpolating_methods_reproduce_samples_at_pixel_centres(method: str) -> None:
    rng = np.random.default_rng(3)
    flat = rng.choice(GRID.nx * GRID.ny, size=400, replace=False)
    rows, cols = np.unravel_index(flat, GRID.shape)
    x, y = pixel_to_xy(rows, cols, GRID.pixel_size_nm, GRID.origin_nm)
    z = bumps(x, y)
    img, valid = reconstruct(x, y, z, GRID, method)
    assert valid[rows, cols].all()
    tol = 1e-9 if method in ("nearest", "linear", "biharmonic") else 1e-7
    np.testing.assert_allclose(img[rows, cols], z, rtol=0.0, atol=tol)


@pytest.mark.parametrize("method", ["linear", "cubic", "rbf", "kriging"])
def test_plane_is_reproduced(method: str) -> None:
    x, y = random_points(300, seed=4)

    def plane(px: np.ndarray, py: np.ndarray) -> np.ndarray:
        return 3.0 + 0.2 * px - 0.1 * py

    img, valid = reconstruct(x, y, plane(x, y), GRID, method)
    gx, gy = GRID.centres()
    assert valid.mean() > 0.9
    np.testing.assert_allclose(img[valid], plane(gx, gy)[valid], rtol=0.0, atol=1e-8)


def test_kriging_fit_of_a_plane_is_the_plane() -> None:
    x, y = random_points(100)
    params = fit_kriging(x, y, 1.0 + 0.5 * x - 0.25 * y)
    assert params.variance_nm2 == 0.0


def test_kriging_beats_every_other_method_on_sparse_noisy_tracks(truth: np.ndarray) -> None:
    """The measured claim of the module docstring, on the test surface."""
    x, y = tracks()
    z = bumps(x, y) + np.random.default_rng(5).normal(0.0, 0.02, x.size)
    results = {m: reconstruct(x, y, z, GRID, m, max_gap_nm=8.0) for m in METHODS}
    common = np.logical_and.reduce([v for _, v in results.values()])
    assert common.mean() > 0.4
    errors = {m: rmse(img, truth, common) for m, (img, _) in results.items()}
    others = min(e for m, e in errors.items() if m != "kriging")
    assert errors["kriging"] < 0.7 * others, errors


def test_kriging_recovers_the_noise_level() -> None:
    x, y = tracks()
    z = bumps(x, y) + np.random.default_rng(6).normal(0.0, 0.05, x.size)
    params = fit_kriging(x, y, z)
    assert 0.035 < params.noise_nm < 0.065
    assert 2.0 < params.length_scale_nm < 100.0


def test_kriging_fit_keeps_fixed_parameters() -> None:
    x, y = tracks()
    z = bumps(x, y) + np.random.default_rng(6).normal(0.0, 0.05, x.size)
    fixed_noise = fit_kriging(x, y, z, kernel="matern52", noise_nm=0.05)
    assert fixed_noise.noise_nm == 0.05 and fixed_noise.kernel == "matern52"
    assert 2.0 < fixed_noise.length_scale_nm < 100.0
    fixed_length = fit_kriging(x, y, z, kernel="gaussian", length_scale_nm=9.0)
    assert fixed_length.length_scale_nm == 9.0
    assert 0.035 < fixed_length.noise_nm < 0.065


def test_a_length_scale_ceiling_keeps_sparse_features_resolved() -> None:
    """Two narrow bumps on a wide, gently undulating field: a subsample of 60 holds almost no
    sample on them, and the likelihood fits the undulation's length; with a ceiling the
    family is fitted again at it, and the map keeps the bumps' heights."""
    rng = np.random.default_rng(3)
    x, y = rng.uniform(0.0, 200.0, 20000), rng.uniform(0.0, 200.0, 20000)

    def field(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        ground = 0.3 * np.sin(x / 25.0) * np.cos(y / 30.0)
        tops = sum(
            3.0 * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * 1.5**2))
            for cx, cy in ((60.0, 70.0), (140.0, 120.0))
        )
        return ground + tops

    z = field(x, y) + rng.normal(0.0, 0.02, x.size)
    free = fit_kriging(x, y, z, kernel="gaussian", n_fit=60, rng=1)
    capped = fit_kriging(x, y, z, kernel="gaussian", n_fit=60, max_length_scale_nm=3.0, rng=1)
    assert free.length_scale_nm > 10.0, free  # the undulation's length, not the bumps'
    assert capped.length_scale_nm == 3.0
    assert fit_kriging(x, y, z, kernel="gaussian", n_fit=60, max_length_scale_nm=1e3, rng=1) == free
    grid = GridSpec(x0_nm=50.0, y0_nm=60.0, pixel_size_nm=1.0, nx=20, ny=20)
    truth = float(field(np.array([60.5]), np.array([70.5]))[0])
    err = {
        cap: abs(
            float(
                reconstruct_kriging(
                    x, y, z, grid, n_fit=60, kernel="gaussian", max_length_scale_nm=cap, rng=1
                )[0][10, 10]
            )
            - truth
        )
        for cap in (None, 3.0)
    }
    assert err[3.0] < 0.5 * err[None], err  # the free fit's map smooths the bump away


def test_kriging_std_grows_away_from_the_samples() -> None:
    x, y = tracks()
    z = bumps(x, y) + np.random.default_rng(7).normal(0.0, 0.02, x.size)
    img, valid, std = reconstruct_kriging(x, y, z, GRID, max_gap_nm=np.inf, return_std=True)
    assert valid.all() and np.isfinite(std).all() and (std >= 0).all()
    d = distance_to_samples(x, y, GRID)
    near, far = std[d < 0.5], std[d > 6.0]
    assert np.median(near) < 0.05  # about the averaged noise
    assert np.median(far) > 3.0 * np.median(near)
    img2, _ = reconstruct_kriging(x, y, z, GRID, max_gap_nm=np.inf)
    np.testing.assert_allclose(img2, img, rtol=0, atol=1e-9)  # std path, same mean


def test_local_kriging_equals_global_gaussian_process_on_small_data() -> None:
    x, y = random_points(60, seed=8)
    z = bumps(x, y)
    params = KrigingParams(kernel="matern52", variance_nm2=2.0, length_scale_nm=9.0, noise_nm=0.1)
    img, valid, std = reconstruct_kriging(
        x, y, z, GRID, params=params, neighbors=100, cells_per_length=1e6, return_std=True
    )
    # direct simple kriging around the least-squares plane
    a = np.column_stack([np.ones_like(x), x, y])
    c = np.linalg.lstsq(a, z, rcond=None)[0]
    r = z - a @ c
    p = np.column_stack([x, y])

    def cov(d: np.ndarray) -> np.ndarray:
        s = np.sqrt(5.0) * d / 9.0
        return 2.0 * (1 + s + s * s / 3) * np.exp(-s)

    kmat = cov(np.linalg.norm(p[:, None] - p[None], axis=-1)) + 0.01 * np.eye(x.size)
    gx, gy = GRID.centres()
    q = np.column_stack([gx[valid], gy[valid]])
    ks = cov(np.linalg.norm(q[:, None] - p[None], axis=-1))
    mean = ks @ np.linalg.solve(kmat, r) + c[0] + c[1] * q[:, 0] + c[2] * q[:, 1]
    var = 2.0 - np.einsum("ij,ji->i", ks, np.linalg.solve(kmat, ks.T))
    np.testing.assert_allclose(img[valid], mean, rtol=0, atol=1e-7)
    np.testing.assert_allclose(std[valid], np.sqrt(np.maximum(var, 0)), rtol=0, atol=1e-6)


@pytest.mark.parametrize("smoothing", [0.0, 0.5])
def test_rbf_equals_scipy_rbfinterpolator_with_one_neighbourhood(smoothing: float) -> None:
    x, y = random_points(40, seed=9)
    z = bumps(x, y)
    img, valid = reconstruct_rbf(x, y, z, GRID, neighbors=50, smoothing=smoothing, merge_nm=0)
    ref = RBFInterpolator(
        np.column_stack([x, y]), z, kernel="thin_plate_spline", degree=1, smoothing=smoothing
    )
    gx, gy = GRID.centres()
    expected = ref(np.column_stack([gx[valid], gy[valid]]))
    np.testing.assert_allclose(img[valid], expected, rtol=0, atol=1e-8)


def test_rbf_on_a_straight_track_stays_bounded() -> None:
    t = np.linspace(5.0, 40.0, 400)
    x, y = t, 0.5 * t + 3.0
    z = np.sin(t / 4.0)
    img, valid = reconstruct_rbf(x, y, z, GRID)
    assert valid.any()
    assert np.nanmax(np.abs(img)) < 1.5


# --------------------------------------------------------------------------------------
# valid masks
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
def test_valid_mask_is_false_far_from_samples(method: str) -> None:
    rng = np.random.default_rng(10)
    ang, rad = rng.uniform(0, 2 * np.pi, 200), 8.0 * np.sqrt(rng.uniform(0, 1, 200))
    x, y = 12.0 + rad * np.cos(ang), 12.0 + rad * np.sin(ang)
    _, valid = reconstruct(x, y, bumps(x, y), GRID, method)
    assert valid[12, 12]
    assert not valid[40, 40] and not valid[12, 40] and not valid[40, 12]
    d = distance_to_samples(x, y, GRID)
    assert (d[valid] <= 3.0 + 1e-9).all()  # default max gap: 3 pixels


@pytest.mark.parametrize("method", METHODS)
def test_gap_between_two_tracks_is_valid_only_with_a_wide_enough_max_gap(method: str) -> None:
    t = np.arange(2.0, 46.0, 0.25)
    x = np.r_[t, t]
    y = np.r_[np.full(t.size, 14.0), np.full(t.size, 34.0)]  # two tracks 20 nm apart
    z = bumps(x, y)
    _, narrow = reconstruct(x, y, z, GRID, method)
    _, wide = reconstruct(x, y, z, GRID, method, max_gap_nm=11.0)
    mid = (24, 24)  # pixel centre (24.5, 24.5): 10.5 nm from both tracks
    assert not narrow[mid]
    assert wide[mid]


@pytest.mark.parametrize("method", ["nearest", "linear", "cubic"])
def test_triangulation_methods_are_valid_inside_the_hull_only(method: str) -> None:
    x = np.array([10.0, 30.0, 10.0, 18.0])
    y = np.array([10.0, 10.0, 30.0, 15.0])
    _, valid = reconstruct(x, y, x + y, GRID, method, max_gap_nm=np.inf)
    assert valid[12, 12]
    assert not valid[28, 28]  # beyond the hypotenuse
    assert not valid[5, 5]


# --------------------------------------------------------------------------------------
# input validation
# --------------------------------------------------------------------------------------
def test_nan_position_is_an_error_naming_the_array() -> None:
    x, y = random_points(20)
    x[3] = np.nan
    with pytest.raises(ConfigError, match="x_nm"):
        reconstruct(x, y, x + y, GRID, "linear")
    x[3] = 1.0
    y[5] = np.inf
    with pytest.raises(ConfigError, match="y_nm"):
        reconstruct(x, y, x + y, GRID, "linear")


def test_nan_heights_are_dropped_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    x, y = random_points(80)
    z = bumps(x, y)
    z_bad = z.copy()
    z_bad[[4, 9]] = np.nan
    with caplog.at_level(logging.WARNING, logger="reconstruction.grid"):
        img, valid = reconstruct(x, y, z_bad, GRID, "linear")
    assert "dropped 2 of 80" in caplog.text
    keep = np.isfinite(z_bad)
    ref, ref_valid = reconstruct(x[keep], y[keep], z[keep], GRID, "linear")
    np.testing.assert_array_equal(valid, ref_valid)
    np.testing.assert_allclose(img[valid], ref[valid])


def test_samples_at_one_position_are_merged_into_their_mean() -> None:
    x = np.array([10.5, 10.5, 30.5, 10.5, 30.5])
    y = np.array([10.5, 10.5, 10.5, 30.5, 30.5])
    z = np.array([1.0, 3.0, 0.0, 0.0, 0.0])
    img, _ = reconstruct(x, y, z, GRID, "nearest")
    assert img[10, 10] == 2.0


@pytest.mark.parametrize(
    ("x", "y", "z", "match"),
    [
        (np.zeros(5), np.zeros(4), np.zeros(5), "equal lengths"),
        (np.zeros((5, 2)), np.zeros(5), np.zeros(5), "1-D"),
        ([1.0, 2.0], [1.0, 2.0], [1.0, 2.0], "at least 3"),
        ([1.0, 2.0, 3.0], [1.0, 5.0, 2.0], [np.nan, 1.0, 2.0], "at least 3"),
        (["a", "b", "c"], [1.0, 2.0, 3.0], [1.0, 2.0, 3.0], "x_nm"),
    ],
)
def test_bad_sample_arrays_raise_config_error(x: object, y: object, z: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        reconstruct(x, y, z, GRID, "linear")


def test_cubic_needs_four_samples() -> None:
    x, y = np.array([1.0, 10.0, 5.0]), np.array([1.0, 2.0, 9.0])
    reconstruct(x, y, x, GRID, "linear")
    with pytest.raises(ConfigError, match=r"cubic.*at least 4"):
        reconstruct(x, y, x, GRID, "cubic")


def test_collinear_samples_cannot_be_triangulated() -> None:
    t = np.linspace(0.0, 40.0, 20)
    with pytest.raises(ConfigError, match="collinear"):
        reconstruct(t, t, t, GRID, "linear")


def test_unknown_method_lists_the_methods() -> None:
    x, y = random_points(10)
    with pytest.raises(ConfigError) as err:
        reconstruct(x, y, x, GRID, "spline")
    for m in METHODS:
        assert m in str(err.value)


@pytest.mark.parametrize(
    ("method", "options", "match"),
    [
        ("linear", {"neighbors": 3}, "neighbors"),
        ("linear", {"max_gap_nm": 0.0}, "max_gap_nm"),
        ("nearest", {"max_gap_nm": float("nan")}, "max_gap_nm"),
        ("rbf", {"neighbors": 2}, "neighbors"),
        ("rbf", {"smoothing": -1.0}, "smoothing"),
        ("kriging", {"kernel": "cauchy"}, "kernel"),
        ("kriging", {"params": {"length_scale_nm": 3}}, "params"),
        ("kriging", {"return_std": True}, "reconstruct_kriging|return_std"),
    ],
)
def test_bad_options_raise_config_error_naming_them(
    method: str, options: dict[str, object], match: str
) -> None:
    x, y = random_points(30)
    with pytest.raises(ConfigError, match=match):
        reconstruct(x, y, bumps(x, y), GRID, method, **options)


def test_grid_must_be_a_gridspec() -> None:
    x, y = random_points(10)
    with pytest.raises(ConfigError, match="GridSpec"):
        reconstruct(x, y, x, (48, 48), "linear")  # type: ignore[arg-type]


def test_biharmonic_without_samples_inside_the_grid_is_all_invalid() -> None:
    x = np.array([-10.0, -12.0, -11.0])
    y = np.array([-10.0, -10.0, -13.0])
    img, valid = reconstruct(x, y, x, GRID, "biharmonic", max_gap_nm=np.inf)
    assert not valid.any() and np.isnan(img).all()


def test_kriging_params_are_validated() -> None:
    with pytest.raises(ConfigError, match="length_scale_nm"):
        KrigingParams(variance_nm2=1.0, length_scale_nm=0.0, noise_nm=0.1)
    with pytest.raises(ConfigError, match="kernel"):
        KrigingParams(kernel="rbf", variance_nm2=1.0, length_scale_nm=1.0, noise_nm=0.1)
