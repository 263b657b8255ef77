"""A small CAN hub that speaks the socketcand protocol (raw mode) on the loopback interface.

Machines without kernel CAN (no ``vcan0``) still need the stage controller and the simulated
stage node in separate processes on one CAN bus.  :class:`CanHub` is that bus: a TCP server
implementing the subset of the `socketcand <https://github.com/linux-can/socketcand>`_
protocol that python-can's stock ``socketcand`` interface uses, so both sides are ordinary
python-can buses::

    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="vcan0")

The messages, their checks and the frame and error lines are :mod:`instruments.socketcand`'s;
this module is the server: ``< open BUS >``, ``< rawmode >``, then every ``< send ... >`` relayed
as ``< frame ... >`` to every other raw client on the bus.  A sender does not receive its own
frames (CAN_RAW's default ``CAN_RAW_RECV_OWN_MSGS = 0``).

The hub binds 127.0.0.1 by default and refuses non-loopback addresses unless
``allow_remote=True``.  Every line is validated; overlong lines, non-ASCII/control bytes,
too many clients, clients that never finish the handshake (``< open BUS >`` and
``< rawmode >`` within ``handshake_timeout_s``, else disconnected: idle connections cannot
hold the client slots), frame floods (token bucket per client) and slow readers (bounded
output queue) are handled without unbounded memory.  Input is only ever parsed (regular
expressions, ``int(..., 16)``): never evaluated or executed.  Optional
:class:`~instruments.faults.BusFaults` act on every relayed frame (drops, duplicates,
reordering, delays, truncated or out-of-range payloads, error frames -- sent as socketcand
``< error ID SEC.USEC >`` messages, which python-can reads as error frames --, a bus-off
and a silent bus) for fault-injection tests.

Only the standard library is used (``selectors``, one thread), plus the project's fault model.
What the hub keeps per connection (``_Client``, its handshake ``_State``) and its counters
(``_Counters``, snapshot :class:`HubStats`) are :mod:`instruments.hubstate`'s; this module
re-exports them.  The command line (``spm-scan can-hub``) is :mod:`spm_scan.cli.can_bus`'s.
"""

from __future__ import annotations

import functools
import heapq
import ipaddress
import logging
import selectors
import signal
import socket
import threading
import time
from collections.abc import Callable, Sequence
from types import FrameType
from typing import Any

from instruments.faults import BusFaults, FaultInjector
from instruments.hubstate import HubStats, _Client, _Counters, _State
from instruments.socketcand import (
    ALLOWED_BYTES,
    BUS_NAME,
    LT,
    MIN_LINE_BYTES,
    UNSUPPORTED,
    WHITESPACE,
    BadMessage,
    error_frame_line,
    error_line,
    frame_line,
    message_tokens,
    parse_send,
)
from spm_scan.base.errors import ConfigError, InstrumentError, check_finite

__all__ = ["HANDSHAKE_TIMEOUT_S", "STOP_SIGNALS", "CanHub", "HubStats", "serve_until_signal"]

log = logging.getLogger(__name__)

_LINGER_S = 1.0  # a client being closed may drain our last message for this long
#: default time a client has from "< hi >" to its "< rawmode >", s (python-can's client
#: needs about a millisecond on loopback; 5 s leaves room for a loaded machine)
HANDSHAKE_TIMEOUT_S = 5.0
#: the signals :func:`serve_until_signal` stops on
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


