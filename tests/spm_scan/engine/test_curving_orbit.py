"""The climbing orbit at ``CURVING_ORBIT_SCALE`` r0 where the probe measures the ascent path
through the seed curving (docs/climb.md, "Staying in the basin")."""

from __future__ import annotations

import math

import pytest

from spm_scan.base.errors import ConfigError
from spm_scan.control.design import CURVING_ORBIT_SCALE, ORBIT_MIN_DAC_STEPS
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.lock import LockConfig
from tests.spm_scan.engine.test_basin import CC, CONE, R0, _climb, _ellipse, _turned


def test_where_the_ascent_path_curves_the_climb_draws_the_smaller_orbit():
    """Off the axes of an elliptical top the probe measures the path curving: the climbing orbit
    is 0.75 r0 (recorded in /entry/design), and the lock's orbits follow it; it still locks on
    the top.  On a cone (straight paths) r0 stays."""
    surface = _ellipse()
    for start in ((3.0, 1.2), (-3.0, 1.2)):
        p, res, _, design = _turned(surface, start, "ccw", heading=1.0)
        assert design["path_turn_significant"]
        assert design["orbit_scale"] == CURVING_ORBIT_SCALE
        assert design["climb_orbit_radius_nm"] == pytest.approx(CURVING_ORBIT_SCALE * R0)
        assert res.stop == "lock" and math.hypot(p.lock.x_nm, p.lock.y_nm) < 0.05 * R0
        lk = LockConfig()
        small = CURVING_ORBIT_SCALE * R0 / lk.shrink
        assert p.lock.orbit_radius_nm in (
            pytest.approx(small),
            pytest.approx(small / lk.fine_shrink),
        )
    _, _, _, design = _turned(CONE, (6.0, 2.0), "ccw", noise=0.01)
    assert not design["path_turn_significant"]
    assert design["orbit_scale"] == 1.0 and design["climb_orbit_radius_nm"] == pytest.approx(R0)


def test_scale_one_keeps_r0_and_an_undrawable_orbit_is_not_drawn():
    surface = _ellipse()
    p, res, _ = _climb(surface, (3.0, 1.2), noise=0.002, heading=1.0, curving_orbit_scale=1.0)
    assert res.stop == "lock" and p.r0_nm == pytest.approx(R0)
    # a DAC whose step allows the r0 / 2 test orbit (4 steps) but not 0.75 r0 / 2
    lsb = R0 / 2.0 / ORBIT_MIN_DAC_STEPS
    p, res, _ = _climb(surface, (3.0, 1.2), noise=0.002, heading=1.0, dac_lsb_nm=lsb)
    assert p.probe_result.path_turn_side != 0
    assert res.stop == "lock" and p.r0_nm == pytest.approx(R0)


@pytest.mark.parametrize("bad", [0.0, -0.5, 1.5, math.nan])
def test_the_scale_is_a_fraction_of_r0(bad):
    with pytest.raises(ConfigError, match="curving_orbit_scale"):
        ClimbConfig(start_nm=(0.0, 0.0), controller=CC, curving_orbit_scale=bad)


def test_the_setting_reaches_the_climb():
    """``ClimbSettings.curving_orbit_scale``: None is the seeded climb's default; a fraction of
    r0 in (0, 1] is passed on; anything else is a one-line error."""
    from spm_scan.jobs.climb import ClimbSettings, climb_config

    def cfg(settings):
        return climb_config(
            settings, start_nm=(0.0, 0.0), heading_rad=0.0, pixel_size_nm=1.0, plant=None
        )

    assert cfg(ClimbSettings()).curving_orbit_scale == CURVING_ORBIT_SCALE
    assert cfg(ClimbSettings(curving_orbit_scale=1.0)).curving_orbit_scale == 1.0
    assert cfg(ClimbSettings(curving_orbit_scale=0.5)).curving_orbit_scale == 0.5
    for bad in (0.0, 1.5, math.nan):
        with pytest.raises(ConfigError, match="curving_orbit_scale"):
            ClimbSettings(curving_orbit_scale=bad)
