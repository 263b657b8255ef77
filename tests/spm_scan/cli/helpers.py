"""What the CLI tests share: the one-error-line check, a short climb record, a stage config file."""

from __future__ import annotations

from pathlib import Path

import pytest

from spm_scan.cli import main

PTO = "pto-particles"
START = ("9674", "4132")  # beside a particle of the bundled image: a lock after ~4.6 um
SHORT = ["--max-path-nm", "300"]  # a climb of a fraction of a second, no lock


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


def stage_file(folder: Path, text: str, name: str = "stage.toml") -> Path:
    """A stage config file (``--stage-config``) holding ``text`` (TOML) in ``folder``."""
    path = folder / name
    path.write_text(text)
    return path
