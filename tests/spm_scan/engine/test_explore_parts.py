"""The pure parts of explore: the route, the survey paths, the survey's design."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from spm_scan.base.errors import ConfigError
from spm_scan.control.probe import ProbeMeasurement
from spm_scan.control.survey import (
    DEFAULT_SIZE_PER_REGION,
    MIN_PROFILE_PEAKS,
    MIN_SIZE_PX,
    REFINE_BELOW,
    SPACING_PER_SIZE,
    WINDOW_PER_SIZE,
    FeatureSize,
    default_feature_size_nm,
    default_prominence_nm,
    design_survey,
    infill_design,
    measure_feature_size,
    refined_feature_size_nm,
)
from spm_scan.engine.paths import drift_compensated, resample_polyline
from spm_scan.engine.route import plan_route, route_length_nm
from spm_scan.engine.survey import infill_path, survey_path


def test_route_is_optimal_on_small_sets() -> None:
    rng = np.random.default_rng(4)
    for n in (1, 2, 3, 6):
        p = rng.uniform(0, 100, (n, 2))
        order = plan_route((0.0, 0.0), p)
        assert sorted(order.tolist()) == list(range(n))
        best = min(
            route_length_nm((0.0, 0.0), p, np.array(o)) for o in itertools.permutations(range(n))
        )
        assert route_length_nm((0.0, 0.0), p, order) <= best * 1.01 + 1e-9


def test_route_beats_the_nearest_neighbour_tour_on_many_points() -> None:
    rng = np.random.default_rng(5)
    p = rng.uniform(0, 1000, (60, 2))
    order = plan_route((0.0, 0.0), p)
    assert sorted(order.tolist()) == list(range(60))
    # nearest neighbour alone
    left, here, nn = list(range(60)), np.zeros(2), []
    while left:
        k = min(left, key=lambda i: float(np.hypot(*(p[i] - here))))
        nn.append(k)
        left.remove(k)
        here = p[k]
    assert route_length_nm((0, 0), p, order) < route_length_nm((0, 0), p, np.array(nn))
    assert plan_route((0.0, 0.0), np.zeros((0, 2))).size == 0
    with pytest.raises(ConfigError):
        plan_route((0.0, 0.0), np.array([[math.nan, 0.0]]))


def _covering_radius(path: np.ndarray, region: tuple[float, float, float, float]) -> float:
    from scipy.spatial import cKDTree

    x0, y0, x1, y1 = region
    pts = resample_polyline(path, 0.05)
    gx, gy = np.meshgrid(np.linspace(x0, x1, 81), np.linspace(y0, y1, 81))
    d, _ = cKDTree(pts).query(np.column_stack([gx.ravel(), gy.ravel()]))
    return float(d.max())


def test_the_serpentine_leaves_no_point_farther_than_half_a_spacing() -> None:
    region = (0.0, 0.0, 40.0, 30.0)
    path = survey_path("serpentine", region, 4.0, step_nm=0.1)
    assert _covering_radius(path, region) <= 2.0 + 1e-6
    length = float(np.hypot(*np.diff(path, axis=0).T).sum())
    assert length == pytest.approx(40.0 * 8 + 30.0 - 30.0 / 8, rel=1e-9)  # 8 lines, 7 joins


@pytest.mark.parametrize("pattern", ["spiral", "mupath"])
def test_the_other_patterns_stay_in_the_region(pattern: str) -> None:
    region = (10.0, 5.0, 50.0, 35.0)
    path = survey_path(pattern, region, 4.0, step_nm=0.1, seed=2)
    assert path[:, 0].min() >= 10.0 and path[:, 0].max() <= 50.0
    assert path[:, 1].min() >= 5.0 and path[:, 1].max() <= 35.0
    length = float(np.hypot(*np.diff(path, axis=0).T).sum())
    assert 0.8 * 1200 / 4.0 < length < 3.0 * 1200 / 4.0  # about area / spacing
    with pytest.raises(ConfigError, match="pattern"):
        survey_path("zigzag", region, 4.0, step_nm=0.1)


def _probe(noise: float = 0.01) -> ProbeMeasurement:
    return ProbeMeasurement(
        noise_nm=noise, noise_loop_nm=noise, z_seed_nm=0.0, slope=0.0, slope_se=0.01,
        slope_direction_rad=0.0, drift_nm_s=0.0, dwell_samples=64, loop_samples=250,
    )  # fmt: skip


def test_the_design_follows_the_feature_asked_for() -> None:
    region = (0.0, 0.0, 320.0, 640.0)
    d = design_survey(_probe(), region_nm=region, pixel_size_nm=1.0, dt_s=1e-3, feature_size_nm=8.0)
    assert d.spacing_nm == SPACING_PER_SIZE * 8.0 and d.grid_pixel_nm == d.spacing_nm / 2
    assert d.speed_limited_by == "sampling" and d.speed_nm_s == pytest.approx(8.0 / 32 / 1e-3)
    # no size given: a fraction of the shorter side, never below the floor in pixels
    assert default_feature_size_nm(region, 1.0) == DEFAULT_SIZE_PER_REGION * 320.0
    assert default_feature_size_nm((0, 0, 32, 32), 1.0) == MIN_SIZE_PX
    assert not design_survey(
        _probe(), region_nm=region, pixel_size_nm=1.0, dt_s=1e-3
    ).feature_size_given
    # a slow z loop slows the survey
    slow = design_survey(
        _probe(), region_nm=region, pixel_size_nm=1.0, dt_s=1e-3, feature_size_nm=8.0,
        z_bandwidth_hz=50.0,
    )  # fmt: skip
    assert slow.speed_limited_by == "z-lag" and slow.speed_nm_s < d.speed_nm_s
    # an asked prominence close to the noise slows it too, within a bound, and says so
    noisy = design_survey(
        _probe(noise=0.5), region_nm=region, pixel_size_nm=1.0, dt_s=1e-3, feature_size_nm=8.0,
        min_prominence_nm=1.0,
    )  # fmt: skip
    assert noisy.speed_nm_s < d.speed_nm_s and any(
        "close to the measured noise" in n for n in noisy.notes
    )
    with pytest.raises(ConfigError, match="larger than the region"):
        design_survey(
            _probe(), region_nm=(0, 0, 10, 10), pixel_size_nm=1.0, dt_s=1e-3, feature_size_nm=20.0
        )


@pytest.mark.parametrize("fwhm_nm", [3.0, 12.0])
def test_the_line_profiles_measure_the_features_width_whatever_the_lines_offset(
    fwhm_nm: float,
) -> None:
    # one line crossing 20 Gaussian bumps of one width, each at a random offset from it: every
    # section has the bump's own width at half its (lower) prominence
    rng = np.random.default_rng(3)
    step, sigma = 0.05, fwhm_nm / (2 * math.sqrt(2 * math.log(2)))
    s = np.arange(0.0, 2000.0, step)
    z = np.zeros_like(s)
    for c in np.linspace(50.0, 1950.0, 20):
        offset = rng.uniform(0.0, 0.375 * fwhm_nm)  # at most half a line spacing (0.75 D)
        z += (
            2.0 * math.exp(-(offset**2) / (2 * sigma**2)) * np.exp(-((s - c) ** 2) / (2 * sigma**2))
        )
    z += rng.normal(0.0, 0.01, z.size)
    m = measure_feature_size(z, step, min_prominence_nm=0.5, noise_nm=0.01)
    assert m.peaks == 20 and m.width_nm == pytest.approx(fwhm_nm, rel=0.05)
    # a serpentine over a sample tilted along its lines (unlevelled): every line's far end is
    # a peak of the profile as wide as the line, unless a peak's prominence is taken within a
    # window of a few D around it
    line = 40.0  # 50 lines of 40 nm, to and fro: 25 far ends up the slope
    slope = 0.02 * (line - np.abs((s % (2 * line)) - line))
    whole = measure_feature_size(
        slope + rng.normal(0, 0.01, s.size), step, min_prominence_nm=0.5, noise_nm=0.01
    )
    assert whole.peaks == 25 and whole.width_nm == pytest.approx(line, rel=0.1)
    windowed = measure_feature_size(
        slope + rng.normal(0, 0.01, s.size),
        step,
        min_prominence_nm=0.5,
        noise_nm=0.01,
        window_nm=WINDOW_PER_SIZE * fwhm_nm,
    )
    assert windowed.peaks == 0
    ramp = z + slope
    tilted = measure_feature_size(
        ramp, step, min_prominence_nm=0.5, noise_nm=0.01, window_nm=WINDOW_PER_SIZE * fwhm_nm
    )
    assert tilted.peaks == 20 and tilted.width_nm == pytest.approx(fwhm_nm, rel=0.15)
    # noise alone (and fewer peaks than the floor) measures nothing
    flat = measure_feature_size(
        rng.normal(0, 0.01, 40000), step, min_prominence_nm=0.002, noise_nm=0.01
    )
    assert flat.peaks < MIN_PROFILE_PEAKS and math.isnan(flat.width_nm)
    assert flat.threshold_nm == pytest.approx(5 * math.sqrt(2) * 0.01)


def test_a_narrower_measured_feature_gets_an_infill_between_the_first_lines() -> None:
    region = (0.0, 0.0, 320.0, 320.0)
    first = design_survey(_probe(), region_nm=region, pixel_size_nm=1.0, dt_s=1e-3)
    d0 = first.feature_size_nm  # 10 nm
    wide = FeatureSize(width_nm=0.9 * d0, peaks=30, threshold_nm=1.0)
    assert refined_feature_size_nm(d0, wide, 1.0) is None  # fine as it is
    assert (
        refined_feature_size_nm(d0, FeatureSize(width_nm=math.nan, peaks=3, threshold_nm=1.0), 1.0)
        is None
    )
    narrow = FeatureSize(width_nm=0.3 * d0, peaks=30, threshold_nm=1.0)
    size = refined_feature_size_nm(d0, narrow, 1.0)
    assert size is not None and size == pytest.approx(max(0.3 * d0, MIN_SIZE_PX))
    assert refined_feature_size_nm(d0, narrow, 0.8 * d0 / MIN_SIZE_PX) is None  # the floor
    second = design_survey(
        _probe(), region_nm=region, pixel_size_nm=1.0, dt_s=1e-3, feature_size_nm=size
    )
    fill = infill_design(first, second, narrow)
    k = round(first.spacing_nm / fill.spacing_nm)
    assert k >= 2 and fill.spacing_nm <= second.spacing_nm + 1e-9
    assert fill.spacing_nm == pytest.approx(first.spacing_nm / k)
    assert not fill.feature_size_given and "measured by the first pass" in fill.notes[0]
    assert fill.speed_nm_s < first.speed_nm_s  # sampled for the smaller feature
    # the two passes together: a serpentine spacing / k apart, no line run twice
    coarse = survey_path("serpentine", region, first.spacing_nm, step_nm=0.1)
    fine = infill_path(
        "serpentine", region, first.spacing_nm, k, step_nm=0.1, start_nm=tuple(coarse[-1])
    )
    assert tuple(fine[0]) == pytest.approx((coarse[-1][0], fine[0][1]))  # starts at the nearer end
    both = np.vstack([coarse, fine])
    assert _covering_radius(both, region) <= 0.5 * fill.spacing_nm + 1e-6
    ys = np.unique(np.round(both[:, 1], 9))
    assert np.allclose(np.diff(ys), fill.spacing_nm) or np.diff(ys).max() <= fill.spacing_nm + 1e-9
    assert len(np.unique(np.round(fine[:, 1], 9))) == fine.shape[0] // 2
    assert not set(np.round(fine[:, 1], 9)) & set(np.round(coarse[:, 1], 9))
    with pytest.raises(ConfigError, match="in-fill"):
        infill_path("serpentine", region, 4.0, 1, step_nm=0.1, start_nm=(0.0, 0.0))
    assert REFINE_BELOW < 1


def test_the_default_prominence_is_a_fifth_of_the_surveyed_range() -> None:
    z = np.linspace(0.0, 10.0, 10001)
    assert default_prominence_nm(z) == pytest.approx(0.2 * (9.99 - 0.05), rel=1e-3)
    assert math.isnan(default_prominence_nm(np.array([math.nan])))


def test_an_open_loop_path_goes_past_a_set_point_without_its_reading() -> None:
    from spm_scan.engine.planners import PathPlanner

    p = PathPlanner(np.array([[0.0, 0.0], [10.0, 0.0]]), speed_nm_s=1000.0, dt_s=1e-3)
    assert p.pos == 0 and p.n_ticks == 11
    p.skip()  # the stage found the first set-point off the sample
    assert p.pos == 1 and p.cstate[:2].tolist() == [1.0, 0.0]  # the next one is sent
    for _ in range(10):
        p.skip()
    assert p.finished


def _rows_along(path: np.ndarray, surface, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """Rows (spm_scan.base.rows) of a tip that follows ``path`` over ``surface(x, y)``."""
    from spm_scan.base.rows import COL_X_NM, COL_X_SET_NM, COL_Y_NM, COL_Y_SET_NM, COL_Z_NM

    pts = resample_polyline(path, 0.02)
    rows = np.zeros((pts.shape[0], 8))
    rows[:, COL_X_SET_NM], rows[:, COL_Y_SET_NM] = pts[:, 0], pts[:, 1]
    rows[:, COL_X_NM], rows[:, COL_Y_NM] = pts[:, 0], pts[:, 1]
    rows[:, COL_Z_NM] = surface(pts[:, 0], pts[:, 1]) + np.random.default_rng(seed).normal(
        0.0, noise, pts.shape[0]
    )
    return rows


def _two_tops(depth: float):
    """A tall top (7 nm) at (0, 0) and a lower one at (3, 0) nm, with a valley ``depth`` deep
    between them (0: the lower one is a shoulder of the tall one)."""

    def z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        a = 7.0 * np.exp(-(x**2 + y**2) / (2 * 1.2**2))
        b = 5.0 * np.exp(-((x - 3.0) ** 2 + y**2) / (2 * 1.0**2))
        valley = depth * np.exp(-((x - 1.6) ** 2) / (2 * 0.4**2)) * np.exp(-(y**2) / 8.0)
        return a + b - valley

    return z


def test_a_circle_round_a_shoulder_finds_the_higher_top_and_the_way_there_bounds_its_prominence() -> (
    None
):
    from spm_scan.engine.explore_features import higher_ground, lowest_on_way_nm

    a = np.linspace(0, 2 * np.pi, 200)
    circle = np.column_stack([3.0 + 2.25 * np.cos(a), 2.25 * np.sin(a)])  # round the lower top
    for depth, is_shoulder in ((0.0, True), (4.0, False)):
        z = _two_tops(depth)
        top = float(z(np.array([3.0]), np.array([0.0]))[0])
        rows = _rows_along(np.vstack([[3.5, 0.0], circle]), z, noise=0.01)
        k = higher_ground(rows, 3.0, 0.0, 2.25, top, 0.05, "max")
        assert k >= 0 and math.hypot(rows[k, 3], rows[k, 4]) < 1.0  # near the tall top
        way = _rows_along(np.array([rows[-1, 1:3], [3.0, 0.0], rows[k, 1:3]]), z, noise=0.01)
        bound = top - lowest_on_way_nm(way, (3.0, 0.0), "max")
        # the true prominence of the lower top is below this bound; a shoulder's is small
        assert (bound < 1.0) == is_shoulder, bound
    # an isolated top: nothing higher on its circle
    lone = _rows_along(circle, lambda x, y: 5.0 * np.exp(-((x - 3.0) ** 2 + y**2) / 2.0))
    assert higher_ground(lone, 3.0, 0.0, 2.25, 5.0, 0.05, "max") == -1
    # minima: the same with depths
    k = higher_ground(
        _rows_along(circle, lambda x, y: -_two_tops(0.0)(x, y)), 3.0, 0.0, 2.25, -top, 0.05, "min"
    )
    assert k >= 0


def test_the_drift_is_corrected_only_when_the_locks_tell_it_from_zero() -> None:
    from spm_scan.engine.explore_drift import drift_significant, fit_reference_drift

    t = np.array([0.0, 10.0, 20.0, 30.0])
    # four locks repeatable to 0.03 nm (their uncertainty 0.5 nm is mostly the top's shape,
    # the same on each) that lie on a line by chance: the fit's own residuals would claim
    # ~1e-6 nm/s; the locks' repeatability allows ~1e-3
    still = [(ti, 5.0 + 1e-4 * ti, 3.0, 0.5, 0.03) for ti in t]
    vx, vy, sx, sy = fit_reference_drift(still)
    w_spread = float(np.sum((t - t.mean()) ** 2) / 0.03**2)
    assert sx == pytest.approx(1 / math.sqrt(w_spread)) and sy == sx
    assert not drift_significant((vx, vy, sx, sy))
    # 0.5 nm/s over the same locks: significant
    moving = [(ti, 5.0 + 0.4 * ti, 3.0 - 0.3 * ti, 0.5, 0.03) for ti in t]
    v = fit_reference_drift(moving)
    assert v[0] == pytest.approx(0.4) and v[1] == pytest.approx(-0.3) and drift_significant(v)
    # scattered locks: the residuals' error when it is the larger
    rng = np.random.default_rng(0)
    noisy = [(ti, 5.0 + rng.normal(0, 0.5), 3.0 + rng.normal(0, 0.5), 0.5, 0.03) for ti in t]
    assert fit_reference_drift(noisy)[2] > 1 / math.sqrt(w_spread)
    assert not drift_significant(fit_reference_drift(still[:1]))  # one lock: nothing measured
    # a drift of 0.01 nm/s (0.3 nm over the locks): the repeatability tells it from zero,
    # the whole uncertainty (0.5 nm, the same bias on every lock) would not
    slow = [(ti, 5.0 + 0.01 * ti, 3.0, 0.5, 0.03) for ti in t]
    assert drift_significant(fit_reference_drift(slow))
    assert not drift_significant(fit_reference_drift([(*lk[:4], lk[3]) for lk in slow]))
    # two locks: nothing shows whether the top repeats to its repeatability, so their whole
    # uncertainty counts (a broad minimum's two locks 6.5 nm apart in 3 s are not a drift)
    pair = [(0.0, 5.0, 3.0, 5.0, 0.5), (3.0, 9.6, 7.6, 5.0, 0.5)]
    assert not drift_significant(fit_reference_drift(pair))
    assert drift_significant(fit_reference_drift([(*lk[:3], 0.5, 0.5) for lk in pair]))


def test_locks_of_two_tops_are_not_a_drift() -> None:
    """Two locks of the reference on one top, the next two on a neighbour 1.6 px away (the
    nc-AFM chain, 0.02 nm/px): the line through them is significant, but the locks scatter about
    it by hundreds of their repeatability, so nothing is corrected; locks on a line within it
    are, and so are locks of a real drift with their repeatability's scatter."""
    from spm_scan.engine.explore_drift import (
        ReferenceDrift,
        drift_line_consistent,
        drift_significant,
        fit_reference_drift,
    )

    jump = [
        (57.2, 0.6192, 3.7039, 0.0004, 0.0003),
        (72.0, 0.6190, 3.7040, 0.0008, 0.0007),
        (92.1, 0.5957, 3.6798, 0.0011, 0.0006),
        (118.4, 0.5960, 3.6797, 0.0008, 0.0002),
    ]
    assert drift_significant(fit_reference_drift(jump))
    assert not drift_line_consistent(jump)
    ref = ReferenceDrift()
    for lk in jump:
        ref.add(*lk)
    assert not ref.significant and ref.summary(0)["line_consistent"] == 0
    rng = np.random.default_rng(1)
    t = np.linspace(0.0, 120.0, 5)
    moving = [(ti, 5.0 + 0.4 * ti + rng.normal(0, 0.03), 3.0 - 0.3 * ti, 0.5, 0.03) for ti in t]
    assert drift_line_consistent(moving)
    ref = ReferenceDrift(floor_nm=0.05)
    for lk in moving:
        ref.add(*lk)
    assert ref.significant and ref.summary(0)["line_consistent"] == 1
    assert ref.correctable and ref.summary(0)["corrected"] == 1
    assert drift_line_consistent(jump[:2])  # two locks: no line to test


