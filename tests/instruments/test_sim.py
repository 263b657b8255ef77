"""Tests of the simulated plant (:mod:`instruments.sim`): each physical effect against theory."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math

import numpy as np
import pytest
from numba import njit

from instruments.direct import DirectStage, NoiseStream
from instruments.sim import (
    N_NOISE,
    N_PARAMS,
    N_STATE,
    PlantConfig,
    drift_displacement_nm,
    drift_max_speed_nm_s,
    load_drift_profile,
    plant_arrays,
    plant_response,
    plant_step,
)
from instruments.sim.kernels import P_DRIFT_ON, S_TICK, S_X, S_Y
from instruments.stage import StageReading
from spm_scan.base.errors import ConfigError
from spm_scan.sample.surface import KIND_FLAT, RadialSurface

F0 = 1000.0
ZETA = 0.05


# --------------------------------------------------------------------------------------
# compiled helpers: plant_step called from other compiled code
# --------------------------------------------------------------------------------------
@njit
def _run(state, params, xs, ys, noise, kind, sdata, sparams):
    """Drive ``plant_step`` from a compiled loop; rows of (x_meas, y_meas, z_meas, on, x, y)."""
    n = xs.size
    res = np.empty((n, 6))
    out3 = np.empty(3)
    for k in range(n):
        on = plant_step(state, params, xs[k], ys[k], noise[k], kind, sdata, sparams, out3)
        res[k, 0] = out3[0]
        res[k, 1] = out3[1]
        res[k, 2] = out3[2]
        res[k, 3] = 1.0 if on else 0.0
        res[k, 4] = state[S_X]
        res[k, 5] = state[S_Y]
    return res


def _drive(config, dt_s, xs, ys=None, *, noise=None, surface=None, x0=None, y0=None):
    """``_run`` on ``surface`` (default: the flat kind, height 0 everywhere)."""
    xs = np.asarray(xs, float)
    ys = np.zeros_like(xs) if ys is None else np.asarray(ys, float)
    noise = np.zeros((xs.size, N_NOISE)) if noise is None else noise
    params, state = plant_arrays(
        config, dt_s, xs[0] if x0 is None else x0, ys[0] if y0 is None else y0
    )
    if surface is None:
        return _run(state, params, xs, ys, noise, KIND_FLAT, np.zeros((1, 1)), np.zeros(1))
    return _run(state, params, xs, ys, noise, surface.kind, surface.data, surface.params)


#: a Gaussian bump 10 nm tall, centred at x = -10 nm, inside |x|, |y| <= 5e4 nm: its heights
#: at x = -10 and x = +10 differ (a step for the z filter), and x = 9e4 is off the sample
BUMP = RadialSurface(
    "gaussian", centre_nm=(-10.0, 0.0), amplitude_nm=10.0, width_nm=15.0, half_width_nm=5e4
)


def _h(x_nm, y_nm=0.0):
    return float(BUMP.height_nm(x_nm, y_nm))


def _resonant(**kw) -> PlantConfig:
    return PlantConfig(f0_hz=F0, damping_ratio=ZETA, **kw)


# --------------------------------------------------------------------------------------
# second-order dynamics
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("zeta", [0.02, ZETA, 0.3])
def test_step_response_matches_analytic_second_order(zeta: float) -> None:
    w0 = 2 * math.pi * F0
    wd = w0 * math.sqrt(1 - zeta**2)
    tp = math.pi / wd
    n_peak = 64
    dt = tp / n_peak  # the peak falls on a sample instant
    amp = 1000.0
    n = 40 * n_peak
    u = np.r_[0.0, np.full(n, amp)]
    x = plant_response(PlantConfig(f0_hz=F0, damping_ratio=zeta), dt, u)
    t = np.arange(n + 1) * dt
    env = np.exp(-zeta * w0 * t)
    exact = amp * (1 - env * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t)))
    np.testing.assert_allclose(x, exact, rtol=0, atol=1e-9 * amp)
    # overshoot and peak time
    assert int(np.argmax(x)) == n_peak
    overshoot = x.max() / amp - 1
    assert overshoot == pytest.approx(math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-9)
    # 2 % settling: the envelope bound exp(-zeta w0 t) / sqrt(1 - zeta^2) guarantees it
    ts = -math.log(0.02 * math.sqrt(1 - zeta**2)) / (zeta * w0)
    assert np.all(np.abs(x[t >= ts] - amp) <= 0.02 * amp)
    assert np.any(np.abs(x[t < 0.5 * ts] - amp) > 0.02 * amp)


@pytest.mark.parametrize("ratio", [0.1, 1.0, 3.0])
def test_frequency_response_matches_transfer_function(ratio: float) -> None:
    dt = 1e-7
    f = ratio * F0
    w = 2 * math.pi * f
    n_settle = round(12.0 / (ZETA * 2 * math.pi * F0) / dt)  # transients down by e^-12
    n_fit = round(max(1, round(f * 0.01)) / f / dt)  # an integer number of periods
    k = np.arange(1, n_settle + n_fit + 1)
    # tick k holds its set-point over ((k-1) dt, k dt]: sample the sine mid-interval
    u = np.r_[0.0, np.sin(w * (k - 0.5) * dt)]
    x = plant_response(_resonant(), dt, u, x0_nm=0.0)[-n_fit:]
    t = k[-n_fit:] * dt
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    (a, b, _), *_ = np.linalg.lstsq(basis, x, rcond=None)
    amp = math.hypot(a, b)
    phase = math.atan2(b, a)
    h = 1.0 / complex(1 - ratio**2, 2 * ZETA * ratio)
    assert amp == pytest.approx(abs(h), rel=0.01)
    assert phase == pytest.approx(np.angle(h), abs=0.01)


def test_ideal_stage_is_exact() -> None:
    rng = np.random.default_rng(1)
    u = rng.uniform(-9e4, 9e4, 1000)
    for cfg in (PlantConfig(), PlantConfig.ideal(), PlantConfig(f0_hz=0.0)):
        assert np.array_equal(plant_response(cfg, 1e-4, u), u)
    res = _drive(PlantConfig(), 1e-4, u, -u)
    assert np.array_equal(res[:, 0], u) and np.array_equal(res[:, 1], -u)


def test_default_config_is_ideal_and_noiseless() -> None:
    c = PlantConfig()
    assert c == PlantConfig.ideal()
    assert c.is_ideal_dynamics and c.dac_bits == 0
    assert c.sensor_noise_nm == c.height_noise_nm == 0.0
    assert math.isinf(c.z_bandwidth_hz)
    assert c.hysteresis_alpha == 0.0 and c.creep_per_decade == 0.0
    assert (c.travel_min_nm, c.travel_max_nm) == (-1e5, 1e5)


def test_realistic_resonant_stage_rings_and_settles() -> None:
    c = PlantConfig.realistic()
    assert 300 <= c.f0_hz <= 10_000 and 0.01 <= c.damping_ratio <= 0.1
    x = plant_response(c, 1e-5, np.r_[0.0, np.full(20_000, 100.0)])
    assert x.max() > 100.0 + 0.5 * 100 * math.exp(-math.pi * c.damping_ratio)  # it overshoots
    assert abs(x[-1] - 100.0) <= c.dac_lsb_nm


# --------------------------------------------------------------------------------------
# command path: travel, DAC, NaN
# --------------------------------------------------------------------------------------
def test_dac_quantisation_step_is_range_over_two_to_the_bits() -> None:
    c = PlantConfig(dac_bits=16)
    lsb = (c.travel_max_nm - c.travel_min_nm) / 2**16
    assert c.dac_lsb_nm == lsb
    u = np.linspace(1000.0, 1000.0 + 50 * lsb, 5001)
    x = plant_response(c, 1e-4, u)
    levels = np.unique(x)
    np.testing.assert_allclose(np.diff(levels), lsb, rtol=1e-9)
    assert np.all(np.abs(x - u) <= 0.5 * lsb * (1 + 1e-12))
    np.testing.assert_allclose((levels - c.travel_min_nm) / lsb, np.round((levels + 1e5) / lsb))


def test_travel_clip() -> None:
    c = PlantConfig(travel_min_nm=-1000.0, travel_max_nm=2000.0)
    x = plant_response(c, 1e-4, np.array([0.0, 5000.0, -1e6, 1500.0, np.inf, -np.inf]))
    assert x.tolist() == [0.0, 2000.0, -1000.0, 1500.0, 2000.0, -1000.0]
    q = PlantConfig(travel_min_nm=0.0, travel_max_nm=1024.0, dac_bits=10)
    x = plant_response(q, 1e-4, np.array([0.0, 5000.0, -5.0]))
    assert x.tolist() == [0.0, 1023.0, 0.0]  # full scale is one LSB short of travel_max
    # the y axis is clipped alike
    res = _drive(c, 1e-4, [0.0, 0.0], [0.0, 9e9])
    assert res[1, 5] == 2000.0


def test_nan_set_point_holds_the_last_command() -> None:
    x = plant_response(PlantConfig(), 1e-4, np.array([0.0, 5.0, np.nan, np.nan, 7.0]))
    assert x.tolist() == [0.0, 5.0, 5.0, 5.0, 7.0]


# --------------------------------------------------------------------------------------
# noise (also: plant_step inside another compiled function)
# --------------------------------------------------------------------------------------
def test_sensor_and_height_noise_rms_inside_a_compiled_loop() -> None:
    n = 100_000
    c = PlantConfig(sensor_noise_nm=0.3, height_noise_nm=0.1)
    rng = np.random.default_rng(7)
    noise = rng.standard_normal((n, N_NOISE))
    xs = np.linspace(0.0, 500.0, n)
    res = _drive(c, 1e-4, xs, 2 * xs, noise=noise)
    assert np.all(res[:, 3] == 1.0)
    np.testing.assert_array_equal(res[:, 4], xs)  # the actual position carries no noise
    for col, truth, rms in ((0, xs, 0.3), (1, 2 * xs, 0.3), (2, 0.0, 0.1)):
        err = res[:, col] - truth
        assert np.sqrt(np.mean(err**2)) == pytest.approx(rms, rel=0.05)
    assert abs(np.corrcoef(res[:, 0] - xs, res[:, 1] - 2 * xs)[0, 1]) < 0.02


# --------------------------------------------------------------------------------------
# probe: z lag, actual position, off the sample
# --------------------------------------------------------------------------------------
def test_z_lag_reaches_63_percent_after_one_time_constant() -> None:
    fz = 1000.0
    n_tau = 50
    dt = 1.0 / (2 * math.pi * fz * n_tau)  # tau = 50 control periods
    c = PlantConfig(z_bandwidth_hz=fz)
    xs = np.r_[-10.0, -10.0, np.full(3 * n_tau, 10.0)]
    z = _drive(c, dt, xs, surface=BUMP)[:, 2]
    lo, hi = _h(-10.0), _h(10.0)
    assert z[0] == z[1] == lo  # the filter starts settled on the first height
    after = z[2:]  # after[k - 1]: k periods after the step
    expected = hi + (lo - hi) * np.exp(-np.arange(1, after.size + 1) / n_tau)
    np.testing.assert_allclose(after, expected, rtol=1e-12)
    f = after[n_tau - 1]
    assert (f - lo) / (hi - lo) == pytest.approx(1 - math.exp(-1), rel=1e-9)
    # no lag when the bandwidth is infinite
    z = _drive(PlantConfig(), dt, xs, surface=BUMP)[:, 2]
    assert z.tolist() == [lo, lo] + [hi] * (3 * n_tau)


def test_probe_reads_the_surface_at_the_actual_position() -> None:
    xs = np.r_[-50.0, np.full(200, 50.0)]
    res = _drive(_resonant(), 1e-5, xs, surface=BUMP)
    actual = res[:, 4]
    assert actual[1] < 0.0  # the lagging stage is still far from its set-point...
    np.testing.assert_allclose(res[:, 2], BUMP.height_nm(actual, res[:, 5]), rtol=0, atol=1e-12)
    assert abs(res[1, 2] - _h(50.0)) > 0.1  # ...so the probe does not read the set-point's height


def test_off_sample_returns_false_and_nan_height() -> None:
    surf = RadialSurface("gaussian", amplitude_nm=5.0, width_nm=30.0, half_width_nm=100.0)
    params, state = plant_arrays(PlantConfig(), 1e-4, 0.0, 0.0)
    out3 = np.empty(3)
    noise = np.zeros(N_NOISE)
    assert plant_step(state, params, 10.0, 0.0, noise, surf.kind, surf.data, surf.params, out3)
    assert out3[2] == pytest.approx(5.0 * math.exp(-0.5 * (10.0 / 30.0) ** 2))
    on = plant_step(state, params, 150.0, 20.0, noise, surf.kind, surf.data, surf.params, out3)
    assert on is False
    assert math.isnan(out3[2]) and out3[0] == 150.0 and out3[1] == 20.0
    assert plant_step(state, params, 0.0, 0.0, noise, surf.kind, surf.data, surf.params, out3)
    assert out3[2] == pytest.approx(5.0)
    # in a compiled loop, off the sample as well
    res = _drive(PlantConfig(), 1e-4, [0.0, 9e4, 0.0], surface=BUMP)
    assert res[:, 3].tolist() == [1.0, 0.0, 1.0] and math.isnan(res[1, 2])


def test_off_sample_is_decided_at_the_actual_position() -> None:
    # the set-point jumps off the sample for one tick; the slow stage never gets there
    c = PlantConfig(f0_hz=10.0, damping_ratio=0.7)
    res = _drive(c, 1e-4, [0.0, 9e4, 0.0], surface=BUMP)
    assert np.all(res[:, 3] == 1.0) and np.all(np.abs(res[:, 4]) < 5e4)
    # an ideal stage does get there
    res = _drive(PlantConfig(), 1e-4, [0.0, 9e4, 0.0], surface=BUMP)
    assert res[:, 3].tolist() == [1.0, 0.0, 1.0]


# --------------------------------------------------------------------------------------
# hysteresis and creep
# --------------------------------------------------------------------------------------
HYST = {"hysteresis_alpha": 0.3, "hysteresis_beta_per_nm": 2e-5, "hysteresis_gamma_per_nm": 2e-5}


def _triangle(amp: float, n: int, cycles: int) -> np.ndarray:
    up = np.linspace(-amp, amp, n)
    return np.concatenate([np.linspace(0.0, -amp, n // 2)] + [up, up[::-1]] * cycles)


def _loop_area(u: np.ndarray, x: np.ndarray) -> float:
    return float(np.sum(0.5 * (x[1:] + x[:-1]) * np.diff(u)))


def test_hysteresis_loop_has_area_and_none_without_it() -> None:
    amp, n = 20_000.0, 2000
    u = _triangle(amp, n, 3)
    last = slice(u.size - 2 * n, u.size)  # the last full cycle
    x_on = plant_response(PlantConfig(**HYST), 1e-4, u, x0_nm=0.0)
    x_off = plant_response(PlantConfig(), 1e-4, u, x0_nm=0.0)
    area_on = abs(_loop_area(u[last], x_on[last]))
    area_off = abs(_loop_area(u[last], x_off[last]))
    assert area_on > 0.02 * (2 * amp) ** 2
    assert area_off < 1e-9 * (2 * amp) ** 2
    # the descending branch lies above the ascending one (counter-clockwise loop in (u, x))
    up = x_on[u.size - 2 * n : u.size - n]
    down = x_on[u.size - n :][::-1]
    assert np.all(down[1:-1] > up[1:-1])


def test_realistic_hysteresis_loop_width_is_documented_range() -> None:
    c = PlantConfig.realistic(hysteresis=True)
    c = dataclasses.replace(c, f0_hz=math.inf, dac_bits=0)  # the static loop alone
    n = 2000
    u = 50_000.0 + _triangle(50_000.0, n, 4)  # the full 0..100 um travel
    x = plant_response(c, 1e-4, u, x0_nm=50_000.0)
    up = x[-2 * n : -n]
    down = x[-n:][::-1]
    width = np.max(down - up) / (x[-2 * n :].max() - x[-2 * n :].min())
    assert 0.10 <= width <= 0.15


def test_bouc_wen_update_is_exact_for_any_step_size() -> None:
    c = PlantConfig(**HYST)
    a, b = HYST["hysteresis_alpha"], HYST["hysteresis_beta_per_nm"]
    # first loading from h = 0 with beta = gamma: h(u) = a/(2b) (1 - exp(-2 b u))
    u = np.linspace(0.0, 60_000.0, 7)
    x = plant_response(c, 1e-4, u)
    np.testing.assert_allclose(x, u - a / (2 * b) * (1 - np.exp(-2 * b * u)), rtol=1e-12)
    # rate independence: one big step == many small ones, also across a reversal
    path = np.r_[0.0, 30_000.0, -10_000.0, 5_000.0]
    fine = np.concatenate(
        [np.linspace(p, q, 999, endpoint=False) for p, q in itertools.pairwise(path)]
    )
    x_fine = plant_response(c, 1e-4, np.r_[fine, path[-1]])
    x_coarse = plant_response(c, 1e-4, path)
    assert x_coarse[-1] == pytest.approx(x_fine[-1], rel=1e-10)
    # a Bouc-Wen state that crosses zero within one command step (gamma < beta)
    c2 = PlantConfig(hysteresis_alpha=0.3, hysteresis_beta_per_nm=2e-5, hysteresis_gamma_per_nm=0.0)
    fine = np.concatenate(
        [np.linspace(p, q, 4999, endpoint=False) for p, q in itertools.pairwise(path)]
    )
    x_fine = plant_response(c2, 1e-4, np.r_[fine, path[-1]])
    assert plant_response(c2, 1e-4, path)[-1] == pytest.approx(x_fine[-1], rel=1e-10)


def test_creep_makes_a_step_keep_drifting() -> None:
    g = 0.01
    c = PlantConfig(creep_per_decade=g, creep_tau_min_s=0.1, creep_decades=3)
    dt, step = 1e-3, 1000.0
    u = np.r_[0.0, np.full(200_000, step)]
    x = plant_response(c, dt, u)
    at = {t: x[round(t / dt)] for t in (dt, 0.1, 1.0, 10.0, 200.0)}
    assert at[dt] == pytest.approx(step * (1 - 3 * g))  # the immediate part of the step
    assert np.all(np.diff(x[1:]) >= 0)  # then a monotonic drift...
    for t0, t1 in ((0.1, 1.0), (1.0, 10.0)):  # ...of about g per decade
        assert 0.7 * g * step <= at[t1] - at[t0] <= 1.3 * g * step
    assert at[200.0] == pytest.approx(step, abs=1e-6)  # DC gain 1
    # without creep the step is complete at once
    x0 = plant_response(PlantConfig(), dt, u[:1000])
    assert np.all(x0[1:] == step)
    # a single slow pole: 1 - g e^{-t/tau}
    c1 = PlantConfig(creep_per_decade=0.05, creep_tau_min_s=2.0, creep_decades=1)
    x1 = plant_response(c1, 0.01, np.r_[0.0, np.full(1000, step)])
    t = np.arange(1001) * 0.01
    # the drive of tick k uses the filter state after k - 1 periods
    expect = step * (1 - 0.05 * np.exp(-(t - 0.01) / 2.0))
    np.testing.assert_allclose(x1[1:], expect[1:], rtol=1e-12)


# --------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "kw"),
    [
        ("f0_hz", {"f0_hz": -1.0}),
        ("f0_hz", {"f0_hz": math.nan}),
        ("f0_hz", {"f0_hz": "fast"}),
        ("damping_ratio", {"damping_ratio": 0.0}),
        ("damping_ratio", {"damping_ratio": math.inf}),
        ("travel_min_nm", {"travel_min_nm": -math.inf}),
        ("travel_max_nm", {"travel_min_nm": 10.0, "travel_max_nm": 10.0}),
        ("dac_bits", {"dac_bits": 1.5}),
        ("dac_bits", {"dac_bits": True}),
        ("dac_bits", {"dac_bits": -1}),
        ("dac_bits", {"dac_bits": 64}),
        ("sensor_noise_nm", {"sensor_noise_nm": -0.1}),
        ("height_noise_nm", {"height_noise_nm": math.inf}),
        ("z_bandwidth_hz", {"z_bandwidth_hz": 0.0}),
        ("hysteresis_alpha", {"hysteresis_alpha": 1.0}),
        ("hysteresis_beta_per_nm", {"hysteresis_alpha": 0.2}),
        ("hysteresis_gamma_per_nm", {**HYST, "hysteresis_gamma_per_nm": 3e-5}),
        ("hysteresis_gamma_per_nm", {**HYST, "hysteresis_gamma_per_nm": -2e-5}),
        ("creep_per_decade", {"creep_per_decade": 0.4, "creep_decades": 3}),
        ("creep_decades", {"creep_decades": 0}),
        ("creep_decades", {"creep_decades": 7}),
        ("creep_tau_min_s", {"creep_tau_min_s": 0.0}),
    ],
)
def test_config_validation_names_field_expected_and_given(field: str, kw: dict) -> None:
    with pytest.raises(ConfigError) as exc:
        PlantConfig(**kw)
    msg = str(exc.value)
    assert msg.startswith(field + ":") and "expected" in msg and "got" in msg


def test_config_is_frozen_and_json_round_trips() -> None:
    for c in (PlantConfig(), PlantConfig.realistic(hysteresis=True, creep=True)):
        d = c.to_dict()
        text = json.dumps(d, allow_nan=False)
        assert PlantConfig.from_dict(json.loads(text)) == c
    assert PlantConfig().to_dict()["f0_hz"] == "inf"
    with pytest.raises(dataclasses.FrozenInstanceError):
        PlantConfig().f0_hz = 5.0  # type: ignore[misc]
    with pytest.raises(ConfigError, match="unknown"):
        PlantConfig.from_dict({"f0": 1.0})
    with pytest.raises(TypeError):
        PlantConfig(1000.0)  # type: ignore[misc]  # keyword-only


def test_plant_arrays_layout_and_validation() -> None:
    params, state = plant_arrays(PlantConfig.realistic(), 1e-4, 12.0, 7.0)
    assert params.shape == (N_PARAMS,) and state.shape == (N_STATE,)
    assert params.dtype == state.dtype == np.float64
    lsb = PlantConfig.realistic().dac_lsb_nm
    assert abs(state[S_X] - 12.0) <= lsb / 2 and abs(state[S_Y] - 7.0) <= lsb / 2
    # a start outside the 0..100 um travel is clipped to it
    _, clipped = plant_arrays(PlantConfig.realistic(), 1e-4, -5.0, 2e5)
    assert clipped[S_X] == 0.0 and abs(clipped[S_Y] - 100_000.0) <= lsb
    with pytest.raises(ConfigError, match="dt_s"):
        plant_arrays(PlantConfig(), 0.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="x0_nm"):
        plant_arrays(PlantConfig(), 1e-4, math.nan, 0.0)


# --------------------------------------------------------------------------------------
# the users of the seam
# --------------------------------------------------------------------------------------
def test_direct_stage_runs_the_plant() -> None:
    surf = RadialSurface("gaussian", amplitude_nm=5.0, width_nm=30.0, half_width_nm=100.0)
    stage = DirectStage(surf, dt_s=1e-4, config=PlantConfig.realistic(), seed=3)
    readings = [stage.step(10.0 * k / 50, 0.0) for k in range(50)]
    assert all(isinstance(r, StageReading) and r.on_sample for r in readings)
    assert readings[-1].t_s == pytest.approx(50 * 1e-4)
    assert abs(readings[-1].x_nm - 9.8) < 5.0
    json.dumps(stage.describe(), allow_nan=False)
    # ideal default: readings are exact
    ideal = DirectStage(surf, dt_s=1e-4)
    r = ideal.step(20.0, -30.0)
    assert (r.x_nm, r.y_nm) == (20.0, -30.0)
    assert r.z_nm == pytest.approx(np.asarray(surf.height_nm(20.0, -30.0)).item())
    off = ideal.step(500.0, 0.0)
    assert not off.on_sample and math.isnan(off.z_nm)


def test_noise_stream_width_follows_n_noise() -> None:
    assert NoiseStream(0).take(4).shape == (4, N_NOISE)


# --------------------------------------------------------------------------------------
# sample drift (thermal drift, creep of the mount): invisible to the position sensors
# --------------------------------------------------------------------------------------
def test_drift_displacement_constant_velocity_turn_and_profile() -> None:
    t = np.linspace(0.0, 50.0, 501)
    dx, dy = drift_displacement_nm(PlantConfig(drift_nm_s=(0.3, -0.1)), t)
    np.testing.assert_allclose(dx, 0.3 * t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dy, -0.1 * t, rtol=0, atol=1e-12)
    # turning drift: constant speed, the velocity turns at w, a full turn comes back home
    w = 0.1
    c = PlantConfig(drift_nm_s=(0.5, 0.0), drift_turn_rad_s=w)
    tt = np.linspace(0.0, 2 * math.pi / w, 20001)
    dx, dy = drift_displacement_nm(c, tt)
    speed = np.hypot(np.diff(dx), np.diff(dy)) / np.diff(tt)
    np.testing.assert_allclose(speed, 0.5, rtol=1e-6)
    heading = np.unwrap(np.arctan2(np.diff(dy), np.diff(dx)))
    np.testing.assert_allclose(heading, w * 0.5 * (tt[1:] + tt[:-1]), atol=1e-6)
    assert math.hypot(dx[-1], dy[-1]) < 1e-9
    # radius of the drift circle: |v| / w
    np.testing.assert_allclose(np.hypot(dx, dy - 0.5 / w).max(), 0.5 / w, rtol=1e-9)
    # profile: linear between breakpoints, held outside, added to the velocity part
    prof = ((1.0, 0.0, 0.0), (3.0, 4.0, -2.0), (5.0, 4.0, 6.0))
    c = PlantConfig(drift_profile=prof)
    dx, dy = drift_displacement_nm(c, np.array([0.0, 1.0, 2.0, 3.0, 4.5, 5.0, 9.0]))
    np.testing.assert_allclose(dx, [0, 0, 2, 4, 4, 4, 4])
    np.testing.assert_allclose(dy, [0, 0, -1, -2, 4, 6, 6])
    both = PlantConfig(drift_nm_s=(1.0, 0.0), drift_profile=prof)
    bx, _ = drift_displacement_nm(both, np.array([2.0]))
    assert bx[0] == pytest.approx(2.0 + 2.0)
    assert drift_max_speed_nm_s(both) == pytest.approx(
        1.0 + 4.0
    )  # |v0| + fastest segment (8 nm / 2 s)


def test_drift_moves_the_sample_under_a_still_stage() -> None:
    """The stage stands still; the probe reads the surface at (x, y) - d(t); sensors read (x, y)."""
    surf = RadialSurface("gaussian", amplitude_nm=5.0, width_nm=20.0, half_width_nm=100.0)
    dt = 1e-3
    c = PlantConfig(drift_nm_s=(2.0, 1.0), drift_turn_rad_s=0.3)
    stage = DirectStage(surf, dt_s=dt, config=c, start_nm=(10.0, -5.0))
    readings = [stage.step(10.0, -5.0) for _ in range(3000)]
    t = np.array([r.t_s for r in readings])
    dx, dy = drift_displacement_nm(c, t)
    expect = surf.height_nm(10.0 - dx, -5.0 - dy)
    np.testing.assert_array_equal([r.z_nm for r in readings], expect)
    assert {(r.x_nm, r.y_nm) for r in readings} == {(10.0, -5.0)}
    assert stage.state[S_TICK] == 3000
    # the sample drifts off under the tip: off-sample is judged in the sample's frame
    far = PlantConfig(drift_nm_s=(-1e6, 0.0))  # 1 um in the first 1 ms tick
    assert not DirectStage(surf, dt_s=dt, config=far).step(0.0, 0.0).on_sample


def test_no_drift_leaves_the_plant_untouched() -> None:
    params, _ = plant_arrays(PlantConfig(drift_turn_rad_s=0.2), 1e-4, 0.0, 0.0)
    assert params[P_DRIFT_ON] == 0.0 and params.shape == (N_PARAMS,)
    p2, _ = plant_arrays(PlantConfig(drift_profile=((0.0, 1.0, 0.0),)), 1e-4, 0.0, 0.0)
    assert p2[P_DRIFT_ON] == 1.0  # a constant offset is a displacement too
    surf = RadialSurface("gaussian", amplitude_nm=5.0, width_nm=20.0, half_width_nm=100.0)
    a = DirectStage(surf, dt_s=1e-4, config=PlantConfig.realistic(), seed=1)
    b = DirectStage(
        surf,
        dt_s=1e-4,
        config=dataclasses.replace(PlantConfig.realistic(), drift_turn_rad_s=1.0),
        seed=1,
    )
    ra = [a.step(0.1 * k, 0.0) for k in range(200)]
    rb = [b.step(0.1 * k, 0.0) for k in range(200)]
    assert ra == rb


@pytest.mark.parametrize(
    ("field", "kw"),
    [
        ("drift_nm_s", {"drift_nm_s": (1.0,)}),
        ("drift_nm_s[1]", {"drift_nm_s": (1.0, math.inf)}),
        ("drift_turn_rad_s", {"drift_turn_rad_s": math.nan}),
        ("drift_profile[1]", {"drift_profile": ((0.0, 0.0, 0.0), (0.0, 1.0, 1.0))}),
        ("drift_profile[0]", {"drift_profile": ((-1.0, 0.0, 0.0),)}),
        ("drift_profile[0]", {"drift_profile": ((0.0, 1.0),)}),
        ("drift_profile", {"drift_profile": tuple((float(k), 0.0, 0.0) for k in range(65))}),
    ],
)
def test_drift_validation_names_field(field: str, kw: dict) -> None:
    with pytest.raises(ConfigError) as exc:
        PlantConfig(**kw)
    msg = str(exc.value)
    assert msg.startswith(field + ":") and "expected" in msg and "got" in msg


def test_drift_profile_files_and_json_round_trip(tmp_path) -> None:
    csv = tmp_path / "drift.csv"
    csv.write_text("# measured on the AFM\nt_s,dx_nm,dy_nm\n0, 0, 0\n60, 3.5, -1\n120, 5, -1.5\n")
    prof = load_drift_profile(csv)
    assert prof == ((0.0, 0.0, 0.0), (60.0, 3.5, -1.0), (120.0, 5.0, -1.5))
    js = tmp_path / "drift.json"
    js.write_text(json.dumps({"t_s": [0, 60, 120], "dx_nm": [0, 3.5, 5], "dy_nm": [0, -1, -1.5]}))
    assert load_drift_profile(js) == prof
    c = PlantConfig(drift_nm_s=(0.1, 0.2), drift_turn_rad_s=0.01, drift_profile=prof)
    assert PlantConfig.from_dict(json.loads(json.dumps(c.to_dict(), allow_nan=False))) == c
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,dx_nm,dy_nm\n0,0,0\n1,2\n")
    with pytest.raises(ConfigError, match=r"bad.csv, line 3: expected three numbers"):
        load_drift_profile(bad)
    bad.write_text("0,0,0\n0,1,1\n")
    with pytest.raises(ConfigError, match=r"bad.csv: drift_profile\[1\]: expected a time > 0.0"):
        load_drift_profile(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_drift_profile(tmp_path / "missing.csv")
    (tmp_path / "k.json").write_text('{"t_s": [0, 1]}')
    with pytest.raises(ConfigError, match="expected keys t_s, dx_nm, dy_nm"):
        load_drift_profile(tmp_path / "k.json")
