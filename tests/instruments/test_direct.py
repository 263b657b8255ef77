"""DirectStage's noise stream: the generator's sequence whatever the page size and the takes; its
serial loop cached per tick."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from instruments.direct import NoiseStream
from spm_scan.base.errors import ConfigError

TAKES = [1, 1, 5, 1023, 1, 2048, 3, 700, 1, 65536, 1, 9000, 17]


@pytest.mark.parametrize("page", [1, 2, 7, 1024, 4096, 65536])
def test_noise_stream_gives_the_generator_sequence_for_any_page_and_takes(page):
    ref = np.random.default_rng(42).standard_normal((sum(TAKES), 3))  # one call, in order
    s = NoiseStream(42, page=page)
    got = np.concatenate([s.take(n).copy() for n in TAKES])
    np.testing.assert_array_equal(got, ref)  # to the bit
    assert sum(TAKES) <= s.drawn < sum(TAKES) + page


def test_noise_stream_draws_a_large_take_exactly_and_nothing_up_front():
    s = NoiseStream(0, page=1024)
    assert s.drawn == 0
    s.take(20_000)
    assert s.drawn == 20_000
    s.take(1)
    assert s.drawn == 20_000 + 1024


def test_noise_stream_rejects_a_bad_page():
    with pytest.raises(ConfigError, match="page"):
        NoiseStream(0, page=0)


def test_the_serial_loop_is_cached_once_per_package_tick_and_gives_the_uncached_loops_rows(
    monkeypatch,
):
    import functools

    from instruments import direct
    from instruments.direct import DirectStage
    from instruments.sim import PlantConfig
    from spm_scan.control.laws import ControllerConfig, Gains
    from spm_scan.engine.climb_config import ClimbConfig
    from spm_scan.engine.planners import ReactivePlanner
    from spm_scan.engine.runner import MemorySink, StopRules, run_scan
    from spm_scan.engine.ticks import climb_tick
    from spm_scan.sample.surface import RadialSurface

    loop = direct._serial(climb_tick)
    assert loop is direct._serial(climb_tick)  # one per tick
    assert type(loop._cache).__name__ == "FunctionCache"  # on disk, like the other kernels
    assert "climb_tick" in loop.py_func.__qualname__  # its own cache file
    # a tick outside the packages that key the cache folder: the uncached loop
    other = numba.njit(lambda *a: 0)
    assert isinstance(direct._serial(other), functools.partial)

    surf = RadialSurface("gaussian", amplitude_nm=50.0, width_nm=30.0, half_width_nm=200.0)
    cc = ControllerConfig(gains=Gains(k1_rad_s=25.5, k2_s_nm=0.06), speed_nm_s=1000.0, dt_s=1e-3)

    def rows():
        sink = MemorySink()
        res = run_scan(
            ReactivePlanner(ClimbConfig(start_nm=(40.0, -25.0), controller=cc)),
            DirectStage(surf, dt_s=cc.dt_s, config=PlantConfig.realistic(), seed=5),
            StopRules(max_path_nm=3000.0), step_nm=1.0, sinks=(sink,),
        )  # fmt: skip
        return sink.rows, res.lock

    cached = rows()
    monkeypatch.setattr(direct, "_serial", lambda tick: functools.partial(direct._run_serial, tick))
    uncached = rows()
    np.testing.assert_array_equal(cached[0], uncached[0])  # to the bit
    assert repr(cached[1]) == repr(uncached[1])
