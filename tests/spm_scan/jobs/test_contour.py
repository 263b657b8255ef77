"""Isoline following (our law): stability conditions, exact circles, closure, CAN, CLI."""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest

from instruments.direct import DirectStage
from instruments.factory import StageConfig, open_stage
from instruments.sim import PlantConfig
from spm_scan.base.errors import ConfigError
from spm_scan.base.geometry import polygon_area_nm2, polyline_length_nm
from spm_scan.cli import main
from spm_scan.control.isoline import (
    ContourConfig,
    check_isoline_gains,
    isoline_bandwidth_rad_s,
    isoline_gains,
)
from spm_scan.engine.contour import ContourPlanner, feature_level
from spm_scan.engine.runner import MemorySink, StopRules, run_scan
from spm_scan.jobs.contour import contour_errors
from spm_scan.records.scan import read_scan
from spm_scan.sample.surface import RadialSurface
from spm_scan.sample.truth import true_contour

A, W = 50.0, 30.0  # Gaussian bump: height a exp(-r^2 / (2 w^2)), nm
V, DT = 200.0, 1e-3


def _config(level: float, surf_r: float, **kw) -> ContourConfig:
    return ContourConfig(
        level_nm=level,
        bandwidth_rad_s=isoline_bandwidth_rad_s(V, 1.0 / surf_r, DT),
        approach_k1_rad_s=20.0,
        approach_k2_s_nm=0.05,
        speed_nm_s=V,
        dt_s=DT,
        **kw,
    )


def _trace(surf, cfg, start, *, plant=None, stage=None, heading=2.0):
    planner = ContourPlanner(
        cfg, start_nm=start, heading_rad=heading, close_radius_nm=2.0, polyline_step_nm=1.0
    )
    mem = MemorySink()
    if stage is None:
        stage = DirectStage(surf, dt_s=DT, config=plant or PlantConfig(), seed=3, start_nm=start)
    res = run_scan(
        planner, stage, StopRules(max_path_nm=5e4, stop_on_lock=False), step_nm=V * DT, sinks=(mem,)
    )
    return planner.result(), res, mem.rows, planner


# ---------------------------------------------------------------------------------------
# the law's conditions (pure)
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("sigma, wn", [(0.1, 5.0), (1.0, 40.0), (3.0, 12.0)])
def test_gains_place_a_triple_pole_and_meet_routh_hurwitz(sigma, wn):
    kp, kd, ki = isoline_gains(sigma, V, wn)
    poles = np.roots([1.0, V * sigma * kd, V * sigma * kp, V * sigma * ki])
    np.testing.assert_allclose(poles.real, -wn, rtol=1e-3)
    assert np.abs(poles.imag).max() < 1e-2 * wn
    eta = wn / (4 * V)  # the default bandwidth rule wn = 4 V eta
    assert check_isoline_gains(kp, kd, ki, sigma=sigma, eta=eta, speed_nm_s=V) == ()
    # steeper than designed: still stable (the bound tightens only as M falls)
    assert check_isoline_gains(kp, kd, ki, sigma=3 * sigma, eta=eta, speed_nm_s=V) == ()


def test_bandwidth_rule_and_its_caps():
    assert isoline_bandwidth_rad_s(V, 0.01, DT) == pytest.approx(4 * V * 0.01)
    assert isoline_bandwidth_rad_s(V, 10.0, DT) == pytest.approx(0.05 / DT)  # sampling cap
    assert isoline_bandwidth_rad_s(V, 0.1, DT, 0.01) == pytest.approx(25.0)  # estimator-lag cap


def test_conditions_name_what_fails():
    kp, kd, ki = isoline_gains(0.5, V, 20.0)
    (msg,) = check_isoline_gains(kp, kd, 100 * ki, sigma=0.5, eta=0.01, speed_nm_s=V)
    assert "Routh-Hurwitz" in msg
    assert any(
        "kd" in m for m in check_isoline_gains(kp, kd, ki, sigma=0.5, eta=10.0, speed_nm_s=V)
    )
    (flat,) = check_isoline_gains(kp, kd, ki, sigma=0.0, eta=0.01, speed_nm_s=V)
    assert flat.startswith("Assumption violated")


