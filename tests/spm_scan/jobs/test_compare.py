"""The non-raster vs raster comparison and its report, on a synthetic image with known maxima."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest

from spm_scan.jobs.climb import ClimbSettings
from spm_scan.jobs.compare import (
    CompareConfig,
    RunResult,
    compare_sample,
    equal_error_path,
    read_seeds,
)
from spm_scan.reports.compare import feature_table, format_table, write_figures, write_report
from spm_scan.sample.levelling import Preprocessing
from spm_scan.sample.readers.gsf import write_gsf
from spm_scan.sample.spec import SampleSpec
from tests.conftest import PARTICLES_PX, particle_image

# 10 nm pixels and 20-nm-wide particles: a slower tip keeps the refined orbit (5 nm) well resolved
CFG = CompareConfig(
    prominence_nm=10.0,
    border_px=6,
    sweep_lines=(4, 8, 16, 32),
    seed=1,
    climb=ClimbSettings(speed_nm_s=250.0),
)


@pytest.fixture(scope="module")
def comparison(tmp_path_factory):
    path = tmp_path_factory.mktemp("cmp") / "particles.gsf"
    write_gsf(path, particle_image())
    spec = SampleSpec(path=str(path), preprocessing=Preprocessing())
    return compare_sample(spec, CFG)


def test_every_particle_is_a_target_and_locked(comparison):
    truths = sorted(
        (round(f.truth.y_nm / 10 - 0.5, 1), round(f.truth.x_nm / 10 - 0.5, 1))
        for f in comparison.features
    )
    expect = sorted((r, c) for r, c, _, _ in PARTICLES_PX)
    np.testing.assert_allclose(
        truths, expect, atol=0.05
    )  # refined maxima of the continuous surface
    assert all(f.nonraster.ok for f in comparison.features)
    # the climbs localise to a fraction of a pixel
    assert max(f.nonraster.error_nm for f in comparison.features) < 0.3 * 10.0


def test_raster_matches_path_and_sweep_is_consistent(comparison):
    for f in comparison.features:
        # the matched raster's path is the closest a whole line count gets to the climb's
        assert abs(f.raster.path_nm - f.nonraster.path_nm) < 0.5 * f.nonraster.path_nm
        paths = [r.path_nm for r in f.sweep]
        assert paths == sorted(paths)
        # the densest raster localises to a small fraction of a pixel
        assert f.sweep[-1].error_nm < 0.1 * 10.0
        eq, censored = equal_error_path(list(f.sweep), f.nonraster.error_nm)
        assert eq == f.raster_path_for_equal_error_nm and censored == f.censored
        if not censored:
            assert min(paths) <= eq <= max(paths)


def test_equal_error_interpolation():
    def run(p, e):
        return RunResult(
            method="raster", x_nm=0, y_nm=0, error_nm=e, path_nm=p, samples=0, time_s=0, ok=True
        )

    sweep = [run(1000, 10.0), run(10000, 1.0), run(100000, 0.1)]
    p, c = equal_error_path(sweep, 0.316227766)
    assert not c and math.isclose(p, 31622.7766, rel_tol=1e-6)
    p, c = equal_error_path(sweep, 0.01)
    assert c and p == 100000


def test_report_file_layout_and_json(comparison, tmp_path):
    out = write_report(comparison, tmp_path / "report.h5")
    with h5py.File(out, "r") as f:
        assert f["summary"].attrs["NX_class"] == "NXentry"
        cols = f["summary/features"]
        n = len(comparison.features)
        assert all(cols[k].shape == (n,) for k in cols)
        assert cols["nonraster_error_nm"].attrs["units"] == "nm"
        cfg = json.loads(f["summary/config_json"][()])
        assert cfg["sweep_lines"] == [4, 8, 16, 32]
        e = f["feature_01_nonraster"]
        assert e["reconstruction"].attrs["signal"] == "image_nm"
        assert e["reconstruction/image_nm"].shape == (
            e["reconstruction/y_nm"].shape[0],
            e["reconstruction/x_nm"].shape[0],
        )
        assert e["samples/z_nm"].shape[0] == comparison.features[0].nonraster.samples
        a = f["feature_01_atom"]
        assert a.attrs["default"] == "samples"
        assert a["samples/z_nm"].shape[0] == comparison.features[0].atom.samples
        assert a.attrs["crb_quadratic_nm"] == comparison.features[0].atom.crb_quadratic_nm
        assert f["summary/aggregate"].attrs["features"] == n
    d = comparison.to_json()
    row = d["features"][0]
    assert set(row) >= {
        "truth_x_nm",
        "truth_y_nm",
        "nonraster",
        "raster",
        "raster_path_for_equal_error_nm",
        "atom_tracking",
    }
    assert set(row["atom_tracking"]) >= {"error_nm", "path_nm", "locked", "error_over_bound"}
    assert set(row["nonraster"]) >= {"x_nm", "y_nm", "error_nm", "path_nm"}
    json.dumps(d)
    with pytest.raises(Exception, match="overwrite"):
        write_report(comparison, tmp_path / "report.h5")


def test_figures_and_table(comparison, tmp_path):
    paths = write_figures(comparison, tmp_path)
    assert [p.name for p in paths] == [
        "trajectories.png",
        "reconstructions.png",
        "error_vs_path.png",
    ]
    assert all(p.stat().st_size > 20_000 for p in paths)
    lines = format_table(comparison)
    assert len(lines) == 1 + len(comparison.features) + 4
    assert "atom tracking" in lines[0] and "/CRB" in lines[0]
    assert lines[-3].startswith("median: climb") and "atom tracking" in lines[-3]
    assert "Cramer-Rao" in lines[-2]
    table = feature_table(comparison)
    assert np.all(table["nonraster_locked"] == 1)
    for who in ("nonraster", "raster", "atom"):
        assert np.all(table[f"{who}_crb_quadratic_nm"] > 0)
        assert np.allclose(
            table[f"{who}_error_over_bound"],
            table[f"{who}_error_nm"] / table[f"{who}_crb_quadratic_nm"],
        )


def test_seeds_file_formats(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("x_nm,y_nm\n1.5,2\n3,4\n")
    assert read_seeds(str(p)) == [(1.5, 2.0), (3.0, 4.0)]
    j = tmp_path / "s.json"
    j.write_text(json.dumps([{"x_nm": 1, "y_nm": 2}, [3, 4]]))
    assert read_seeds(str(j)) == [(1.0, 2.0), (3.0, 4.0)]
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2\nfoo,bar\n")
    with pytest.raises(Exception, match="--seeds"):
        read_seeds(str(bad))


def test_survey_seeding_finds_the_particles_and_charges_its_path(tmp_path):
    path = tmp_path / "p.gsf"
    write_gsf(path, particle_image())
    spec = SampleSpec(path=str(path), preprocessing=Preprocessing())
    cfg = CompareConfig(
        prominence_nm=10.0,
        border_px=6,
        sweep_lines=(4, 8),
        seed=1,
        climb=ClimbSettings(speed_nm_s=250.0),
        survey_spacing_px=3.0,
    )
    cmp = compare_sample(spec, cfg)
    assert len(cmp.features) == 3 and cmp.survey_path_nm > 0
    share = cmp.survey_path_nm / 3
    for f in cmp.features:
        assert f.nonraster.ok and f.nonraster.error_nm < 3.0
        assert f.nonraster.path_nm > share and f.raster.path_nm > share
        # the seed came from the survey: within one spacing of the truth
        assert math.hypot(f.seed_nm[0] - f.truth.x_nm, f.seed_nm[1] - f.truth.y_nm) <= 3.0 * 10.0


def test_compare_climbs_on_the_batch_engine_equal_one_run_scan_each(tmp_path):
    """compare's climbs through the batch engine give the run_scan path's rows, locks, stops."""
    from dataclasses import replace

    from instruments.sim import scanner_for
    from spm_scan.jobs.compare import climb_setup, run_feature_climbs, simulated_seeds
    from spm_scan.sample.spec import load_sample
    from spm_scan.sample.truth import prominent_extrema

    path = tmp_path / "particles.gsf"
    write_gsf(path, particle_image())
    spec = SampleSpec(path=str(path), preprocessing=Preprocessing())
    topo, surface = load_sample(spec)
    cfg = replace(CFG, plant=scanner_for(topo))  # as compare_sample resolves --plant auto
    truths = prominent_extrema(topo, surface, prominence_nm=10.0, border_px=6)
    seeds = simulated_seeds(truths, cfg, topo.pixel_size_nm)
    setups = [
        climb_setup(k, t, s, topo, surface, cfg)
        for k, (t, s) in enumerate(zip(truths, seeds, strict=True))
    ]
    # and one whose own short budget ends it: budgets differ within one engine call
    setups.append(replace(setups[0], noise_seed=5, budget_nm=150.0))
    one = run_feature_climbs(setups, surface, cfg, batch=False)
    many = run_feature_climbs(setups, surface, cfg, batch=True)
    assert sum(r.lock is not None for r in one) == len(truths) and one[-1].stop == "budget"
    for a, b in zip(one, many, strict=True):
        assert (a.samples, a.stop, a.lock) == (b.samples, b.stop, b.lock)
        assert a.path_nm == b.path_nm and a.time_s == b.time_s
        np.testing.assert_array_equal(a.rows, b.rows)


def test_compare_features_equal_the_run_scan_path(comparison):
    """compare_sample (its climbs, atom trackers and rasters on the batch engine) gives each
    feature the per-run path's rows, errors and bounds (compare_feature runs one run_scan
    each)."""
    from spm_scan.jobs.compare import compare_feature
    from spm_scan.sample.spec import load_sample

    spec = comparison.sample
    topo, surface = load_sample(spec)
    for k, f in enumerate(comparison.features[:2]):
        g = compare_feature(k, f.truth, f.seed_nm, topo, surface, comparison.config)
        for name in ("nonraster", "raster", "atom"):
            np.testing.assert_array_equal(f.rows[name], g.rows[name])
        assert f.sweep == g.sweep and f.atom == g.atom  # every field, to the bit
        for a, b in ((f.nonraster, g.nonraster), (f.raster, g.raster)):
            assert (a.x_nm, a.y_nm, a.error_nm, a.path_nm) == (
                b.x_nm,
                b.y_nm,
                b.error_nm,
                b.path_nm,
            )
            assert (a.samples, a.time_s, a.ok) == (b.samples, b.time_s, b.ok)
        assert f.raster_path_for_equal_error_nm == g.raster_path_for_equal_error_nm


def test_compare_picks_the_scanner_matched_to_each_image():
    """CompareConfig's default plant is the class ``--plant auto`` picks for the sample (a
    batch holds images of every scale): on the STM lattice (0.016 nm/px) the 1 um tube, where
    the 100 um flexure's 95 pm DAC step refused the climb's test orbit before."""
    from instruments.sim import scanner_for
    from spm_scan.jobs.compare import compare_sample
    from spm_scan.sample.spec import read_sample

    spec = SampleSpec(path="stm-lattice")
    cmp = compare_sample(spec, CompareConfig(features=1, sweep_lines=(4, 8)))
    assert cmp.config.plant == scanner_for(read_sample(spec))
    assert cmp.config.plant.scanner == "tube-1um"
    assert len(cmp.features) == 1 and cmp.features[0].nonraster.ok


def test_no_cramer_rao_bound_without_measured_noise():
    """An ideal stage's probe measures a noise of rounding size (1e-15 nm on 50 nm heights): the
    bound is then not defined (nan, said so in the report), not 1e-16 nm, which made the error
    over it 1e15; with a real noise it is a positive bound."""
    from spm_scan.jobs.compare_metrics import sample_bounds
    from spm_scan.sample.surface import RadialSurface
    from spm_scan.sample.truth import Extremum

    surf = RadialSurface("gaussian", amplitude_nm=50.0, width_nm=30.0, half_width_nm=200.0)
    a = np.linspace(0.0, 2.0 * math.pi, 200)
    rows = np.zeros((a.size, 8))
    rows[:, 1], rows[:, 2] = 10.0 * np.cos(a), 10.0 * np.sin(a)
    rows[:, 3], rows[:, 4] = rows[:, 1], rows[:, 2]
    rows[:, 5] = surf.height_nm(rows[:, 1], rows[:, 2])
    truth = Extremum(x_nm=0.0, y_nm=0.0, z_nm=50.0, prominence_nm=50.0, kind="max")
    px = 10.0  # the samples within the quadratic bound's 1.5 px
    assert all(math.isnan(b) for b in sample_bounds(rows, surf, truth, 1e-15, px))
    t, q = sample_bounds(rows, surf, truth, 0.1, px)
    assert 0.0 < t < 1.0 and 0.0 < q < 1.0


def test_no_quadratic_bound_where_the_samples_do_not_locate_the_top():
    """Samples on two lines far from the top within the bound's 1.5 px (a raster of few lines):
    the local quadratic's top is not identifiable, the bound not finite or larger than the
    radius; it is reported as nan, not as a bound an error over which reads 0."""
    from spm_scan.jobs.compare_metrics import CRB_RADIUS_PX, sample_bounds
    from spm_scan.sample.surface import RadialSurface
    from spm_scan.sample.truth import Extremum

    surf = RadialSurface("gaussian", amplitude_nm=50.0, width_nm=30.0, half_width_nm=200.0)
    px = 10.0
    xs = np.linspace(-12.0, 12.0, 60)
    rows = np.zeros((2 * xs.size, 8))
    rows[:, 1] = np.concatenate([xs, xs])
    rows[:, 2] = np.concatenate([np.full(xs.size, 13.0), np.full(xs.size, 14.0)])  # one side
    rows[:, 3], rows[:, 4] = rows[:, 1], rows[:, 2]
    rows[:, 5] = surf.height_nm(rows[:, 1], rows[:, 2])
    truth = Extremum(x_nm=0.0, y_nm=0.0, z_nm=50.0, prominence_nm=50.0, kind="max")
    t, q = sample_bounds(rows, surf, truth, 0.1, px)
    assert math.isfinite(t) and math.isnan(q)
    # the same lines through the top: a bound well inside the radius
    rows[:, 2] = np.concatenate([np.full(xs.size, -1.0), np.full(xs.size, 1.0)])
    rows[:, 5] = surf.height_nm(rows[:, 1], rows[:, 2])
    t, q = sample_bounds(rows, surf, truth, 0.1, px)
    assert 0.0 < q < CRB_RADIUS_PX * px
