"""Files and inputs a user can get wrong end in one line and exit 2; a bug says so.

Each case was a traceback (exit 1) before: a 10-byte ``.h5``, the ``.partial`` file a killed
sweep leaves, a binary file given as a drift profile or as seeds.  An unexpected exception
(a bug) is reported as an internal error in one line, with the traceback under ``-v``.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from spm_scan.cli import app, main
from tests.spm_scan.cli.helpers import one_error_line

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture
def binary_file(tmp_path: Path) -> Path:
    path = tmp_path / "random.bin"
    path.write_bytes(np.random.default_rng(1).bytes(300))
    return path


@pytest.mark.parametrize("command", ["reconstruct", "inspect", "recover"])
def test_a_ten_byte_h5_is_one_line(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "ten.h5"
    path.write_bytes(b"\x89HDF\r\n\x1a\n\x03\x08")  # the first 10 bytes of a record
    args = ["--out", str(tmp_path / "m.h5")] if command == "reconstruct" else []
    assert main([command, str(path), *args]) == 2
    line = one_error_line(capsys, command)
    assert "ten.h5" in line and "truncated" in line


KILLED_SWEEP = """
import os, signal, sys
from spm_scan.jobs.sweep import CLIMB_KINDS, point_columns
from spm_scan.records.sweep import SweepWriter

w = SweepWriter.create(sys.argv[1], overwrite=False, config_json="{}", sample={"name": "x"},
                       grid={}, climb_columns=CLIMB_KINDS, point_columns=point_columns(()),
                       climbs_planned=3)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_inspect_of_a_killed_sweep_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A sweep killed before its first commit: the file is there under its name (streamed), and
    inspect says in one line how far it got, exit 0 (it reads: not an error)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = tmp_path / "sw.h5"
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(KILLED_SWEEP), str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=False,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert main(["inspect", str(out)]) == 0
    text = capsys.readouterr().out
    assert "sweep, incomplete, 0 of 1 points and 0 of 3 climbs committed" in text, text


def test_track_with_a_binary_drift_profile_is_one_line(
    binary_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(
        [
            "track",
            "pto-particles",
            "--start",
            "9674",
            "4132",
            "--drift-profile",
            str(binary_file),
            "--out",
            str(tmp_path / "t.h5"),
        ]
    )
    assert rc == 2
    line = one_error_line(capsys, "track")
    assert "random.bin" in line and "not a text file" in line
    assert not (tmp_path / "t.h5").exists()


def test_stage_sim_with_a_binary_drift_profile_is_one_line(
    binary_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["stage-sim", "pto-particles", "--drift-profile", str(binary_file)]) == 2
    line = one_error_line(capsys, "stage-sim")
    assert "random.bin" in line and "not a text file" in line


def test_compare_with_binary_seeds_is_one_line(
    binary_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = str(tmp_path / "report.h5")  # a file name: compare now checks --out first
    rc = main(["compare", "pto-particles", "--seeds", str(binary_file), "--out", out])
    assert rc == 2
    line = one_error_line(capsys, "compare")
    assert "random.bin" in line and "not a text file" in line


def _buggy(a: argparse.Namespace) -> int:
    return {}["a bug"]  # type: ignore[no-any-return]


def test_a_bug_is_an_internal_error_with_the_traceback_under_v(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    real = app.build_parser

    def parser_with_a_bug() -> argparse.ArgumentParser:
        p = real()
        p.set_defaults(func=_buggy)
        for action in p._subparsers._group_actions if p._subparsers else []:
            for sub in getattr(action, "choices", {}).values():
                sub.set_defaults(func=_buggy)
        return p

    monkeypatch.setattr(app, "build_parser", parser_with_a_bug)
    path = tmp_path / "x.h5"
    assert main(["inspect", str(path)]) == 1
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "internal error" in lines[0] and "KeyError" in lines[0] and "-v" in lines[0]
    assert main(["-v", "inspect", str(path)]) == 1
    err = capsys.readouterr().err
    assert "internal error" in err and "Traceback" in err and "_buggy" in err