def test_config_validation_names_the_field():
    with pytest.raises(ConfigError, match="side"):
        _config(25.0, 30.0, side=0)
    with pytest.raises(ConfigError, match="slope_fraction"):
        _config(25.0, 30.0, slope_fraction=1.5)
    with pytest.raises(ConfigError, match="bandwidth_rad_s"):
        ContourConfig(
            level_nm=1.0,
            bandwidth_rad_s=500.0,
            approach_k1_rad_s=20.0,
            approach_k2_s_nm=0.05,
            speed_nm_s=V,
            dt_s=DT,
        )


def test_shoelace_and_length_of_a_square():
    x, y = np.array([0.0, 2.0, 2.0, 0.0]), np.array([0.0, 0.0, 3.0, 3.0])
    assert polygon_area_nm2(x, y) == 6.0 and polygon_area_nm2(x[::-1], y[::-1]) == 6.0
    assert polyline_length_nm(x, y, closed=True) == 10.0
    assert polyline_length_nm(x, y, closed=False) == 7.0


def test_feature_level_from_measured_heights():
    z = np.r_[np.full(50, 2.0), np.linspace(2, 12, 100), np.full(50, 12.0)]
    base, peak, level = feature_level(z + 0.0, 0.5)
    assert (base, peak) == pytest.approx((2.0, 12.0)) and level == pytest.approx(7.0)
    with pytest.raises(ConfigError, match="fraction"):
        feature_level(z, 1.0)


# ---------------------------------------------------------------------------------------
# exact circles: Gaussian and cone fields
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("level", [10.0, 25.0, 40.0])
def test_gaussian_circle_closes_with_bounded_level_error(level):
    surf = RadialSurface("gaussian", amplitude_nm=A, width_nm=W, half_width_nm=200.0)
    r = W * math.sqrt(2 * math.log(A / level))  # the contour's exact radius
    c, res, rows, _ = _trace(surf, _config(level, r), (r + 25.0, 0.0))
    assert c.closed and res.stop == "path-complete"
    assert c.closure_gap_nm < 2.0
    # after the settling transient the error is small and bounded (ideal plant)
    assert abs(c.level_error_mean_nm) < 0.02 and c.level_error_max_nm < 0.2
    radii = np.hypot(
        rows[c.loop_rows[0] : c.loop_rows[1], 3], rows[c.loop_rows[0] : c.loop_rows[1], 4]
    )
    assert np.abs(radii - r).max() < 0.3
    assert c.length_nm == pytest.approx(2 * math.pi * r, rel=3e-3)
    assert c.area_nm2 == pytest.approx(math.pi * r * r, rel=3e-3)
    # the heading turned one whole loop (counter-clockwise: higher side on the left)
    loop = rows[c.loop_rows[0] : c.loop_rows[1], 6]
    assert loop[-1] - loop[0] == pytest.approx(2 * math.pi, abs=0.2)


def test_set_points_are_sent_as_the_dac_values_like_the_climb():
    """The contour sends the DAC's value of its set-point (what the stage executes), so the
    recorded x_set, y_set lie on the DAC grid; unquantised, they are off it."""
    from instruments.factory import fit_travel

    surf = RadialSurface("gaussian", amplitude_nm=A, width_nm=W, half_width_nm=200.0)
    plant = fit_travel(PlantConfig.realistic(), surf.bounds_nm)
    lsb, zero = plant.dac_lsb_nm, plant.travel_min_nm
    r = W * math.sqrt(2 * math.log(A / 25.0))
    start, cfg = (r + 25.0, 0.0), _config(25.0, r)
    off = []
    for dac in (0.0, lsb):
        planner = ContourPlanner(
            cfg, start_nm=start, heading_rad=2.0, close_radius_nm=2.0, polyline_step_nm=1.0,
            dac_lsb_nm=dac, dac_zero_nm=zero,
        )  # fmt: skip
        mem = MemorySink()
        stage = DirectStage(surf, dt_s=DT, config=plant, seed=3, start_nm=start)
        run_scan(
            planner,
            stage,
            StopRules(max_path_nm=3e3, stop_on_lock=False),
            step_nm=V * DT,
            sinks=(mem,),
        )
        codes = (mem.rows[:, 1:3] - zero) / lsb
        off.append(float(np.abs(codes - np.rint(codes)).max()))
        assert planner.result().closed
    assert off[0] > 0.1 and off[1] < 1e-6