def _check_int(name: str, value: Any, lo: int, hi: int) -> int:
    """Validate an int in [lo, hi]; raise :class:`ConfigError` naming the field."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{name}: expected an int in [{lo}, {hi}], got {value!r}")
    return value


class CanHub:
    """A socketcand-protocol CAN hub on TCP (loopback by default).

    Parameters
    ----------
    host : str
        Address to bind.  Must be a loopback address (``127.0.0.1``, ``::1``, ``localhost``)
        unless ``allow_remote`` is True.  python-can's client connects over IPv4 only.
    port : int
        TCP port, 0 to let the OS choose (read it back from :meth:`start` or :attr:`address`).
    max_clients : int
        Connections served at once; further ones get ``< error too many clients >`` and are
        closed.
    max_line_bytes : int
        Longest accepted message, bytes; a client sending a longer one gets an error and is
        disconnected.
    faults : BusFaults or None
        Faults injected into relayed frames, decided once per frame sent (not per receiver),
        like a disturbance on the bus itself; None relays faithfully.  ``restart_after_frames``
        is refused (only a node can restart).
    allow_remote : bool
        Allow binding a non-loopback address (exposes an unauthenticated bus to the network).
    max_frames_per_s : float
        Sustained frame rate allowed per client (token bucket); excess frames are discarded
        and counted in :attr:`HubStats.frames_rate_limited`.
    burst_frames : int or None
        Bucket depth, frames; None means ``max(1, max_frames_per_s / 10)``.
    max_queue_bytes : int
        Largest output backlog the hub keeps per client, bytes, beyond what the kernel's
        socket buffers hold (a few MB on Linux loopback); a client whose backlog still
        exceeds it after a write attempt reads too slowly and is disconnected.
    join_grace_s : float
        After ``< ok >`` to ``< rawmode >``, frames for that client are held (queued, not
        lost) this long, s.  python-can's client reads the ``< ok >`` with one ``recv(256)``
        compared to the exact string, so a frame arriving in the same read would make its
        constructor fail.
    handshake_timeout_s : float
        Time a connection has from ``< hi >`` to ``< ok >`` for its ``< rawmode >``, s; a
        client still in the handshake then gets ``< error handshake timeout ... >`` and is
        disconnected, so connections that never open a bus cannot hold the client slots.

    Notes
    -----
    One thread runs the event loop (:meth:`serve_forever`, or :meth:`start_in_thread`); the
    other methods and properties may be called from any thread.  A stopped hub cannot be
    restarted: create a new one.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        max_clients: int = 64,
        max_line_bytes: int = 256,
        faults: BusFaults | None = None,
        allow_remote: bool = False,
        max_frames_per_s: float = 50_000.0,
        burst_frames: int | None = None,
        max_queue_bytes: int = 1 << 20,
        join_grace_s: float = 0.1,
        handshake_timeout_s: float = HANDSHAKE_TIMEOUT_S,
    ) -> None:
        if not isinstance(host, str) or not host.strip():
            raise ConfigError(f"host: expected a non-empty host name or address, got {host!r}")
        self._port = _check_int("port", port, 0, 65535)
        self._max_clients = _check_int("max_clients", max_clients, 1, 4096)
        self._max_line = _check_int("max_line_bytes", max_line_bytes, MIN_LINE_BYTES, 65536)
        if faults is not None and not isinstance(faults, BusFaults):
            raise ConfigError(f"faults: expected a BusFaults or None, got {faults!r}")
        if faults is not None and faults.restart_after_frames is not None:
            raise ConfigError(
                "faults.restart_after_frames: expected None at the hub (only a node restarts), "
                f"got {faults.restart_after_frames!r}"
            )
        rate = check_finite("max_frames_per_s", max_frames_per_s)
        if rate <= 0:
            raise ConfigError(f"max_frames_per_s: expected a number > 0, got {max_frames_per_s!r}")
        if burst_frames is None:
            burst_frames = max(1, int(rate / 10))
        self._burst = float(_check_int("burst_frames", burst_frames, 1, 10**9))
        self._rate = rate
        self._max_queue = _check_int("max_queue_bytes", max_queue_bytes, 4096, 1 << 30)
        grace = check_finite("join_grace_s", join_grace_s)
        if not 0.0 <= grace <= 5.0:
            raise ConfigError(f"join_grace_s: expected a number in [0, 5], got {join_grace_s!r}")
        self._grace = grace
        handshake = check_finite("handshake_timeout_s", handshake_timeout_s)
        if not 0.0 < handshake <= 3600.0:
            raise ConfigError(
                f"handshake_timeout_s: expected a number in (0, 3600], got {handshake_timeout_s!r}"
            )
        self._handshake_s = handshake
        self._host = host.strip()
        self._allow_remote = bool(allow_remote)
        try:
            literal = ipaddress.ip_address(self._host)
        except ValueError:
            literal = None  # a host name: checked once resolved, in start()
        if literal is not None:
            self._check_loopback(literal)
        self._injector = FaultInjector(faults) if faults is not None and faults.active else None

        self._lock = threading.Lock()
        self._sel: selectors.BaseSelector | None = None
        self._lsock: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._bound: tuple[str, int] | None = None
        self._running = False
        self._closed = False
        self._stop_flag = False
        self._loop_ident: int | None = None
        self._thread: threading.Thread | None = None
        self._finished = threading.Event()

        self._clients: dict[int, _Client] = {}
        self._buses: dict[str, set[_Client]] = {}
        self._dirty: set[_Client] = set()
        self._timers: list[tuple[float, int, Callable[[], None]]] = []
        self._timer_seq = 0
        self._n = _Counters()

    # ------------------------------------------------------------------ public API

    def _check_loopback(self, ip: ipaddress.IPv4Address | ipaddress.IPv6Address) -> None:
        if not ip.is_loopback and not self._allow_remote:
            raise ConfigError(
                "host: expected a loopback address (127.0.0.1, ::1 or localhost) unless "
                f"allow_remote=True, got {self._host!r} ({ip})"
            )

    def start(self) -> tuple[str, int]:
        """Bind and listen (idempotent).

        Returns
        -------
        tuple of (str, int)
            The bound host address and port.

        Raises
        ------
        ConfigError
            The host resolves to a non-loopback address and ``allow_remote`` is False.
        InstrumentError
            The address cannot be resolved or bound, or the hub was stopped.
        """
        with self._lock:
            bound = self._start_locked()
        log.info("can hub listening on %s:%d", *bound)
        return bound

    def _start_locked(self) -> tuple[str, int]:
        if self._closed:
            raise InstrumentError("can hub: this hub was stopped; create a new CanHub")
        if self._bound is not None:
            return self._bound
        try:
            infos = socket.getaddrinfo(
                self._host, self._port, socket.AF_UNSPEC, socket.SOCK_STREAM, 0,
                socket.AI_PASSIVE,
            )  # fmt: skip
        except OSError as exc:
            raise InstrumentError(f"can hub: cannot resolve host {self._host!r}: {exc}") from exc
        family, _, _, _, sockaddr = infos[0]
        self._check_loopback(ipaddress.ip_address(str(sockaddr[0]).split("%", 1)[0]))
        lsock = socket.socket(family, socket.SOCK_STREAM)
        try:
            lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            lsock.bind(sockaddr)
            lsock.listen(min(self._max_clients, 128))
            lsock.setblocking(False)
        except OSError as exc:
            lsock.close()
            raise InstrumentError(
                f"can hub: cannot listen on {self._host}:{self._port}: {exc}"
            ) from exc
        self._lsock = lsock
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel = selectors.DefaultSelector()
        self._sel.register(lsock, selectors.EVENT_READ, "listen")
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        name = lsock.getsockname()
        self._bound = (str(name[0]), int(name[1]))
        return self._bound

    @property
    def address(self) -> tuple[str, int]:
        """The bound ``(host, port)``; raises :class:`InstrumentError` before :meth:`start`."""
        if self._bound is None:
            raise InstrumentError("can hub: not started (call start() first)")
        return self._bound

    @property
    def stats(self) -> HubStats:
        """A snapshot of the counters (see :class:`HubStats`)."""
        faults = dict(self._injector.stats) if self._injector is not None else {}
        return self._n.snapshot(len(self._clients), faults)

    def serve_forever(self) -> None:
        """Run the event loop in the calling thread until :meth:`stop` (binds if needed)."""
        with self._lock:
            if self._running:
                raise InstrumentError("can hub: serve_forever is already running")
            if self._closed or self._stop_flag:
                self._finished.set()
                return
            bound = self._start_locked()
            self._running = True
            self._loop_ident = threading.get_ident()
        log.info("can hub serving on %s:%d", *bound)
        try:
            self._loop()
        finally:
            with self._lock:
                self._teardown()
                self._running = False
            self._finished.set()
            log.info("can hub stopped")

    def start_in_thread(self) -> int:
        """Bind, then serve in a daemon thread.

        Returns
        -------
        int
            The bound TCP port.
        """
        _, port = self.start()
        with self._lock:
            if self._thread is not None:
                return port
            self._thread = threading.Thread(
                target=self.serve_forever, name=f"can-hub:{port}", daemon=True
            )
        self._thread.start()
        return port

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop serving and close every connection (idempotent, any thread).

        Parameters
        ----------
        timeout_s : float
            How long to wait for the loop thread to finish, s (not waited for when called
            from the loop's own thread, e.g. a signal handler).
        """
        self._request_stop()
        with self._lock:
            running = self._running
            if not running and not self._closed:
                self._teardown()
        if running and threading.get_ident() != self._loop_ident:
            self._finished.wait(timeout_s)
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)

    def __enter__(self) -> CanHub:
        self.start_in_thread()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ event loop

    def _request_stop(self) -> None:
        """Ask the loop to stop; lock-free, so safe in a signal handler."""
        self._stop_flag = True
        self._wake()

    def _wake(self) -> None:
        w = self._wake_w
        if w is not None:
            try:
                w.send(b"\0")
            except OSError:
                pass  # full (a wake-up is pending anyway) or closed

    def _loop(self) -> None:
        sel = self._sel
        assert sel is not None
        read_ev, write_ev = selectors.EVENT_READ, selectors.EVENT_WRITE
        while not self._stop_flag:
            timeout = None
            if self._timers:
                timeout = max(0.0, self._timers[0][0] - time.monotonic())
            for key, mask in sel.select(timeout):
                data = key.data
                if isinstance(data, _Client):
                    try:
                        if mask & read_ev and not data.closed:
                            self._on_readable(data)
                        if mask & write_ev and not data.closed:
                            self._flush(data)
                    except Exception:  # a bug must cost one client, not the bus
                        log.exception("can hub: internal error serving %s", data.peer)
                        self._close(data)
                elif data == "listen":
                    self._accept()
                else:  # "wake"
                    try:
                        key.fileobj.recv(4096)  # type: ignore[union-attr]
                    except OSError:
                        pass
            if self._timers:
                self._run_timers()
            if self._dirty:
                self._flush_dirty()

    def _teardown(self) -> None:
        """Close every socket (lock held; loop not running)."""
        self._closed = True
        for client in list(self._clients.values()):
            self._close(client)
        for sock in (self._lsock, self._wake_r, self._wake_w):
            if sock is not None:
                sock.close()
        if self._sel is not None:
            self._sel.close()
        self._lsock = self._wake_r = self._wake_w = None
        self._sel = None
        self._timers.clear()

    def _schedule(self, due: float, fn: Callable[[], None]) -> None:
        self._timer_seq += 1
        heapq.heappush(self._timers, (due, self._timer_seq, fn))

    def _run_timers(self) -> None:
        now = time.monotonic()
        timers = self._timers
        while timers and timers[0][0] <= now:
            _, _, fn = heapq.heappop(timers)
            try:
                fn()
            except Exception:
                log.exception("can hub: internal error in a timer")

    def _accept(self) -> None:
        assert self._lsock is not None and self._sel is not None
        for _ in range(64):
            try:
                sock, addr = self._lsock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. EMFILE: keep serving the others
                log.warning("can hub: accept failed: %s", exc)
                return
            peer = f"{addr[0]}:{addr[1]}"
            if len(self._clients) >= self._max_clients:
                self._n.clients_rejected += 1
                log.warning("can hub: refusing %s: %d clients connected", peer, self._max_clients)
                try:
                    sock.send(error_line("too many clients"))
                except OSError:
                    pass
                sock.close()
                continue
            sock.setblocking(False)
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:
                pass
            client = _Client(sock=sock, peer=peer, tokens=self._burst, refill_t=time.monotonic())
            self._clients[sock.fileno()] = client
            self._sel.register(sock, selectors.EVENT_READ, client)
            self._n.clients_total += 1
            log.info("can hub: client %s connected", peer)
            client.outbuf += b"< hi >"
            self._schedule(
                time.monotonic() + self._handshake_s,
                functools.partial(self._handshake_expired, client),
            )
            self._flush(client)

    def _handshake_expired(self, c: _Client) -> None:
        """Disconnect a client still in the handshake ``handshake_timeout_s`` after it came."""
        if c.closed or c.state in (_State.RAW, _State.CLOSING):
            return
        self._n.handshake_timeouts += 1
        limit = f"{self._handshake_s:g} s"
        c.outbuf += error_line(f"handshake timeout: no open and rawmode within {limit}")
        self._begin_close(c, f"handshake timeout: no open and rawmode within {limit}")

    def _on_readable(self, c: _Client) -> None:
        try:
            data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            log.info("can hub: client %s: %s", c.peer, exc)
            self._close(c)
            return
        if not data:
            log.info("can hub: client %s disconnected", c.peer)
            self._close(c)
            return
        if c.state is _State.CLOSING:
            return  # draining: discard
        if data.translate(None, ALLOWED_BYTES):
            self._reject(c, "garbage bytes: the protocol is printable ASCII")
            self._begin_close(c, "sent non-ASCII or control bytes")
            return
        c.inbuf += data
        self._process_input(c)

    def _process_input(self, c: _Client) -> None:
        buf = c.inbuf
        n = len(buf)
        pos = 0
        max_line = self._max_line
        while pos < n:
            if buf[pos] in WHITESPACE:
                pos += 1
                continue
            if buf[pos] != LT:
                nxt = buf.find(b"<", pos)
                pos = n if nxt < 0 else nxt
                if not c.in_garbage:  # one error per run of garbage, however it arrives
                    self._reject(c, "syntax: text outside a message")
                c.in_garbage = nxt < 0
                if c.closed:
                    return
                continue
            c.in_garbage = False
            end = buf.find(b">", pos, pos + max_line)
            if end < 0:
                if n - pos >= max_line:
                    self._reject(c, f"line too long: more than {max_line} bytes")
                    self._begin_close(c, "sent an overlong line")
                    return
                break  # incomplete: wait for more
            line = bytes(buf[pos : end + 1])
            pos = end + 1
            self._handle_line(c, line)
            if c.state is _State.CLOSING or c.closed:
                return
        del buf[:pos]

    def _reject(self, c: _Client, reason: str) -> None:
        """Count a bad line and answer ``< error reason >``."""
        self._n.bad_lines += 1
        c.bad_lines += 1
        level = logging.WARNING if c.bad_lines <= 5 else logging.DEBUG
        log.log(level, "can hub: client %s: %s", c.peer, reason)
        self._queue(c, error_line(reason))

    def _handle_line(self, c: _Client, line: bytes) -> None:
        try:
            tokens = message_tokens(line)
        except BadMessage as exc:
            self._reject(c, str(exc))
            return
        cmd = tokens[0]
        if cmd == "send" and c.state is _State.RAW:
            self._on_send(c, tokens)
        elif cmd == "echo":
            if len(tokens) != 1:
                self._reject(c, "syntax: echo takes no arguments")
            else:
                self._queue(c, b"< echo >")
        elif cmd == "open":
            self._on_open(c, tokens)
        elif cmd == "rawmode":
            self._on_rawmode(c, tokens)
        elif cmd == "send":
            self._reject(c, "not in raw mode: open a bus, then rawmode")
        elif cmd in UNSUPPORTED:
            self._reject(c, f"unsupported command {cmd}: this hub implements raw mode only")
        else:
            self._reject(c, "unknown command")

    def _on_open(self, c: _Client, tokens: list[str]) -> None:
        if c.state is not _State.HANDSHAKE:
            self._reject(c, f"already open on {c.bus}")
            return
        if len(tokens) != 2 or not BUS_NAME.fullmatch(tokens[1]):
            self._reject(c, "invalid bus name: expected 1-15 of A-Z a-z 0-9 _ . -")
            return
        c.bus = tokens[1]
        c.state = _State.OPEN
        log.info("can hub: client %s opened %s", c.peer, c.bus)
        self._queue(c, b"< ok >")

    def _on_rawmode(self, c: _Client, tokens: list[str]) -> None:
        if len(tokens) != 1:
            self._reject(c, "syntax: rawmode takes no arguments")
            return
        if c.state is _State.HANDSHAKE:
            self._reject(c, "no bus open: open a bus first")
            return
        if c.state is _State.RAW:
            self._queue(c, b"< ok >")
            return
        assert c.bus is not None
        c.state = _State.RAW
        # "< ok >" leaves now, alone; frames queued after it wait for the grace period.
        c.outbuf += b"< ok >"
        self._flush(c)
        if c.closed:
            return
        self._buses.setdefault(c.bus, set()).add(c)
        if self._grace > 0:
            c.hold_until = time.monotonic() + self._grace
            self._schedule(c.hold_until, lambda: self._release(c))

    def _release(self, c: _Client) -> None:
        c.hold_until = 0.0
        if not c.closed and c.outbuf:
            self._flush(c)

    def _on_send(self, c: _Client, tokens: list[str]) -> None:
        try:
            id_str, data_hex = parse_send(tokens)
        except BadMessage as exc:
            self._reject(c, str(exc))
            return
        # Token bucket: refill, then spend one token per frame.
        now = time.monotonic()
        c.tokens = min(self._burst, c.tokens + (now - c.refill_t) * self._rate)
        c.refill_t = now
        if c.tokens < 1.0:
            self._n.frames_rate_limited += 1
            c.limited += 1
            if now - c.limit_log_t >= 1.0:
                log.warning(
                    "can hub: client %s exceeds %.0f frames/s: %d frames discarded so far",
                    c.peer, self._rate, c.limited,
                )  # fmt: skip
                c.limit_log_t = now
            return
        c.tokens -= 1.0
        self._n.frames_received += 1
        self._relay(c, id_str, data_hex)

    def _relay(self, sender: _Client, id_str: str, data_hex: str) -> None:
        bus = sender.bus
        assert bus is not None
        inj = self._injector
        if inj is None:
            self._deliver(bus, sender, frame_line(id_str, data_hex))
            return
        now = time.monotonic()
        n = inj.stats
        lost0 = n["dropped"] + n["silenced"] + n["bus_off_dropped"] + n["bus_off"]
        dup0 = n["duplicated"]
        for e in inj.process(int(id_str, 16), bytes.fromhex(data_hex), now):
            if e.error:  # python-can's client reads "< error ID SEC.USEC >" as an error frame
                line = error_frame_line(e.arbitration_id)
            else:
                width = 3 if len(id_str) == 3 else 8
                line = frame_line(f"{e.arbitration_id:0{width}X}", e.data.hex().upper())
            # an error frame is seen by every node on the bus, its transmitter included
            to = None if e.error else sender
            if e.due_s <= now:
                self._deliver(bus, to, line)
            else:
                self._schedule(e.due_s, functools.partial(self._deliver, bus, to, line))
        self._n.frames_dropped_fault += (
            n["dropped"] + n["silenced"] + n["bus_off_dropped"] + n["bus_off"] - lost0
        )
        self._n.frames_duplicated += n["duplicated"] - dup0

    def _deliver(self, bus: str, sender: _Client | None, line: bytes) -> None:
        members = self._buses.get(bus)
        if not members:
            return
        slow: list[_Client] = []
        for r in members:
            if r is sender:
                continue
            r.outbuf += line
            self._n.frames_relayed += 1
            if len(r.outbuf) > self._max_queue:
                self._flush(r)  # over the cap: write now; still over means a slow reader
                if not r.closed and len(r.outbuf) > self._max_queue:
                    slow.append(r)
            else:
                self._dirty.add(r)
        for r in slow:
            self._n.clients_dropped += 1
            log.warning(
                "can hub: client %s reads too slowly (%d bytes queued): disconnected",
                r.peer, len(r.outbuf),
            )  # fmt: skip
            self._close(r)

    # ------------------------------------------------------------------ output

    def _queue(self, c: _Client, msg: bytes) -> None:
        c.outbuf += msg
        if len(c.outbuf) > self._max_queue:
            self._flush(c)
        if c.closed:
            return
        if len(c.outbuf) > self._max_queue:
            self._n.clients_dropped += 1
            log.warning("can hub: client %s does not read its replies: disconnected", c.peer)
            self._close(c)
        else:
            self._dirty.add(c)

    def _flush_dirty(self) -> None:
        dirty = self._dirty
        self._dirty = set()
        now = time.monotonic()
        for c in dirty:
            if not c.closed and c.hold_until <= now:
                self._flush(c)

    def _flush(self, c: _Client) -> None:
        """Send as much of the client's backlog as the socket takes now."""
        held = (
            c.hold_until > 0.0 and c.state is not _State.CLOSING and c.hold_until > time.monotonic()
        )
        if c.outbuf and not held:
            try:
                sent = c.sock.send(c.outbuf)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError as exc:
                log.info("can hub: client %s: %s", c.peer, exc)
                self._close(c)
                return
            del c.outbuf[:sent]
        want = bool(c.outbuf) and not held
        if want != c.want_write and self._sel is not None:
            events = selectors.EVENT_READ | (selectors.EVENT_WRITE if want else 0)
            self._sel.modify(c.sock, events, c)
            c.want_write = want
        if c.state is _State.CLOSING and not c.outbuf and not c.write_shut:
            c.write_shut = True
            try:
                c.sock.shutdown(socket.SHUT_WR)
            except OSError:
                self._close(c)

    def _leave_bus(self, c: _Client) -> None:
        if c.bus is not None:
            members = self._buses.get(c.bus)
            if members is not None:
                members.discard(c)
                if not members:
                    del self._buses[c.bus]

    def _begin_close(self, c: _Client, reason: str) -> None:
        """Disconnect gracefully: flush our last message, FIN, discard input, then close."""
        if c.closed or c.state is _State.CLOSING:
            return
        self._n.clients_dropped += 1
        log.warning("can hub: disconnecting %s: %s", c.peer, reason)
        self._leave_bus(c)
        c.state = _State.CLOSING
        c.inbuf.clear()
        c.hold_until = 0.0
        self._dirty.discard(c)
        self._flush(c)
        if not c.closed:
            self._schedule(time.monotonic() + _LINGER_S, lambda: self._close(c))

    def _close(self, c: _Client) -> None:
        if c.closed:
            return
        c.closed = True
        self._leave_bus(c)
        self._dirty.discard(c)
        self._clients.pop(c.sock.fileno(), None)
        if self._sel is not None:
            try:
                self._sel.unregister(c.sock)
            except (KeyError, ValueError):
                pass
        c.sock.close()
        c.outbuf.clear()


def serve_until_signal(
    hub: CanHub, signals: Sequence[signal.Signals] = STOP_SIGNALS
) -> signal.Signals | None:
    """Serve ``hub`` in the calling thread until one of ``signals`` arrives, then stop it.

    The handlers only ask the loop to stop (lock-free, :meth:`CanHub.stop` is not called
    inside them); they are installed only in the main thread and restored on return.  Called
    from another thread it just serves until :meth:`CanHub.stop`.

    Parameters
    ----------
    hub : CanHub
        A hub, bound or not (:meth:`CanHub.serve_forever` binds it).
    signals : sequence of signal.Signals
        What stops it (default SIGTERM and SIGINT: Ctrl-C and SIGTERM alike).

    Returns
    -------
    signal.Signals or None
        The signal that stopped the hub; None when it stopped otherwise.
    """
    got: list[signal.Signals] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        if not got:
            got.append(signal.Signals(signum))
        hub._request_stop()  # lock-free: safe in a handler

    previous: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for signum in signals:
            previous[signum] = signal.signal(signum, on_signal)
    try:
        hub.serve_forever()
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        hub.stop()
    return got[0] if got else None
