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
    MIN_SIZE_PX,
    SPACING_PER_SIZE,
    default_feature_size_nm,
    default_prominence_nm,
    design_survey,
)
from spm_scan.engine.paths import resample_polyline
from spm_scan.engine.route import plan_route, route_length_nm
from spm_scan.engine.survey import survey_path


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