def test_right_side_goes_clockwise():
    surf = RadialSurface("gaussian", amplitude_nm=A, width_nm=W, half_width_nm=200.0)
    r = W * math.sqrt(2 * math.log(2.0))
    c, _, rows, _ = _trace(surf, _config(25.0, r, side=-1), (r + 25.0, 0.0))
    loop = rows[c.loop_rows[0] : c.loop_rows[1], 6]
    assert c.closed and loop[-1] - loop[0] == pytest.approx(-2 * math.pi, abs=0.2)


def test_a_pit_is_traced_clockwise_with_the_higher_ground_on_the_left():
    surf = RadialSurface("gaussian", amplitude_nm=-A, width_nm=W, half_width_nm=200.0)
    r = W * math.sqrt(2 * math.log(2.0))
    c, _, rows, _ = _trace(surf, _config(-25.0, r), (r + 25.0, 0.0))  # starts above: descends
    loop = rows[c.loop_rows[0] : c.loop_rows[1], 6]
    assert c.closed and loop[-1] - loop[0] == pytest.approx(-2 * math.pi, abs=0.2)
    assert c.area_nm2 == pytest.approx(math.pi * r * r, rel=3e-3)


def test_cone_with_noise_and_z_lag_keeps_the_level():
    # S = -a r: |grad S| = a everywhere, isolines are circles of curvature 1/r
    surf = RadialSurface("cone", amplitude_nm=0.5, half_width_nm=200.0)
    r0 = 60.0
    plant = PlantConfig(height_noise_nm=0.2, sensor_noise_nm=0.05, z_bandwidth_hz=2000.0)
    cfg = _config(-0.5 * r0, r0, estimator_tau_s=2e-3)
    c, *_ = _trace(surf, cfg, (20.0, 10.0), plant=plant)
    assert c.closed
    assert abs(c.level_error_mean_nm) < 0.1
    assert c.level_error_rms_nm < 0.35  # the height noise alone is 0.2 nm rms
    assert c.area_nm2 == pytest.approx(math.pi * r0 * r0, rel=0.02)
    assert c.length_nm == pytest.approx(2 * math.pi * r0, rel=0.02)
    # the designed slope is within a factor 2 of the true one (0.5), times the 0.5 margin
    assert 0.5 * 0.5 / 2 < c.slope < 0.5 * 0.5 * 2


def test_truth_from_find_contours_matches_the_analytic_circle():
    surf = RadialSurface("gaussian", amplitude_nm=A, width_nm=W, half_width_nm=200.0)
    r = W * math.sqrt(2 * math.log(2.0))
    c, *_ = _trace(surf, _config(25.0, r), (r + 25.0, 0.0))
    truth = true_contour(surf, 25.0, c.x_nm, c.y_nm, step_nm=0.5, margin_nm=10.0)
    assert truth is not None and truth.closed
    np.testing.assert_allclose(np.hypot(truth.x_nm, truth.y_nm), r, atol=0.01)
    e = contour_errors(c, truth, resolution_nm=0.1)
    assert e["hausdorff_nm"] < 0.3 and abs(e["area_error"]) < 3e-3 and abs(e["length_error"]) < 3e-3


def test_an_open_contour_leaving_the_sample_is_reported_open():
    # a wide cone whose apex is outside the top-right corner's view: its contour through
    # (-40, -300) nm runs up-left and leaves the sample at its top edge (y = 100 nm)
    surf = RadialSurface(
        "cone", amplitude_nm=0.5, centre_nm=(-3000.0, -2900.0), half_width_nm=3000.0
    )
    level = float(surf.height_nm(-40.0, -300.0))
    c, res, _, _ = _trace(surf, _config(level, 1000.0), (-20.0, -300.0), heading=0.0)
    assert res.stop == "left-sample" and not c.closed and c.reached
    assert math.isnan(c.area_nm2) and c.length_nm > 50.0


def test_over_a_can_virtual_stage_as_direct():
    """Same law over a real python-can virtual bus.  The CAN frames carry positions and
    heights in 1 pm quanta, so the first rows agree within a few quanta (5 pm) and the
    closed loops within 0.5 % in length and area."""
    surf = RadialSurface("gaussian", amplitude_nm=A, width_nm=W, half_width_nm=200.0)
    r = W * math.sqrt(2 * math.log(2.0))
    cfg = _config(25.0, r)
    start = (r + 25.0, 0.0)
    direct, _, rows_d, _ = _trace(surf, cfg, start)
    with open_stage(StageConfig(kind="can"), surface=surf, dt_s=DT, seed=3, start_nm=start) as st:
        can, _, rows_c, _ = _trace(surf, cfg, start, stage=st)
    assert can.closed and direct.closed
    n = 200
    np.testing.assert_allclose(rows_c[:n, 3:6], rows_d[:n, 3:6], atol=5e-3)
    assert can.area_nm2 == pytest.approx(direct.area_nm2, rel=5e-3)
    assert can.length_nm == pytest.approx(direct.length_nm, rel=5e-3)


