"""Issue 21, "never destroy what the user did not name": the one check of a command's paths.

Every case was reproduced first on the command line (exit 0 and the file gone, or a hang):

1. ``--overwrite`` replaced a record a live scan was still writing;
2. an output that is an input (same path, a symlink, a hard link) replaced the input;
3. two outputs of one command collided (``--out m.h5 --gsf m.h5``; the ``.mask.gsf``);
4. ``batch`` wrote outside ``--out`` (an image named ``...gsf``), or over its summary;
5. ``--can-log`` replaced an existing file without ``--overwrite``;
6. ``--overwrite`` replaced FIFOs, devices and folders;
9. FIFOs as side inputs (``--drift-profile``, ``--seeds``, ``--config``) hung the command;

and a 253-byte ``--out`` failed on the ``.creating`` suffix.  Now each is one line, exit 2,
before any output is touched (``spm_scan.base.files.check_paths``).
"""

from __future__ import annotations

import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from spm_scan.base.errors import RecordingError
from spm_scan.base.files import atomic_path, publish
from spm_scan.cli import main
from spm_scan.records.scan import ScanWriter, read_scan
from spm_scan.sample.registry import resolve_sample
from tests.spm_scan.cli.helpers import (
    PTO,
    SHORT,
    START,
    long_scan,
    one_error_line,
    short_climb,
)

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return short_climb(tmp_path_factory.mktemp("rec"))


@pytest.fixture
def sample_copy(tmp_path: Path) -> Path:
    p = tmp_path / "in.gsf"
    shutil.copy(resolve_sample(PTO)[0], p)
    return p


def _cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "spm_scan", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


