"""The batch engine gives exactly the single-climb results."""

from __future__ import annotations

import math

import numpy as np
import pytest

from instruments.direct import DirectStage
from instruments.factory import fit_travel
from instruments.sim import PlantConfig
from spm_scan.control.laws import ControllerConfig, Gains
from spm_scan.control.probe import ProbeConfig
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.lock import LockConfig
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import MemorySink, StopRules, run_scan
from spm_scan.engine.swarm import run_climbs
from spm_scan.sample.surface import RadialSurface

SURF = RadialSurface("gaussian", amplitude_nm=50.0, width_nm=30.0, half_width_nm=200.0)
PLANT = fit_travel(PlantConfig.realistic(), SURF.bounds_nm)  # the sample straddles the origin


def _climbs(m: int):
    rng = np.random.default_rng(3)
    out = []
    for p in range(m):
        k1 = float(rng.uniform(15, 30))
        cc = ControllerConfig(
            gains=Gains(k1_rad_s=k1, k2_s_nm=float(rng.uniform(0.03, 0.1))),
            speed_nm_s=200.0,
            dt_s=1e-3,
        )
        start = (float(rng.uniform(-80, 80)), float(rng.uniform(-80, 80)))
        # designed from a probe, given gains with a probe, given gains at once; two shrinks
        probe = ProbeConfig(loop_radius_nm=200.0 / k1) if p % 3 < 2 else None
        cfg = ClimbConfig(
            start_nm=start,
            heading_rad=float(rng.uniform(0, 6.28)),
            controller=cc,
            probe=probe,
            design=p % 3 == 0,
            tau_follows_orbit=p % 3 == 0,
            lock=LockConfig(shrink=2.0 if p % 2 else 1.5),
            dac_lsb_nm=PLANT.dac_lsb_nm if p % 2 else 0.0,
            dac_zero_nm=PLANT.travel_min_nm,
        )
        out.append((cfg, start, p))
    return out


def test_batch_engine_equals_single_climbs_bit_for_bit():
    rules = StopRules(max_path_nm=3000.0)
    specs = _climbs(12)
    single = []
    for cfg, start, seed in specs:
        r = run_scan(
            ReactivePlanner(cfg),
            DirectStage(SURF, dt_s=1e-3, config=PLANT, seed=seed, start_nm=start),
            rules,
            step_nm=0.2,
        )
        single.append(r)
    planners = [ReactivePlanner(cfg) for cfg, _, _ in specs]
    stages = [
        DirectStage(SURF, dt_s=1e-3, config=PLANT, seed=seed, start_nm=start)
        for _, start, seed in specs
    ]
    many = run_climbs(planners, stages, rules)
    assert any(r.stop == "lock" for r in single)
    for a, b in zip(single, many, strict=True):
        assert (a.samples, a.stop) == (b.samples, b.stop)
        assert math.isclose(a.path_nm, b.path_nm)
        if a.lock is None:
            assert b.lock is None
        else:
            assert a.lock == b.lock  # every field, to the bit


def test_batch_engine_on_threads_equals_the_serial_loop():
    rules = StopRules(max_path_nm=2000.0)
    specs = _climbs(6)

    def run(threads):
        planners = [ReactivePlanner(cfg) for cfg, _, _ in specs]
        stages = [
            DirectStage(SURF, dt_s=1e-3, config=PLANT, seed=seed, start_nm=start)
            for _, start, seed in specs
        ]
        return run_climbs(planners, stages, rules, threads=threads, noise_page=333, capture=True)

    serial, threaded = run(None), run(2)
    assert serial == threaded  # outcomes, locks included, to the bit
    for a, b in zip(serial, threaded, strict=True):
        np.testing.assert_array_equal(a.rows, b.rows)  # each thread captures its own climbs


