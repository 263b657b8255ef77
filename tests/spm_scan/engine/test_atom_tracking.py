"""Atom tracking (spm_scan.engine.atom_tracking): converges, runs on any stage bit for bit,
refuses bad configurations, and behaves as measured where there is no maximum."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from instruments.direct import DirectStage
from instruments.sim import PlantConfig
from spm_scan.base.errors import ConfigError
from spm_scan.base.rows import COL_X_SET_NM, COL_Y_SET_NM
from spm_scan.control.probe import ProbeConfig
from spm_scan.engine.atom_tick import PH_DONE
from spm_scan.engine.atom_tracking import AtomTrackConfig, AtomTrackingPlanner
from spm_scan.engine.kernel import S_PHASE
from spm_scan.engine.runner import MemorySink, StopRules, run_scan
from spm_scan.sample.surface import RadialSurface, image_surface
from spm_scan.sample.topography import Topography


class PerTick:
    """Hides DirectStage's compiled-loop capability so the per-tick path (as over CAN) is taken."""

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


SPEED_PX_S = 25.0
DT_S = 1e-3
NOISE = 0.005  # of the feature's height
BUDGET_PX = 640.0
CENTRE_PX = (1000.3, 2000.7)  # the bump's maximum, px (inside the realistic stage's travel)


def _bump(px: float, *, amplitude_px: float = 2.0, width_px: float = 2.5):
    """A Gaussian bump 2 px high, w = 2.5 px, and its maximum (nm)."""
    c = (CENTRE_PX[0] * px, CENTRE_PX[1] * px)
    surf = RadialSurface(
        "gaussian",
        centre_nm=c,
        amplitude_nm=amplitude_px * px,
        width_nm=width_px * px,
        half_width_nm=24 * px,
    )
    return surf, c


def _plant(kind: str, height_nm: float) -> PlantConfig:
    base = PlantConfig.realistic() if kind == "realistic" else PlantConfig()
    return replace(base, height_noise_nm=NOISE * height_nm)


def _seeds(centre: tuple[float, float], px: float, n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = rng.uniform(2.5, 3.0, n) * px
    a = rng.uniform(0.0, 2.0 * math.pi, n)
    h = rng.uniform(0.0, 2.0 * math.pi, n)
    return np.column_stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a), h])


def _config(px: float, s: np.ndarray, plant: PlantConfig, **kw) -> AtomTrackConfig:
    return AtomTrackConfig.for_pixel(
        px,
        start_nm=(float(s[0]), float(s[1])),
        heading_rad=float(s[2]),
        speed_nm_s=SPEED_PX_S * px,
        dt_s=DT_S,
        dac_lsb_nm=plant.dac_lsb_nm,
        dac_zero_nm=plant.travel_min_nm,
        stage_f0_hz=plant.f0_hz,
        z_bandwidth_hz=plant.z_bandwidth_hz,
        **kw,
    )


def _run(surf, plant, cfg, *, seed: int, per_tick: bool = False, px: float = 1.0):
    stage = DirectStage(surf, dt_s=DT_S, config=plant, seed=seed, start_nm=cfg.start_nm)
    planner = AtomTrackingPlanner(cfg)
    sink = MemorySink()
    res = run_scan(
        planner,
        PerTick(stage) if per_tick else stage,
        StopRules(max_path_nm=BUDGET_PX * px),
        step_nm=cfg.speed_nm_s * DT_S,
        sinks=(sink,),
    )
    return res, planner, sink


@pytest.mark.parametrize("px", [1.0, 5.0])
def test_converges_on_a_gaussian_bump_with_the_realistic_plant(px):
    """Measured (these 5 seeds, 0.5 % noise, w = 2.5 px): errors 0.004-0.011 px at 1 nm/px
    (DAC step 0.095 px, the dither 4.2 steps), 0.0015-0.0066 px at 5 nm/px, in 104-111 px of
    path."""
    surf, c = _bump(px)
    plant = _plant("realistic", 2.0 * px)
    errors, paths = [], []
    for i, s in enumerate(_seeds(c, px, 5)):
        res, planner, sink = _run(surf, plant, _config(px, s, plant), seed=100 + i, px=px)
        assert res.stop == "lock" and planner.locked and res.lock is not None
        assert res.lock.estimator == "atom-tracking"
        errors.append(math.hypot(res.lock.x_nm - c[0], res.lock.y_nm - c[1]) / px)
        paths.append(res.path_nm / px)
        # the set-points are the DAC's values
        for col in (COL_X_SET_NM, COL_Y_SET_NM):
            q = (sink.rows[:, col] - plant.travel_min_nm) / plant.dac_lsb_nm
            np.testing.assert_allclose(q, np.round(q), atol=1e-6)
    assert max(errors) < 0.03, errors
    assert max(paths) < 250.0, paths


