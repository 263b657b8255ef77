"""Tests of the socketcand-protocol CAN hub (real sockets on 127.0.0.1, bounded in time)."""

from __future__ import annotations

import faulthandler
import ipaddress
import logging
import os
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from instruments import protocol as proto
from instruments.faults import CAN_ERR_BUSOFF, CAN_ERR_PROT, BusFaults
from instruments.hub import HANDSHAKE_TIMEOUT_S, CanHub, serve_until_signal
from instruments.socketcand import error_line as _error_line
from spm_scan.base.errors import ConfigError, InstrumentError
from spm_scan.cli import main as spm_scan_main

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 5.0
FRAME_RE = re.compile(rb"< frame ([0-9A-F]{3}|[0-9A-F]{8}) (\d+)\.(\d{6}) ((?:[0-9A-F]{2})*) >")


@pytest.fixture(autouse=True)
def _watchdog() -> Iterator[None]:
    """Kill the run with a traceback if a test hangs (no pytest-timeout needed)."""
    faulthandler.dump_traceback_later(60, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


@pytest.fixture(autouse=True)
def _quiet_python_can(caplog: pytest.LogCaptureFixture) -> None:
    # python-can's client logs a WARNING each time a read ends inside a frame.
    caplog.set_level(logging.ERROR, logger="can.interfaces.socketcand.socketcand")


@pytest.fixture
def hub_factory() -> Iterator[Callable[..., CanHub]]:
    hubs: list[CanHub] = []

    def make(**kwargs: object) -> CanHub:
        hub = CanHub(**kwargs)  # type: ignore[arg-type]
        hub.start_in_thread()
        hubs.append(hub)
        return hub

    yield make
    for hub in hubs:
        hub.stop()


@pytest.fixture
def hub(hub_factory: Callable[..., CanHub]) -> CanHub:
    return hub_factory()


@pytest.fixture
def bus_factory() -> Iterator[Callable[..., can.BusABC]]:
    buses: list[can.BusABC] = []

    def make(port: int, channel: str = "vcan0", **kwargs: Any) -> can.BusABC:
        bus = can.Bus(
            interface="socketcand", host="127.0.0.1", port=port, channel=channel, **kwargs
        )
        buses.append(bus)
        return bus

    yield make
    for bus in buses:
        bus.shutdown()


class RawClient:
    """A protocol-level client on a plain socket (every read bounded by a timeout)."""

    def __init__(self, port: int, *, rcvbuf: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(TIMEOUT_S)
        self.sock.connect(("127.0.0.1", port))
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b""

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def read_msg(self, timeout: float = TIMEOUT_S) -> bytes:
        """Read one ``< ... >`` message (raise on timeout or EOF)."""
        deadline = time.monotonic() + timeout
        while b">" not in self.buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no message within {timeout} s, have {self.buf!r}")
            self.sock.settimeout(left)
            chunk = self.sock.recv(4096)
            if not chunk:
                raise EOFError(f"connection closed, have {self.buf!r}")
            self.buf += chunk
        end = self.buf.index(b">") + 1
        msg, self.buf = self.buf[:end], self.buf[end:]
        return msg.lstrip()

    def expect_nothing(self, wait: float = 0.2) -> None:
        self.sock.settimeout(wait)
        try:
            chunk = self.sock.recv(4096)
        except TimeoutError:
            return
        finally:
            self.sock.settimeout(TIMEOUT_S)
        raise AssertionError(f"unexpected data {self.buf + chunk!r}")

    def expect_eof(self, timeout: float = TIMEOUT_S) -> bytes:
        """Read until the hub closes; return what came before."""
        deadline = time.monotonic() + timeout
        data = self.buf
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"hub did not close within {timeout} s, have {data!r}")
            self.sock.settimeout(left)
            try:
                chunk = self.sock.recv(4096)
            except ConnectionResetError:
                return data
            if not chunk:
                return data
            data += chunk

    def handshake(self, channel: str = "vcan0") -> RawClient:
        assert self.read_msg() == b"< hi >"
        self.send(f"< open {channel} >".encode())
        assert self.read_msg() == b"< ok >"
        self.send(b"< rawmode >")
        assert self.read_msg() == b"< ok >"
        return self

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def raw_factory() -> Iterator[Callable[..., RawClient]]:
    clients: list[RawClient] = []

    def make(port: int, *, handshake: str | None = "vcan0", **kwargs: object) -> RawClient:
        c = RawClient(port, **kwargs)  # type: ignore[arg-type]
        clients.append(c)
        if handshake is not None:
            c.handshake(handshake)
        return c

    yield make
    for c in clients:
        c.close()


def wait_for(pred: Callable[[], bool], timeout: float = TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.01)


def recv_or_fail(bus: can.BusABC, timeout: float = TIMEOUT_S) -> can.Message:
    msg = bus.recv(timeout)
    assert msg is not None, "no frame received in time"
    return msg


def assert_error(msg: bytes) -> None:
    """An error reply python-can's client cannot mistake for a CAN error frame."""
    assert msg.startswith(b"< error ") and msg.endswith(b" >"), msg
    first = msg[8:].split(b" ", 1)[0]
    assert not re.fullmatch(rb"[0-9A-Fa-f]+", first), msg
    assert b"<" not in msg[1:] and b">" not in msg[:-1], msg


MESSAGES = [
    can.Message(arbitration_id=0x000, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x7FF, data=bytes(range(8)), is_extended_id=False),
    can.Message(arbitration_id=0x123, data=b"\x0a\xff\x00", is_extended_id=False),
    can.Message(arbitration_id=0x1FFFFFFF, data=b"\xde\xad\xbe\xef", is_extended_id=True),
    can.Message(arbitration_id=0x00000001, data=b"\x01", is_extended_id=True),
    *(
        can.Message(
            arbitration_id=0x200 + n, data=bytes(range(0xF0, 0xF0 + n)), is_extended_id=False
        )
        for n in range(9)
    ),
]


# --------------------------------------------------------------------------- python-can clients


def test_python_can_clients_exchange_frames_both_ways(hub: CanHub, bus_factory) -> None:
    port = hub.address[1]
    a, b = bus_factory(port), bus_factory(port)
    for sender, receiver in ((a, b), (b, a)):
        for sent in MESSAGES:
            t0 = time.time()
            sender.send(sent)
            got = recv_or_fail(receiver)
            assert got.arbitration_id == sent.arbitration_id
            assert got.is_extended_id == sent.is_extended_id
            assert got.dlc == sent.dlc == len(sent.data)
            assert bytes(got.data) == bytes(sent.data)
            assert not got.is_error_frame and not got.is_remote_frame
            assert t0 - 1.0 <= got.timestamp <= time.time() + 1.0
    assert hub.stats.frames_received == hub.stats.frames_relayed == 2 * len(MESSAGES)


def test_sender_does_not_receive_its_own_frames(hub: CanHub, bus_factory) -> None:
    port = hub.address[1]
    a, b, c = bus_factory(port), bus_factory(port), bus_factory(port)
    a.send(can.Message(arbitration_id=0x42, data=b"\x01", is_extended_id=False))
    assert recv_or_fail(b).arbitration_id == 0x42
    assert recv_or_fail(c).arbitration_id == 0x42
    assert a.recv(0.3) is None
    assert hub.stats.frames_relayed == 2


def test_frames_stay_on_their_channel(hub: CanHub, bus_factory) -> None:
    port = hub.address[1]
    a0, b0 = bus_factory(port, "vcan0"), bus_factory(port, "vcan0")
    a1, b1 = bus_factory(port, "vcan1"), bus_factory(port, "vcan1")
    a0.send(can.Message(arbitration_id=0x10, data=b"\x00", is_extended_id=False))
    a1.send(can.Message(arbitration_id=0x11, data=b"\x01", is_extended_id=False))
    assert recv_or_fail(b0).arbitration_id == 0x10
    assert recv_or_fail(b1).arbitration_id == 0x11
    assert b0.recv(0.2) is None and b1.recv(0.2) is None
    assert a0.recv(0.05) is None and a1.recv(0.05) is None


def test_clients_joining_during_traffic_are_not_broken(hub: CanHub, bus_factory, raw_factory):
    """python-can reads "< ok >" with one recv(256) compared to the exact string: frames
    must not arrive in that read (the hub holds them for ``join_grace_s``)."""
    port = hub.address[1]
    sender = raw_factory(port)
    stop = threading.Event()

    def flood() -> None:
        while not stop.is_set():
            sender.send(b"< send 123 1 1 >")
            time.sleep(0.0005)

    t = threading.Thread(target=flood, daemon=True)
    t.start()
    try:
        for _ in range(10):
            bus = bus_factory(port)  # raises CanError on "< ok >< frame ...>"
            assert recv_or_fail(bus).arbitration_id == 0x123
    finally:
        stop.set()
        t.join(TIMEOUT_S)


def test_python_can_connects_to_a_hub_started_late(bus_factory) -> None:
    with socket.socket() as s:  # a free port
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    hub = CanHub(port=port)
    timer = threading.Timer(0.3, hub.start_in_thread)
    timer.start()
    try:
        a = bus_factory(port)  # python-can retries connect() for up to 10 s
        b = bus_factory(port)
        a.send(can.Message(arbitration_id=0x1, data=b"\x02", is_extended_id=False))
        assert bytes(recv_or_fail(b).data) == b"\x02"
    finally:
        timer.join()
        hub.stop()


# --------------------------------------------------------------------------- protocol level


def test_handshake_and_frame_format(hub: CanHub, raw_factory) -> None:
    port = hub.address[1]
    rx = raw_factory(port)
    tx = raw_factory(port)
    t0 = time.time()
    tx.send(b"< send 1a 3 1 a FF >< send 0000001a 0  >\r\n< send 1FFFFFFF 8 0 1 2 3 4 5 6 7 >")
    m1, m2, m3 = rx.read_msg(), rx.read_msg(), rx.read_msg()
    f1, f2, f3 = FRAME_RE.fullmatch(m1), FRAME_RE.fullmatch(m2), FRAME_RE.fullmatch(m3)
    assert f1 and f2 and f3, (m1, m2, m3)
    assert (f1[1], f1[4]) == (b"01A", b"010AFF")
    assert (f2[1], f2[4]) == (b"0000001A", b"")
    assert m2.endswith(b"  >")  # python-can's parser needs the empty data field
    assert (f3[1], f3[4]) == (b"1FFFFFFF", b"0001020304050607")
    assert abs(float(f1[2] + b"." + f1[3]) - t0) < 5.0
    tx.expect_nothing()


def test_echo(hub: CanHub, raw_factory) -> None:
    c = raw_factory(hub.address[1], handshake=None)
    assert c.read_msg() == b"< hi >"
    c.send(b"< echo >")
    assert c.read_msg() == b"< echo >"
    c.send(b"< open vcan0 >< rawmode >< echo >")
    assert [c.read_msg() for _ in range(3)] == [b"< ok >", b"< ok >", b"< echo >"]


BAD_RAW_LINES = [
    b"< send 123 2 1 zz >",  # bad hex
    b"< send 123 3 1 2 >",  # dlc mismatch
    b"< send 123 1 1 2 >",  # dlc mismatch
    b"< send 123 9 1 2 3 4 5 6 7 8 9 >",  # dlc > 8
    b"< send 123 a >",  # dlc not a digit
    b"< send 800 0 >",  # standard id > 7FF
    b"< send 20000000 0 >",  # extended id > 1FFFFFFF
    b"< send 1234 0 >",  # ambiguous id length
    b"< send xyz 0 >",  # id not hex
    b"< send 0x1 0 >",  # no prefixes
    b"< send 12_3 0 >",  # int() would accept this
    b"< send 123 1 123 >",  # byte of 3 digits
    b"< send 123 >",  # missing dlc
    b"< send >",
    b"< frobnicate >",  # unknown command
    b"< bcmmode >",  # known to socketcand, unsupported here
    b"< open vcan1 >",  # already open
    b"< echo extra >",
    b"<send 123 0>",  # no spaces
    b"< >",
    b"hello",  # text outside a message
]


@pytest.mark.parametrize("line", BAD_RAW_LINES, ids=[x.decode() for x in BAD_RAW_LINES])
def test_malformed_lines_get_an_error_and_the_hub_keeps_serving(
    hub: CanHub, raw_factory, line: bytes
) -> None:
    port = hub.address[1]
    bad = raw_factory(port)
    rx = raw_factory(port)
    bad.send(line)
    assert_error(bad.read_msg())
    assert hub.stats.bad_lines == 1
    rx.expect_nothing(0.05)  # nothing relayed
    bad.send(b"< send 321 1 7 >")  # the same client still works
    assert FRAME_RE.fullmatch(rx.read_msg())[4] == b"07"  # type: ignore[index]
    assert hub.stats.frames_received == 1


def test_commands_out_of_order_are_refused(hub: CanHub, raw_factory) -> None:
    c = raw_factory(hub.address[1], handshake=None)
    assert c.read_msg() == b"< hi >"
    for line in (b"< send 123 0 >", b"< rawmode >", b"< open >", b"< open no/slash >",
                 b"< open a_very_long_bus_name >", b"< rawmode now >"):  # fmt: skip
        c.send(line)
        assert_error(c.read_msg())
    c.send(b"< open vcan0 >")
    assert c.read_msg() == b"< ok >"
    c.send(b"< send 123 0 >")  # opened but not in raw mode
    assert_error(c.read_msg())
    c.send(b"< rawmode >")
    assert c.read_msg() == b"< ok >"


@pytest.mark.parametrize(
    "payload",
    [
        b"< send " + b"1 " * 200,
        b"< send 123 0 " + b" " * 300 + b">",
        b"x" * 100 + b"<" + b"y" * 400,
    ],
    ids=["no-terminator", "terminated-too-late", "text-then-long"],
)
def test_overlong_line_is_refused_and_client_dropped(
    hub: CanHub, raw_factory, bus_factory, payload: bytes
) -> None:
    port = hub.address[1]
    a, b = bus_factory(port), bus_factory(port)
    bad = raw_factory(port)
    bad.send(payload)
    rest = bad.expect_eof()
    bad.close()
    assert b"< error line too long" in rest
    assert_error(rest[rest.index(b"< error line") :].split(b">")[0] + b">")
    wait_for(lambda: hub.stats.clients == 2)
    assert hub.stats.clients_dropped == 1
    a.send(can.Message(arbitration_id=0x5, data=b"\x05", is_extended_id=False))
    assert bytes(recv_or_fail(b).data) == b"\x05"


@pytest.mark.parametrize("payload", [b"\x00\x01", b"< send 123 1 \xff >", b"\x1b[2J< echo >"])
def test_garbage_bytes_get_an_error_and_a_disconnect(
    hub: CanHub, raw_factory, bus_factory, payload: bytes
) -> None:
    port = hub.address[1]
    a, b = bus_factory(port), bus_factory(port)
    bad = raw_factory(port)
    bad.send(payload)
    rest = bad.expect_eof()
    assert rest.startswith(b"< error garbage bytes"), rest
    assert_error(rest)
    a.send(can.Message(arbitration_id=0x6, data=b"\x06", is_extended_id=False))
    assert bytes(recv_or_fail(b).data) == b"\x06"


def test_max_clients_is_enforced(hub_factory, bus_factory, raw_factory) -> None:
    hub = hub_factory(max_clients=2)
    port = hub.address[1]
    a, b = bus_factory(port), bus_factory(port)
    extra = raw_factory(port, handshake=None)
    assert extra.expect_eof() == b"< error too many clients >"
    with pytest.raises(can.CanError, match="too many clients"):
        bus_factory(port)
    assert hub.stats.clients_rejected == 2
    a.send(can.Message(arbitration_id=0x7, data=b"\x07", is_extended_id=False))
    assert bytes(recv_or_fail(b).data) == b"\x07"
    b.shutdown()
    wait_for(lambda: hub.stats.clients == 1)
    c = bus_factory(port)  # a slot is free again
    a.send(can.Message(arbitration_id=0x8, data=b"\x08", is_extended_id=False))
    assert bytes(recv_or_fail(c).data) == b"\x08"


def test_idle_connections_cannot_lock_the_hub_out(hub_factory, bus_factory, raw_factory) -> None:
    """Connections that never send ``< open >`` fill every slot, then time out: the real
    client gets in."""
    hub = hub_factory(max_clients=6, handshake_timeout_s=0.5)
    port = hub.address[1]
    idle = [raw_factory(port, handshake=None) for _ in range(5)]
    half = raw_factory(port, handshake=None)  # opens a bus, never enters raw mode
    assert half.read_msg() == b"< hi >"
    half.send(b"< open vcan0 >")
    assert half.read_msg() == b"< ok >"
    wait_for(lambda: hub.stats.clients == 6)
    with pytest.raises(can.CanError, match="too many clients"):
        bus_factory(port)  # locked out while they hold the slots
    t0 = time.monotonic()
    for c in [*idle, half]:
        got = c.expect_eof(timeout=TIMEOUT_S)
        assert got.endswith(b"< error handshake timeout: no open and rawmode within 0.5 s >"), got
    print(f"idle clients dropped {time.monotonic() - t0:.3f} s after the lock-out")
    deadline = time.monotonic() + TIMEOUT_S
    while True:  # the slots free up as the hub closes them
        try:
            a = bus_factory(port)
            break
        except can.CanError:
            assert time.monotonic() < deadline, hub.stats
            time.sleep(0.05)
    b = bus_factory(port)
    time.sleep(0.15)  # past the join grace
    a.send(can.Message(arbitration_id=0x10, data=b"\x10", is_extended_id=False))
    assert bytes(recv_or_fail(b).data) == b"\x10"
    st = hub.stats
    assert st.handshake_timeouts == 6 and st.clients_dropped == 6 and st.clients == 2


def test_clients_in_raw_mode_are_never_timed_out(hub_factory, bus_factory) -> None:
    hub = hub_factory(handshake_timeout_s=0.2)
    a, b = bus_factory(hub.address[1]), bus_factory(hub.address[1])
    time.sleep(0.6)  # three timeouts later
    a.send(can.Message(arbitration_id=0x11, data=b"\x11", is_extended_id=False))
    assert bytes(recv_or_fail(b).data) == b"\x11"
    assert hub.stats.handshake_timeouts == 0 and hub.stats.clients == 2


def test_default_handshake_timeout() -> None:
    assert HANDSHAKE_TIMEOUT_S == 5.0
    hub = CanHub()
    assert hub._handshake_s == HANDSHAKE_TIMEOUT_S


def test_rate_limit_discards_excess_frames(hub_factory, raw_factory) -> None:
    hub = hub_factory(max_frames_per_s=10.0, burst_frames=5)
    port = hub.address[1]
    rx = raw_factory(port)
    tx = raw_factory(port)
    time.sleep(0.15)  # past the join grace
    tx.send(b"< send 100 0  >" * 20)
    got = 0
    with pytest.raises(TimeoutError):
        while True:
            assert FRAME_RE.fullmatch(rx.read_msg(timeout=0.3))
            got += 1
    assert 5 <= got <= 7
    s = hub.stats
    assert s.frames_received == got and s.frames_rate_limited == 20 - got
    assert s.frames_dropped == 20 - got


def test_slow_reader_is_dropped_not_buffered(hub_factory, raw_factory, bus_factory) -> None:
    hub = hub_factory(max_queue_bytes=8192, max_frames_per_s=1e9)
    port = hub.address[1]
    slow = raw_factory(port, rcvbuf=4096)  # on vcan0, never reads
    tx = raw_factory(port)  # on vcan0, the only sender
    a, b = bus_factory(port, "vcan1"), bus_factory(port, "vcan1")
    burst = b"< send 123 8 1 2 3 4 5 6 7 8 >" * 500
    time.sleep(0.15)  # past the join grace, so the hub writes to the slow socket
    deadline = time.monotonic() + 20.0
    while hub.stats.clients_dropped == 0:
        assert time.monotonic() < deadline, hub.stats
        tx.send(burst)
        tx.send(b"< echo >")  # wait until the hub has relayed the burst
        assert tx.read_msg() == b"< echo >"
    assert hub.stats.clients_dropped == 1 and hub.stats.clients == 3
    received = slow.expect_eof(timeout=20.0)
    assert 0 < len(received) < 10 * 2**20  # bounded backlog
    tx.send(b"< echo >")  # the others are still served
    assert tx.read_msg() == b"< echo >"
    a.send(can.Message(arbitration_id=0x9, data=b"\x09", is_extended_id=False))
    assert bytes(recv_or_fail(b).data) == b"\x09"


# --------------------------------------------------------------------------- fault injection


def test_fault_drop_all(hub_factory, bus_factory) -> None:
    hub = hub_factory(faults=BusFaults(drop_p=1.0))
    a, b = bus_factory(hub.address[1]), bus_factory(hub.address[1])
    for i in range(5):
        a.send(can.Message(arbitration_id=i, data=b"", is_extended_id=False))
    assert b.recv(0.3) is None
    assert hub.stats.frames_dropped_fault == 5 and hub.stats.frames_relayed == 0


def test_fault_duplicate_all(hub_factory, bus_factory) -> None:
    hub = hub_factory(faults=BusFaults(duplicate_p=1.0))
    a, b = bus_factory(hub.address[1]), bus_factory(hub.address[1])
    a.send(can.Message(arbitration_id=0x33, data=b"\x33", is_extended_id=False))
    assert recv_or_fail(b).arbitration_id == 0x33
    assert recv_or_fail(b).arbitration_id == 0x33
    assert b.recv(0.2) is None
    assert hub.stats.frames_duplicated == 1 and hub.stats.frames_relayed == 2


def test_fault_delay_and_jitter_keep_order(hub_factory, bus_factory) -> None:
    hub = hub_factory(faults=BusFaults(delay_s=0.2, jitter_s=0.05, seed=3))
    a, b = bus_factory(hub.address[1]), bus_factory(hub.address[1])
    t0 = time.monotonic()
    for i in range(30):
        a.send(can.Message(arbitration_id=i, data=bytes([i]), is_extended_id=False))
    first = recv_or_fail(b)
    assert time.monotonic() - t0 >= 0.2
    ids = [first.arbitration_id] + [recv_or_fail(b).arbitration_id for _ in range(29)]
    assert ids == list(range(30))


def test_fault_seed_is_deterministic(hub_factory, raw_factory) -> None:
    def run() -> list[bytes]:
        hub = hub_factory(faults=BusFaults(drop_p=0.5, seed=1234), join_grace_s=0.0)
        rx = raw_factory(hub.address[1])
        tx = raw_factory(hub.address[1])
        tx.send(b"".join(b"< send %03X 0  >" % i for i in range(40)) + b"< echo >")
        assert tx.read_msg() == b"< echo >"  # all 40 processed
        got = []
        with pytest.raises(TimeoutError):
            while True:
                got.append(FRAME_RE.fullmatch(rx.read_msg(timeout=0.2))[1])  # type: ignore[index]
        return got

    first, second = run(), run()
    assert first == second and 5 < len(first) < 35


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"drop_p": 1.5}, "drop_p"),
        ({"duplicate_p": -0.1}, "duplicate_p"),
        ({"delay_s": -1.0}, "delay_s"),
        ({"jitter_s": float("nan")}, "jitter_s"),
        ({"seed": 1.5}, "seed"),
    ],
)
def test_faults_are_validated(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=f"BusFaults.{field}"):
        BusFaults(**kwargs)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- configuration, life