# ---------------------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------------------
@pytest.fixture
def bump(tmp_path):
    """A 128x128 image (pixel 2 nm) with one Gaussian bump (a = 40 nm, w = 20 nm) at (90, 90) nm,
    flat elsewhere."""
    px = 2.0
    c = (np.arange(128) + 0.5) * px
    xx, yy = np.meshgrid(c, c)
    h = 40.0 * np.exp(-((xx - 90.0) ** 2 + (yy - 90.0) ** 2) / (2 * 20.0**2))
    p = tmp_path / "bump.npy"
    np.save(p, h)
    return str(p)


def _cli(image):
    """The contour command on the raw image (no levelling: heights are the analytic ones)."""
    return ["contour", image, "--pixel-size-nm", "2", "--level", "none", "--align-rows", "none"]


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_cli_traces_and_records_the_contour(bump, tmp_path, capsys):
    out = tmp_path / "c.h5"
    rc, text, err = _run(
        capsys,
        *_cli(bump),
        "--start",
        "130",
        "90",
        "--level-nm",
        "20",
        "--out",
        str(out),
        "--plant",
        "ideal",
        "--figures",
        str(tmp_path / "fig"),
    )
    assert rc == 0, err
    assert "closed" in text
    r = 20.0 * math.sqrt(2 * math.log(2.0))
    with h5py.File(out, "r") as f:
        g = f["entry/contour"]
        assert int(g["closed"][()]) == 1
        assert g["x_nm"].shape == g["y_nm"].shape and g["x_nm"].shape[0] > 20
        assert float(g["area_nm2"][()]) == pytest.approx(math.pi * r * r, rel=0.01)
        assert float(g["length_nm"][()]) == pytest.approx(2 * math.pi * r, rel=0.01)
        assert float(g["level_error_rms_nm"][()]) < 0.2
        assert f["entry/samples/x_nm"].shape[0] > 0
    rec = read_scan(out)
    assert rec.exit_status == "success" and rec.complete
    assert (tmp_path / "fig" / "contour.png").stat().st_size > 0


def test_cli_fraction_climbs_then_reports_feature_size(bump, tmp_path, capsys):
    rc, text, err = _run(
        capsys,
        *_cli(bump),
        "--start",
        "140",
        "90",
        "--fraction",
        "0.5",
        "--out",
        str(tmp_path / "f.h5"),
        "--plant",
        "ideal",
        "--json",
    )
    assert rc == 0, err
    import json

    d = json.loads(text)
    f = d["feature"]
    # base and peak come from the climb's measured heights (the start is at 40 exp(-3.1) nm)
    # the peak is the top of the lock orbit (radius 1 px = 2 nm): slightly below the apex
    assert 39.0 < f["peak_nm"] <= 40.0
    assert f["base_nm"] == pytest.approx(40.0 * math.exp(-(50.0**2) / 800.0), abs=0.5)
    r = 20.0 * math.sqrt(2 * math.log(40.0 / f["level_nm"]))  # exact radius at that level
    assert f["equivalent_diameter_nm"] == pytest.approx(2 * r, rel=0.01)
    assert d["contour"]["closed"] is True


@pytest.mark.parametrize(
    "args, match",
    [
        (["--start", "130", "90", "--level-nm", "99"], "outside the sample's height range"),
        (["--start", "9999", "90", "--level-nm", "20"], "outside the sample"),
        (["--start", "20", "230", "--level-nm", "20"], "Assumption violated"),
    ],
)
def test_cli_errors_are_one_line_exit_2(bump, tmp_path, capsys, args, match):
    rc, _, err = _run(capsys, *_cli(bump), *args, "--out", str(tmp_path / "e.h5"))
    assert rc == 2 and match in err and len(err.strip().splitlines()) == 1


def test_cli_level_and_fraction_are_exclusive(bump, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(
            [
                *_cli(bump),
                "--start",
                "130",
                "90",
                "--level-nm",
                "20",
                "--fraction",
                "0.5",
                "--out",
                str(tmp_path / "x.h5"),
            ]
        )
    assert e.value.code == 2
