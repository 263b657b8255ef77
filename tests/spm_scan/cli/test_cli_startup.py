"""What the command line imports before it runs a command: python-can only for the commands
that take a bus (importing it costs ~0.1-0.3 s of every ``spm-scan`` call)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


def _python(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # this checkout, from any working directory
    return subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, timeout=120, cwd=cwd, env=env
    )


def _imported(importtime_stderr: str) -> set[str]:
    """The modules ``python -X importtime`` reports (``import time: self | cumulative | name``)."""
    names = set()
    for line in importtime_stderr.splitlines():
        if line.startswith("import time:") and line.count("|") == 2:
            names.add(line.rsplit("|", 1)[1].strip())
    return names


def _talks_can(names: set[str]) -> list[str]:
    return sorted(n for n in names if n.split(".")[0] in ("can", "cantools"))


@pytest.mark.parametrize(
    "argv",
    [
        ["--version"],
        ["datasets", "list"],
        ["inspect", "not-a-record.h5"],
        ["can-hub", "--help"],
        ["scan", "--help"],
        ["stage-sim", "--help"],
    ],
    ids=[
        "--version",
        "datasets list",
        "inspect",
        "can-hub --help",
        "scan --help",
        "stage-sim --help",
    ],
)
def test_commands_without_a_bus_import_no_python_can(argv: list[str], tmp_path: Path) -> None:
    """The bus options are spm-scan's own (``--can-interface``, ``--can-channel``,
    ``--can-config``; the rest in the stage config file): no command imports python-can to
    build its parser or print its help."""
    (tmp_path / "not-a-record.h5").write_bytes(b"not HDF5")
    r = _python("-X", "importtime", "-m", "spm_scan", *argv, cwd=tmp_path)
    assert r.returncode in (0, 2), r.stderr[-2000:]
    names = _imported(r.stderr)
    assert "spm_scan.cli.app" in names, "importtime reported nothing"
    assert _talks_can(names) == [], f"spm-scan {' '.join(argv)} imported python-can"


CHECK = """
import contextlib, io, sys
from spm_scan.cli import build_parser, main

parser = build_parser()
out = io.StringIO()
with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
    parser.parse_args(["scan", "--help"])
assert "--can-interface" in out.getvalue() and "--stage-config" in out.getvalue()
assert "can" not in sys.modules, "scan --help imported python-can"

# the direct stage resolves no bus: python-can is not imported by a scan on it
err = io.StringIO()
with contextlib.redirect_stderr(err):
    rc = main(["scan", "pto-particles", "--start", "9674", "4132", "--max-path-nm", "50",
               "--out", "direct.h5"])
assert rc == 0, err.getvalue()
assert "can" not in sys.modules, "a scan on the direct stage imported python-can"
# the can stage does, when it runs
with contextlib.redirect_stderr(err):
    rc = main(["scan", "pto-particles", "--start", "9674", "4132", "--max-path-nm", "50",
               "--stage", "can", "--out", "can.h5"])
assert rc == 0 and "can" in sys.modules, err.getvalue()
print("ok")
"""


def test_python_can_is_imported_by_the_command_that_opens_a_bus(tmp_path: Path) -> None:
    env_free = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env = {**env_free, "PYTHONPATH": str(ROOT), "HOME": str(tmp_path)}
    r = subprocess.run(
        [sys.executable, "-c", CHECK],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
        env=env,
    )
    assert r.returncode == 0 and r.stdout.strip().splitlines()[-1] == "ok", r.stderr[-3000:]