@pytest.mark.parametrize("host", ["0.0.0.0", "192.0.2.1", "::", "10.1.2.3"])
def test_non_loopback_bind_is_refused(host: str) -> None:
    with pytest.raises(ConfigError, match="loopback") as info:
        CanHub(host=host)
    assert isinstance(info.value, ValueError)
    CanHub(host=host, allow_remote=True)  # allowed on request (not bound here)


def test_localhost_name_is_accepted() -> None:
    hub = CanHub(host="localhost")
    try:
        host, port = hub.start()
        assert host in ("127.0.0.1", "::1") and port > 0
    finally:
        hub.stop()


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"port": -1}, "port"),
        ({"port": 70000}, "port"),
        ({"port": True}, "port"),
        ({"max_clients": 0}, "max_clients"),
        ({"max_line_bytes": 10}, "max_line_bytes"),
        ({"max_frames_per_s": 0}, "max_frames_per_s"),
        ({"max_queue_bytes": 10}, "max_queue_bytes"),
        ({"join_grace_s": -1}, "join_grace_s"),
        ({"handshake_timeout_s": 0}, "handshake_timeout_s"),
        ({"handshake_timeout_s": float("nan")}, "handshake_timeout_s"),
        ({"handshake_timeout_s": 1e9}, "handshake_timeout_s"),
        ({"faults": "none"}, "faults"),
        ({"host": ""}, "host"),
    ],
)
def test_hub_config_is_validated(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=f"^{field}:"):
        CanHub(**kwargs)  # type: ignore[arg-type]


