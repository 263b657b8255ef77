"""Drive the hub's receive path (``_on_readable`` -> ``_process_input`` -> ``_handle_line``)
through real connected sockets, without the selector loop (which would hide an exception
behind ``log.exception``).  Shared by ``tests/instruments/test_hub_parser_fuzz.py`` and the
atheris harness ``fuzz/fuzz_hub.py``.

:func:`feed` raises ``AssertionError`` when a property breaks: the input buffer holds a
complete message or more than ``max_line_bytes``, a reply is not a ``< ... >`` message, a
frame relayed to the listener is not a well-formed ``< frame ... >`` line, or the listener
was dropped; any exception of the hub escapes as it is.
"""

from __future__ import annotations

import re
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from instruments.hub import CanHub, _Client, _State

MAX_LINE = 64
MAX_QUEUE = 4096
MESSAGE = re.compile(rb"< [\x20-\x7e]*? >")
FRAME = re.compile(rb"< frame ([0-9A-F]{3}|[0-9A-F]{8}) \d+\.\d{6} (?:[0-9A-F]{2}){0,8} >")


def client(hub: CanHub, name: str) -> tuple[_Client, socket.socket]:
    """A hub-side client on one end of a socket pair; returns it and the other end."""
    ours, theirs = socket.socketpair()
    ours.setblocking(False)
    theirs.setblocking(False)
    c = _Client(sock=ours, peer=name, tokens=hub._burst, refill_t=time.monotonic())
    hub._clients[ours.fileno()] = c
    return c, theirs


def drain(s: socket.socket) -> bytes:
    """Everything readable now on ``s``."""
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


def join(hub: CanHub, c: _Client, s: socket.socket) -> None:
    """Put a client on bus vcan0 in raw mode."""
    s.sendall(b"< open vcan0 >< rawmode >")
    hub._on_readable(c)
    assert c.state is _State.RAW
    drain(s)


def feed(chunks: list[bytes], *, joined: bool) -> None:
    """Send ``chunks`` one by one from a client (on a bus with a listener if ``joined``)."""
    hub = CanHub(max_line_bytes=MAX_LINE, join_grace_s=0.0, max_queue_bytes=MAX_QUEUE)
    listener, lsock = client(hub, "listener")
    fuzzer, fsock = client(hub, "fuzzer")
    try:
        if joined:
            join(hub, listener, lsock)
            join(hub, fuzzer, fsock)
        replies = b""
        for chunk in chunks:
            if fuzzer.closed:
                break
            try:
                fsock.sendall(chunk)
            except OSError:
                break  # the hub closed the connection
            hub._on_readable(fuzzer)
            replies += drain(fsock)
            if not fuzzer.closed:
                assert len(fuzzer.inbuf) < MAX_LINE, fuzzer.inbuf
                assert b">" not in fuzzer.inbuf, fuzzer.inbuf  # complete messages handled
                assert len(fuzzer.outbuf) <= MAX_QUEUE
        replies += bytes(fuzzer.outbuf)
        assert MESSAGE.sub(b"", replies) == b"", replies
        relayed = drain(lsock) + bytes(listener.outbuf)
        assert FRAME.sub(b"", relayed) == b"", relayed
        assert not listener.closed
    finally:
        for c in (listener, fuzzer):
            hub._close(c)
        lsock.close()
        fsock.close()


def replies_to(chunks: list[bytes]) -> bytes:
    """The hub's replies to ``chunks`` sent one by one (for split-invariance checks)."""
    hub = CanHub(max_line_bytes=MAX_LINE, join_grace_s=0.0)
    c, s = client(hub, "split")
    out = b""
    try:
        for chunk in chunks:
            if c.closed:
                break
            s.sendall(chunk)
            hub._on_readable(c)
            out += drain(s)
        return out + bytes(c.outbuf)
    finally:
        hub._close(c)
        s.close()
