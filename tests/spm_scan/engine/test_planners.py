"""ReactivePlanner: what the extremum test is fitted to (docs/climb.md, section 3)."""

from __future__ import annotations

import math

import numpy as np

from instruments.direct import DirectStage
from instruments.sim import PlantConfig
from spm_scan.control.laws import ControllerConfig, Gains
from spm_scan.control.probe import ProbeConfig
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import MemorySink, ScanResult, StopRules, run_scan
from spm_scan.sample.surface import RadialSurface

R0_NM = 1.0
CC = ControllerConfig(
    gains=Gains(k1_rad_s=25.0, k2_s_nm=1.0), speed_nm_s=25.0, dt_s=1e-3, estimator_tau_s=0.01
)
# a broad top (curvature 1/400 of its height per nm^2: 0.25 % of it at the orbit radius), like
# an atom of the bundled lattices, at 1 % height noise: the orbit's two loops alone leave its
# curvature inconclusive
BROAD = RadialSurface("gaussian", amplitude_nm=1.0, width_nm=20.0 * R0_NM, half_width_nm=200.0)
NOISE = PlantConfig(height_noise_nm=0.01)


def _climb(seed: int, sink: MemorySink | None = None) -> tuple[ReactivePlanner, ScanResult]:
    a = 1.3 * seed
    planner = ReactivePlanner(
        ClimbConfig(
            start_nm=(3.0 * R0_NM * math.cos(a), 3.0 * R0_NM * math.sin(a)),
            heading_rad=a,
            controller=CC,
            probe=ProbeConfig(loop_radius_nm=R0_NM),
            design=True,
            tau_follows_orbit=True,
        )
    )
    stage = DirectStage(BROAD, dt_s=CC.dt_s, seed=seed, config=NOISE)
    res = run_scan(
        planner,
        stage,
        StopRules(max_path_nm=400.0 * R0_NM),
        step_nm=CC.speed_nm_s * CC.dt_s,
        sinks=(sink,) if sink is not None else (),
    )
    return planner, res


def test_the_extremum_test_fits_the_heights_already_measured_near_the_candidate():
    """Its samples: every earlier one within fit_radius_factor * r0 of the candidate's centre,
    not only the candidate's last two loops, the half-turn and the small loops."""
    sink = MemorySink()
    planner, _ = _climb(0, sink)
    t_s, first = planner.tests[0]
    rows = sink.rows[sink.rows[:, 0] <= t_s + 1e-12]
    lk = planner.config.lock
    assert lk is not None
    probe_end = planner.config.probe_ticks()[1]
    loop = 2.0 * math.pi * R0_NM / (CC.speed_nm_s * CC.dt_s)
    own = 2 * loop + 0.5 * (loop + loop / lk.shrink) + lk.test_loops * loop / lk.shrink
    assert first.samples > 1.5 * own  # the candidate's own loops are far from all it used
    # and none from outside the neighbourhood: at most every row after the probe within reach
    climb = rows[probe_end:]
    x, y = climb[:, 1], climb[:, 2]  # set-points
    cx, cy = np.median(x[-int(own) :]), np.median(y[-int(own) :])
    reach = np.hypot(x - cx, y - cy) <= (lk.fit_radius_factor + 0.5) * R0_NM
    assert first.samples <= int(reach.sum())


def test_a_broad_top_at_one_percent_noise_locks_within_the_budget():
    """The lattices' weak spot (docs/robustness.md): with the candidate's two loops alone the
    test was inconclusive, the orbit grew twice and 2 of 6 climbs ran out of the 400 r0
    budget; with the heights measured near the top nearly all lock, near it (measured over
    seeds 0-119: 114 of 120 lock; the rest need a third test, at four times the orbit, and
    run out of budget)."""
    errors = []
    for seed in range(16):
        _, res = _climb(seed)
        if res.stop != "lock":
            continue
        assert res.lock is not None
        err = math.hypot(res.lock.x_nm, res.lock.y_nm)
        assert err <= 3.0 * res.lock.uncertainty_nm, (seed, err, res.lock.uncertainty_nm)
        errors.append(err)
    assert len(errors) >= 14, len(errors)
    assert float(np.median(errors)) < 0.15 * R0_NM  # 0.079 r0 measured (0.085 before the approach)
