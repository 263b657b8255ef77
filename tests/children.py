"""Child processes of the tests and benchmarks (a stage node, a hub, a scan): their first line
with a deadline, and their stop.  One copy for the SocketCAN and cross-process tests and the
explore benchmark's CAN run."""

from __future__ import annotations

import selectors
import signal
import subprocess


def first_line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    """The child's first stdout line, with a deadline (never hangs the run): an AssertionError
    naming the command when nothing comes in ``timeout_s`` (the child is killed) or when it
    exits before its first line."""
    sel = selectors.DefaultSelector()
    assert proc.stdout is not None
    sel.register(proc.stdout, selectors.EVENT_READ)
    if not sel.select(max(timeout_s, 0.0)):
        proc.kill()
        proc.wait()
        raise AssertionError(f"no output from {proc.args!r} within {timeout_s:.0f} s")
    line = proc.stdout.readline().strip()
    if not line:
        proc.wait(timeout=10)
        raise AssertionError(f"{proc.args!r} exited {proc.returncode} before its first line")
    return line


def stop(proc: subprocess.Popen[str], timeout_s: float = 10.0) -> None:
    """SIGTERM (the child's clean shutdown), then kill after ``timeout_s``."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