def test_lifecycle(raw_factory) -> None:
    hub = CanHub()
    with pytest.raises(InstrumentError):
        _ = hub.address
    host, port = hub.start()
    assert (host, port) == hub.address == hub.start() and host == "127.0.0.1"
    assert hub.start_in_thread() == port
    c = raw_factory(port)
    hub.stop()
    hub.stop()  # idempotent
    c.expect_eof()
    with pytest.raises(InstrumentError, match="stopped"):
        hub.start()
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=1.0).close()


def test_stop_before_serving_and_context_manager() -> None:
    hub = CanHub()
    hub.start()
    hub.stop()  # never served
    with CanHub() as hub2:
        port = hub2.address[1]
        with socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT_S) as s:
            assert s.recv(64) == b"< hi >"
    assert hub2.stats.clients_total == 1


def test_error_line_is_never_read_as_an_error_frame() -> None:
    assert _error_line("bad dlc") == b"< error hub: bad dlc >"  # "bad" is hex
    assert _error_line("dlc mismatch") == b"< error dlc mismatch >"
    assert _error_line("unknown <command>") == b"< error unknown command >"
    assert_error(_error_line("add 1"))


# --------------------------------------------------------------------------- process mode


def _start_hub_process(*args: str) -> tuple[subprocess.Popen[str], int]:
    code = (
        "from spm_scan.cli import main; "
        f"raise SystemExit(main({['can-hub', '--port', '0', *args]!r}))"
    )
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], 20.0)
    if not ready:
        proc.kill()
        raise AssertionError("hub process printed nothing within 20 s")
    line = proc.stdout.readline()
    m = re.fullmatch(r"listening on 127\.0\.0\.1:(\d+)\n", line)
    if m is None:
        proc.kill()
        raise AssertionError(f"unexpected first line {line!r}: {proc.communicate(timeout=10)}")
    return proc, int(m[1])


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_main_process_serves_until_signal(bus_factory, sig: signal.Signals) -> None:
    proc, port = _start_hub_process()
    try:
        a, b = bus_factory(port), bus_factory(port)
        a.send(can.Message(arbitration_id=0x1AB, data=b"\x01\x02", is_extended_id=False))
        got = recv_or_fail(b)
        assert (got.arbitration_id, bytes(got.data)) == (0x1AB, b"\x01\x02")
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 128 + sig, err  # 143, 130: the README's codes
        # SIGTERM as Ctrl-C: a clean stop, said in one line
        assert err.splitlines() == [
            f"spm-scan can-hub: stopped by {sig.name} (2 clients served, 1 frames relayed)"
        ], err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)