def test_converges_on_an_image_surface_and_ends_exactly_after_the_estimate():
    px = 2.0
    jj, ii = np.meshgrid(np.arange(48) + 0.5, np.arange(48) + 0.5)
    c_px = (24.2, 23.7)
    h = 2.0 * px * np.exp(-((jj - c_px[0]) ** 2 + (ii - c_px[1]) ** 2) / (2 * 2.5**2))
    surf = image_surface(Topography(height_nm=h, pixel_size_nm=px))
    plant = _plant("ideal", 2.0 * px)
    cfg = _config(px, np.array([(c_px[0] + 2.0) * px, (c_px[1] - 2.0) * px, 0.4]), plant)
    res, planner, sink = _run(surf, plant, cfg, seed=5, px=px)
    assert res.stop == "lock"
    # the spline's own maximum is within ~0.005 px of the Gaussian's
    assert math.hypot(res.lock.x_nm / px - c_px[0], res.lock.y_nm / px - c_px[1]) < 0.03
    # the run stops at the end of the last averaged period: no tick more
    n_probe = cfg.probe_ticks()[1]
    assert (res.samples - n_probe) % cfg.period_ticks == 0
    assert res.lock.loops == cfg.average_periods
    assert planner.cstate[S_PHASE] == PH_DONE
    # what the run measured reaches the sinks as events (the record's groups)
    rec = sink.groups
    assert (
        rec["probe"]["noise_nm"] > 0
        and rec["atom_tracking"]["averaged_periods"] == cfg.average_periods
    )
    json.dumps(planner.describe(), allow_nan=False)


@pytest.mark.parametrize("rule", ["classic", "extremum"])
def test_direct_and_per_tick_stages_give_bit_identical_rows(rule):
    px = 1.0
    surf, c = _bump(px)
    plant = _plant("realistic", 2.0 * px)
    cfg = _config(px, _seeds(c, px, 1)[0], plant, rule=rule)
    got = [_run(surf, plant, cfg, seed=11, per_tick=p) for p in (False, True)]
    (r0, p0, s0), (r1, p1, s1) = got
    np.testing.assert_array_equal(s0.rows, s1.rows)
    np.testing.assert_array_equal(p0.cstate, p1.cstate)
    assert r0.stop == r1.stop == "lock" and r0.lock == r1.lock


def test_finds_a_minimum():
    px = 1.0
    surf, c = _bump(px, amplitude_px=-2.0)
    plant = _plant("ideal", 2.0)
    for i, s in enumerate(_seeds(c, px, 2)):
        res, _, _ = _run(surf, plant, _config(px, s, plant, extremum="min"), seed=i)
        assert res.stop == "lock"
        assert math.hypot(res.lock.x_nm - c[0], res.lock.y_nm - c[1]) < 0.03


def test_the_extremum_rule_locks_on_a_maximum_and_records_its_test():
    px = 1.0
    surf, c = _bump(px)
    plant = _plant("ideal", 2.0)
    s = _seeds(c, px, 1)[0]
    res, _, sink = _run(surf, plant, _config(px, s, plant, rule="extremum"), seed=2)
    assert res.stop == "lock"
    assert math.hypot(res.lock.x_nm - c[0], res.lock.y_nm - c[1]) < 0.03
    tests = sink.groups["lock_tests"]
    assert [n for n, _ in sink.events if n == "test"] == ["test"] * len(tests["t_s"])
    assert tests["passed"][-1] == 1 and tests["z_score"][-1] > 5.0
    assert res.lock.curvature_z > 5.0 and res.lock.uncertainty_nm > 0


def _no_maximum(kind: str, px: float = 1.0):
    """A flat field with noise, or a straight level ridge along x (no maximum): 1 px high."""
    jj, ii = np.meshgrid(np.arange(48) + 0.5, np.arange(48) + 0.5)
    h = np.zeros_like(jj) if kind == "flat" else px * np.exp(-((ii - 24.0) ** 2) / (2 * 2.5**2))
    return image_surface(Topography(height_nm=h, pixel_size_nm=px)), (24.0 * px, 24.0 * px)