def test_batch_engine_captures_every_row_of_run_scan_with_per_climb_budgets():
    specs = _climbs(8)
    # budgets differ per climb; a small noise page makes the captured blocks cross many calls
    rules = [StopRules(max_path_nm=400.0 + 300.0 * p) for p in range(len(specs))]
    single = []
    for (cfg, start, seed), r in zip(specs, rules, strict=True):
        sink = MemorySink()
        res = run_scan(
            ReactivePlanner(cfg),
            DirectStage(SURF, dt_s=1e-3, config=PLANT, seed=seed, start_nm=start),
            r,
            step_nm=0.2,
            sinks=(sink,),
        )
        single.append((res, sink.rows))
    planners = [ReactivePlanner(cfg) for cfg, _, _ in specs]
    stages = [
        DirectStage(SURF, dt_s=1e-3, config=PLANT, seed=seed, start_nm=start)
        for _, start, seed in specs
    ]
    many = run_climbs(planners, stages, rules, capture=True, noise_page=97)
    assert {r.stop for r, _ in single} >= {"lock", "budget"}
    for (a, rows), b in zip(single, many, strict=True):
        assert (a.samples, a.stop, a.lock, a.time_s) == (b.samples, b.stop, b.lock, b.time_s)
        assert b.rows is not None
        np.testing.assert_array_equal(rows, b.rows)  # every column of every row, to the bit
    # without capture nothing is kept, and the outcome is the same
    planners = [ReactivePlanner(cfg) for cfg, _, _ in specs]
    stages = [
        DirectStage(SURF, dt_s=1e-3, config=PLANT, seed=seed, start_nm=start)
        for _, start, seed in specs
    ]
    plain = run_climbs(planners, stages, rules)
    assert all(o.rows is None for o in plain) and plain == many


def test_batch_engine_rejects_bad_arguments():
    cfg, start, seed = _climbs(1)[0]
    planner = ReactivePlanner(cfg)
    stage = DirectStage(SURF, dt_s=1e-3, config=PLANT, seed=seed, start_nm=start)
    rules = StopRules(max_path_nm=100.0)
    with pytest.raises(ValueError, match="threads"):
        run_climbs([planner], [stage], rules, threads=0)
    with pytest.raises(ValueError, match="noise_page"):
        run_climbs([planner], [stage], rules, noise_page=0)
    with pytest.raises(ValueError, match="rules"):
        run_climbs([planner], [stage], [rules, rules])


def test_batch_engine_equals_single_climbs_when_orbits_grow_their_history():
    # a broad, low top under the realistic plant's noise: the first lock tests are
    # inconclusive, the orbit doubles and the planner replaces its history by a larger one;
    # the batch engine must carry on with the new arrays exactly as run_scan does
    broad = RadialSurface("gaussian", amplitude_nm=2.0, width_nm=100.0, half_width_nm=400.0)
    plant = fit_travel(PlantConfig.realistic(), broad.bounds_nm)
    specs = []
    for p in range(4):
        cc = ControllerConfig(gains=Gains(k1_rad_s=20.0, k2_s_nm=0.05), speed_nm_s=200.0, dt_s=1e-3)
        start = (30.0 * math.cos(p), 30.0 * math.sin(p))
        cfg = ClimbConfig(
            start_nm=start,
            heading_rad=float(p),
            controller=cc,
            probe=ProbeConfig(loop_radius_nm=10.0),
            design=True,
            lock=LockConfig(),
        )
        specs.append((cfg, start, p))
    rules = StopRules(max_path_nm=20000.0)

    def stage(start, seed):
        return DirectStage(broad, dt_s=1e-3, config=plant, seed=seed, start_nm=start)

    single = [run_scan(ReactivePlanner(c), stage(st, s), rules, step_nm=0.2) for c, st, s in specs]
    planners = [ReactivePlanner(c) for c, _, _ in specs]
    initial = [p.history.capacity for p in planners]
    many = run_climbs(planners, [stage(st, s) for _, st, s in specs], rules)
    grown = [p.history.capacity > c for p, c in zip(planners, initial, strict=True)]
    assert sum(grown) >= 2, grown  # the case this test is about happened
    for a, b in zip(single, many, strict=True):
        assert (a.samples, a.stop) == (b.samples, b.stop)
        assert a.lock == b.lock  # every field, to the bit


