"""run_scan: stop rules, parking, exit status, sinks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from instruments.direct import DirectStage
from instruments.stage import StageReading
from spm_scan.base.errors import ConfigError, InstrumentTimeout
from spm_scan.control.design import FINE_SHRINK, FINE_Z, LOCK_SHRINK
from spm_scan.control.laws import ControllerConfig, Gains
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import MemorySink, StopRules, run_scan
from spm_scan.sample.surface import RadialSurface

SURF = RadialSurface("gaussian", amplitude_nm=50.0, width_nm=30.0, half_width_nm=200.0)
CC = ControllerConfig(gains=Gains(k1_rad_s=20.0, k2_s_nm=0.05), speed_nm_s=200.0, dt_s=1e-3)


def _planner(start=(60.0, -40.0)):
    return ReactivePlanner(ClimbConfig(start_nm=start, heading_rad=0.3, controller=CC))


def test_stops_on_lock_near_the_maximum_and_parks():
    stage = DirectStage(SURF, dt_s=CC.dt_s, seed=0)
    sink = MemorySink()
    res = run_scan(
        _planner(),
        stage,
        StopRules(max_path_nm=1e5),
        step_nm=CC.speed_nm_s * CC.dt_s,
        sinks=(sink,),
    )
    assert res.stop == "lock" and res.exit_status == "success"
    assert stage.parked
    assert sink.exit_status == "success" and sink.lock is not None
    assert math.hypot(res.lock.x_nm, res.lock.y_nm) < 0.05 * CC.orbit_radius_nm
    # the estimate orbit: r0 / 2, and r0 / 3 on a top the test resolved this well
    assert res.lock.curvature_z >= FINE_Z
    assert res.lock.orbit_radius_nm == pytest.approx(CC.orbit_radius_nm / LOCK_SHRINK / FINE_SHRINK)
    assert sink.rows.shape == (res.samples, 8)


def test_path_budget_is_exact():
    stage = DirectStage(SURF, dt_s=CC.dt_s, seed=0)
    sink = MemorySink()
    res = run_scan(
        _planner(),
        stage,
        StopRules(max_path_nm=100.0, stop_on_lock=False),
        step_nm=0.2,
        sinks=(sink,),
    )
    assert res.stop == "budget"
    assert res.samples == 500 and math.isclose(res.path_nm, 100.0)
    assert sink.rows.shape[0] == 500


def test_time_budget():
    stage = DirectStage(SURF, dt_s=CC.dt_s, seed=0)
    res = run_scan(_planner(), stage, StopRules(max_time_s=0.25, stop_on_lock=False), step_nm=0.2)
    assert res.samples == 250


def test_needs_a_budget():
    with pytest.raises(ConfigError, match="budget"):
        StopRules()
    with pytest.raises(ConfigError, match="max_path_nm"):
        StopRules(max_path_nm=-1.0)


def test_leaving_the_sample_is_a_defined_stop():
    stage = DirectStage(SURF, dt_s=CC.dt_s, seed=0)
    planner = ReactivePlanner(ClimbConfig(start_nm=(199.0, 0.0), heading_rad=0.0, controller=CC))
    res = run_scan(planner, stage, StopRules(max_path_nm=1e4), step_nm=0.2)
    assert res.stop == "left-sample" and "left the sample" in res.reason


class FailingStage:
    """A stage that answers a few ticks, then times out (as a dead CAN node would)."""

    def __init__(self, fail_after: int, exc: BaseException) -> None:
        self.n = 0
        self.fail_after = fail_after
        self.exc = exc
        self.parked = 0

    @property
    def dt_s(self) -> float:
        return 1e-3

    def step(self, x, y):
        self.n += 1
        if self.n > self.fail_after:
            raise self.exc
        return StageReading(self.n * 1e-3, x, y, float(SURF.height_nm(x, y)), True)

    def park(self):
        self.parked += 1

    def describe(self):
        return {"stage": "failing"}


@pytest.mark.parametrize(
    ("exc", "status"),
    [(InstrumentTimeout("node 1 silent"), "fail"), (KeyboardInterrupt(), "abort")],
)
def test_errors_park_and_close_sinks_with_status(exc, status):
    stage = FailingStage(100, exc)
    sink = MemorySink()
    with pytest.raises(type(exc)):
        run_scan(_planner(), stage, StopRules(max_path_nm=1e4), step_nm=0.2, sinks=(sink,))
    assert stage.parked == 1
    assert sink.exit_status == status
    # every row answered before the failure reached the sink
    assert sink.rows.shape[0] == 100
    np.testing.assert_array_equal(sink.rows[:, 0], np.arange(1, 101) * 1e-3)


def test_the_lock_is_declared_on_the_small_orbit_after_the_test_and_the_estimate():
    planner = _planner()
    res = run_scan(
        planner, DirectStage(SURF, dt_s=CC.dt_s, seed=0), StopRules(max_path_nm=1e5), step_nm=0.2
    )
    lk = res.lock
    assert res.stop == "lock" and planner.locked
    # one extremum test passed (on the r0 / 2 orbit), then the estimate's loops on the finer
    # r0 / 3 orbit (the test resolved the top by more than FINE_Z standard errors)
    cfg = planner.config.lock
    assert [t.passed for _, t in planner.tests][-1] and lk.curvature_z > cfg.fine_z
    assert lk.orbit_radius_nm == pytest.approx(CC.orbit_radius_nm / cfg.shrink / cfg.fine_shrink)
    assert lk.loops == cfg.fine_loops
    assert res.path_nm > lk.path_to_lock_nm  # the estimate's path counts
    assert math.isclose(res.path_nm, res.samples * 0.2)
    assert lk.t_lock_s < res.time_s


def test_the_lock_shrink_factor_is_validated():
    from spm_scan.engine.lock import LockConfig

    with pytest.raises(ConfigError, match="shrink"):
        ClimbConfig(start_nm=(0.0, 0.0), controller=CC, lock=LockConfig(shrink=0.5))
    with pytest.raises(ConfigError, match="shrink"):
        ClimbConfig(start_nm=(0.0, 0.0), controller=CC, lock=LockConfig(shrink=9.0))
    with pytest.raises(ConfigError, match="test orbit turns"):
        ClimbConfig(
            start_nm=(0.0, 0.0),
            controller=ControllerConfig(gains=CC.gains, speed_nm_s=200.0, dt_s=0.02),
            lock=LockConfig(shrink=2.0),
        )


def test_no_lock_without_an_extremum():
    """A flat field with noise: the tip circles forever, but the statistical test never passes."""
    from instruments.sim import PlantConfig
    from spm_scan.control.probe import ProbeConfig

    flat = RadialSurface("gaussian", amplitude_nm=0.0, width_nm=30.0, half_width_nm=400.0)
    for seed in range(5):
        planner = ReactivePlanner(
            ClimbConfig(
                start_nm=(0.0, 0.0),
                heading_rad=0.3,
                controller=CC,
                probe=ProbeConfig(loop_radius_nm=CC.orbit_radius_nm),
            )
        )
        res = run_scan(
            planner,
            DirectStage(
                SURF if False else flat,
                dt_s=CC.dt_s,
                seed=seed,
                config=PlantConfig(height_noise_nm=0.1),
            ),
            StopRules(max_path_nm=2e4),
            step_nm=0.2,
        )
        assert res.lock is None and res.stop == "budget"
        assert planner.tests and not any(t.passed for _, t in planner.tests)


class _Log:
    """A sink that keeps the names of the documents in the order they came."""

    def __init__(self) -> None:
        self.names: list[str] = []
        self.rows = 0

    def start(self, document):
        assert "planner" in document and document["budget_ticks"] > 0
        self.names.append("start")

    def append(self, block):
        self.rows += block.shape[0]
        if self.names[-1] != "rows":
            self.names.append("rows")

    def event(self, name, document):
        self.names.append(name)

    def close(self, exit_status, reason=""):
        self.names.append(f"close:{exit_status}")


def test_sinks_receive_start_rows_the_planners_events_and_close_in_order():
    from spm_scan.control.probe import ProbeConfig
    from spm_scan.engine.runner import ProgressSink

    cfg = ClimbConfig(
        start_nm=(60.0, -40.0), heading_rad=0.3, controller=CC,
        probe=ProbeConfig(loop_radius_nm=CC.orbit_radius_nm), design=True,
    )  # fmt: skip
    log, mem, times = _Log(), MemorySink(), []
    res = run_scan(
        ReactivePlanner(cfg), DirectStage(SURF, dt_s=CC.dt_s, seed=0), StopRules(max_path_nm=1e5),
        step_nm=CC.speed_nm_s * CC.dt_s, sinks=(log, mem, ProgressSink(times.append)),
    )  # fmt: skip
    assert res.stop == "lock"
    names = [n for n in log.names if n != "rows"]
    assert names[:3] == ["start", "probe", "design"]
    assert names[-2:] == ["lock", "close:success"]
    assert set(names[3:-2]) == {"test"}  # every extremum test, the last one passed
    assert log.rows == res.samples
    # the memory sink folds the same events into a record's groups
    assert set(mem.groups) == {"probe", "design", "lock_tests"}
    assert mem.groups["lock_tests"]["passed"].tolist()[-1] == 1
    assert mem.lock == res.lock.to_dict()
    # the progress sink reported the simulated time after every block, up to the last row
    assert times == sorted(times) and times[-1] == pytest.approx(res.time_s)
