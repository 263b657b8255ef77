"""``spm-scan explore`` on the command line: the printed table, ``--json``, the files beside the
record, and every bad input as one line with exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from spm_scan.cli import main
from spm_scan.records.scan import read_scan
from tests.spm_scan.jobs.explore_fields import field, plant_for, write_field


@pytest.fixture(scope="module")
def bumps(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, float]:
    topo = field()
    path = write_field(tmp_path_factory.mktemp("explore") / "bumps.gsf", topo)
    return path, plant_for(topo).height_noise_nm


def test_json_prints_one_object_with_the_features(bumps, tmp_path: Path, capsys) -> None:
    path, noise = bumps
    out = tmp_path / "e.h5"
    code = main(["explore", path, "--noise-nm", str(noise), "--out", str(out), "--json"])
    assert code == 0
    d = json.loads(capsys.readouterr().out)  # strict JSON: one object
    assert d["exit_status"] == "success" and d["samples"] > 0 and d["path_nm"] > 0
    assert len(d["features"]) == 4
    for f in d["features"]:
        assert {"x_nm", "y_nm", "uncertainty_nm", "prominence_nm"} <= set(f)
    assert d["out"] == str(out) and Path(d["csv"]).exists() and Path(d["figure"]).exists()
    rec = read_scan(out)
    assert [f["x_nm"] for f in d["features"]] == pytest.approx(list(rec.extras["features"]["x_nm"]))
    # inspect still reads the record, and says how many features it holds
    assert main(["inspect", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "complete" in printed and "4 features in /entry/features" in printed


def test_the_table_names_the_files(bumps, tmp_path: Path, capsys) -> None:
    path, noise = bumps
    out = tmp_path / "t.h5"
    args = ["explore", path, "--noise-nm", str(noise), "--out", str(out), "--no-figure"]
    assert main(args) == 0
    text = capsys.readouterr().out.splitlines()
    assert text[0].startswith("success: explored: 4 features")
    assert any(line.startswith("drift (") for line in text)
    assert text[-1].endswith(f"-> {out}, {tmp_path / 't.csv'}")
    assert not (tmp_path / "t.png").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (
            ["--region", "-50", "0", "30", "30"],
            "--region: (-50, 0) - (30, 30) nm is not inside the sample",
        ),
        (["--region", "30", "0", "10", "30"], "region: expected finite X0 < X1 and Y0 < Y1"),
        (["--feature-size-nm", "500"], "--feature-size-nm: 500 nm is larger than the region"),
        (["--k1", "10", "--k2", "0.1"], "--k1/--k2 are not taken"),
        (["--figure", "x.jpg"], "expected a .png file name"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(bumps, tmp_path: Path, capsys, extra, message) -> None:
    path, _ = bumps
    code = main(["explore", path, "--out", str(tmp_path / "bad.h5"), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert message in err[0], err[0]
    assert "Traceback" not in err[0]


def test_no_sample_needs_an_external_node(tmp_path: Path, capsys) -> None:
    code = main(["explore", "--out", str(tmp_path / "x.h5")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "SAMPLE: required" in err[0]
    external = tmp_path / "external.toml"  # an external node: the stage config file says so
    external.write_text('stage = "can"\n[node]\nembedded = false\n')
    args = ["explore", "--stage-config", str(external), "--out", str(tmp_path / "x.h5")]
    code = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--region: required" in err[0]


def test_gains_is_gone_saying_what_to_do(bumps, tmp_path: Path, capsys) -> None:
    """``--gains`` took only ``auto`` (explore designs every climb): giving it is one line."""
    path, _ = bumps
    with pytest.raises(SystemExit) as info:
        main(["explore", path, "--out", str(tmp_path / "g.h5"), "--gains", "manual"])
    err = capsys.readouterr().err.strip().splitlines()
    assert info.value.code == 2 and len(err) == 1, err
    assert "--gains: gone: the gains are designed from the probe" in err[0]


@pytest.mark.parametrize("value", ["nan", "-1", "inf", "0"])
def test_numbers_are_checked_at_parse_time(bumps, tmp_path: Path, capsys, value: str) -> None:
    path, _ = bumps
    with pytest.raises(SystemExit) as info:
        main(["explore", path, "--min-prominence-nm", value, "--out", str(tmp_path / "n.h5")])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--min-prominence-nm" in err[0]


def test_existing_outputs_are_kept_without_overwrite(bumps, tmp_path: Path, capsys) -> None:
    path, _ = bumps
    out = tmp_path / "o.h5"
    (tmp_path / "o.csv").write_text("mine\n")
    code = main(["explore", path, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "o.csv: exists; pass --overwrite" in err[0]
    assert (tmp_path / "o.csv").read_text() == "mine\n" and not out.exists()


def test_the_progress_bar_follows_the_survey_and_the_climbs(bumps, tmp_path: Path) -> None:
    import io

    from spm_scan.cli.explore import _ExploreBar
    from spm_scan.jobs.explore import ExploreJob, run_explore_job
    from spm_scan.sample.spec import SampleSpec

    path, noise = bumps
    text = io.StringIO()
    bar = _ExploreBar(disable=False, file=text, mininterval=0.0)  # every update drawn
    job = ExploreJob(sample=SampleSpec(path=path), noise_nm=noise, out=str(tmp_path / "e.h5"))
    r = run_explore_job(job, sinks=(bar,))
    bar.close("")
    shown = text.getvalue().replace("\r", "\n")
    assert "survey: 100%" in shown  # the survey's pass ran to its end
    n = r.candidates
    assert "climbs: 100%" in shown and f"{n}/{n}" in shown  # every candidate climbed
    assert f"features={len(r.features)}" in shown and len(r.features) == 4
