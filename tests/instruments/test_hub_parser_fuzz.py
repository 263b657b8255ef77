"""Property-based fuzzing of the hub's socketcand line parser and handler (hypothesis).

The hub's own receive path (``_on_readable`` -> ``_process_input`` -> ``_handle_line``) is
driven through real connected sockets (``socket.socketpair``), one client that fuzzes and one
listener on the same bus, without the selector loop: any exception would escape to the test
(the loop would hide it behind ``log.exception``).  Properties: no exception, bounded time
(SIGALRM watchdog), the input buffer never holds a complete line or more than
``max_line_bytes``, every reply is a well-formed ``< ... >`` message, frames relayed to the
listener are well-formed ``< frame ... >`` lines, and a client that sent garbage is closed or
keeps a usable state.
"""

from __future__ import annotations

import contextlib
import re
import signal
import socket
import time
from collections.abc import Iterator

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from instruments.hub import CanHub, _Client, _State

FAST = settings(
    max_examples=150, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)
LONG = settings(FAST, max_examples=5000)
MESSAGE = re.compile(rb"< [\x20-\x7e]*? >")
FRAME = re.compile(rb"< frame ([0-9A-F]{3}|[0-9A-F]{8}) \d+\.\d{6} (?:[0-9A-F]{2}){0,8} >")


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


def _client(hub: CanHub, name: str) -> tuple[_Client, socket.socket]:
    ours, theirs = socket.socketpair()
    ours.setblocking(False)
    theirs.setblocking(False)
    c = _Client(sock=ours, peer=name, tokens=hub._burst, refill_t=time.monotonic())
    hub._clients[ours.fileno()] = c
    return c, theirs


def _drain(s: socket.socket) -> bytes:
    out = b""
    while True:
        try:
            chunk = s.recv(1 << 16)
        except (BlockingIOError, InterruptedError):
            return out
        except OSError:
            return out
        if not chunk:
            return out
        out += chunk


def _feed(chunks: list[bytes], *, join: bool) -> None:
    hub = CanHub(max_line_bytes=64, join_grace_s=0.0, max_queue_bytes=4096)
    listener, lsock = _client(hub, "listener")
    fuzzer, fsock = _client(hub, "fuzzer")
    try:
        if join:  # both on bus vcan0 in raw mode, so fuzzed sends reach the listener
            for c, s in ((listener, lsock), (fuzzer, fsock)):
                s.sendall(b"< open vcan0 >< rawmode >")
                hub._on_readable(c)
                assert c.state is _State.RAW
            _drain(lsock)
            _drain(fsock)
        replies = b""
        with within(5.0):
            for chunk in chunks:
                if fuzzer.closed:
                    break
                try:
                    fsock.sendall(chunk)
                except OSError:
                    break  # the hub closed the connection
                hub._on_readable(fuzzer)
                replies += _drain(fsock)
                if not fuzzer.closed:
                    assert len(fuzzer.inbuf) < 64
                    assert b">" not in fuzzer.inbuf  # every complete message was handled
                    assert len(fuzzer.outbuf) <= 4096
        replies += bytes(fuzzer.outbuf)
        assert MESSAGE.sub(b"", replies) == b"", replies
        relayed = _drain(lsock) + bytes(listener.outbuf)
        assert FRAME.sub(b"", relayed) == b"", relayed
        assert not listener.closed
    finally:
        for c in (listener, fuzzer):
            hub._close(c)
        lsock.close()
        fsock.close()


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

    def replies(chunks: list[bytes]) -> bytes:
        hub = CanHub(max_line_bytes=64, join_grace_s=0.0)
        c, s = _client(hub, "split")
        out = b""
        try:
            for chunk in chunks:
                if c.closed:
                    break
                s.sendall(chunk)
                hub._on_readable(c)
                out += _drain(s)
            return out + bytes(c.outbuf)
        finally:
            hub._close(c)
            s.close()

    pieces, pos = [], 0
    for k in cut * (len(line) // max(1, sum(cut)) + 1):
        if pos >= len(line):
            break
        pieces.append(line[pos : pos + k])
        pos += k
    if pos < len(line):
        pieces.append(line[pos:])
    assert replies(pieces) == replies([line])


def test_the_harness_sees_a_relayed_frame() -> None:
    """The properties can fail: a valid send reaches the listener as a frame line."""
    hub = CanHub(max_line_bytes=64, join_grace_s=0.0)
    a, sa = _client(hub, "a")
    b, sb = _client(hub, "b")
    for c, s in ((a, sa), (b, sb)):
        s.sendall(b"< open vcan0 >< rawmode >")
        hub._on_readable(c)
    _drain(sb)
    sa.sendall(b"< send 123 2 01 ff >")
    hub._on_readable(a)
    hub._flush(b)
    got = _drain(sb)
    assert FRAME.fullmatch(got) and b" 01FF >" in got
