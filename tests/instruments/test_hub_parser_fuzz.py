"""Property-based fuzzing of the hub's socketcand line parser and handler (hypothesis).

The hub's own receive path (``_on_readable`` -> ``_process_input`` -> ``_handle_line``) is
driven through real connected sockets (``socket.socketpair``), one client that fuzzes and one
listener on the same bus, without the selector loop: any exception would escape to the test
(the loop would hide it behind ``log.exception``).  Properties: no exception, bounded time
(SIGALRM watchdog), the input buffer never holds a complete line or more than
``max_line_bytes``, every reply is a well-formed ``< ... >`` message, frames relayed to the
listener are well-formed ``< frame ... >`` lines and the listener is never dropped; a message
split anywhere gets the same replies as in one piece.  The driver is ``fuzz/hub_driver.py``
(shared with the atheris harness ``fuzz/fuzz_hub.py``).
"""

from __future__ import annotations

import contextlib
import importlib.util
import signal
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

FAST = settings(
    max_examples=150, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)
LONG = settings(FAST, max_examples=5000)


@contextlib.contextmanager
def within(seconds: float) -> Iterator[None]:
    def alarm(signum: int, frame: object) -> None:
        raise TimeoutError(f"the parser took longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


_spec = importlib.util.spec_from_file_location(
    "hub_driver", Path(__file__).parents[2] / "fuzz" / "hub_driver.py"
)
assert _spec is not None and _spec.loader is not None
hd = importlib.util.module_from_spec(_spec)
sys.modules["hub_driver"] = hd
_spec.loader.exec_module(hd)


def _feed(chunks: list[bytes], *, join: bool) -> None:
    with within(5.0):
        hd.feed(chunks, joined=join)


TOKENS = st.sampled_from(
    [
        "send", "open", "rawmode", "echo", "frame", "error", "bcmmode", "vcan0", "7FF", "800",
        "1FFFFFFF", "20000000", "0", "8", "9", "ff", "FFF", "-1", "", "<", ">", "x" * 70,
    ]
) | st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=12)  # fmt: skip
LINES = st.lists(TOKENS, max_size=12).map(lambda ts: ("< " + " ".join(ts) + " >").encode())
CHUNKS = st.lists(st.binary(max_size=200) | LINES, min_size=1, max_size=20)


@FAST
@given(chunks=CHUNKS, join=st.booleans())
def test_arbitrary_bytes_and_lines_never_break_the_parser(chunks: list[bytes], join: bool) -> None:
    _feed(chunks, join=join)


@pytest.mark.slow
@LONG
@given(chunks=CHUNKS, join=st.booleans())
def test_arbitrary_bytes_and_lines_long(chunks: list[bytes], join: bool) -> None:
    _feed(chunks, join=join)


@FAST
@given(
    line=LINES,
    cut=st.lists(st.integers(1, 8), min_size=1, max_size=10),
)
def test_a_message_split_anywhere_is_handled_once(line: bytes, cut: list[int]) -> None:
    """Byte-at-a-time or any split: the same replies as in one piece."""

    pieces, pos = [], 0
    for k in cut * (len(line) // max(1, sum(cut)) + 1):
        if pos >= len(line):
            break
        pieces.append(line[pos : pos + k])
        pos += k
    if pos < len(line):
        pieces.append(line[pos:])
    with within(5.0):
        assert hd.replies_to(pieces) == hd.replies_to([line])


def test_the_harness_sees_a_relayed_frame() -> None:
    """The properties can fail: a valid send reaches the listener as a frame line."""
    hub = hd.CanHub(max_line_bytes=64, join_grace_s=0.0)
    a, sa = hd.client(hub, "a")
    b, sb = hd.client(hub, "b")
    hd.join(hub, a, sa)
    hd.join(hub, b, sb)
    sa.sendall(b"< send 123 2 01 ff >")
    hub._on_readable(a)
    hub._flush(b)
    got = hd.drain(sb)
    assert hd.FRAME.fullmatch(got) and b" 01FF >" in got
