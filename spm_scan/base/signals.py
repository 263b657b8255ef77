"""Ctrl-C and SIGTERM that always land: one latch for the whole process.

Python's own handler raises ``KeyboardInterrupt`` wherever the signal lands.  Inside a
finaliser (a weakref callback, a ``__del__``: h5py, numba and llvmlite run many) the exception
is printed as "Exception ignored in ..." and lost, and the program runs on: about 1 in 40
SIGTERMs sent while numba loaded made ``spm-scan scan`` exit 0 after its whole budget (issue
21), 2 in 5 Ctrl-Cs during HDF5 writes did the same before the tick loop deferred them.

:func:`installed` (``spm-scan``'s ``main`` enters it before anything heavy is imported)
takes SIGINT and SIGTERM for the whole run:

* a signal raises at once, like Python's handler (``KeyboardInterrupt`` for Ctrl-C,
  :class:`~spm_scan.base.errors.Terminated` for SIGTERM), and is remembered;
* one lost in a finaliser reaches ``sys.unraisablehook``: the latch takes it (no "Exception
  ignored" line) and delivers the signal again, so it is raised again in ordinary code;
* inside :func:`deferred` (the tick loop, closing a record) the first signal only sets the
  latch, which the code checks where stopping is safe; a second one raises at once;
* :func:`pending` says whether a signal came (``main`` exits 130/143 even if some library
  swallowed the exception, and a record closing then is closed ``abort``).

Without :func:`installed` (the library used from Python), :func:`deferred` takes the two
signals for its block only, where their handlers are Python's defaults.
"""

from __future__ import annotations

import _thread
import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Any

from spm_scan.base.errors import Interrupted, Terminated, raise_terminated

__all__ = ["deferred", "ending", "installed", "pending"]

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def exception_for(signum: int) -> KeyboardInterrupt:
    """What a signal raises: :class:`Terminated` for SIGTERM, :class:`Interrupted` (a
    ``KeyboardInterrupt``) for Ctrl-C."""
    return Terminated() if signum == signal.SIGTERM else Interrupted()


class _Latch:
    """The handler's state: the signals delivered, and the deferred blocks open."""

    def __init__(self) -> None:
        self.delivered: list[int] = []
        self.deferring = 0
        self.latched: list[int] = []
        self.ended = False

    def on_signal(self, signum: int, frame: FrameType | None) -> None:
        if self.ended:  # the run is already ending because of one (an echo, a repeat)
            return
        self.delivered.append(signum)
        if self.deferring and not self.latched:
            self.latched.append(signum)
            return
        raise exception_for(signum)


_installed: _Latch | None = None


REDELIVER_S = 0.005
"""How soon a signal whose exception a finaliser lost is delivered again (from a timer thread:
delivered from the hook itself, its handler would run, and raise, inside the hook)."""


def _again(latch: _Latch, signum: int) -> None:
    if _installed is latch and not latch.ended:
        _thread.interrupt_main(signal.Signals(signum))


def ending() -> None:
    """The run ends because of a signal (its exception reached the top): from now on the
    latch ignores signals, and delivers none again."""
    if _installed is not None:
        _installed.ended = True


def _on_unraisable(hook: Callable[[Any], object]) -> Callable[[Any], object]:
    def on_unraisable(u: Any) -> object:
        latch = _installed
        if latch is not None and isinstance(u.exc_value, KeyboardInterrupt) and latch.delivered:
            # our exception, lost in a finaliser: the signal again, to land in ordinary code
            again = threading.Timer(REDELIVER_S, _again, (latch, latch.delivered[-1]))
            again.daemon = True
            again.start()
            return None
        return hook(u)

    return on_unraisable


@contextlib.contextmanager
def installed() -> Iterator[None]:
    """SIGINT and SIGTERM through the latch for the block (main thread only; the previous
    handlers and ``sys.unraisablehook`` are put back when it ends)."""
    global _installed
    if threading.current_thread() is not threading.main_thread() or _installed is not None:
        yield
        return
    latch = _Latch()
    before = {sig: signal.getsignal(sig) for sig in SIGNALS}
    hook = sys.unraisablehook
    _installed = latch
    try:
        for sig in SIGNALS:
            signal.signal(sig, latch.on_signal)
        sys.unraisablehook = _on_unraisable(hook)
        yield
    finally:
        for sig, h in before.items():
            signal.signal(sig, h if h is not None else signal.SIG_DFL)
        sys.unraisablehook = hook
        _installed = None


def pending() -> KeyboardInterrupt | None:
    """The exception of the first signal delivered since :func:`installed` began (None: no
    signal, or no latch installed)."""
    latch = _installed
    if latch is None or not latch.delivered:
        return None
    return exception_for(latch.delivered[0])


@contextlib.contextmanager
def deferred() -> Iterator[Callable[[], KeyboardInterrupt | None]]:
    """A block where the first Ctrl-C or SIGTERM only sets the latch; a second raises at once.

    Yields ``caught()``: the exception of the first signal that arrived in the block, or
    None; the block raises it where stopping is safe (a loop also asks :func:`pending`, for a
    signal some library swallowed before the block).  Nothing is raised when the block ends.
    """
    latch = _installed
    own: dict[signal.Signals, Any] = {}
    if latch is None:
        latch = _Latch()
        if threading.current_thread() is threading.main_thread():
            defaults = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: raise_terminated}
            for sig in SIGNALS:
                h = signal.getsignal(sig)
                if h is defaults[sig] or (sig == signal.SIGTERM and h == signal.SIG_DFL):
                    own[sig] = h
                    signal.signal(sig, latch.on_signal)
    outer = latch.latched
    latch.latched = []
    latch.deferring += 1

    def caught() -> KeyboardInterrupt | None:
        return exception_for(latch.latched[0]) if latch.latched else None

    try:
        yield caught
    finally:
        latch.deferring -= 1
        latch.latched = outer or latch.latched
        for sig, h in own.items():
            signal.signal(sig, h)
