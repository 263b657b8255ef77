"""The compiled tick loop and the per-tick Stage loop are one implementation."""

from __future__ import annotations

import math

import numpy as np

from instruments.direct import DirectStage
from instruments.sim import PlantConfig
from instruments.stage import EVENT_LEFT_SAMPLE
from spm_scan.control.laws import ControllerConfig, Gains
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.kernel import EVENT_BLOCK_END, run_block
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.sample.surface import RadialSurface


class PerTick:
    """Hides DirectStage's compiled-loop capability so the generic per-tick path is taken."""

    def __init__(self, stage: DirectStage) -> None:
        self.inner = stage

    @property
    def dt_s(self) -> float:
        return self.inner.dt_s

    def step(self, x: float, y: float):
        return self.inner.step(x, y)

    def park(self) -> None:
        self.inner.park()

    def describe(self):
        return self.inner.describe()


def _setup(noise: float = 0.3):
    surf = RadialSurface("gaussian", amplitude_nm=50.0, width_nm=30.0, half_width_nm=200.0)
    cc = ControllerConfig(
        gains=Gains(k1_rad_s=20.0, k2_s_nm=0.05), speed_nm_s=200.0, dt_s=1e-3, estimator_tau_s=2e-3
    )
    plant = PlantConfig(height_noise_nm=noise, sensor_noise_nm=0.1)
    return surf, cc, plant


def test_compiled_and_per_tick_paths_are_bit_identical():
    surf, cc, plant = _setup()
    n = 5000
    rows = []
    for generic in (False, True):
        stage = DirectStage(surf, dt_s=cc.dt_s, config=plant, seed=7, start_nm=(60.0, -40.0))
        cfg = ClimbConfig(start_nm=(60.0, -40.0), heading_rad=0.3, controller=cc)
        planner = ReactivePlanner(cfg)
        out, event, err = run_block(PerTick(stage) if generic else stage, planner, n)
        assert err is None and event == EVENT_BLOCK_END  # the block's n ticks are done
        assert out.shape[0] == n
        assert stage.tick == n
        rows.append(out)
    np.testing.assert_array_equal(rows[0], rows[1])


def test_climb_rises_and_heading_follows_law():
    surf, cc, plant = _setup(noise=0.0)
    stage = DirectStage(surf, dt_s=cc.dt_s, config=plant, seed=0)
    cfg = ClimbConfig(start_nm=(80.0, 0.0), heading_rad=1.0, controller=cc, lock=None)
    out, _, _ = run_block(stage, ReactivePlanner(cfg), 3000)
    # the height rises from the seed (ascend)
    assert out[-1, 5] > out[0, 5] + 20.0
    # heading increments are omega*dt with omega = K1 (1 - K2 dS/dt) of the recorded estimate
    dh = np.diff(out[:, 6])
    expect = cc.gains.k1_rad_s * (1 - cc.gains.k2_s_nm * out[:-1, 7]) * cc.dt_s
    np.testing.assert_allclose(dh, expect, rtol=1e-12, atol=1e-12)
    # set-points advance V dt per tick
    step = np.hypot(np.diff(out[:, 1]), np.diff(out[:, 2]))
    np.testing.assert_allclose(step, cc.speed_nm_s * cc.dt_s, rtol=1e-9)


def test_leaving_the_sample_stops_the_block():
    surf = RadialSurface("cone", half_width_nm=10.0)
    cc = ControllerConfig(
        law="descend", gains=Gains(k1_rad_s=0.001, k2_s_nm=1e-6), speed_nm_s=1000.0, dt_s=1e-3
    )
    stage = DirectStage(surf, dt_s=cc.dt_s, seed=0)
    cfg = ClimbConfig(start_nm=(0.0, 0.0), controller=cc, lock=None)
    out, event, _ = run_block(stage, ReactivePlanner(cfg), 100)
    done = out.shape[0]
    assert event == EVENT_LEFT_SAMPLE
    # 1 nm per tick straight along +x: x = 0..10 nm is on the sample, x = 11 nm is not
    assert done == 11
    assert math.isclose(out[done - 1, 1], 10.0, rel_tol=1e-6)


def test_leaving_the_sample_is_the_same_on_both_paths():
    """The failing tick is executed on both paths: the stage's clock counts it."""
    surf = RadialSurface("cone", half_width_nm=10.0)
    cc = ControllerConfig(
        law="descend", gains=Gains(k1_rad_s=0.001, k2_s_nm=1e-6), speed_nm_s=1000.0, dt_s=1e-3
    )
    got = []
    for generic in (False, True):
        stage = DirectStage(surf, dt_s=cc.dt_s, seed=0)
        cfg = ClimbConfig(start_nm=(0.0, 0.0), controller=cc, lock=None)
        out, event, _ = run_block(PerTick(stage) if generic else stage, ReactivePlanner(cfg), 100)
        assert event == EVENT_LEFT_SAMPLE
        got.append((out, stage.tick))
    np.testing.assert_array_equal(got[0][0], got[1][0])
    assert got[0][1] == got[1][1] == 12