@pytest.mark.parametrize("kind", ["flat", "ridge"])
def test_where_there_is_no_maximum(kind):
    """Measured (benchmarks/bench_atom_tracking.py, 0.5 % of 1 px, ideal plant, 640 px): with
    the default gain (normalised by the slope the probe measured) the classic rule does not
    converge on a flat field (0 of 1000) -- the seed's slope is noise, so the gain is large
    and the centre wanders at its step limit -- but converges on a level ridge in 973 of 1000
    runs (false locks).  A hand-set gain (``fixed``, right for the 1 px feature) converges on
    both: 300 of 300 each.  The extremum rule locks on neither (0 of 1000 each).  Here: 4
    seeds each."""
    surf, c = _no_maximum(kind)
    plant = _plant("ideal", 1.0)
    seeds = _seeds(c, 1.0, 4, seed=9)
    outcome = {}
    for name, kw in (
        ("classic", {}),
        ("fixed", {"gain_mode": "fixed", "fixed_gain_nm": 4.0}),
        ("extremum", {"rule": "extremum"}),
    ):
        outcome[name] = [
            _run(surf, plant, _config(1.0, s, plant, **kw), seed=20 + i)[0].stop
            for i, s in enumerate(seeds)
        ]
    assert "lock" not in outcome["extremum"]
    assert outcome["fixed"].count("lock") == 4  # the classic rule's false lock
    if kind == "ridge":
        assert outcome["classic"].count("lock") >= 3
    else:
        assert "lock" not in outcome["classic"]


def _base(**kw):
    args = {
        "start_nm": (0.0, 0.0),
        "speed_nm_s": 25.0,
        "dither_radius_nm": 0.5,
        "convergence_nm": 0.01,
        "probe": ProbeConfig(loop_radius_nm=1.0),
    }
    args.update(kw)
    return AtomTrackConfig(**args)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"start_nm": (0.0,)}, "start_nm"),
        ({"start_nm": (math.nan, 0.0)}, "start x_nm"),
        ({"speed_nm_s": 0.0}, "speed_nm_s"),
        ({"dt_s": -1e-3}, "dt_s"),
        ({"dither_radius_nm": math.inf}, "dither_radius_nm"),
        ({"dither_radius_nm": 0.01}, "dither_radius_nm"),  # 2.5 ticks per circle
        ({"extremum": "top"}, "extremum"),
        ({"gain_mode": "auto"}, "gain_mode"),
        ({"rule": "strict"}, "rule"),
        ({"probe": None}, "probe"),
        ({"gain_mode": "fixed"}, "fixed_gain_nm"),
        ({"gain": -1.0}, "gain"),
        ({"loop_gain": 2.5}, "loop_gain"),
        ({"max_step": 0.0}, "max_step"),
        ({"convergence_nm": 0.0}, "convergence_nm"),
        ({"convergence_noise": -1.0}, "convergence_noise"),
        ({"convergence_periods": 0}, "convergence_periods"),
        ({"average_periods": 2.5}, "average_periods"),
        ({"test_offset": 3.0}, "test_offset"),
        ({"forgetting": 0.0}, "forgetting"),
        ({"dac_lsb_nm": 0.2}, "dither_radius_nm"),  # 2.5 DAC steps
        ({"z_bandwidth_hz": 100.0}, "speed_nm_s"),  # 8 Hz dither > 5 % of 100 Hz
        ({"stage_f0_hz": 0.0}, "stage_f0_hz"),
    ],
)
def test_refuses_bad_configs_naming_the_field(kw, field):
    with pytest.raises(ConfigError) as info:
        _base(**kw)
    msg = str(info.value)
    assert msg.startswith(field) and "\n" not in msg


def test_the_default_config_is_valid():
    cfg = _base()
    assert cfg.period_ticks == 126
    assert abs(cfg.radius_drawn_nm / 0.5 - 1.0) < 0.01
    json.dumps(AtomTrackingPlanner(cfg).describe(), allow_nan=False)


def test_for_pixel_draws_the_smallest_circle_the_stage_can():
    """0.4 px is 3.4 DAC steps of the realistic stage at 0.85 nm/px: the dither is 4 steps."""
    plant = PlantConfig.realistic()
    lsb = plant.dac_lsb_nm
    kw = {"start_nm": (100.0, 100.0), "speed_nm_s": 25.0 * 0.85, "dac_lsb_nm": lsb}
    cfg = AtomTrackConfig.for_pixel(0.85, **kw)
    assert cfg.dither_radius_nm == pytest.approx(4.0 * lsb)
    with pytest.raises(ConfigError, match=r"^dither_radius_nm"):
        AtomTrackConfig.for_pixel(0.85, dither_radius_nm=0.4 * 0.85, **kw)
    slow = AtomTrackConfig.for_pixel(
        1.0, start_nm=(0.0, 0.0), speed_nm_s=25.0, z_bandwidth_hz=100.0
    )
    assert slow.speed_nm_s / (2 * math.pi * slow.dither_radius_nm) <= 5.0 + 1e-9