@pytest.mark.skipif(not hasattr(signal, "SIGTERM"), reason="needs SIGTERM")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_serve_until_signal_stops_the_hub_and_says_which(bus_factory, sig) -> None:
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signal handlers are installed only in the main thread")
    hub = CanHub()
    port = hub.start()[1]
    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    seen: list[bytes] = []

    def client() -> None:
        try:
            a, b = bus_factory(port), bus_factory(port)
            time.sleep(0.15)
            a.send(can.Message(arbitration_id=0x12, data=b"\x12", is_extended_id=False))
            seen.append(bytes(recv_or_fail(b).data))
        finally:
            os.kill(os.getpid(), sig)

    th = threading.Thread(target=client, daemon=True)
    th.start()
    got = serve_until_signal(hub)
    th.join(TIMEOUT_S)
    assert got == sig and seen == [b"\x12"]
    assert {s: signal.getsignal(s) for s in before} == before  # handlers restored
    with pytest.raises(OSError):  # stopped: nothing listens any more
        socket.create_connection(("127.0.0.1", port), timeout=1.0).close()


def _start_cli_hub(*args: str) -> tuple[subprocess.Popen[str], int]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "spm_scan.cli", "can-hub", "--port", "0", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], 60.0)
    if not ready:
        proc.kill()
        raise AssertionError("spm-scan can-hub printed nothing within 60 s")
    line = proc.stdout.readline()
    m = re.fullmatch(r"listening on 127\.0\.0\.1:(\d+)\n", line)
    if m is None:
        proc.kill()
        raise AssertionError(f"unexpected first line {line!r}: {proc.communicate(timeout=10)}")
    return proc, int(m[1])


