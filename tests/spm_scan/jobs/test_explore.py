"""``spm-scan explore`` as a job: every feature found with the instrument alone, none on fields
without an extremum, dropped candidates said, the drift measured and corrected, the record."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spm_scan.base.errors import ConfigError
from spm_scan.control.survey import SPACING_PER_SIZE
from spm_scan.engine.events import MemorySink
from spm_scan.engine.explore_config import ANCHOR_LOCKS
from spm_scan.engine.explore_features import merge_radius_nm
from spm_scan.engine.explore_tables import TABLES
from spm_scan.jobs.climb import ClimbSettings
from spm_scan.jobs.explore import ExploreJob, run_explore_job
from spm_scan.records.scan import read_scan
from spm_scan.sample.spec import SampleSpec
from tests.spm_scan.jobs.explore_fields import direct, field, match_px, truth, write_field


def _run(tmp_path: Path, topo, name: str = "e.h5", sinks: tuple = (), **kw) -> tuple:
    sample = SampleSpec(path=write_field(tmp_path / f"{name}.gsf", topo))
    job = ExploreJob(
        sample=sample, stage=kw.pop("stage", direct(topo)), out=str(tmp_path / name), **kw
    )
    result = run_explore_job(job, sinks=sinks)
    return result, read_scan(tmp_path / name)


def _table(rec, name: str) -> dict:
    group = rec.extras
    for part in name.split("/"):
        group = group[part]
    return {k: v for k, v in group.items() if k != "n_rows"}


def test_the_record_holds_what_the_events_carried(tmp_path: Path) -> None:
    """The tables ride the event data path: a memory sink beside the writer folds the same
    events into the same columns, and the probe at the start is the record's."""
    mem = MemorySink()
    _r, rec = _run(tmp_path, field(), sinks=(mem,))
    assert set(mem.started["tables"]) == set(TABLES)
    for name in TABLES:
        on_disk, in_memory = _table(rec, name), mem.groups[name]
        assert set(on_disk) == set(in_memory), name
        for col, v in on_disk.items():
            assert list(v) == pytest.approx(list(in_memory[col]), nan_ok=True), (name, col)
    assert rec.extras["probe"]["noise_nm"] == mem.groups["probe"]["noise_nm"]
    # the anchor's three locks, a candidate's climb that ended on it, two re-locks and the end's
    assert mem.groups["explore/drift"]["reference_locks"] == 3 + 1 + 3
    assert mem.exit_status == "success" and mem.reason.startswith("path complete")
    assert rec.reason.startswith("explored: 4 features")  # the job's words for the record


