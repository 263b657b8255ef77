"""Issue 16's smaller items, each as a user meets it on the command line.

* ``reconstruct --region`` holding no sample: one line, exit 2, no file (was a 1x1 map, rc 0).
* ``MAP.mask.gsf``: a unitless 0/1 field titled "Mask" (was a 1 nm "Height" field).
* A scan that never locked says "no lock" first; ``--require-lock`` makes it exit 3.
* Budgets beyond 10^8 control periods (``track --duration-s 1e12``, ``scan --max-path-nm
  1e12``) are refused at once, in one line (they ran until killed, silent).
* ``reconstruct`` and ``track`` draw a progress bar on a terminal (a real pty), none when
  stderr is not one.
"""

from __future__ import annotations

import fcntl
import json
import os
import pty
import struct
import subprocess
import sys
import termios
import threading
from pathlib import Path

import h5py
import numpy as np
import pytest

from spm_scan.cli import main
from spm_scan.records.scan import read_scan
from tests.spm_scan.cli.helpers import one_error_line

ROOT = Path(__file__).resolve().parents[3]
PTO = "pto-particles"
START = ("9674", "4132")  # beside a particle of the bundled image: a lock after ~4.6 um


@pytest.fixture(scope="module")
def climb(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A complete climb record of the bundled image (direct stage; it locks)."""
    out = tmp_path_factory.mktemp("climb") / "climb.h5"
    assert main(["scan", PTO, "--start", *START, "--out", str(out)]) == 0
    return out


# -- reconstruct --region ------------------------------------------------------------------
@pytest.mark.parametrize(
    ("region", "needle"),
    [
        (["0", "0", "10", "10"], "no sample inside --region (0, 0) - (10, 10) nm"),
        (["9800", "4000", "9500", "4300"], "expected X0 < X1 and Y0 < Y1"),
    ],
    ids=["no-sample-inside", "reversed"],
)
def test_a_region_without_samples_is_one_line_and_writes_nothing(
    climb: Path,
    region: list[str],
    needle: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out, gsf = tmp_path / "m.h5", tmp_path / "m.gsf"
    args = ["reconstruct", str(climb), "--region", *region, "--out", str(out), "--gsf", str(gsf)]
    assert main(args) == 2
    assert needle in one_error_line(capsys, "reconstruct")
    assert list(tmp_path.iterdir()) == []  # no map, no GSF, no temporary left


def test_a_region_with_samples_still_maps(
    climb: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "m.h5"
    region = ["9400", "4000", "9700", "4300"]
    args = ["--region", *region, "--pixel-size-nm", "39.2", "--out", str(out), "--json"]
    assert main(["reconstruct", str(climb), *args]) == 0
    d = json.loads(capsys.readouterr().out)
    # the climb covers 9 of the 64 pixels since the law takes over from the probe at a chosen
    # phase (the lead-in; 12 before, 13 or more before the estimate ended where the bias
    # outweighs the noise): the region maps, with what the climb sampled
    assert d["shape"] == [8, 8] and d["coverage"] > 0.1


# -- the Gwyddion mask ----------------------------------------------------------------------
def _read_gsf(path: Path) -> tuple[dict[str, str], np.ndarray]:
    raw = path.read_bytes()
    nul = raw.index(b"\0")
    lines = raw[:nul].decode().splitlines()
    assert lines[0] == "Gwyddion Simple Field 1.0"
    hdr = dict(line.split(" = ", 1) for line in lines[1:])
    start = nul + 4 - nul % 4
    z = np.frombuffer(raw, "<f4", offset=start).reshape(int(hdr["YRes"]), int(hdr["XRes"]))
    return hdr, z


def test_the_mask_gsf_is_a_unitless_zero_one_mask_on_the_maps_grid(
    climb: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, gsf = tmp_path / "m.h5", tmp_path / "m.gsf"
    assert main(["reconstruct", str(climb), "--out", str(out), "--gsf", str(gsf)]) == 0
    hdr_map, _ = _read_gsf(gsf)
    hdr, z = _read_gsf(tmp_path / "m.mask.gsf")
    assert hdr["Title"] == "Mask"
    assert "ZUnits" not in hdr  # Gwyddion: no ZUnits is a dimensionless field
    assert hdr_map["ZUnits"] == "m" and hdr_map["Title"] != "Mask"
    for key in ("XRes", "YRes", "XReal", "YReal", "XOffset", "YOffset", "XYUnits"):
        assert hdr[key] == hdr_map[key], key
    with h5py.File(out, "r") as f:
        valid = f["entry/map/valid"][()]
    assert set(np.unique(z)) == {0.0, 1.0}
    np.testing.assert_array_equal(z, valid.astype(np.float32))


# -- a scan without a lock ------------------------------------------------------------------
def test_a_never_locked_scan_says_so_and_require_lock_exits_3(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    short = ["scan", PTO, "--start", *START, "--max-path-nm", "300"]  # spent before any lock
    out = tmp_path / "a.h5"
    assert main([*short, "--out", str(out)]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("success: no lock: budget spent: 300 nm path"), first
    assert main([*short, "--out", str(tmp_path / "b.h5"), "--require-lock", "--json"]) == 3
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    assert d["locked"] is False and d["lock"] is None and d["stop"] == "budget"
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and "no lock (--require-lock): exit 3" in err[0], cap.err
    rec = read_scan(tmp_path / "b.h5")  # the record is complete all the same
    assert rec.complete and rec.exit_status == "success" and rec.lock is None


def test_require_lock_is_silent_when_the_scan_locks(
    climb: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "a.h5"
    assert main(["scan", PTO, "--start", *START, "--out", str(out), "--require-lock"]) == 0
    cap = capsys.readouterr()
    assert cap.out.startswith("success: locked on (") and cap.err == ""


# -- bounded work ---------------------------------------------------------------------------
NO_STOP = "--no-stop-on-lock"  # a scan that stops at its lock would end anyway


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["track", PTO, "--start", *START, "--duration-s", "1e12"], "--duration-s 1e+12 s"),
        (["track", PTO, "--start", *START, "--duration-s", "1e4", "--dt-s", "1e-5"], "1e+09"),
        (["scan", PTO, "--start", *START, "--max-path-nm", "1e12", NO_STOP], "path 1e+12 nm"),
        (["scan", PTO, "--start", *START, "--max-time-s", "1e9", NO_STOP], "time 1e+09 s"),
        (
            ["contour", PTO, "--start", *START, "--level-nm", "30", "--max-path-nm", "1e13"],
            "contour: --max-path-nm / (V dt)",
        ),
    ],
    ids=["track-duration", "track-dt", "scan-path", "scan-time", "contour-path"],
)
def test_unbounded_budgets_are_refused_at_once_in_one_line(
    args: list[str], needle: str, tmp_path: Path
) -> None:
    """In a subprocess with a timeout: before the cap these ran until killed."""
    out = tmp_path / "x.h5"
    proc = subprocess.run(
        [sys.executable, "-m", "spm_scan.cli", *args, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0] and "above the limit of 1e+08" in lines[0], lines[0]
    assert not out.exists()


# -- progress bars --------------------------------------------------------------------------
def _run_on_a_pty(args: list[str], timeout_s: float = 240.0) -> tuple[int, str]:
    """Run the CLI with stderr on a pseudo-terminal; return (rc, what the terminal got)."""
    master, slave = pty.openpty()
    # a new pty is 0 x 0: tqdm would draw its bar in no columns at all
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
    chunks: list[bytes] = []

    def drain() -> None:
        while True:
            try:
                data = os.read(master, 4096)
            except OSError:  # EIO: the child closed the terminal
                return
            if not data:
                return
            chunks.append(data)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "spm_scan.cli", *args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=slave,
            timeout=timeout_s,
            env=dict(os.environ, PYTHONPATH=str(ROOT)),
            check=False,
        )
    finally:
        os.close(slave)
        reader.join(timeout=10)
        os.close(master)
    return proc.returncode, b"".join(chunks).decode(errors="replace")


def test_track_shows_progress_by_simulated_time_on_a_terminal(tmp_path: Path) -> None:
    out = tmp_path / "t.h5"
    rc, tty = _run_on_a_pty(
        ["track", PTO, "--start", *START, "--duration-s", "20", "--out", str(out)]
    )
    assert rc == 0, tty
    assert "track:" in tty and "/20 s simulated" in tty, tty


def test_reconstruct_shows_its_stages_on_a_terminal_and_nothing_elsewhere(
    climb: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, tty = _run_on_a_pty(["reconstruct", str(climb), "--out", str(tmp_path / "a.h5")])
    assert rc == 0, tty
    assert "reconstruct:" in tty and "grid" in tty and "write" in tty, tty
    # not a terminal (pytest captures stderr): no bar, nothing on stderr
    assert main(["reconstruct", str(climb), "--out", str(tmp_path / "b.h5")]) == 0
    assert capsys.readouterr().err == ""


def test_reconstruct_job_reports_the_kriging_stages_and_maps_as_before(
    climb: Path, tmp_path: Path
) -> None:
    from reconstruction.grid import GridSpec, reconstruct
    from spm_scan.jobs.reconstruct import ReconstructJob, run_reconstruct_job

    seen: list[tuple[str, int, int]] = []
    job = ReconstructJob(scan=str(climb), method="kriging", out=str(tmp_path / "k.h5"))
    d = run_reconstruct_job(job, progress=lambda *s: seen.append(s))
    assert seen == [("read", 0, 4), ("fit", 1, 4), ("predict", 2, 4), ("write", 3, 4)]
    # the separate fit is the one reconstruct(kriging) makes itself: the same map
    rec = read_scan(climb)
    x, y, z = (rec.columns[k] for k in ("x_nm", "y_nm", "z_nm"))
    px = d["pixel_size_nm"]  # the samples' spacing (the default)
    ny, nx = d["shape"]
    grid = GridSpec(x0_nm=float(x.min()), y0_nm=float(y.min()), pixel_size_nm=px, nx=nx, ny=ny)
    img, valid = reconstruct(x, y, z, grid, "kriging")
    with h5py.File(tmp_path / "k.h5", "r") as f:
        np.testing.assert_array_equal(f["entry/map/valid"][()].astype(bool), valid)
        np.testing.assert_array_equal(f["entry/map/image_nm"][()], img)
