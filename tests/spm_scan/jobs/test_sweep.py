"""Gain/noise sweeps through the batch engine."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import h5py
import numpy as np
import pytest

from spm_scan.base.errors import ConfigError
from spm_scan.base.stats import bootstrap_median_ci, wilson_interval
from spm_scan.cli import main
from spm_scan.jobs.climb import ClimbSettings
from spm_scan.jobs.sweep import CLIMB_COLUMNS, SweepConfig, parse_param, run_sweep
from spm_scan.records.sweep import read_sweep
from spm_scan.reports.sweep import format_sweep_table, sweep_figure
from spm_scan.sample.levelling import Preprocessing
from spm_scan.sample.readers.gsf import write_gsf
from spm_scan.sample.spec import SampleSpec
from tests.conftest import particle_image

TARGETS = {
    "prominence_nm": 10.0,
    "border_px": 6,
    "climb": ClimbSettings(speed_nm_s=250.0),
    "seed": 1,
}


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep") / "particles.gsf"
    write_gsf(path, particle_image())
    return SampleSpec(path=str(path), preprocessing=Preprocessing())


@pytest.fixture(scope="module")
def swept(sample, tmp_path_factory):
    """2 x 2 grid, 6 climbs per point, batches of 5 (points straddle batches)."""
    out = tmp_path_factory.mktemp("sweep-out") / "sweep.h5"
    cfg = SweepConfig(
        grid=(("noise_nm", (0.05, 2.0)), ("k1_scale", (1.0, 0.2))),
        seeds_per_point=6,
        batch_size=5,
        max_path_nm=4000.0,
        **TARGETS,
    )
    return cfg, run_sweep(sample, cfg, str(out)), out


def test_parse_param_lists_ranges_log_and_aliases():
    assert parse_param("k1=10,20,40") == ("k1_rad_s", (10.0, 20.0, 40.0))
    assert parse_param("noise_nm=0:1:3") == ("noise_nm", (0.0, 0.5, 1.0))
    name, v = parse_param("k2=log:0.01:1:3")
    assert name == "k2_s_nm"
    np.testing.assert_allclose(v, (0.01, 0.1, 1.0))
    assert parse_param(" Speed = 500 ") == ("speed_nm_s", (500.0,))
    assert parse_param("tau=0,0.002") == ("tau_s", (0.0, 0.002))


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("k1", "NAME=VALUES"),
        ("gain=1", "unknown parameter"),
        ("k1=", "no values"),
        ("k1=1,x", "k1_rad_s: expected a number, got 'x'"),
        ("k1=0,1", "k1_rad_s: expected values > 0"),
        ("noise_nm=-1", "noise_nm: expected values >= 0"),
        ("k2=1:2:0", "k2_s_nm: expected an integer count >= 1"),
        ("k2=1:2:2.5", "k2_s_nm: expected an integer count >= 1"),
        ("k2=log:0:1:3", "log spacing needs START and STOP > 0"),
        ("k2=log:1:3", "log:START:STOP:COUNT"),
        ("k2=1:2", "START:STOP:COUNT"),
        ("k1=5,5", "repeated value"),
        ("k1=nan", "k1_rad_s: expected values > 0"),
    ],
)
def test_parse_param_errors_name_the_parameter(text, says):
    with pytest.raises(ConfigError, match=says.replace("(", r"\(").replace("+", r"\+")):
        parse_param(text)


def test_config_rejects_conflicts():
    with pytest.raises(ConfigError, match="given more than once"):
        SweepConfig(grid=(("k1_rad_s", (1.0,)), ("k1_rad_s", (2.0,))))
    with pytest.raises(ConfigError, match="k1_rad_s and k1_scale"):
        SweepConfig(grid=(("k1_rad_s", (1.0,)), ("k1_scale", (2.0,))))
    with pytest.raises(ConfigError, match="seeds_per_point: expected an integer >= 1, got 0"):
        SweepConfig(seeds_per_point=0)
    assert SweepConfig().points() == [{}]  # no grid: one point at the defaults
    pts = SweepConfig(grid=(("k1_rad_s", (1.0, 2.0)), ("noise_nm", (0.0, 0.1, 0.2)))).points()
    assert len(pts) == 6 and pts[1] == {"k1_rad_s": 1.0, "noise_nm": 0.1}


def test_intervals():
    lo, hi = wilson_interval(5, 10)
    assert math.isclose(lo, 0.2366, abs_tol=1e-4) and math.isclose(hi, 0.7634, abs_tol=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and math.isclose(hi, 0.2775, abs_tol=1e-4)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    rng = np.random.default_rng(0)
    v = rng.lognormal(size=200)
    lo, hi = bootstrap_median_ci(v, rng)
    assert lo < np.median(v) < hi and hi - lo < 0.5
    assert all(math.isnan(x) for x in bootstrap_median_ci(np.array([np.nan]), rng))


def test_noise_and_a_larger_orbit_cost_what_the_design_predicts(swept):
    _, res, _ = swept
    p = res.points
    at = {(p["noise_nm"][i], p["k1_scale"][i]): i for i in range(p["point"].size)}
    quiet, noisy, wide = at[(0.05, 1.0)], at[(2.0, 1.0)], at[(0.05, 0.2)]
    # gains designed from the probe, little noise: every climb locks, to a small fraction of a px
    assert p["lock_rate"][quiet] == 1.0
    assert p["error_px_median"][quiet] < 0.05
    # 2 nm of height noise (3-8 % of the particles' heights): the design caps the heading
    # jitter, so the climbs still lock, and the error grows with the noise
    assert p["lock_rate"][noisy] >= 5 / 6
    assert p["error_nm_median"][noisy] > 2 * p["error_nm_median"][quiet]
    # a 5x larger orbit (K1 / 5): the lock takes longer to reach
    assert p["path_to_lock_nm_median"][wide] > 2 * p["path_to_lock_nm_median"][quiet]
    # the noise-aware K2 is far below Theorem 1's bound for the weakest slope of the region
    # around the seed (Theorem 1 is sufficient, not necessary): the check says so
    assert p["theorem1_ok_fraction"][quiet] < 0.5
    assert p["path_to_lock_nm_median_lo"][quiet] <= p["path_to_lock_nm_median"][quiet]


def test_output_layout_and_streamed_rows(swept):
    cfg, res, out = swept
    with h5py.File(out, "r") as f:
        assert f["entry"].attrs["NX_class"] == "NXentry"
        assert f["entry/sweep/climbs/n_committed"][()] == 24
        assert f["entry/sweep/climbs/error_nm"].attrs["units"] == "nm"
        assert f["entry/sweep/climbs/error_nm"].maxshape == (None,)
        assert f["entry/sample/pixel_size_nm"][()] == 10.0
    d = read_sweep(out)
    assert d["params"] == ["noise_nm", "k1_scale"]
    np.testing.assert_array_equal(d["grid"]["noise_nm"], [0.05, 2.0])
    c = d["climbs"]
    assert set(CLIMB_COLUMNS) <= set(c) and c["point"].size == 24
    assert d["totals"]["n_climbs"] == 24 and d["totals"]["ticks"] == c["samples"].sum()
    config = json.loads(d["config_json"])
    assert config["sweep"]["grid"] == {"noise_nm": [0.05, 2.0], "k1_scale": [1.0, 0.2]}
    assert len(config["targets"]) == 3
    # every point ran the same seeds (common random numbers)
    seeds = c["seed_x_nm"].reshape(4, 6)
    assert (seeds == seeds[0]).all()
    # the per-point table is its climbs' statistics, rows streamed across batches of 5
    for i in range(4):
        sel = c["point"] == i
        assert d["points"]["lock_rate"][i] == c["locked"][sel].mean()
        locked = sel & c["locked"].astype(bool)
        if locked.any():
            assert d["points"]["error_nm_median"][i] == np.median(c["error_nm"][locked])
    assert set(np.unique(c["stop"])) <= {"lock", "budget", "left-sample"}
    # seeds lie within the radius of their target; errors are to the nearest target
    t = config["targets"]
    for k in range(6):
        f = t[int(c["feature"][k])]
        assert (
            math.hypot(c["seed_x_nm"][k] - f["x_nm"], c["seed_y_nm"][k] - f["y_nm"]) <= 30.0 + 1e-9
        )
    lines = format_sweep_table(res.points, list(cfg.names))
    assert len(lines) == 5 and "noise_nm" in lines[0]


def test_figures_for_zero_one_and_two_parameters(swept, sample, tmp_path):
    _, _, out = swept
    assert sweep_figure(read_sweep(out), tmp_path / "two.png", title="t").stat().st_size > 10_000
    one = SweepConfig(
        grid=(("speed_nm_s", (250.0, 500.0)),),
        seeds_per_point=3,
        **{k: v for k, v in TARGETS.items() if k != "climb"},
    )
    run_sweep(sample, one, str(tmp_path / "one.h5"))
    assert sweep_figure(read_sweep(tmp_path / "one.h5"), tmp_path / "one.png").exists()
    none = SweepConfig(seeds_per_point=3, **TARGETS)
    r = run_sweep(sample, none, str(tmp_path / "none.h5"))
    assert r.points["point"].size == 1 and r.points["climbs"][0] == 3
    assert sweep_figure(read_sweep(tmp_path / "none.h5"), tmp_path / "none.png").exists()
    with pytest.raises(Exception, match="exists; pass --overwrite"):
        run_sweep(sample, none, str(tmp_path / "none.h5"))


def test_cli_exit_codes(sample, tmp_path, capsys):
    out = tmp_path / "s.h5"
    common = ["--level", "none", "--prominence-nm", "10", "--speed-nm-s", "250"]
    args = ["--param", "k1_scale=1,0.5", "--seeds", "2", "--figures", str(tmp_path / "figs")]
    assert main(["sweep", sample.path, "--out", str(out), "--json", *args, *common]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["climbs"] == 4 and len(d["points"]) == 2 and d["params"] == ["k1_scale"]
    assert (tmp_path / "figs" / "s.png").exists()
    assert main(["sweep", sample.path, "--out", str(out), "--overwrite", *args, *common]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:2] == ["k1_scale", "locked"] and len(table) >= 4
    for bad, says in (
        (["--param", "k1=a"], "k1_rad_s: expected a number, got 'a'"),
        (["--param", "nope=1"], "unknown parameter"),
        (["--param", "k1=1", "--param", "k1=2"], "given more than once"),
        ([], "exists; pass --overwrite"),
    ):
        again = ["--overwrite"] if bad else []  # the paths are checked first
        assert main(["sweep", sample.path, "--out", str(out), *bad, *again, *common]) == 2
        err = capsys.readouterr().err
        assert says in err and len(err.strip().splitlines()) == 1, err
    with pytest.raises(SystemExit) as exc:
        main(["sweep", sample.path, "--seeds", "0", "--out", str(out)])
    assert exc.value.code == 2 and "--seeds" in capsys.readouterr().err


def test_three_parameters_one_row_per_extra_value(sample, tmp_path):
    cfg = SweepConfig(
        grid=(("k1_scale", (1.0, 0.5)), ("k2_scale", (1.0,)), ("noise_nm", (0.05, 0.1))),
        seeds_per_point=1,
        max_path_nm=1500.0,
        **TARGETS,
    )
    run_sweep(sample, cfg, str(tmp_path / "three.h5"))
    d = read_sweep(tmp_path / "three.h5")
    assert d["points"]["point"].size == 4
    assert sweep_figure(d, tmp_path / "three.png").exists()
    many = SweepConfig(grid=(("k1_scale", (1.0,)), ("k2_scale", (1.0,)), ("tau_s", range_(7))))
    assert len(many.points()) == 7  # 7 extra values: too many rows for one figure
    d["params"], d["points"] = (
        list(many.names),
        {
            "point": np.arange(7.0),
            "tau_s": np.arange(7.0),
            "k1_scale": np.ones(7),
            "k2_scale": np.ones(7),
        },
    )
    assert sweep_figure(d, tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()


def range_(n):
    return tuple(0.001 * k for k in range(n))


def test_memory_is_bounded_by_the_batch(sample, tmp_path, monkeypatch):
    """No engine call gets more than batch_size climbs, and points finish as they complete."""
    import spm_scan.jobs.sweep as sweep_mod

    sizes = []
    real = sweep_mod.run_climbs

    def spy(planners, stages, rules):
        sizes.append(len(planners))
        return real(planners, stages, rules)

    monkeypatch.setattr(sweep_mod, "run_climbs", spy)
    cfg = SweepConfig(
        grid=(("k1_scale", (1.0, 0.8, 0.6)),),
        seeds_per_point=3,
        batch_size=4,
        max_path_nm=1500.0,
        **TARGETS,
    )
    res = run_sweep(sample, cfg, str(tmp_path / "b.h5"))
    assert sizes == [4, 4, 1] and res.climbs == 9
    assert read_sweep(tmp_path / "b.h5")["points"]["point"].tolist() == [0.0, 1.0, 2.0]


def test_grid_points_times_seeds_is_capped_before_any_work(sample, tmp_path, capsys, monkeypatch):
    """10^8 grid points ran until killed, silently; now one line, exit 2, nothing loaded."""
    import spm_scan.jobs.sweep as sweep_mod

    def no_work(*a, **k):
        raise AssertionError("the sweep started working")

    monkeypatch.setattr(sweep_mod, "prepare_sample", no_work)
    out = tmp_path / "cap.h5"
    for params, seeds, says in (
        (["k1_scale=1:2:100000000"], "16", "--param k1_scale: 100,000,000 values, more than"),
        (
            ["k1_scale=1:2:1000", "noise_nm=0:1:100"],
            "16",
            "sweep: 100,000 grid points x 16 seeds = 1,600,000 climbs, more than the cap of "
            "1,000,000",
        ),
        (["k1_scale=1:2:1001"], "1000", "1,001 grid points x 1,000 seeds = 1,001,000 climbs"),
    ):
        args = [a for p in params for a in ("--param", p)]
        rc = main(["sweep", sample.path, "--seeds", seeds, "--out", str(out), *args])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, err
        assert says in err[0], err[0]
        assert not out.exists()
    # at the cap: accepted
    MAX_CLIMBS = sweep_mod.MAX_CLIMBS
    grid = (("k1_scale", tuple(1.0 + k / 1000 for k in range(1000))),)
    assert SweepConfig(grid=grid, seeds_per_point=MAX_CLIMBS // 1000).n_points == 1000
    with pytest.raises(ConfigError, match="more than the cap"):
        SweepConfig(grid=grid, seeds_per_point=MAX_CLIMBS // 1000 + 1)


def test_the_file_is_streamed_and_a_resume_of_a_finished_sweep_runs_nothing(
    sample, tmp_path, monkeypatch
):
    """SWEEP.h5 is under its name, SWMR, with committed counts, while the sweep runs; the
    NeXus default plot is the lock-rate map; --resume on a finished sweep runs no climb."""
    import spm_scan.jobs.sweep as sweep_mod
    from spm_scan.records.sweep import read_sweep as read

    out = tmp_path / "live.h5"
    seen = []
    real = sweep_mod.run_climbs

    def spy(planners, stages, rules):
        # between two batches: the file is there, readable by a second reader
        d = read(out, climbs=True)
        seen.append((d["state"].writer.state, d["state"].climbs_committed, d["state"].closed))
        return real(planners, stages, rules)

    monkeypatch.setattr(sweep_mod, "run_climbs", spy)
    cfg = SweepConfig(
        grid=(("k1_scale", (1.0, 0.7)), ("k2_scale", (1.0, 0.5))),
        seeds_per_point=2,
        batch_size=3,
        max_path_nm=1500.0,
        **TARGETS,
    )
    res = run_sweep(sample, cfg, str(out))
    assert seen == [("live", k, False) for k in (0, 3, 6)]
    with h5py.File(out, "r") as f:
        assert f.attrs["default"] == "entry" and f["entry"].attrs["default"] == "lock_rate"
        nx = f["entry/lock_rate"]
        assert nx.attrs["NX_class"] == "NXdata" and nx.attrs["signal"] == "lock_rate"
        assert list(nx.attrs["axes"]) == ["k1_scale", "k2_scale"]
        np.testing.assert_array_equal(nx["k2_scale"][()], [1.0, 0.5])
        np.testing.assert_array_equal(nx["lock_rate"][()].ravel(), res.points["lock_rate"])
        assert f["entry/exit_status"][0] == b"success"
    silx_nxdata = pytest.importorskip("silx.io.nxdata")
    import silx.io

    with silx.io.open(str(out)) as f:
        nxd = silx_nxdata.get_default(f)
        assert nxd is not None and nxd.signal.shape == (2, 2)
        assert nxd.axes_dataset_names == ["k1_scale", "k2_scale"]
    calls = len(seen)
    again = run_sweep(sample, cfg, str(out), resume=True)
    assert len(seen) == calls  # nothing ran
    assert again.climbs == 8
    for k, v in res.points.items():
        np.testing.assert_array_equal(again.points[k], v)
    # another configuration is refused, naming the difference
    other = replace(cfg, seeds_per_point=3)
    with pytest.raises(ConfigError, match=r"another configuration \(sweep.seeds_per_point: 2"):
        run_sweep(sample, other, str(out), resume=True)


def test_a_live_sweep_is_read_but_not_resumed_or_recovered(sample, tmp_path, capsys):
    """While its writer runs, inspect reads the sweep; --resume and recover refuse it."""
    from spm_scan.jobs.sweep import CLIMB_KINDS, point_columns
    from spm_scan.records.sweep import SweepWriter

    out = tmp_path / "live.h5"
    cfg = SweepConfig(seeds_per_point=2, max_path_nm=1500.0, **TARGETS)
    with SweepWriter.create(
        out,
        overwrite=False,
        config_json="{}",
        sample={"source": "x"},
        grid={},
        climb_columns=CLIMB_KINDS,
        point_columns=point_columns(()),
        climbs_planned=2,
    ) as w:
        assert main(["inspect", str(out)]) == 0
        line = capsys.readouterr().out
        assert "sweep, incomplete, 0 of 1 points and 0 of 2 climbs committed" in line
        assert "still being written (pid" in line
        with pytest.raises(Exception, match="still being written"):
            run_sweep(sample, cfg, str(out), resume=True)
        assert main(["recover", str(out)]) == 2
        assert "still being written" in capsys.readouterr().err
        w.close("fail", "a test")
    assert main(["inspect", str(out)]) == 0
    assert "closed with exit_status fail (a test)" in capsys.readouterr().out
