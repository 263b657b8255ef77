"""Map peaks and their prominence (reconstruction.features): exact on constructed maps."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from reconstruction.features import map_peaks, refine_peak
from spm_scan.base.errors import ConfigError
from spm_scan.sample.truth import dynamics

Y, X = np.mgrid[0:40, 0:50].astype(float)


def _bump(x0: float, y0: float, a: float, s2: float) -> np.ndarray:
    return a * np.exp(-((X - x0) ** 2 + (Y - y0) ** 2) / (2 * s2))


def test_two_bumps_prominence_and_saddle() -> None:
    img = _bump(15, 20, 5.0, 9.0) + _bump(32, 20, 3.0, 9.0)
    pk = map_peaks(img)
    assert len(pk) == 2
    assert (pk.row[0], pk.col[0]) == (20, 15) and (pk.row[1], pk.col[1]) == (20, 32)
    # the lower bump ends where the two meet: the lowest point of the ridge between them
    ridge = img[20, 15:33]
    assert pk.saddle_nm[1] == pytest.approx(ridge.min())
    assert pk.prominence_nm[1] == pytest.approx(3.0 + img[20, 32] - 3.0 - ridge.min())
    assert (pk.saddle_row[1], pk.saddle_col[1]) == (20, 15 + int(np.argmin(ridge)))
    # the highest: down to the map's minimum (the textbook definition)
    assert pk.prominence_nm[0] == pytest.approx(img.max() - img.min())
    # the same as the truth's flooding, to its 1/256 of the range
    ref = dynamics(img, [(20, 15), (20, 32)])
    assert np.allclose(pk.prominence_nm, ref, atol=img.max() / 256 + 1e-9)


def test_minima_are_the_maxima_of_the_negative() -> None:
    img = -(_bump(15, 20, 5.0, 9.0) + _bump(32, 20, 3.0, 9.0))
    lo = map_peaks(img, kind="min")
    hi = map_peaks(-img)
    assert np.array_equal(lo.row, hi.row) and np.array_equal(lo.col, hi.col)
    assert np.allclose(lo.prominence_nm, hi.prominence_nm)
    assert np.allclose(lo.height_nm, -hi.height_nm) and np.allclose(lo.saddle_nm, -hi.saddle_nm)


def test_invalid_pixels_join_nothing_and_mark_the_edge() -> None:
    img = _bump(15, 20, 5.0, 9.0) + _bump(32, 20, 3.0, 9.0)
    valid = np.ones(img.shape, bool)
    valid[:, 24] = False  # a gap between the two
    pk = map_peaks(img, valid)
    assert len(pk) == 2
    # each is the highest of its own region: down to that region's minimum
    assert np.all(np.isnan(pk.saddle_nm) == False)  # noqa: E712 - the regions' minima
    assert pk.prominence_nm[1] == pytest.approx(img[20, 32] - img[:, 25:].min())
    assert map_peaks(np.where(valid, img, np.nan)).row.size == 2  # NaN is invalid too


def test_a_peak_on_the_edge_is_not_interior() -> None:
    img = X * 0.1  # the highest column is the last
    pk = map_peaks(img)
    assert not pk.interior.any()


def test_refine_peak_finds_a_quadratic_top() -> None:
    img = 10.0 - 0.3 * (X - 20.3) ** 2 - 0.2 * (Y - 11.6) ** 2
    r, c, z = refine_peak(img, 12, 20)
    assert (r, c) == pytest.approx((11.6, 20.3), abs=1e-9)
    assert z == pytest.approx(10.0)
    assert refine_peak(img, 0, 20)[:2] == (0.0, 20.0)  # on the border: the pixel


def test_bad_input_is_one_clear_error() -> None:
    with pytest.raises(ConfigError, match="kind"):
        map_peaks(X, kind="top")
    with pytest.raises(ConfigError, match="2-D"):
        map_peaks(np.zeros(5))
    with pytest.raises(ConfigError, match="valid"):
        map_peaks(X, np.ones((3, 3), bool))


def _ridge_map(notch: float = 0.0) -> tuple[np.ndarray, float]:
    """A quarter-circle ridge (radius 20 px round pixel (5, 5), height 2) with a bump of 1 at
    one end and a top of 3 at the other, on flat ground; ``notch`` deep at the ridge's middle.
    Returns the map and the ridge's bearing at the middle (rad)."""
    ii, jj = np.mgrid[0:40, 0:40].astype(float)
    r = np.hypot(ii - 5.0, jj - 5.0)
    ang = np.arctan2(ii - 5.0, jj - 5.0)
    on = (ang > -0.1) & (ang < np.pi / 2 + 0.1)
    img = np.where(on, 2.0 * np.exp(-((r - 20.0) ** 2) / 4.0), 0.0)
    img = img + 1.0 * np.exp(-((ii - 5.0) ** 2 + (jj - 25.0) ** 2) / 4.0)  # the bump, angle 0
    img = img + 3.0 * np.exp(-((ii - 25.0) ** 2 + (jj - 5.0) ** 2) / 4.0)  # the top, angle pi/2
    mid = (5.0 + 20.0 * np.sin(np.pi / 4), 5.0 + 20.0 * np.cos(np.pi / 4))
    img = img - notch * np.exp(-((ii - mid[0]) ** 2 + (jj - mid[1]) ** 2) / 2.0)
    return img, np.pi / 4


def test_the_way_to_higher_ground_follows_the_crest_over_the_key_saddle() -> None:
    from reconstruction.features import way_to_higher_ground

    img, _ = _ridge_map(notch=0.5)
    pk = map_peaks(img)
    k = int(np.flatnonzero((pk.row == 5) & (pk.col == 25))[0])  # the bump
    way = way_to_higher_ground(img, None, pk.row[k], pk.col[k], pk.saddle_nm[k])
    assert way.shape[0] >= 3 and tuple(way[0]) == (5.0, 25.0)
    end = tuple(int(v) for v in way[-1])
    assert img[end] > img[5, 25]  # it ends on higher ground
    # along the crest: every vertex within 1.5 px of the ridge's circle, none below the saddle
    dense = np.vstack([np.linspace(a, b, 20, endpoint=False) for a, b in itertools.pairwise(way)])
    r = np.hypot(dense[:, 0] - 5.0, dense[:, 1] - 5.0)
    near_top = np.hypot(dense[:, 0] - 25.0, dense[:, 1] - 5.0) < 3.0
    assert np.all(np.abs(r[~near_top] - 20.0) < 1.5)
    z = img[np.rint(dense[:, 0]).astype(int), np.rint(dense[:, 1]).astype(int)]
    assert z.min() >= pk.saddle_nm[k] - 0.1
    # the highest peak has no higher ground: no way
    top = int(np.argmax(pk.height_nm))
    assert way_to_higher_ground(img, None, pk.row[top], pk.col[top], pk.saddle_nm[top]).size == 0
    # minima: the same way on the negative map
    kmin = map_peaks(-img, kind="min")
    m = int(np.flatnonzero((kmin.row == 5) & (kmin.col == 25))[0])
    wmin = way_to_higher_ground(-img, None, kmin.row[m], kmin.col[m], kmin.saddle_nm[m], kind="min")
    assert np.array_equal(wmin, way)
