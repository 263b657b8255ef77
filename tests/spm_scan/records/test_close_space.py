"""Issue 21: closing a record must not need twice its size free.

Every climb adds groups SWMR cannot create (``probe``, ``design``, ``lock_tests``), and the
close added them to a copy of the whole record, then renamed it: a disk with room for the
record but not for a second one lost the exit status at the very end ("cannot write the final
groups").  Where there is no room for the copy, the groups now go into the record in place.
"""

from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

import spm_scan.records.scan as scan_mod
from spm_scan.cli import main
from spm_scan.records.scan import read_scan

ROOT = Path(__file__).resolve().parents[3]
SCAN = ["scan", "pto-particles", "--start", "9674", "4132", "--no-stop-on-lock"]


@pytest.mark.parametrize("room", [True, False], ids=["room-for-a-copy", "no-room"])
def test_close_copies_only_where_there_is_room(
    room: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    real = scan_mod.shutil.disk_usage
    inodes: list[int] = []

    def usage(path: object) -> object:
        out = tmp_path / "s.h5"
        inodes.append(out.stat().st_ino)
        u = real(path)  # type: ignore[arg-type]
        return u if room else u._replace(free=out.stat().st_size // 2)

    monkeypatch.setattr(scan_mod.shutil, "disk_usage", usage)
    out = tmp_path / "s.h5"
    assert main([*SCAN, "--max-time-s", "3", "--out", str(out)]) == 0
    rec = read_scan(out)
    assert rec.exit_status == "success" and {"probe", "design", "lock_tests"} <= set(rec.extras)
    assert (out.stat().st_ino == inodes[0]) is not room  # in place: the same file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"]
    assert main(["recover", str(out)]) == 0  # nothing to clear: closed properly
    assert "nothing to clear" in capsys.readouterr().out


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tmpfs needs root")
def test_a_record_larger_than_the_free_space_left_still_closes(tmp_path: Path) -> None:
    """A 2 MB tmpfs and a record of 1.5 MB: the copy (another 1.5 MB) cannot fit (main: exit 2,
    "cannot write the final groups", the record left incomplete)."""
    where = tmp_path / "small"
    where.mkdir()
    mount = ["mount", "-t", "tmpfs", "-o", "size=2m", f"spm-{uuid.uuid4().hex[:8]}", str(where)]
    proc = subprocess.run(mount, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {proc.stderr.strip() or proc.returncode}")
    try:
        out = where / "big.h5"
        r = subprocess.run(
            [sys.executable, "-m", "spm_scan", *SCAN, "--max-time-s", "45", "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=ROOT,
        )
        assert r.returncode == 0, r.stderr
        size = out.stat().st_size
        assert size > 1.0e6  # more than the free space a copy would need
        rec = read_scan(out)
        assert rec.exit_status == "success" and rec.n_committed == 45_000
        assert "probe" in rec.extras
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)