def test_cli_can_hub_times_out_idle_clients_and_stops_on_sigterm(raw_factory, bus_factory):
    proc, port = _start_cli_hub("--handshake-timeout-s", "0.3")
    try:
        idle = raw_factory(port, handshake=None)
        assert b"handshake timeout" in idle.expect_eof(timeout=TIMEOUT_S)
        a, b = bus_factory(port), bus_factory(port)
        time.sleep(0.15)
        a.send(can.Message(arbitration_id=0x13, data=b"\x13", is_extended_id=False))
        assert bytes(recv_or_fail(b).data) == b"\x13"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 143, err
        lines = err.splitlines()
        assert lines[-1] == (
            "spm-scan can-hub: stopped by SIGTERM (3 clients served, 1 frames relayed)"
        ), err
        # the idle client's disconnection is logged once; nothing else
        assert len(lines) == 2 and "handshake timeout" in lines[0], err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)


def test_main_refuses_a_remote_host(capsys: pytest.CaptureFixture[str]) -> None:
    assert spm_scan_main(["can-hub", "--host", "0.0.0.0", "--port", "0"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "loopback" in err and err.count("\n") == 1


def test_main_reports_a_busy_port(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        assert spm_scan_main(["can-hub", "--port", str(s.getsockname()[1])]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "cannot listen" in err


# ------------------------------------------------------------- timing (not run by default)


@pytest.mark.benchmark
def test_ping_pong_round_trips_per_second(bus_factory) -> None:
    """Print round trips/s between two python-can clients through a hub process."""
    proc, port = _start_hub_process()
    try:
        a, b = bus_factory(port, tcp_tune=True), bus_factory(port, tcp_tune=True)
        time.sleep(0.2)
        stop = threading.Event()

        def echo() -> None:
            while not stop.is_set():
                m = b.recv(0.2)
                if m is not None:
                    b.send(can.Message(arbitration_id=0x101, data=m.data, is_extended_id=False))

        t = threading.Thread(target=echo, daemon=True)
        t.start()
        n = 3000
        t0 = time.perf_counter()
        for i in range(n):
            a.send(can.Message(arbitration_id=0x100, data=[i & 0xFF], is_extended_id=False))
            assert recv_or_fail(a).data[0] == i & 0xFF
        rate = n / (time.perf_counter() - t0)
        stop.set()
        t.join(TIMEOUT_S)
        print(f"\nping-pong through hub process: {rate:,.0f} round trips/s")
    finally:
        proc.terminate()
        proc.communicate(timeout=10)


def test_fault_error_frames_reach_python_can_as_error_frames(hub_factory, bus_factory) -> None:
    hub = hub_factory(faults=BusFaults(error_frame_p=1.0))
    a, b = bus_factory(hub.address[1]), bus_factory(hub.address[1])
    a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
    err, frame = recv_or_fail(b), recv_or_fail(b)
    assert err.is_error_frame and err.arbitration_id == CAN_ERR_PROT
    assert not frame.is_error_frame and frame.arbitration_id == 0x123 and frame.data == b"\x01\x02"
    assert hub.stats.faults_injected["error_frames"] == 1


def test_fault_wrong_dlc_and_out_of_range(hub_factory, bus_factory) -> None:
    hub = hub_factory(faults=BusFaults(corrupt_dlc_p=1.0, seed=4))
    a, b = bus_factory(hub.address[1]), bus_factory(hub.address[1])
    data = proto.encode_payload(proto.PositionReadback(1.0, 2.0, 3))
    a.send(
        can.Message(
            arbitration_id=proto.frame_id(proto.PositionReadback, 1),
            data=data,
            is_extended_id=False,
        )
    )
    assert len(recv_or_fail(b).data) < 8
    hub = hub_factory(faults=BusFaults(corrupt_range_p=1.0))
    a, b = bus_factory(hub.address[1]), bus_factory(hub.address[1])
    a.send(
        can.Message(
            arbitration_id=proto.frame_id(proto.PositionReadback, 1),
            data=data,
            is_extended_id=False,
        )
    )
    got = proto.decode_payload(proto.PositionReadback, recv_or_fail(b).data)
    assert proto.invalid_value(got) is not None and got.y_nm == 2.0 and got.counter == 3


def test_fault_cut_bus_and_bus_off(hub_factory, bus_factory) -> None:
    hub = hub_factory(faults=BusFaults(silence_after_frames=2))
    a, b = bus_factory(hub.address[1]), bus_factory(hub.address[1])
    for i in range(5):
        a.send(can.Message(arbitration_id=i, data=b"", is_extended_id=False))
    assert [recv_or_fail(b).arbitration_id for _ in range(2)] == [0, 1]
    assert b.recv(0.2) is None and hub.stats.frames_dropped_fault == 3
    hub = hub_factory(faults=BusFaults(bus_off_after_frames=1, bus_off_s=0.3))
    a, b = bus_factory(hub.address[1]), bus_factory(hub.address[1])
    a.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False))
    a.send(can.Message(arbitration_id=2, data=b"", is_extended_id=False))  # -> bus-off
    a.send(can.Message(arbitration_id=3, data=b"", is_extended_id=False))  # lost in bus-off
    assert recv_or_fail(b).arbitration_id == 1
    err = recv_or_fail(b)
    assert err.is_error_frame and err.arbitration_id & CAN_ERR_BUSOFF
    assert b.recv(0.1) is None
    time.sleep(0.3)
    a.send(can.Message(arbitration_id=4, data=b"", is_extended_id=False))
    assert recv_or_fail(b).arbitration_id == 4  # recovered


def test_hub_cannot_restart_a_node() -> None:
    with pytest.raises(ConfigError, match="restart_after_frames: expected None at the hub"):
        CanHub(faults=BusFaults(restart_after_frames=10))


def test_default_bind_is_loopback() -> None:
    hub = CanHub()
    try:
        host, _ = hub.start()
        assert ipaddress.ip_address(host).is_loopback
    finally:
        hub.stop()


def test_hub_never_evaluates_input(hub: CanHub, raw_factory) -> None:
    """The hub parses with regular expressions and int(); nothing evaluates or executes."""
    import inspect
    import re as re_

    import instruments.hub as hub_module
    import instruments.socketcand as wire_module

    src = inspect.getsource(hub_module) + inspect.getsource(wire_module)
    for pattern in (r"(?<![.\w])eval\(", r"(?<![.\w])exec\(", r"(?<![.\w])compile\(", r"\bpickle\b", r"\bsubprocess\b",
                    r"os\.system", r"__import__", r"\bmarshal\b", r"\bshelve\b"):  # fmt: skip
        assert not re_.search(pattern, src), pattern
    c = raw_factory(hub.address[1], handshake=None)
    assert c.read_msg() == b"< hi >"
    c.send(b"< open __import__('os').system('true') >< echo >")
    assert c.read_msg().startswith(b"< error ")
    assert c.read_msg() == b"< echo >"  # still served
