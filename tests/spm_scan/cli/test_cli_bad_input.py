"""Issue 21, item 10 and the smaller items: bad input is one line and exit 2, never "internal
error (a bug)", exit 1.

Each case was reproduced first (exit 1 and the exception's name): NaN in a record's ``x_nm``
and a string ``pixel_size_nm`` (reconstruct); ``--can-timeout-s 1e300``; ``--seed-radius-px
1e300``; ``--config`` JSON with ``seed: -1``, a 5,000-digit integer or 50,000-deep nesting;
``--can-config '{"port": "x"}'``; ``batch --resume`` over a ``result.json`` that is a list; a
malformed ``~/.canrc`` in five forms, even with every bus option on the command line.  The
causes were few: user input parsed outside the project's readers (one JSON reader now,
``spm_scan.base.serial.parse_json``; one configuration-file reader for python-can's files),
values no bound stopped (``--can-timeout-s``, ``--can-retries``, ``--seed-radius-px``,
``--noise-nm``, a replayed seed), and python-can reading its files again for every bus.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from spm_scan.base.errors import ConfigError
from spm_scan.cli import main
from spm_scan.records.scan import ScanWriter, read_scan
from tests.spm_scan.cli.helpers import (
    PTO,
    SHORT,
    START,
    one_error_line,
    short_climb,
    stage_file,
)


@pytest.fixture(scope="module")
def record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return short_climb(tmp_path_factory.mktemp("rec"))


# -- records that are not what they claim --------------------------------------------------
def test_a_record_with_nan_positions_is_one_line(
    record: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "nan.h5"
    shutil.copy(record, bad)
    with h5py.File(bad, "r+") as f:
        f["entry/samples/x_nm"][5] = np.nan
    assert main(["reconstruct", str(bad), "--out", str(tmp_path / "m.h5")]) == 2
    assert "non-finite x_nm, y_nm or z_nm (first at row 5)" in one_error_line(capsys, "reconstruct")


@pytest.mark.parametrize(
    ("value", "got"),
    [("abc", "got 'abc'"), (True, "got True"), (np.zeros((3, 2)), "got an array of shape (3, 2)")],
    ids=["string", "bool", "array"],
)
@pytest.mark.parametrize("command", ["reconstruct", "plot"])
def test_a_record_whose_pixel_size_is_not_a_number_is_one_line(
    value: object,
    got: str,
    command: str,
    record: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """plot said "internal error" (ValueError, TypeError from ``float``); an array's message was
    cut at its repr's first line (``got array([[0., 0.],``)."""
    bad = tmp_path / "px.h5"
    shutil.copy(record, bad)
    with h5py.File(bad, "r+") as f:
        del f["entry/sample/pixel_size_nm"]
        f["entry/sample"].create_dataset("pixel_size_nm", data=value)
    out = tmp_path / ("m.h5" if command == "reconstruct" else "m.png")
    assert main([command, str(bad), "--out", str(out)]) == 2
    line = one_error_line(capsys, command)
    assert f"/entry/sample/pixel_size_nm: expected a number in nm, {got}" in line