def _other_planners():
    """Atom trackers (both rules, a fixed gain, a DAC), rasters and a contour: every kind of
    compiled planner besides the climb, each with its own seed, start and budget."""
    from spm_scan.control.isoline import ContourConfig
    from spm_scan.engine.atom_tracking import AtomTrackConfig, AtomTrackingPlanner
    from spm_scan.engine.contour import ContourPlanner
    from spm_scan.engine.paths import raster_path
    from spm_scan.engine.planners import PathPlanner

    out = []
    kinds = [
        {},
        {"rule": "extremum"},
        {"gain_mode": "fixed", "fixed_gain_nm": 20.0, "probe": None},
        {"dac_lsb_nm": PLANT.dac_lsb_nm, "dac_zero_nm": PLANT.travel_min_nm},
    ]
    for i, kw in enumerate(kinds):
        a = AtomTrackConfig.for_pixel(
            4.0, start_nm=(30.0 - 7 * i, -20.0 + 5 * i), speed_nm_s=200.0, heading_rad=0.7 + i, **kw
        )
        out.append((AtomTrackingPlanner(a), a.start_nm, 11 + i, 2000.0 + 1000 * i))
    for i, lines in enumerate([4, 7, 9]):
        p = PathPlanner(raster_path((-60, -60, 60, 60), lines), speed_nm_s=200.0, dt_s=1e-3)
        out.append((p, (float(p.points[0, 0]), float(p.points[0, 1])), 5 + i, p.path_nm + 2.0))
    cc = ContourConfig(
        level_nm=20.0, bandwidth_rad_s=40.0, approach_k1_rad_s=20.0, approach_k2_s_nm=0.05,
        speed_nm_s=200.0, dt_s=1e-3,
    )  # fmt: skip
    c = ContourPlanner(
        cc, start_nm=(80.0, 10.0), heading_rad=0.2, close_radius_nm=2.0, polyline_step_nm=1.0
    )
    out.append((c, (80.0, 10.0), 2, 20000.0))
    return out


def test_batch_engine_runs_every_kind_of_planner_as_run_scan_does():
    def rules(budget):
        return StopRules(max_path_nm=budget, stop_on_lock=True)

    single = []
    for planner, start, seed, budget in _other_planners():
        sink = MemorySink()
        stage = DirectStage(SURF, dt_s=1e-3, config=PLANT, seed=seed, start_nm=start)
        single.append((run_scan(planner, stage, rules(budget), step_nm=0.2, sinks=(sink,)), sink))
    specs = _other_planners()
    sinks = [[MemorySink()] for _ in specs]
    stages = [
        DirectStage(SURF, dt_s=1e-3, config=PLANT, seed=s, start_nm=st) for _, st, s, _ in specs
    ]
    many = run_climbs(
        [p for p, _, _, _ in specs], stages, [rules(b) for *_, b in specs],
        capture=True, noise_page=300, sinks=sinks,
    )  # fmt: skip
    assert {r.stop for r, _ in single} == {"lock", "path-complete"}
    for (a, sink), b, (got,) in zip(single, many, sinks, strict=True):
        assert (a.samples, a.stop, a.lock, a.reason) == (b.samples, b.stop, b.lock, b.reason)
        np.testing.assert_array_equal(sink.rows, b.rows)  # to the bit
        np.testing.assert_array_equal(sink.rows, got.rows)  # the run's own sinks get them too
        assert [n for n, _ in sink.events] == [n for n, _ in got.events]
        assert (got.exit_status, got.reason) == (sink.exit_status, sink.reason)
    contour = specs[-1][0]
    assert contour.finished and contour.result().closed  # read every block in the batch too
