"""The basin oracle of the benchmarks (spm_scan.sample.truth): many ascents at once, and the
seeds within a margin of their basin's watershed."""

from __future__ import annotations

import numpy as np

from spm_scan.sample.surface import image_surface
from spm_scan.sample.topography import Topography
from spm_scan.sample.truth import (
    basin_at,
    basin_labels,
    near_watershed,
    steepest_ascent,
    steepest_ascents,
)


def _two_tops():
    """Two equal Gaussian tops at x = -/+ 4 px: the watershed is the line x = 0."""
    n = 48
    yy, xx = np.mgrid[0:n, 0:n] - n / 2 + 0.5
    z = sum(np.exp(-0.5 * ((xx - c) ** 2 + yy**2) / 4.0) for c in (4.0, -4.0))
    topo = Topography(height_nm=z, pixel_size_nm=1.0, origin_nm=(-n / 2, -n / 2))
    return topo, image_surface(topo)


def test_many_ascents_end_where_one_at_a_time_do():
    _topo, surf = _two_tops()
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-15, 15, 40), rng.uniform(-15, 15, 40)
    ex, ey = steepest_ascents(surf, x, y, step_nm=0.05)
    for a, b, u, v in zip(x, y, ex, ey, strict=True):
        sx, sy = steepest_ascent(surf, a, b, step_nm=0.05)
        assert np.hypot(sx - u, sy - v) < 0.05
    assert set(np.round(np.abs(ex[np.abs(ey) < 1]))) <= {4.0}


def test_an_ascent_that_leaves_the_surface_is_nan():
    topo, _surf = _two_tops()
    # on the rim the surface falls toward the tops; uphill from the rim's outside corner is off it
    z = np.asarray(topo.height_nm)
    z2 = z - 0.02 * (np.mgrid[0 : z.shape[0], 0 : z.shape[1]][1] - 24.0)  # a tilt up to -x
    t2 = Topography(height_nm=z2, pixel_size_nm=1.0, origin_nm=topo.origin_nm)
    ex, _ = steepest_ascents(image_surface(t2), np.array([-20.0]), np.array([20.0]), step_nm=0.05)
    assert np.isnan(ex[0])


def test_near_watershed_flags_the_seeds_within_the_margin():
    topo, surf = _two_tops()
    labels = basin_labels(topo, resolvable_nm=1e-3)
    assert basin_at(labels, topo, -4.0, 0.0) != basin_at(labels, topo, 4.0, 0.0)
    x = np.array([0.2, 0.4, 0.7, 1.5, -0.3])
    y = np.array([1.0, -2.0, 0.5, 0.0, 3.0])
    near = near_watershed(surf, topo, labels, x, y, radius_nm=0.5)
    assert near.tolist() == [True, True, False, False, True]