def test_a_slow_drift_read_from_the_locks_biases_is_not_corrected_for() -> None:
    from spm_scan.engine.explore_drift import ReferenceDrift
    from spm_scan.engine.explore_features import Feature

    # seven re-locks of one pillar over 2,500 s (58.6 nm/px), each 1 nm uncertain and 0.9 nm
    # repeatable, on a line of 0.0013 nm/s: their biases, which the repeatability tells from
    # zero (the grating from outside the repository, seed 1: 0.0013 +- 0.00035 nm/s)
    t = np.linspace(0.0, 2500.0, 7)
    bias = 0.0013 * t + np.array([0.3, -0.2, 0.1, -0.3, 0.2, 0.0, -0.1])
    floor = 0.05 * 58.6
    ref = ReferenceDrift(floor_nm=floor)
    for ti, b in zip(t, bias, strict=True):
        ref.add(float(ti), 1000.0 + float(b), 2000.0, 1.0, 0.9)
    assert ref.significant  # told from zero against the repeatability
    assert not ref.correctable  # not against the locks' whole uncertainties
    f = Feature(
        x_nm=500.0, y_nm=500.0, uncertainty_nm=0.5, height_nm=1.0, prominence_nm=1.0,
        saddle_nm=0.0, curvature_per_nm=-0.1, lock_z=10.0, t_s=2000.0, row_start=0,
        row_end=1, candidate=0,
    )  # fmt: skip
    fc = ref.corrected([f])
    assert fc["x_nm"][0] == 500.0 and not fc["corrected"][0]
    assert fc["uncertainty_nm"][0] > 0.5  # the drift that may be there counts
    assert ref.summary(0)["corrected"] == 0
    # a real drift (0.5 nm/s) is corrected for
    fast = ReferenceDrift(floor_nm=floor)
    for ti, b in zip(t, bias, strict=True):
        fast.add(float(ti), 1000.0 + 0.5 * float(ti) + float(b), 2000.0, 1.0, 0.9)
    assert fast.correctable
    assert fast.corrected([f])["x_nm"][0] == pytest.approx(500.0 - 0.5 * 2000.0, abs=5.0)