def test_every_bump_is_found_and_located(tmp_path: Path) -> None:
    topo = field()
    r, rec = _run(tmp_path, topo)
    assert r.exit_status == "success" and rec.exit_status == "success"
    h = r.min_prominence_nm  # from the survey: a fifth of the heights it measured
    assert 0.5 < h < 2.0
    want = [e for e in truth(topo, h / 2) if e.prominence_nm >= 1.5 * h]
    assert len(want) == 4
    feats = rec.extras["features"]
    d = match_px(feats, want, topo.pixel_size_nm)
    assert max(d) < 0.05, d  # every one, to a few hundredths of a pixel
    assert feats["x_nm"].size == 4  # and nothing else
    assert np.all(feats["prominence_nm"] >= h) and np.all(feats["lock_z"] > 5)
    assert np.all(feats["uncertainty_nm"] > 0)
    # the record: every row of every segment, in order, and the features' rows among them
    seg = rec.extras["explore"]["segments"]
    assert seg["row_start"][0] == 0 and seg["row_end"][-1] == rec.n_committed
    assert np.array_equal(seg["row_start"][1:], seg["row_end"][:-1])
    kinds = list(seg["kind"])
    assert kinds[:2] == ["probe", "survey"] and kinds.count("climb") == 4
    climbs = [
        (a, b)
        for k, a, b in zip(kinds, seg["row_start"], seg["row_end"], strict=True)
        if k == "climb"
    ]
    assert sorted(zip(feats["row_start"], feats["row_end"], strict=True)) == sorted(climbs)
    assert r.path_nm == pytest.approx(seg["path_nm"].sum())
    ex = rec.extras["explore"]
    assert ex["design"]["spacing_nm"][0] == pytest.approx(
        SPACING_PER_SIZE * ex["design"]["feature_size_nm"][0]
    )
    assert ex["candidates"]["x_nm"].size == 4
    assert sorted(ex["candidates"]["route_order"]) == [0, 1, 2, 3]
    assert set(ex["climbs"]["outcome"]) == {"feature", "reference"}
    assert "probe" in rec.extras and ex["map"]["image_nm"].ndim == 2
    # the CSV beside it is the same table
    with open(tmp_path / "e.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [float(x["x_nm"]) for x in rows] == pytest.approx(list(feats["x_nm"]))
    # no drift here: the fitted one is not told from zero, so no feature is moved by it, and
    # each uncertainty counts the drift that may be there
    assert all(x["drift_corrected"] == "0" for x in rows)
    assert rec.extras["explore"]["drift"]["corrected"] == 0
    assert list(feats["x_nm"]) == list(feats["x_measured_nm"])
    assert np.all(feats["uncertainty_nm"] > feats["uncertainty_measured_nm"])


def test_features_narrower_than_the_default_are_measured_and_filled_in_for(
    tmp_path: Path,
) -> None:
    """The default D (1/32 of a 192 px region: 6 px, lines 4.5 px apart) is wider than these
    bumps (FWHM 3 px); half of them sit midway between two of the first pass's lines, where
    their section is a fifth of their height.  The first pass's line profiles measure their
    width, an in-fill pass halves the spacing, and every bump is found; with D given as the
    default (no measurement) the ones between the lines are missed."""
    n_px, fwhm_px = 192, 3.0
    sigma = fwhm_px / 2.3548
    a = n_px / np.ceil(n_px / (SPACING_PER_SIZE * n_px / 32))  # the first pass's line spacing
    bumps = tuple(
        (24.3 + 36.1 * i, (round((30.0 + 44.0 * j) / a) + (0.5 if (i + j) % 2 else 0.0)) * a, 4.0, sigma)
        for i in range(4)
        for j in range(4)
    )  # fmt: skip
    topo = field(bumps, n_px=n_px)
    r, rec = _run(tmp_path, topo)
    design = rec.extras["explore"]["design"]
    assert list(design["survey_pass"]) == [0, 1] and list(design["feature_size_given"]) == [0, 0]
    assert design["width_measured_nm"][0] == pytest.approx(fwhm_px, rel=0.2)
    assert design["profile_peaks"][0] >= 8
    assert design["spacing_nm"][1] == pytest.approx(design["spacing_nm"][0] / 2)
    kinds = list(rec.extras["explore"]["segments"]["kind"])
    assert kinds[:3] == ["probe", "survey", "survey"]
    h = r.min_prominence_nm
    want = [e for e in truth(topo, h / 2) if e.prominence_nm >= 1.5 * h]
    assert len(want) == 16
    d = match_px(rec.extras["features"], want, topo.pixel_size_nm)
    assert max(d) < 0.1, d
    # the same region with D given as the default's 6 px: one pass, and the bumps between its
    # lines are missed
    _r6, rec6 = _run(tmp_path, topo, name="given.h5", feature_size_nm=n_px / 32, anchor_locks=0)
    assert list(rec6.extras["explore"]["design"]["survey_pass"]) == [0]
    missed = sum(x > 1.0 for x in match_px(rec6.extras["features"], want, topo.pixel_size_nm))
    assert missed >= 4, missed
    # a path budget the in-fill would spend: not run, and the design says why
    budget = 1.3 * float(design["survey_path_nm"][0])
    _rb, recb = _run(tmp_path, topo, name="budget.h5", max_path_nm=budget)
    db = recb.extras["explore"]["design"]
    assert list(db["survey_pass"]) == [0]
    assert "would spend the path budget" in str(db["notes"][0])


def test_features_too_wide_to_hide_between_the_lines_get_a_local_infill(tmp_path: Path) -> None:
    """Bumps of FWHM 4 px on a 192 px region (default D 6 px): narrower than 0.75 D, so lines
    are filled in, but wide enough that every one shows on a first-pass line, so only around
    the peaks the first pass saw; every bump is found for a fraction of a global in-fill."""
    n_px, fwhm_px = 192, 4.0
    sigma = fwhm_px / 2.3548
    bumps = tuple(
        (30.3 + 44.1 * i, 28.7 + 45.2 * j + 7.0 * (i % 2), 4.0, sigma) for i in range(4) for j in range(3)
    )  # fmt: skip
    topo = field(bumps, n_px=n_px)
    r, rec = _run(tmp_path, topo)
    design = rec.extras["explore"]["design"]
    assert list(design["survey_pass"]) == [0, 1]
    assert "local:" in str(design["notes"][1])
    assert design["survey_path_nm"][1] < 0.25 * design["survey_path_nm"][0]
    h = r.min_prominence_nm
    want = [e for e in truth(topo, h / 2) if e.prominence_nm >= 1.5 * h]
    assert len(want) == 12
    assert max(match_px(rec.extras["features"], want, topo.pixel_size_nm)) < 0.1


@pytest.mark.parametrize("kind", ["flat", "tilt", "ridge"])
def test_no_feature_on_a_field_without_an_extremum(tmp_path: Path, kind: str) -> None:
    topo = field(kind=kind)
    for h in (None, 1e-4):  # the default, and an asked prominence far below the noise
        r, rec = _run(tmp_path, topo, name=f"{kind}-{h}.h5", min_prominence_nm=h)
        assert r.exit_status == "success"
        assert rec.extras["features"]["x_nm"].size == 0, kind
        assert r.features == []


def test_a_candidate_below_the_asked_prominence_is_dropped_with_the_reason(tmp_path: Path) -> None:
    # a tall bump and a small one: the small one's map peak clears half of H, its climb less than H
    topo = field(((20.5, 30.2, 8.0, 2.5), (44.3, 33.6, 2.4, 2.5)))
    r, rec = _run(tmp_path, topo, min_prominence_nm=3.0)
    ex = rec.extras["explore"]
    assert ex["candidates"]["x_nm"].size == 2
    climbs = ex["climbs"]
    dropped = [i for i, o in enumerate(climbs["outcome"]) if o == "dropped"]
    assert len(dropped) == 1 and r.dropped == 1
    assert "below the asked 3 nm" in climbs["reason"][dropped[0]]
    assert 1.5 < climbs["prominence_nm"][dropped[0]] < 3.0  # measured by its own climb
    assert rec.extras["features"]["x_nm"].size == 1


def test_a_prominence_above_the_surveyed_span_is_said(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level("WARNING", logger="spm_scan.engine.explore"):
        r, _rec = _run(tmp_path, field(), min_prominence_nm=1e6)
    assert r.features == [] and r.exit_status == "success"
    assert any("more than the span of the surveyed" in m for m in caplog.messages)
    caplog.clear()
    with caplog.at_level("WARNING", logger="spm_scan.engine.explore"):
        _run(tmp_path, field(), name="f.h5", min_prominence_nm=3.0)
    assert not any("span of the surveyed" in m for m in caplog.messages)


def test_locks_on_one_extremum_merge() -> None:
    r0 = 1.0
    # within the climbing orbit: one extremum, however small the uncertainties
    assert merge_radius_nm(0.001, 0.002, r0, 5.0) == r0
    # large uncertainties widen it to k times the larger one
    assert merge_radius_nm(0.5, 0.1, r0, 5.0) == pytest.approx(2.5)


def test_the_reference_relocks_are_merged_into_it(tmp_path: Path) -> None:
    topo = field()
    _r, rec = _run(tmp_path, topo, relocks=1, anchor_locks=0)  # the first feature: the reference
    ex = rec.extras["explore"]
    ref = ex["drift"]["reference_feature"]
    n_ref = int(np.sum(ex["climbs"]["outcome"] == "reference"))
    assert n_ref == 2  # one during the climbs, one at the end
    assert rec.extras["features"]["climbs"][ref] == 1 + n_ref
    assert ex["reference"]["t_s"].size == 1 + n_ref
    assert ex["drift"]["reference_locks"] == 1 + n_ref


def _drift_errors_px(topo, r, rec) -> tuple[list, list, list]:
    """The targets of a run (prominence >= 1.5 H), and each one's distance to the nearest
    feature as corrected to t = 0 and as locked, px."""
    h = r.min_prominence_nm
    want = [e for e in truth(topo, h / 2) if e.prominence_nm >= 1.5 * h]
    feats, px = rec.extras["features"], topo.pixel_size_nm
    corrected = match_px(feats, want, px)
    measured = match_px({"x_nm": feats["x_measured_nm"], "y_nm": feats["y_measured_nm"]}, want, px)
    return want, corrected, measured


def test_the_drift_is_measured_and_every_position_corrected(tmp_path: Path) -> None:
    """0.5 nm/s of plant drift on a 10 nm/px field: the sample moves 3 px over the run."""
    topo = field(n_px=96, pixel_nm=10.0, bumps=(
        (30.3, 40.2, 5.0, 2.5), (60.7, 35.1, 6.0, 2.4), (45.2, 62.8, 4.5, 2.6), (70.4, 70.9, 5.5, 2.5),
    ))  # fmt: skip
    px = topo.pixel_size_nm
    stage = direct(topo, drift_nm_s=(0.5, -0.3))
    region = (8 * px, 8 * px, 88 * px, 88 * px)  # the sample drifts under the region, not off it
    r, rec = _run(tmp_path, topo, stage=stage, region_nm=region)
    d = rec.extras["explore"]["drift"]
    assert d["corrected"] == 1 and d["reference_locks"] >= 3
    assert d["vx_nm_s"] == pytest.approx(0.5, abs=max(0.01, 3 * d["vx_se_nm_s"]))
    assert d["vy_nm_s"] == pytest.approx(-0.3, abs=max(0.01, 3 * d["vy_se_nm_s"]))
    want, corrected, measured = _drift_errors_px(topo, r, rec)
    assert len(want) == 4 and max(corrected) <= 0.1, corrected
    assert max(measured) > 1.0  # as locked, late in the run: off by the drift


def test_minima_with_descend(tmp_path: Path) -> None:
    base = field()
    topo = replace(base, height_nm=-base.height_nm)
    _r, rec = _run(tmp_path, topo, climb=ClimbSettings(law="descend"))
    assert rec.extras["features"]["x_nm"].size == 4
    d = match_px(rec.extras["features"], truth(base, 1.0), topo.pixel_size_nm)
    assert max(d) < 0.05


def test_bad_jobs_are_one_clear_error(tmp_path: Path) -> None:
    topo = field()
    sample = SampleSpec(path=write_field(tmp_path / "f.gsf", topo))
    with pytest.raises(ConfigError, match="not inside the sample"):
        run_explore_job(
            ExploreJob(sample=sample, region_nm=(-50, 0, 30, 30), out=str(tmp_path / "a.h5"))
        )
    with pytest.raises(ConfigError, match="X0 < X1"):
        ExploreJob(sample=sample, region_nm=(30, 0, 10, 30))
    with pytest.raises(ConfigError, match="--region: required"):
        ExploreJob(sample=None)
    with pytest.raises(ConfigError, match="--k1/--k2 are not taken"):
        ExploreJob(sample=sample, climb=ClimbSettings(k1_rad_s=10.0, k2_s_nm=0.1))
    with pytest.raises(ConfigError, match="larger than the region"):
        run_explore_job(
            ExploreJob(
                sample=sample, feature_size_nm=500.0, out=str(tmp_path / "b.h5"), stage=direct(topo)
            )
        )


def test_the_path_budget_ends_the_run_where_it_is_spent(tmp_path: Path) -> None:
    """A survey advances in long blocks; the budget cuts the block, it is not looked at after
    it (--max-path-nm 10 once spent 20 um). Only the probe at the start is run whole."""
    topo = field()
    full, _ = _run(tmp_path, topo, name="full.h5", relocks=0)
    probe_nm = float(_table(read_scan(tmp_path / "full.h5"), "explore/segments")["path_nm"][0])
    budget = probe_nm + 0.1 * (full.path_nm - probe_nm)
    r, rec = _run(tmp_path, topo, name="cut.h5", relocks=0, max_path_nm=budget)
    px = float(topo.pixel_size_nm)
    assert "path budget spent" in r.reason
    assert budget <= r.path_nm <= budget + px, (budget, r.path_nm)
    x, y = rec.columns["x_set_nm"], rec.columns["y_set_nm"]
    assert rec.n_committed == r.samples and x.size == r.samples and y.size == r.samples


def test_a_feature_found_as_the_budget_runs_out_is_kept(tmp_path: Path) -> None:
    """The summit circle after a lock needs path; when the budget has no room for it, the lock
    is a feature without it rather than lost with the circle cut short."""
    topo = field()
    _full, rec = _run(tmp_path, topo, name="full.h5", relocks=0)
    seg = _table(rec, "explore/segments")
    kinds, path = list(seg["kind"]), np.cumsum(seg["path_nm"])
    first = kinds.index("summit")  # the circle after the first feature's climb
    assert kinds[first - 1] == "climb"
    budget = float(path[first - 1] + 0.5 * seg["path_nm"][first])
    r, cut = _run(tmp_path, topo, name="cut.h5", relocks=0, max_path_nm=budget)
    assert "path budget spent" in r.reason
    assert cut.extras["features"]["x_nm"].size == 1
    assert "summit" not in list(_table(cut, "explore/segments")["kind"])


def test_the_anchor_feeds_the_drift_forward_so_the_survey_maps_the_sample(tmp_path: Path) -> None:
    """0.5 nm/s on a 5 nm/px field: the sample moves 0.1 px/s, 3-5 px over the run.  The
    anchor (a bump by the start) is locked three times first; the drift measured on it is
    confirmed by a re-lock where it predicted a quarter of D of motion (the anchor locked until
    then), then fed forward, so the survey draws the sample as it was at t = 0 and every bump
    is found."""
    bumps = (
        (12.5, 11.0, 5.0, 2.5), (30.3, 40.2, 5.0, 2.5), (60.7, 35.1, 6.0, 2.4),
        (45.2, 62.8, 4.5, 2.6), (70.4, 70.9, 5.5, 2.5),
    )  # fmt: skip
    topo = field(n_px=96, pixel_nm=5.0, bumps=bumps)
    px = topo.pixel_size_nm
    stage = direct(topo, drift_nm_s=(0.4, -0.3))
    region = (6 * px, 6 * px, 84 * px, 84 * px)
    r, rec = _run(tmp_path, topo, stage=stage, region_nm=region, anchor_locks=3)
    ex = rec.extras["explore"]
    d, climbs = ex["drift"], ex["climbs"]
    anchor = climbs["kind"] == "anchor"
    assert int(anchor.sum()) == 3 and set(climbs["outcome"][anchor]) == {"reference"}
    assert d["feed_forward_from_s"] > 0 and d["corrected"] == 1
    why = [str(w) for w in climbs["reason"]]
    confirm = [k for k, w in enumerate(why) if w.startswith("confirms the drift")]
    assert len(confirm) == 1 and d["feed_forward_refused"] == 0, why
    k = confirm[0]
    assert climbs["kind"][k] == "relock" and d["feed_forward_from_s"] >= climbs["t_s"][k]
    # the anchor dwelt for it: its locks and the re-locks before it one after the other, the
    # survey not resumed until the drift was fed forward
    assert list(climbs["kind"][: k + 1]) == ["anchor"] * 3 + ["relock"] * (k - 2)
    seg = ex["segments"]
    between = (seg["t_start_s"] >= climbs["t_s"][0]) & (seg["t_end_s"] <= climbs["t_s"][k])
    assert "survey" not in set(seg["kind"][between])
    assert d["feed_forward_vx_nm_s"] == pytest.approx(0.4, abs=max(0.01, 3 * d["vx_se_nm_s"]))
    assert d["feed_forward_vy_nm_s"] == pytest.approx(-0.3, abs=max(0.01, 3 * d["vy_se_nm_s"]))
    assert d["reference_feature"] >= 0  # the anchor lies in the region: it is a feature too
    want, corrected, measured = _drift_errors_px(topo, r, rec)
    assert len(want) == 5 and max(corrected) <= 0.1, corrected
    assert max(measured) > 3.0  # as locked: the drift moved the sample that far


def test_without_drift_the_anchor_is_the_reference_and_nothing_is_fed_forward(
    tmp_path: Path,
) -> None:
    topo = field()
    _r0, rec0 = _run(tmp_path, topo, name="plain.h5", anchor_locks=0)
    _r, rec = _run(tmp_path, topo)  # the default: the anchor's three locks
    assert ANCHOR_LOCKS == 3
    ex = rec.extras["explore"]
    climbs, d = ex["climbs"], ex["drift"]
    anchor = climbs["kind"] == "anchor"
    assert int(anchor.sum()) == 3 and set(climbs["outcome"][anchor]) == {"reference"}
    # the anchor's locks do not tell a drift from zero: nothing is fed forward, no re-lock
    # during the survey, no position corrected
    assert d["corrected"] == 0 and not np.isfinite(d["feed_forward_from_s"])
    assert d["feed_forward_vx_nm_s"] == d["feed_forward_vy_nm_s"] == 0.0
    assert d["reference_feature"] >= 0 and d["reference_locks"] == 3 + 1 + 3
    # the first pass ran in bands until one showed the anchor: one design row for it still
    assert list(ex["design"]["survey_pass"]) == list(
        rec0.extras["explore"]["design"]["survey_pass"]
    )
    a, b = rec.extras["features"], rec0.extras["features"]
    assert a["x_nm"].size == b["x_nm"].size == 4
    # the anchor's feature counts every climb of its top: the anchor's, its own, the re-locks
    assert a["climbs"][d["reference_feature"]] == d["reference_locks"]
    # each lock of the reference names its climb's row
    for k in ex["reference"]["climb"]:
        assert climbs["outcome"][k] in ("reference", "feature")
    for x, y in zip(b["x_nm"], b["y_nm"], strict=True):
        assert np.min(np.hypot(a["x_nm"] - x, a["y_nm"] - y)) < 0.05 * topo.pixel_size_nm