# -- 2. an output that is an input ----------------------------------------------------------
@pytest.mark.parametrize("how", ["same", "symlink", "hardlink"])
def test_scan_never_writes_over_its_sample(
    how: str, sample_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = sample_copy.read_bytes()
    out = {"same": sample_copy, "symlink": tmp_path / "l.h5", "hardlink": tmp_path / "h.h5"}[how]
    if how == "symlink":
        out.symlink_to(sample_copy)
    if how == "hardlink":
        os.link(sample_copy, out)
    args = ["scan", str(sample_copy), "--start", *START, *SHORT, "--out", str(out), "--overwrite"]
    assert main(args) == 2
    assert "is the input SAMPLE" in one_error_line(capsys, "scan")
    assert sample_copy.read_bytes() == before


def test_compare_and_reconstruct_never_write_over_their_input(
    sample_copy: Path, record: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = sample_copy.read_bytes()
    assert main(["compare", str(sample_copy), "--out", str(sample_copy), "--overwrite"]) == 2
    assert "is the input SAMPLE" in one_error_line(capsys, "compare")
    assert sample_copy.read_bytes() == before
    rec = tmp_path / "rec.h5"
    shutil.copy(record, rec)
    rows = read_scan(rec).n_committed
    assert main(["reconstruct", str(rec), "--out", str(rec), "--overwrite"]) == 2
    assert "is the input SCAN.h5" in one_error_line(capsys, "reconstruct")
    assert read_scan(rec).n_committed == rows


def test_plot_and_dbc_never_write_over_their_input_or_a_fifo(
    record: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``plot REC --out REC`` replaced the record with its PNG (exit 0, the record gone)."""
    rec = tmp_path / "rec.h5"
    shutil.copy(record, rec)
    before = rec.read_bytes()
    assert main(["plot", str(rec), "--out", str(rec)]) == 2
    assert "is the input FILE" in one_error_line(capsys, "plot")
    fifo = tmp_path / "f.png"
    os.mkfifo(fifo)
    assert main(["plot", str(rec), "--out", str(fifo)]) == 2
    assert "is a FIFO; not replaced" in one_error_line(capsys, "plot")
    assert main(["dbc", "--out", str(rec)]) == 2
    assert "exists; pass --overwrite" in one_error_line(capsys, "dbc")
    assert main(["dbc", "--out", str(fifo), "--overwrite"]) == 2
    assert "is a FIFO; not replaced" in one_error_line(capsys, "dbc")
    assert rec.read_bytes() == before and stat.S_ISFIFO(fifo.lstat().st_mode)


def test_a_replay_never_writes_over_the_recorded_sample(
    sample_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = tmp_path / "rec.h5"
    assert main(["scan", str(sample_copy), "--start", *START, *SHORT, "--out", str(rec)]) == 0
    capsys.readouterr()
    before = sample_copy.read_bytes()
    assert main(["scan", "--config", str(rec), "--out", str(sample_copy), "--overwrite"]) == 2
    assert "is the input the recorded sample" in one_error_line(capsys, "scan")
    assert sample_copy.read_bytes() == before


def test_no_command_writes_over_a_samples_sidecar(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``scan x.npy --out x.json --overwrite`` replaced the sidecar the reader had just read
    (its pixel size) with the record: exit 0, the sidecar gone; a replay of that record then
    could not read its sample."""
    import numpy as np

    npy = tmp_path / "x.npy"
    np.save(npy, np.random.default_rng(0).normal(size=(32, 32)))
    side = tmp_path / "x.json"
    side.write_text('{"pixel_size_nm": 1.0}')
    before = side.read_bytes()
    start, short = ["--start", "16", "16"], ["--max-path-nm", "30"]
    rec = tmp_path / "rec.h5"
    assert main(["scan", str(npy), *start, *short, "--out", str(rec)]) == 0
    capsys.readouterr()
    for args in (
        ["scan", str(npy), *start, *short],
        ["compare", str(npy)],
        ["scan", "--config", str(rec)],
    ):
        assert main([*args, "--out", str(side), "--overwrite"]) == 2
        assert f"sidecar {side}; writing it would destroy" in one_error_line(capsys, args[0])
        assert side.read_bytes() == before
    other = tmp_path / "y.gsf"  # a format without a sidecar: y.json is no input
    shutil.copy(resolve_sample(PTO)[0], other)
    (tmp_path / "y.json").write_text("{}")
    args = ["scan", str(other), "--start", *START, *SHORT, "--out", str(tmp_path / "y.json")]
    assert main([*args, "--overwrite"]) == 0


# -- 3. outputs of one command ----------------------------------------------------------------
@pytest.mark.parametrize(
    ("out", "gsf", "says"),
    [
        ("m.h5", "m.h5", "--gsf m.h5: is also --out m.h5"),
        ("q.mask.gsf", "q.gsf", "--gsf's mask q.mask.gsf: is also --out q.mask.gsf"),
    ],
)
def test_reconstruct_outputs_must_be_different_files(
    out: str,
    gsf: str,
    says: str,
    record: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["reconstruct", str(record), "--out", out, "--gsf", gsf]) == 2
    assert says in one_error_line(capsys, "reconstruct")
    assert list(tmp_path.iterdir()) == []


def test_an_output_inside_the_figures_folder_collides_with_a_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    figs = tmp_path / "figs"
    args = ["contour", PTO, "--start", *START, "--level-nm", "100", "--figures", str(figs)]
    assert main([*args, "--out", str(figs / "contour.png")]) == 2
    assert "is also --out" in one_error_line(capsys, "contour")
    assert list(tmp_path.iterdir()) == []


# -- 5. every output checked before any is touched ---------------------------------------------
def test_can_log_needs_overwrite_and_is_checked_with_out(
    record: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "c.log"
    log.write_text("mine")
    out = tmp_path / "s.h5"
    base = ["scan", PTO, "--start", *START, *SHORT, "--stage", "can"]
    assert main([*base, "--out", str(out), "--can-log", str(log)]) == 2
    assert "--can-log" in one_error_line(capsys, "scan") and log.read_text() == "mine"
    # --out is refused: the can log is not touched either
    assert main([*base, "--out", str(record), "--can-log", str(tmp_path / "new.log")]) == 2
    assert "--out" in one_error_line(capsys, "scan")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.log"]


# -- 6. non-regular outputs -------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["fifo", "folder", "device"])
def test_overwrite_never_replaces_what_is_not_a_regular_file(
    kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "x.h5"
    if kind == "fifo":
        os.mkfifo(out)
    elif kind == "folder":
        out.mkdir()
    else:
        try:
            os.mknod(out, stat.S_IFCHR | 0o600, os.makedev(1, 3))  # a /dev/null
        except PermissionError:
            pytest.skip("mknod of a character device is not allowed here")
    mode = out.lstat().st_mode
    assert main(["scan", PTO, "--start", *START, *SHORT, "--out", str(out), "--overwrite"]) == 2
    line = one_error_line(capsys, "scan")
    assert ("is a folder" if kind == "folder" else "not replaced (even with --overwrite)") in line
    assert out.lstat().st_mode == mode  # still what it was


def test_publish_and_atomic_path_refuse_non_regular_targets(tmp_path: Path) -> None:
    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    done = tmp_path / "done"
    done.write_text("x")
    with pytest.raises(RecordingError, match="is a FIFO; not replaced"):
        publish(done, fifo, overwrite=True)
    with pytest.raises(RecordingError, match="is a FIFO"), atomic_path(fifo):
        pytest.fail("the block must not run")
    assert stat.S_ISFIFO(fifo.lstat().st_mode)


# -- 1. a record a live writer holds ------------------------------------------------------------
def test_overwrite_never_replaces_a_record_being_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "live.h5"
    meta = {"x": 1}
    with ScanWriter(out, config=meta, instrument=meta, sample=meta, controller=meta) as w:
        w.append([[0.0] * 8] * 10)
        w.flush()
        scan = ["scan", PTO, "--start", *START, *SHORT, "--out", str(out), "--overwrite"]
        assert main(scan) == 2
        assert "open in another process" in one_error_line(capsys, "scan")
        recon = ["reconstruct", str(tmp_path / "none.h5"), "--out", str(out), "--overwrite"]
        assert main(recon) == 2
        assert "open in another process" in one_error_line(capsys, "reconstruct")
        # and below the CLI: the writer itself refuses it at its publish
        with pytest.raises(RecordingError, match="open in another process"):
            ScanWriter(
                out, config=meta, instrument=meta, sample=meta, controller=meta, overwrite=True
            )
        w.append([[1.0] * 8] * 5)
    rec = read_scan(out)
    assert rec.exit_status == "success" and rec.n_committed == 15


def test_a_second_scan_cannot_overwrite_a_running_one(tmp_path: Path) -> None:
    """The reviewer's case with real processes: A records, B --overwrite is refused, A keeps
    every row and ends with its own status."""
    out = tmp_path / "a.h5"
    a = long_scan(out, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if out.exists() and read_scan(out).n_committed > 0:
                break
            time.sleep(0.2)
        else:
            pytest.fail("scan A never committed a row")
        b = _cli("scan", PTO, "--start", *START, *SHORT, "--out", str(out), "--overwrite")
        assert b.returncode == 2, b.stderr
        assert "open in another process" in b.stderr and len(b.stderr.splitlines()) == 1
        assert read_scan(out).writer.state == "live"
    finally:
        a.send_signal(signal.SIGTERM)
        _, err = a.communicate(timeout=60)
    assert a.returncode == 143, err
    rec = read_scan(out)
    assert rec.exit_status == "abort" and rec.n_committed > 0


# -- 4. batch folders -----------------------------------------------------------------------
def test_batch_folders_are_names_of_their_own_inside_out(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    images = tmp_path / "images"
    images.mkdir()
    for name in ("...gsf", "summary.csv.gsf"):
        (images / name).write_bytes(b"Gwyddion Simple Field 1.0\nXRes = 4\n")  # fails at once
    out = tmp_path / "out"
    inputs = [str(images / "...gsf"), str(images / "summary.csv.gsf")]
    rc = main(["batch", *inputs, "--out", str(out), "--no-figures"])
    assert rc == 2  # both images fail (not images): the batch says so, in one line
    capsys.readouterr()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["images", "out"]  # nothing beside
    assert sorted(p.name for p in out.iterdir()) == [
        "_.",
        "summary.csv",
        "summary.csv-2",
        "summary.h5",
    ]
    assert (out / "summary.csv").is_file() and (out / "summary.csv-2" / "result.json").is_file()


def test_batch_refuses_a_summary_that_is_not_a_file_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import spm_scan.studies.batch as batch

    def never(*a: object, **k: object) -> None:
        raise AssertionError("an image was compared before the outputs were checked")

    monkeypatch.setattr(batch, "run_image_job", never)
    out = tmp_path / "out"
    (out / "summary.h5").mkdir(parents=True)
    assert main(["batch", PTO, "--out", str(out)]) == 2
    assert "summary.h5" in one_error_line(capsys, "batch")


# -- 9. FIFOs as side inputs -------------------------------------------------------------------
@pytest.mark.parametrize(
    "args",
    [
        ["track", PTO, "--start", *START, "--drift-profile", "{fifo}", "--out", "{tmp}/t.h5"],
        ["compare", PTO, "--seeds", "{fifo}", "--out", "{tmp}/c.h5"],
        ["scan", "--config", "{fifo}", "--out", "{tmp}/s.h5"],
        ["stage-sim", PTO, "--drift-profile", "{fifo}"],
        ["inspect", "{fifo}"],
        ["plot", "{fifo}", "--out", "{tmp}/p.png"],
    ],
    ids=["drift-profile", "seeds", "config", "stage-sim", "inspect", "plot"],
)
def test_a_fifo_as_an_input_is_one_line_not_a_hang(args: list[str], tmp_path: Path) -> None:
    fifo = tmp_path / "in.json"
    os.mkfifo(fifo)
    r = _cli(*[x.format(fifo=fifo, tmp=tmp_path) for x in args], timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().endswith("is a FIFO; expected a regular file"), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("name", "says"),
    [
        ("loop", "cannot look at it (Too many levels of symbolic links)"),
        ("loop.npy", "cannot look at it (Too many levels of symbolic links)"),
        ("in.gsf/x.gsf", "cannot look at it (Not a directory)"),
    ],
    ids=["loop-name-like", "loop", "file-as-folder"],
)
@pytest.mark.parametrize("command", ["scan", "plot"])
def test_an_input_that_cannot_be_looked_at_says_why(
    command: str,
    name: str,
    says: str,
    sample_copy: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A symlink loop was "no such file" (a name-like one "neither a bundled dataset nor an
    existing file"), a path through a file too: the reason hidden."""
    monkeypatch.chdir(tmp_path)
    if "/" not in name:  # a loop of two links (in.gsf/x.gsf goes through the sample)
        Path(f"{name}-b").symlink_to(name)
        Path(name).symlink_to(f"{name}-b")
    args = {
        "scan": ["scan", name, "--start", *START, *SHORT, "--out", "s.h5"],
        "plot": ["plot", name, "--out", "p.png"],
    }[command]
    assert main(args) == 2
    assert f"{name}: {says}" in one_error_line(capsys, command)


# -- names ------------------------------------------------------------------------------------
def test_a_253_byte_out_is_written_and_its_companions_checked(
    record: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / ("a" * 250 + ".h5")
    assert main(["scan", PTO, "--start", *START, *SHORT, "--out", str(out)]) == 0
    assert read_scan(out).exit_status == "success"
    m = tmp_path / ("m" * 249 + ".h5")
    assert main(["reconstruct", str(out), "--out", str(m)]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([out.name, m.name])
    gsf = tmp_path / ("g" * 250 + ".gsf")  # its .mask.gsf would be 255 + 5 bytes
    assert main(["reconstruct", str(out), "--out", str(tmp_path / "x.h5"), "--gsf", str(gsf)]) == 2
    assert "longer than the file system allows" in one_error_line(capsys, "reconstruct")


def test_datasets_show_checks_the_preview_before_reading(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["datasets", "show", PTO, "--preview", str(tmp_path / "y.gsf")]) == 2
    assert "expected a picture file name" in one_error_line(capsys, "datasets")
    png = tmp_path / "y.png"
    assert main(["datasets", "show", PTO, "--preview", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_sibling_names_fit_the_limit_and_stay_distinct(tmp_path: Path) -> None:
    from spm_scan.base.files import sibling

    short = sibling(tmp_path / "a.h5", suffix=".x.creating")
    assert short.name == "a.h5.x.creating"  # ordinary names are kept as they are
    names = {sibling(tmp_path / (c * 250 + ".h5"), suffix=".u" * 20).name for c in "ab"}
    assert len(names) == 2 and all(len(os.fsencode(n)) <= 255 for n in names)
    name = sibling(tmp_path / ("é" * 126 + ".h5"), prefix=".", suffix=".partial").name
    assert len(os.fsencode(name)) <= 255 and name.startswith(".é")  # cut between characters


# -- an empty name -------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("command", "args", "label"),
    [
        ("explore", [PTO, "--out", ""], "--out"),  # was an internal error (the CSV beside it)
        ("scan", ["", "--start", *START, "--out", "x.h5"], "SAMPLE"),
        ("reconstruct", ["", "--out", "m.h5"], "SCAN.h5"),
    ],
)
def test_an_empty_path_is_named_not_read_as_the_current_folder(
    command: str,
    args: list[str],
    label: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main([command, *args]) == 2
    assert f"{label}: an empty name" in one_error_line(capsys, command)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("out", [".", "..", "/"])
def test_explore_out_a_folder_with_no_name_is_one_line(
    out: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # explore's companions (FILE.csv, FILE.png) were derived from --out before it was checked:
    # a folder with no name of its own ('.', '/') was an internal error
    monkeypatch.chdir(tmp_path)
    assert main(["explore", PTO, "--out", out]) == 2
    assert "is a folder; expected a file name" in one_error_line(capsys, "explore")
    assert list(tmp_path.iterdir()) == []