def test_a_local_infill_covers_the_line_peaks_seen_and_only_them() -> None:
    from spm_scan.control.survey import VISIBLE_WIDTH_PER_SIZE, infill_is_local
    from spm_scan.engine.survey import local_infill_path

    region = (0.0, 0.0, 100.0, 100.0)
    # a Gaussian VISIBLE_WIDTH_PER_SIZE D wide, half a spacing (0.375 D) off a line, keeps a
    # third of its height there
    sigma = VISIBLE_WIDTH_PER_SIZE / (2 * math.sqrt(2 * math.log(2)))
    assert math.exp(-(0.375**2) / (2 * sigma**2)) == pytest.approx(1 / 3)
    assert infill_is_local(10.0, FeatureSize(width_nm=6.0, peaks=9, threshold_nm=1.0))
    assert not infill_is_local(10.0, FeatureSize(width_nm=5.0, peaks=9, threshold_nm=1.0))
    seen = np.array([[20.0, 10.0], [24.0, 10.0], [80.0, 70.0]])  # two close, one far
    path = local_infill_path(region, 7.5, 2, seen, 5.0, start_nm=(0.0, 100.0))
    ys = np.unique(np.round(path[:, 1], 6))
    # the in-fill lines within one first-pass spacing of each seen peak, and no others
    a = 100.0 / 14
    for y in ys:
        assert np.any(np.abs(seen[:, 1] - y) <= a + 1e-9)
    near10 = path[np.abs(path[:, 1] - 10.0) <= a]
    assert near10[:, 0].min() == pytest.approx(15.0) and near10[:, 0].max() == pytest.approx(29.0)
    length = float(np.hypot(*np.diff(path, axis=0).T).sum())
    assert length < 0.5 * 100.0 * 100.0 / 7.5  # far less than the global in-fill
    assert local_infill_path(region, 7.5, 2, np.zeros((0, 2)), 5.0, start_nm=(0, 0)).size == 0


