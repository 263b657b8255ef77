"""An explore run ended by Ctrl-C, SIGTERM or kill -9 keeps every feature it had found.

Each feature is committed to ``/entry/features`` (an appendable table: columns, flush, then its
row count, flush) the moment it is accepted, so the record read after any ending holds them,
with the samples of their climbs."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from spm_scan.cli import main
from spm_scan.records.scan import read_scan
from tests.spm_scan.jobs.explore_fields import field, plant_for, write_field

#: twelve bumps on a 96 px field: features keep coming for several seconds
MANY = tuple(
    (14.3 + 22.7 * (k % 4), 15.6 + 27.1 * (k // 4) + 3.0 * (k % 2), 4.0 + 0.4 * k, 2.5)
    for k in range(12)
)


@pytest.fixture(scope="module")
def many(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, float]:
    topo = field(MANY, n_px=96)
    path = write_field(tmp_path_factory.mktemp("crash") / "many.gsf", topo)
    return path, plant_for(topo).height_noise_nm


def _start(sample: str, noise: float, out: Path) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "spm_scan.cli", "explore", sample, "--noise-nm", str(noise)]
    cmd += ["--relocks", "6", "--out", str(out), "--no-figure"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _features_on_disk(out: Path) -> int:
    if not out.exists():
        return 0
    try:
        rec = read_scan(out)
    except Exception:  # the layout is still being published
        return 0
    return int(rec.extras.get("features", {}).get("x_nm", np.zeros(0)).size)


def _wait_for_features(proc: subprocess.Popen[str], out: Path, n: int = 2) -> int:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        k = _features_on_disk(out)
        if k >= n:
            return k
        time.sleep(0.05)
    raise AssertionError(f"no {n} features on disk before the run ended (rc {proc.poll()})")


@pytest.mark.parametrize(("sig", "code", "line"), [
    (signal.SIGINT, 130, "spm-scan explore: interrupted"),
    (signal.SIGTERM, 143, "spm-scan explore: terminated (SIGTERM)"),
])  # fmt: skip
def test_a_signal_ends_the_run_with_every_feature_kept(
    many, tmp_path: Path, sig: int, code: int, line: str
) -> None:
    sample, noise = many
    out = tmp_path / "sig.h5"
    proc = _start(sample, noise, out)
    try:
        seen = _wait_for_features(proc, out)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == code, err
    assert err.strip().splitlines() == [line]
    rec = read_scan(out)
    assert rec.exit_status == "abort"
    feats = rec.extras["features"]
    assert feats["x_nm"].size >= seen
    assert np.all(feats["row_end"] <= rec.n_committed)  # their climbs' samples are there
    assert rec.extras["explore"]["drift"]["reference_locks"] >= 1  # the close wrote the rest
    rows = (tmp_path / "sig.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + feats["x_nm"].size
    with h5py.File(out, "r") as f:  # closed properly: plain readers open it
        assert f["entry/exit_status"][0].decode() == "abort"


def test_kill_9_keeps_every_feature_committed(many, tmp_path: Path, capsys) -> None:
    sample, noise = many
    out = tmp_path / "kill.h5"
    proc = _start(sample, noise, out)
    try:
        seen = _wait_for_features(proc, out)
        proc.kill()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    rec = read_scan(out)  # the SWMR reader opens a killed record
    assert rec.exit_status is None
    feats = rec.extras["features"]
    assert feats["x_nm"].size >= seen
    assert np.all(np.isfinite(feats["x_nm"])) and np.all(feats["row_end"] <= rec.n_rows_on_disk)
    assert main(["recover", str(out)]) == 0
    capsys.readouterr()
    with h5py.File(out, "r") as f:  # after recover, plain readers open it too
        n = int(f["entry/features/n_rows"][()])
        assert n == feats["x_nm"].size
        assert np.allclose(f["entry/features/x_nm"][:n], feats["x_nm"])
    assert main(["inspect", str(out)]) == 0
    assert "incomplete" in capsys.readouterr().out
