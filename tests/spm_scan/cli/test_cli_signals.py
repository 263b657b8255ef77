"""Issue 21, signals that always land: Ctrl-C and SIGTERM at any moment of a run end it with
130 or 143 and one line (:mod:`spm_scan.base.signals`, installed by ``main`` first).

Reproduced first: about 1 in 40 SIGTERMs sent 0.4-0.65 s after ``spm-scan scan`` started
(numba loading) was raised inside a finaliser, printed as "Exception ignored in ...
llvmlite ..." and lost; the scan then ran its whole budget and exited 0.  The latch now takes
what a finaliser lost and delivers the signal again, and a signal some library swallowed
still ends the run.  The statistical test (``-m slow``) sends the signal at random moments of
the start-up window; the default run has the deterministic cases.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from spm_scan.cli import main
from spm_scan.records.scan import read_scan
from tests.spm_scan.cli.helpers import LONG, PTO, ROOT, START, long_scan

LOSE_A_SIGNAL = """
import os, signal, sys, weakref
import spm_scan.cli.scans as scans

real = scans._cmd_scan

def lose(sig):
    # a finaliser that is running when the signal's handler raises: the exception is
    # 'ignored' by Python, as llvmlite's were while numba loaded
    class Heavy:
        pass
    h = Heavy()
    weakref.finalize(h, lambda: (os.kill(os.getpid(), sig), sum(range(10000))))
    del h

def cmd(a):
    lose(getattr(signal, os.environ["LOSE"]))
    return real(a)

scans._cmd_scan = cmd
from spm_scan.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize(
    ("sig", "code", "line"),
    [("SIGTERM", 143, "terminated (SIGTERM)"), ("SIGINT", 130, "interrupted")],
)
def test_a_signal_lost_in_a_finaliser_still_ends_the_run(
    sig: str, code: int, line: str, tmp_path: Path
) -> None:
    out = tmp_path / "s.h5"
    t0 = time.monotonic()
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            LOSE_A_SIGNAL,
            "scan",
            PTO,
            "--start",
            *START,
            *LONG,
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        env={**os.environ, "LOSE": sig},
    )
    assert r.returncode == code, r.stderr[-2000:]
    assert r.stderr.splitlines() == [f"spm-scan scan: {line}"]  # no "Exception ignored"
    assert not out.exists()  # it never started: the signal came before the record
    assert time.monotonic() - t0 < 120


def test_a_signal_a_library_swallowed_still_ends_the_scan(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A bare ``except:`` that eats the exception: the tick loop stops at its first block, the
    record is closed ``abort`` with the rows it has, and the exit code is 143."""
    import spm_scan.cli.scans as scans

    real = scans._cmd_scan

    def cmd(a: object) -> int:
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            sum(range(10000))  # the handler runs here
        except BaseException:
            pass
        return real(a)  # type: ignore[arg-type]

    monkeypatch.setattr(scans, "_cmd_scan", cmd)
    out = tmp_path / "s.h5"
    assert main(["scan", PTO, "--start", *START, *LONG, "--out", str(out)]) == 143
    assert capsys.readouterr().err.splitlines() == ["spm-scan scan: terminated (SIGTERM)"]
    rec = read_scan(out)
    assert rec.exit_status == "abort" and "SIGTERM" in rec.reason
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # put back after the run


def test_sigterm_during_the_close_leaves_abort_not_incomplete(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Closing copies the record to add its final groups; a SIGTERM in the copy cut it short
    and left the record without an exit status.  The close now finishes (the signal waits),
    closes ``abort``, and the run exits 143."""
    import shutil

    import spm_scan.records.scan as scan_mod

    copy = shutil.copyfile

    def copy_and_signal(src: object, dst: object) -> object:
        os.kill(os.getpid(), signal.SIGTERM)
        sum(range(10000))
        return copy(src, dst)  # type: ignore[arg-type]

    monkeypatch.setattr(scan_mod.shutil, "copyfile", copy_and_signal)
    out = tmp_path / "s.h5"
    assert main(["scan", PTO, "--start", *START, "--max-path-nm", "400", "--out", str(out)]) == 143
    assert capsys.readouterr().err.splitlines()[-1] == "spm-scan scan: terminated (SIGTERM)"
    rec = read_scan(out)
    assert rec.exit_status == "abort" and rec.reason.startswith("terminated (SIGTERM) while")
    assert "probe" in rec.extras and rec.n_committed > 0  # the final groups are there
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"]  # no .partial left


def _trial(sig: signal.Signals, delay_s: float, out: Path) -> tuple[str, str]:
    """One real ``spm-scan scan`` sent ``sig`` ``delay_s`` after it started: its outcome."""
    p = long_scan(out, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    time.sleep(delay_s)
    p.send_signal(sig)
    try:
        _, err = p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()
        return "dropped: still running 120 s after the signal", ""
    code, line = (143, "terminated (SIGTERM)") if sig == signal.SIGTERM else (130, "interrupted")
    if p.returncode == code and err.splitlines() == [f"spm-scan scan: {line}"]:
        if out.exists() and read_scan(out).exit_status != "abort":
            return "landed, but the record is not abort", err
        return "landed", err
    if p.returncode != 0 and "spm-scan scan:" not in err and _MAIN not in err:
        # the interpreter starting or importing spm_scan.cli, before main took the signals:
        # SIGTERM's default action (-15), Ctrl-C's KeyboardInterrupt (a traceback, or
        # "Fatal Python error: init_import_site" while it imports site)
        return "before main: the interpreter's default action", err
    return f"wrong: rc {p.returncode}", err


_MAIN = 'spm_scan/cli/__init__.py", line'
"""A traceback through ``spm_scan.cli.main``: main had taken the signals."""


@pytest.mark.slow
@pytest.mark.parametrize(
    ("sig", "trials"), [(signal.SIGTERM, 80), (signal.SIGINT, 40)], ids=["SIGTERM", "SIGINT"]
)
def test_signals_across_the_start_up_window_always_land(
    sig: signal.Signals, trials: int, tmp_path: Path
) -> None:
    """``trials`` real scans, each sent the signal at a uniform random moment 0-2.5 s after it
    started (the interpreter, the imports, numba loading and compiling, the record created,
    the first blocks): every one ends with the code and one line, or (only in the first
    fraction of a second, before ``main`` runs) by the signal's default action."""
    rng = random.Random(21)
    outcomes: dict[str, list[float]] = {}
    for k in range(trials):
        delay = rng.uniform(0.0, 2.5)
        what, err = _trial(sig, delay, tmp_path / f"t{k}.h5")
        outcomes.setdefault(what, []).append(round(delay, 3))
        assert what in ("landed", "before main: the interpreter's default action"), (
            what,
            delay,
            err[-2000:],
        )
    print({k: (len(v), min(v), max(v)) for k, v in outcomes.items()})
    early = outcomes.get("before main: the interpreter's default action", [])
    assert all(d < 0.6 for d in early), early  # only before spm-scan's code runs