def test_the_saddle_measured_on_the_maps_way_drops_a_bump_the_map_overstates() -> None:
    """A bump at the end of a curved ridge whose other end is a taller top: the survey's map
    (here: the surface with a notch where its lines missed the ridge) gives the bump a
    prominence above H; the way the map draws to higher ground, walked on the real surface,
    bounds it below H.  A straight way would cut across the flat ground and bound nothing."""
    from reconstruction.features import map_peaks, way_to_higher_ground
    from spm_scan.engine.explore_features import lowest_on_way_nm, way_bound_nm
    from tests.reconstruction.test_features import _ridge_map

    def surface(x: np.ndarray, y: np.ndarray) -> np.ndarray:  # x = column, y = row, 1 nm/px
        img, _ = _ridge_map(0.0)
        ii, jj = np.clip(np.rint(y), 0, 39).astype(int), np.clip(np.rint(x), 0, 39).astype(int)
        return img[ii, jj]

    seen, _ = _ridge_map(notch=1.5)
    pk = map_peaks(seen)
    k = int(np.flatnonzero((pk.row == 5) & (pk.col == 25))[0])
    h = 1.5
    assert pk.prominence_nm[k] > h  # the map overstates it
    way = way_to_higher_ground(seen, None, pk.row[k], pk.col[k], pk.saddle_nm[k])
    xy = way[:, ::-1].copy()  # (row, col) -> (x, y)
    top = float(surface(np.array([25.0]), np.array([5.0]))[0])
    rows = _rows_along(xy, surface, noise=0.01)
    bound = way_bound_nm(rows, (25.0, 5.0), top, 1.0, 0.05, "max")
    assert bound < h  # measured: the bump is a bump on the ridge
    straight = _rows_along(xy[[0, -1]], surface, noise=0.01)
    assert top - lowest_on_way_nm(straight, (25.0, 5.0), "max") > h  # a straight way: no bound
    # a way that never reaches higher ground bounds nothing
    short = _rows_along(xy[:2], surface, noise=0.01)
    assert math.isnan(way_bound_nm(short, (25.0, 5.0), top, 1.0, 0.05, "max"))


