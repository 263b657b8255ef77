"""What the CLI tests share: the one-error-line check, a short climb record, a long scan in a child
process, a stage config file."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from spm_scan.cli import main

PTO = "pto-particles"
START = ("9674", "4132")  # beside a particle of the bundled image: a lock after ~4.6 um
SHORT = ["--max-path-nm", "300"]  # a climb of a fraction of a second, no lock
LONG = ["--no-stop-on-lock", "--max-time-s", "50000"]  # 5x10^7 periods: minutes, never reached
ROOT = Path(__file__).resolve().parents[3]


def one_error_line(capsys: pytest.CaptureFixture[str], command: str) -> str:
    """The only line on stderr, ``spm-scan COMMAND: error: ...`` (asserted)."""
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"spm-scan {command}: error: "), err
    return lines[0]


def short_climb(folder: Path) -> Path:
    """A complete short climb record of the bundled image in ``folder``."""
    out = folder / "rec.h5"
    assert main(["scan", PTO, "--start", *START, *SHORT, "--out", str(out)]) == 0
    return out


def long_scan(out: Path, **popen: Any) -> subprocess.Popen[str]:
    """A real ``spm-scan scan`` of the bundled image to ``out`` that runs for minutes (until a
    signal), in a child process (``popen``: its streams)."""
    argv = [sys.executable, "-m", "spm_scan", "scan", PTO, "--start", *START, *LONG]
    return subprocess.Popen([*argv, "--out", str(out)], text=True, cwd=ROOT, **popen)


def stage_file(folder: Path, text: str, name: str = "stage.toml") -> Path:
    """A stage config file (``--stage-config``) holding ``text`` (TOML) in ``folder``."""
    path = folder / name
    path.write_text(text)
    return path