# -- numbers without a bound -----------------------------------------------------------------
@pytest.mark.parametrize(
    ("setting", "says"),
    [
        ("timeout_s = 1e300", "driver.timeout_s: expected a number in (0, 3600], got 1e+300"),
        ("retry_s = 1e300", "driver.retry_s: expected a number in (0, 3600], got 1e+300"),
        ("retries = 1000000000", "driver.retries: expected an integer in [0, 1000], got 1"),
    ],
)
def test_bounded_driver_settings(
    setting: str, says: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--can-timeout-s 1e300`` (OverflowError, exit 1) and ``--can-retries 10^9`` (flooded
    the bus) before: the driver's settings are the stage config file's now, with the same
    bounds, one line naming the file and the key, exit 2, before any work."""
    cfg = stage_file(tmp_path, f'stage = "can"\n[driver]\n{setting}\n')
    args = ["scan", PTO, "--start", *START, "--stage-config", str(cfg)]
    assert main([*args, "--out", str(tmp_path / "s.h5")]) == 2
    assert f"{cfg}: {says}" in one_error_line(capsys, "scan")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stage.toml"]


def test_bounded_scan_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        args = ["scan", PTO, "--start", *START, "--noise-nm", "1e300"]
        main([*args, "--out", str(tmp_path / "s.h5")])
    assert exc.value.code == 2
    assert "--noise-nm: expected a number in [0, 1e+06]" in capsys.readouterr().err


def test_plot_interval_is_bounded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``plot --follow --interval-s 1e300`` on a live record: OverflowError, exit 1."""
    with pytest.raises(SystemExit) as exc:
        main(["plot", str(tmp_path / "r.h5"), "--follow", "--interval-s", "1e300"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--interval-s: expected a number in (0, 3600]" in err[0]


@pytest.mark.parametrize("command", ["compare", "batch"])
def test_seed_radius_is_bounded(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, PTO, "--seed-radius-px", "1e300", "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seed-radius-px: expected a number in (0, 1000]" in err[0]


def test_the_same_bounds_hold_below_the_command_line() -> None:
    from instruments.factory import MAX_RETRIES, MAX_TIMEOUT_S, StageConfig
    from spm_scan.cli import argtypes as options
    from spm_scan.cli.studies import MAX_SEED_RADIUS_PX
    from spm_scan.jobs import compare

    assert compare.MAX_SEED_RADIUS_PX == MAX_SEED_RADIUS_PX
    assert (options.MAX_CAN_WAIT_S, options.MAX_CAN_RETRIES) == (MAX_TIMEOUT_S, MAX_RETRIES)
    with pytest.raises(ConfigError, match="seed_radius_px: expected at most 1000"):
        compare.CompareConfig(seed_radius_px=1e300)
    with pytest.raises(ConfigError, match="timeout_s: expected at most 3600"):
        StageConfig(kind="can", timeout_s=1e300)
    with pytest.raises(ConfigError, match=r"retries: expected an integer in \[0, 1000\]"):
        StageConfig(kind="can", retries=10**9)


# -- a replayed configuration ---------------------------------------------------------------
@pytest.fixture(scope="module")
def config(record: Path) -> dict[str, object]:
    return dict(read_scan(record).config)


@pytest.mark.parametrize(
    ("edit", "says"),
    [
        (lambda t: t.replace('"seed": 0', '"seed": -1'), "seed: expected an integer in [0, 2^63"),
        (lambda t: t.replace('"seed": 0', '"seed": ' + "9" * 5000), "Exceeds the limit"),
        (lambda t: "[" * 50_000 + "]" * 50_000, "nested too deeply"),
        (lambda t: t.replace('"seed": 0', '"seed": NaN'), "NaN is not a JSON number"),
        (lambda t: t[:-5], "c.json: not JSON ("),
    ],
    ids=["seed-1", "5000-digits", "deep", "nan", "cut"],
)
def test_a_bad_config_json_is_one_line(
    edit: object,
    says: str,
    config: dict[str, object],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    p = tmp_path / "c.json"
    p.write_text(edit(json.dumps(config)))  # type: ignore[operator]
    assert main(["scan", "--config", str(p), "--out", str(tmp_path / "s.h5")]) == 2
    assert says in one_error_line(capsys, "scan")


def test_a_replay_finds_a_relative_sample_from_another_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from spm_scan.sample.registry import resolve_sample

    here = tmp_path / "here"
    here.mkdir()
    shutil.copy(resolve_sample(PTO)[0], here / "in.gsf")
    monkeypatch.chdir(here)
    assert main(["scan", "in.gsf", "--start", *START, *SHORT, "--out", "a.h5"]) == 0
    cfg = read_scan(here / "a.h5").config
    assert cfg["sample_file"]["path"] == str(here / "in.gsf")
    (here / "a.json").write_text(json.dumps(cfg))
    monkeypatch.chdir(tmp_path)  # elsewhere: "in.gsf" is not here
    for src in ("here/a.h5", "here/a.json"):
        assert main(["scan", "--config", src, "--out", "b.h5", "--overwrite"]) == 0
        a, b = read_scan(here / "a.h5"), read_scan(tmp_path / "b.h5")
        np.testing.assert_array_equal(a.columns["z_nm"], b.columns["z_nm"])
    capsys.readouterr()


@pytest.mark.parametrize("host", ["10.1.2.3", "example.org"])
def test_a_replayed_bus_off_loopback_is_refused_unless_asked(
    host: str, config: dict[str, object], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = json.loads(json.dumps(config))
    stage = cfg["job"]["stage"]
    stage.update(
        kind="can", interface="socketcand", embedded_node=True, channel="vcan0",
        bus_config={"host": host, "port": 29536},
    )  # fmt: skip
    p = tmp_path / "remote.json"
    p.write_text(json.dumps(cfg))
    assert main(["scan", "--config", str(p), "--out", str(tmp_path / "s.h5")]) == 2
    line = one_error_line(capsys, "scan")
    assert f"connects to {host!r}, not this machine; pass --allow-remote-bus" in line
    stage["bus_config"]["host"] = "127.0.0.1"  # loopback: no question (no hub: exit 2 anyway)
    stage["bus_config"]["port"] = 1
    p.write_text(json.dumps(cfg))
    assert main(["scan", "--config", str(p), "--out", str(tmp_path / "s.h5")]) == 2
    assert "not this machine" not in one_error_line(capsys, "scan")


# -- the bus --------------------------------------------------------------------------------
def test_can_config_with_a_bad_port_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = '{"host": "127.0.0.1", "port": "x"}'
    args = ["scan", PTO, "--start", *START, "--stage", "can", "--can-interface", "socketcand"]
    assert main([*args, "--can-config", cfg, "--out", str(tmp_path / "s.h5")]) == 2
    assert "--can-config: port: expected an integer in 1..65535, got 'x'" in one_error_line(
        capsys, "scan"
    )


CANRC = {
    "no-section": b"interface = virtual\n",
    "duplicate-section": b"[default]\ninterface = virtual\n[default]\nchannel = x\n",
    "bad-interpolation": b"[default]\ninterface = %(nothing)s\n",
    "binary": b"\x00\xff\xfe\x89PNG\r\n",
    "port-not-a-number": b"[default]\ninterface = socketcand\nhost = 127.0.0.1\nport = notanumber\n",
    "fifo": b"",  # a FIFO: python-can's reader blocked on it
}


@pytest.mark.parametrize("form", sorted(CANRC))
def test_a_malformed_canrc(
    form: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Needed (no --can-interface): one line naming ~/.canrc, exit 2.  Not needed (the bus on
    the command line): a warning at most, and the scan runs; the bus a job names in code (the
    demo's) never reads it."""
    home = tmp_path / "home"
    home.mkdir()
    if form == "fifo":
        os.mkfifo(home / ".canrc")
    else:
        (home / ".canrc").write_bytes(CANRC[form])
    monkeypatch.setenv("HOME", str(home))
    scan = ["scan", PTO, "--start", *START, *SHORT, "--stage", "can"]
    assert main([*scan, "--out", str(tmp_path / "a.h5")]) == 2
    assert ".canrc" in one_error_line(capsys, "scan")
    cfg = stage_file(tmp_path, "[bus]\nbitrate = 1000000\n")
    given = ["--can-interface", "virtual", "--can-channel", "x", "--stage-config", str(cfg)]
    assert main([*scan, *given, "--out", str(tmp_path / "b.h5")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) <= 1 and all("not used: the command line names the bus" in e for e in err)
    assert read_scan(tmp_path / "b.h5").exit_status == "success"

    from instruments.bus import open_bus

    open_bus("virtual", None, {}).shutdown()  # the demo's bus


# -- batch --resume --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "content",
    ["[1, 2]", '{"config_hash": 5, "status": "done"}', '{"name": "x", "features": {}}', "{"],
    ids=["list", "hash-int", "features-object", "not-json"],
)
def test_batch_resume_over_a_foreign_result_json_is_one_line_before_any_work(
    content: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import spm_scan.studies.batch as batch

    def never(*a: object, **k: object) -> None:
        raise AssertionError("an image was compared")

    monkeypatch.setattr(batch, "run_image_job", never)
    out = tmp_path / "out"
    (out / PTO).mkdir(parents=True)
    (out / PTO / "result.json").write_text(content)
    assert main(["batch", PTO, "--out", str(out), "--resume"]) == 2
    line = one_error_line(capsys, "batch")
    assert "result.json: not a batch result" in line and "delete it" in line
    assert (out / PTO / "result.json").read_text() == content  # untouched


# -- names and sidecars ----------------------------------------------------------------------
def test_a_sample_name_that_is_not_utf8_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from spm_scan.sample.registry import resolve_sample

    bad = os.fsdecode(os.fsencode(str(tmp_path)) + b"/bad\xff.gsf")
    shutil.copy(resolve_sample(PTO)[0], bad)
    assert main(["scan", bad, "--start", *START, *SHORT, "--out", str(tmp_path / "s.h5")]) == 2
    assert "the name is not valid UTF-8" in one_error_line(capsys, "scan")


@pytest.mark.parametrize("value", [True, "1.0", [1.0]], ids=["true", "string", "list"])
def test_a_sidecar_pixel_size_must_be_a_number(
    value: object, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    np.save(tmp_path / "img.npy", np.zeros((16, 16)))
    (tmp_path / "img.json").write_text(json.dumps({"pixel_size_nm": value}))
    assert main(["datasets", "show", str(tmp_path / "img.npy")]) == 2
    assert "pixel_size_nm: expected a number in nm" in one_error_line(capsys, "datasets")


def test_a_huge_origin_names_the_origin(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    np.save(tmp_path / "img.npy", np.zeros((64, 64)))
    (tmp_path / "img.json").write_text(json.dumps({"pixel_size_nm": 1.0, "origin_nm": [1e20, 0]}))
    assert main(["datasets", "show", str(tmp_path / "img.npy")]) == 2
    assert "origin_nm: (1e+20, 0) nm is 1e+20 pixels from 0" in one_error_line(capsys, "datasets")


# -- JSON output -------------------------------------------------------------------------------
def test_track_json_is_strict_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A track too short to lock has NaN drifts: printed as null (NaN is not JSON)."""
    args = ["track", PTO, "--start", *START, "--duration-s", "0.3", "--json"]
    assert main([*args, "--out", str(tmp_path / "t.h5")]) == 0
    out = capsys.readouterr().out

    def refuse(name: str) -> None:
        raise AssertionError(f"{name} in --json output")

    d = json.loads(out, parse_constant=refuse)
    assert d["track"]["drift_vx_nm_s"] is None and not d["track"]["acquired"]


# -- maps ------------------------------------------------------------------------------------
def _record(path: Path, xy: list[tuple[float, float]], z: list[float], px: float) -> Path:
    rows = np.zeros((len(xy), 8))
    rows[:, 0] = np.arange(len(xy)) * 1e-3
    for i, (x, y) in enumerate(xy):
        rows[i, 1:5] = x, y, x, y
    rows[:, 5] = z
    with ScanWriter(
        path, config={}, instrument={}, sample={"pixel_size_nm": px}, controller={}
    ) as w:
        w.append(rows)
    return path


def test_a_small_map_names_the_convex_hull(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = _record(tmp_path / "tri.h5", [(0, 0), (3, 0), (0, 3)], [1.0, 1.0, 1.0], px=10.0)
    assert main(["reconstruct", str(rec), "--out", str(tmp_path / "m.h5")]) == 2
    assert "lies inside the samples' convex hull (linear maps only inside it" in one_error_line(
        capsys, "reconstruct"
    )


def test_rbf_on_samples_within_one_pixel_is_their_mean(tmp_path: Path) -> None:
    """Four samples merged into one cell: the local system had no point to fix its slopes and
    returned half their height (5 nm for four samples of 10 nm), marked valid."""
    from reconstruction.grid import GridSpec, reconstruct

    x = np.array([0.0, 1.0, 2.0, 3.0]) + 100
    y = np.array([0.0, 0.5, 0.0, 0.5]) + 100
    grid = GridSpec(x0_nm=100, y0_nm=100, pixel_size_nm=39.0, nx=1, ny=1)
    for z in (np.full(4, 10.0), np.array([1.0, 2.0, 3.0, 4.0])):
        img, valid = reconstruct(x, y, z, grid, "rbf")
        assert valid.all() and img[0, 0] == pytest.approx(z.mean(), rel=1e-12)
    assert not math.isnan(img[0, 0])


def test_a_record_whose_sample_digest_is_not_a_string_is_drawn_without_its_sample(
    record: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``/entry/sample/sha256`` an array: plot said "internal error" (ValueError, the truth
    value of an array); the sample cannot be checked, so the path is drawn without it."""
    bad = tmp_path / "sha.h5"
    shutil.copy(record, bad)
    with h5py.File(bad, "r+") as f:
        del f["entry/sample/sha256"]
        f["entry/sample"].create_dataset("sha256", data=np.zeros(4))
    from spm_scan.reports.files import record_sample

    rec = read_scan(bad)
    assert record_sample(rec.config, rec.sample) == (
        None,
        "sample not drawn: the record's /entry/sample/sha256 is not a digest",
    )
    assert main(["plot", str(bad), "--out", str(tmp_path / "p.png")]) == 0
    assert capsys.readouterr().err == ""


def test_a_replay_of_a_record_whose_sample_digest_is_not_a_string_is_one_line(
    record: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``scan --config`` of it said "internal error" (the truth value of an array): the
    replay cannot check its sample, so it refuses, naming the file and the dataset."""
    bad = tmp_path / "sha.h5"
    shutil.copy(record, bad)
    with h5py.File(bad, "r+") as f:
        del f["entry/sample/sha256"]
        f["entry/sample"].create_dataset("sha256", data=np.zeros(4))
    assert main(["scan", "--config", str(bad), "--out", str(tmp_path / "s.h5")]) == 2
    line = one_error_line(capsys, "scan")
    assert f"{bad}: /entry/sample/sha256 is not a digest; the sample cannot be checked" in line
    assert not (tmp_path / "s.h5").exists()