def test_a_flat_crown_is_not_the_higher_ground_of_its_own_way() -> None:
    """A flat-topped pillar whose fitted top reads a little below its crown: the way to a
    taller pillar must not take the crown's own readings for higher ground (which would bound
    the pillar's prominence by nothing and drop it); its bound is its height over the floor."""
    from spm_scan.engine.explore_features import way_bound_nm

    def pillars(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        a = 5.0 * np.exp(-((np.hypot(x, y) / 2.0) ** 8))
        b = 7.0 * np.exp(-((np.hypot(x - 8.0, y) / 2.0) ** 8))
        return a + b

    from spm_scan.engine.explore_features import lowest_on_way_nm

    rows = _rows_along(np.array([[0.0, 0.0], [8.0, 0.0]]), pillars, noise=0.02)
    fitted = 4.99  # the local quadratic's top, below the flat crown's readings
    bound = way_bound_nm(rows, (0.0, 0.0), fitted, 2.0, 0.02, "max")
    assert 4.8 < bound < 5.1, bound
    # without the crown's readings the first noisy one above the fitted top ends the way
    naive = fitted - lowest_on_way_nm(rows, (0.0, 0.0), "max", until_nm=fitted + 0.02)
    assert naive < 0.2, naive
    # minima: the same, deeper
    neg = rows.copy()
    neg[:, 5] = -neg[:, 5]
    assert way_bound_nm(neg, (0.0, 0.0), -fitted, 2.0, 0.02, "min") == pytest.approx(bound)


def test_a_path_drawn_on_a_drifting_sample_is_moved_by_the_drift_over_each_arrival_time() -> None:
    # an L of 30 + 40 nm run at 10 nm/s: the corner is reached at 3 s, the end at 7 s
    verts = np.array([[0.0, 0.0], [30.0, 0.0], [30.0, 40.0]])
    v = (0.5, -0.2)
    moved = drift_compensated(verts, 10.0, v)
    assert moved[0] == pytest.approx([0.0, 0.0])  # where the tip is
    assert moved[1] == pytest.approx([30.0 + 1.5, -0.6])
    assert moved[2] == pytest.approx([30.0 + 3.5, 40.0 - 1.4])
    assert np.array_equal(drift_compensated(verts, 10.0, (0.0, 0.0)), verts)


def test_the_extrapolation_of_the_anchor_counts_each_locks_whole_uncertainty() -> None:
    from spm_scan.engine.explore_drift import extrapolation_se, fit_reference_drift

    # three locks 3 s apart, each uncertain by 1 nm of which 0.1 nm repeats from lock to lock:
    # a bias that differs between locks moves the line, so the prediction counts the whole 1 nm
    locks = [(0.0, 10.0, 5.0, 1.0, 0.1), (3.0, 10.0, 5.0, 1.0, 0.1), (6.0, 10.0, 5.0, 1.0, 0.1)]
    assert extrapolation_se(locks) == pytest.approx(1.0 / math.sqrt(18.0))
    assert fit_reference_drift(locks)[2] == pytest.approx(0.1 / math.sqrt(18.0))
    # locks scattered about their line by more than that: the fit's own standard error
    wild = [
        (0.0, 10.0, 5.0, 0.01, 0.01),
        (3.0, 13.0, 5.0, 0.01, 0.01),
        (6.0, 10.0, 5.0, 0.01, 0.01),
    ]
    assert extrapolation_se(wild) == pytest.approx(fit_reference_drift(wild)[2])
    assert extrapolation_se(locks[:1]) == math.inf


def test_an_anchor_must_be_placed_along_both_axes() -> None:
    from spm_scan.engine.explore_drift import ANCHOR_MAX_FLATNESS_PER_R0, anchor_refusal

    r0 = 40.0
    assert anchor_refusal(0.0, 0.0, r0) == ""  # a round top
    assert anchor_refusal(0.0, ANCHOR_MAX_FLATNESS_PER_R0 * r0, r0) == ""
    assert "flat 12" in anchor_refusal(0.0, 12.0, r0)  # the JPK streaks: 0.4-0.6 r0
    assert "level 3" in anchor_refusal(3.0, 0.0, r0)  # a level crest


def test_a_drift_is_confirmed_only_by_a_lock_where_it_predicted() -> None:
    from spm_scan.engine.explore_drift import CONFIRM_TOLERANCE, drift_confirmed

    # the drift predicted 20 nm of motion since the last lock
    assert drift_confirmed(20.0, 0.3)  # the top went where it said
    assert drift_confirmed(20.0, CONFIRM_TOLERANCE * 20.0)
    assert not drift_confirmed(20.0, 20.0)  # no drift: the top stayed, the whole motion off
    assert not drift_confirmed(20.0, 12.0)
    assert not drift_confirmed(20.0, math.nan)


def _anchored_planner(anchor_speed_nm_s: float):
    """An explore planner whose anchor's three locks, 3 s apart, read ``anchor_speed_nm_s``
    in x (each 0.05 nm uncertain: told from zero), the first pass 100 s long and D 40 nm."""
    from types import SimpleNamespace

    from spm_scan.engine.explore import ExplorePlanner
    from spm_scan.engine.explore_config import ExploreConfig

    cfg = ExploreConfig(
        region_nm=(0.0, 0.0, 1000.0, 1000.0), pixel_size_nm=5.0, dt_s=1e-3,
        climb_speed_nm_s=125.0, climb_orbit_nm=5.0, anchor_locks=3,
    )  # fmt: skip
    p = ExplorePlanner(cfg, make_climb=lambda start, heading: None)  # type: ignore[arg-type,return-value]
    p.design = SimpleNamespace(feature_size_nm=40.0)  # type: ignore[assignment]
    p._anchored, p._pass_time_s = True, 100.0
    for t in (0.0, 3.0, 6.0):
        p.reference.add(t, 100.0 + anchor_speed_nm_s * t, 200.0, 0.05, 0.05)
    p._feed_drift()  # as the anchor is accepted
    return p


def test_a_drift_told_waits_for_the_lock_that_confirms_it() -> None:
    from spm_scan.engine.explore_drift import CONFIRM_PER_SIZE, MAX_CONFIRMS, DriftConfirmation

    # told at t = 6 s at (106, 200) nm: 1 nm/s in x, D 40 nm; the first pass 100 s long
    c = DriftConfirmation()
    c.tell((6.0, 106.0, 200.0, 0.05, 0.05), 1.0, 0.0, size_nm=40.0, dwell_within_s=100.0)
    due = 6.0 + CONFIRM_PER_SIZE * 40.0 / 1.0  # a quarter of D after the lock it was told at
    assert c.waiting and c.dwell and c.due_s == pytest.approx(due)
    assert c.verdict(due - 2.0, 106.0 + due - 8.0, 200.0, size_nm=40.0) == (None, "")  # dwelling
    # the top stayed where it was: the velocity was the locks' biases
    ok, why = c.verdict(due, 106.0, 200.0, size_nm=40.0)
    assert ok is False and why.startswith("does not confirm") and c.refused == 1
    assert not c.waiting and not c.dwell
    # told again: no dwell after a refusal; the top went where the drift said
    c.tell((20.0, 120.0, 200.0, 0.05, 0.05), 1.0, 0.0, size_nm=40.0, dwell_within_s=100.0)
    assert c.waiting and not c.dwell
    ok, why = c.verdict(30.0, 130.3, 200.0, size_nm=40.0)
    assert ok is True and why.startswith("confirms") and c.refused == 1
    # an early re-lock (a pass's end) that the drift moved less than half the way: no verdict
    c.tell((20.0, 120.0, 200.0, 0.05, 0.05), 1.0, 0.0, size_nm=40.0, dwell_within_s=0.0)
    assert c.verdict(24.0, 140.0, 200.0, size_nm=40.0) == (None, "")
    c.end(refused=True)
    assert c.refused == MAX_CONFIRMS == 2 and c.exhausted


def test_a_drift_the_anchor_reads_is_fed_forward_only_once_a_later_lock_confirms_it() -> None:
    from spm_scan.engine.explore_drift import CONFIRM_PER_SIZE

    p = _anchored_planner(1.0)
    due = 6.0 + CONFIRM_PER_SIZE * 40.0 / 1.0  # a quarter of D at 1 nm/s after the last lock
    cf = p._confirm
    assert not p._feeding and cf.due_s == pytest.approx(due)
    assert cf.dwell  # due within the first pass's time: the anchor is locked until then
    # meanwhile the run predicts by the drift told
    assert p._predict(100.0, 200.0, 0.0, 10.0) == pytest.approx((110.0, 200.0))
    # the top stayed: refused, and nothing predicted by it any more
    ok, _ = cf.verdict(due, 106.0, 200.0, size_nm=40.0)
    assert ok is False and p._predict(100.0, 200.0, 0.0, 10.0) == (100.0, 200.0)
    # the top went where the drift said: confirmed, and fed forward from then
    q = _anchored_planner(1.0)
    ok, _ = q._confirm.verdict(due, 100.0 + due + 0.3, 200.0, size_nm=40.0)
    assert ok is True
    q.reference.add(due, 100.0 + due + 0.3, 200.0, 0.05, 0.05)
    q._feed_drift(confirmed=True)
    assert q._feeding and q._feed_forward[0] == pytest.approx(1.0, abs=0.05)
    assert not q._confirm.waiting
    # a drift the locks cannot tell from zero waits for nothing
    assert not _anchored_planner(0.0)._confirm.waiting


def test_a_relock_leaves_the_region_bound_unless_the_anchor_is_the_reference() -> None:
    from spm_scan.engine.explore import ExplorePlanner
    from spm_scan.engine.explore_config import ExploreConfig
    from spm_scan.engine.explore_segments import Segment

    cfg = ExploreConfig(
        region_nm=(0.0, 0.0, 1000.0, 1000.0), pixel_size_nm=5.0, dt_s=1e-3,
        climb_speed_nm_s=125.0, climb_orbit_nm=5.0, anchor_locks=3,
    )  # fmt: skip
    p = ExplorePlanner(cfg, make_climb=lambda start, heading: None)  # type: ignore[arg-type,return-value]

    def seg(kind: str) -> Segment:
        return Segment(
            kind=kind, planner=None, step_nm=0.1, budget_ticks=1, row_start=0, t_start_s=0
        )

    # anchor asked for but refused: the first feature is the reference, its re-locks bound to
    # the region as without an anchor (they were not: the test read the config, not the run)
    assert p._region_bound(seg("relock")) and p._region_bound(seg("climb"))
    p._anchored = True  # the anchor is the reference: its re-locks go where it is
    assert not p._region_bound(seg("relock")) and p._region_bound(seg("climb"))
    assert not p._region_bound(seg("anchor"))


def test_a_probe_that_leaves_the_sample_ends_the_run_not_the_program(tmp_path) -> None:
    """``explore --region 1 1 2 2`` on a 32 px image (the surface from 0.5 nm): the probe's test
    loop went off the sample and the segments called ``skip()``, which a climb's planner has
    not: "internal error" (AttributeError), exit 1.  The run now ends, saying why, and the
    record is complete."""
    import numpy as np

    from spm_scan.cli import main
    from spm_scan.records.scan import read_scan

    y, x = np.mgrid[0:32, 0:32]
    np.save(tmp_path / "b.npy", 3 * np.exp(-((x - 10) ** 2 + (y - 12) ** 2) / 8))
    out = tmp_path / "e.h5"
    args = ["explore", str(tmp_path / "b.npy"), "--pixel-size-nm", "1", "--region", "1", "1"]
    assert main([*args, "2", "2", "--out", str(out)]) == 0
    rec = read_scan(out)
    assert rec.exit_status == "success" and "the tip left the sample" in rec.reason
    assert rec.n_committed > 0
