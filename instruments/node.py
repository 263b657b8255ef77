"""``SimulatedStageNode``: the simulated piezo stage answering on a python-can bus.

The node runs the very plant of :mod:`instruments.sim` (``plant_arrays``/``plant_step``) with
the noise of :class:`instruments.direct.NoiseStream`, so a lock-step node with a given seed
produces exactly the readings of :class:`instruments.direct.DirectStage` with that seed, up
to the protocol's 1 pm quantisation (and bit for bit when the set-points lie on the 1 pm grid,
see :func:`instruments.protocol.quantise_nm`).

Behaviour (frames in :mod:`instruments.protocol`):

- states ``disabled`` -> ``enabled`` (Command enable) -> ``disabled`` (disable); any latched
  fault -> ``fault``, left only by Command reset (-> ``disabled``);
- lock-step mode: every SetPoint executes one control period and is answered by a
  PositionReadback and a HeightReadback echoing its counter;
- real-time mode: the plant advances on the node's own clock (``time.monotonic``) every
  ``dt_s`` while enabled; the latest set-point wins; every period publishes both read-backs
  with the counter of the latest set-point (nothing before the first set-point);
- a SetPoint while disabled, parked or faulted is answered by a Fault frame, never a
  read-back; Command park holds the stage (set-points refused until the next enable);
- every command is answered at once by a Status (``ack=1``); a Status heartbeat goes out
  every ``heartbeat_s``;
- lock-step: a SetPoint repeating the counter of the one just executed (the driver resends
  when a read-back was lost) is answered by the *same* read-backs again; the plant does not
  advance twice for one counter;
- a bus that fails (a receive error; a send refused because the connection is gone: the
  hub or the interface went away) stops the node and sets :attr:`SimulatedStageNode.failure`;
  :func:`serve` then raises one :class:`~spm_scan.base.errors.InstrumentError` ("lost the
  bus: ...").  Other send errors (a full transmit queue) are counted and the node goes on;
- optional :class:`~instruments.faults.BusFaults` act on everything the node transmits
  (drops, duplicates, reordering, delays, corrupted payloads, error frames, bus-off,
  silence, a restart: state, plant, noise and counters reset, announced by a boot-up Status
  with counter 0 and tick 0).
"""

from __future__ import annotations

import errno
import heapq
import logging
import signal
import threading
import time
from collections.abc import Callable
from types import FrameType, TracebackType
from typing import Any

import can
import numpy as np

from instruments import protocol as proto
from instruments.direct import NoiseStream, plant_period
from instruments.faults import BusFaults, Emission, FaultInjector
from instruments.protocol import (
    Command,
    CommandCode,
    Fault,
    FaultCode,
    FaultSource,
    HeightReadback,
    Mode,
    PositionReadback,
    SetPoint,
    State,
    Status,
)
from instruments.sim import N_NOISE, PlantConfig, plant_arrays, plant_step
from spm_scan.base.errors import (
    ConfigError,
    InstrumentError,
    ProtocolError,
    check_finite,
    check_positive,
)
from spm_scan.sample.surface import Surface

__all__ = ["SimulatedStageNode", "serve"]

log = logging.getLogger(__name__)

#: longest blocking wait of the node loop, s (bounds stop() latency)
POLL_S = 0.05
#: real-time mode: most periods executed at once when the loop fell behind
MAX_CATCHUP = 10_000

_TICK_MASK = proto.TICK_MODULO - 1
_STATUS_TICK_MASK = 0xFFFFFFFF
#: send errors logged as warnings before the rest go to debug (they are counted regardless)
_SEND_WARNINGS = 5
#: errno values of a send that mean the bus is gone, not busy (peer closed, interface down)
_GONE_ERRNOS = frozenset(
    {
        errno.EPIPE,
        errno.ECONNRESET,
        errno.ECONNABORTED,
        errno.ENOTCONN,
        errno.ESHUTDOWN,
        errno.ENETDOWN,
        errno.ENODEV,
        errno.EBADF,
    }
)


def _bus_gone(exc: BaseException) -> bool:
    """True when a failed send means the bus is gone (the hub closed the connection, the
    interface went down), False for a transient failure (a full transmit buffer)."""
    for e in (exc, exc.__cause__, exc.__context__):
        if e is None:
            continue
        if isinstance(e, ConnectionError):
            return True
        code = getattr(e, "errno", None)
        if code is None:
            code = getattr(e, "error_code", None)  # python-can's CanOperationError
        if code in _GONE_ERRNOS:
            return True
    return False


def _one_line(exc: BaseException) -> str:
    """The cause of a bus error in one line (python-can wraps the OSError and appends a
    traceback to its message)."""
    root = exc.__cause__ if exc.__cause__ is not None else exc
    text = str(root).splitlines()[0] if str(root) else type(root).__name__
    return text.split("  Traceback", 1)[0].strip()


def _plant_entry(args: tuple[Any, ...]) -> Callable[..., bool]:
    """The compiled ``plant_step`` overload for these argument types, called without dispatch.

    Numba's dispatcher resolves argument types on every call (microseconds per call);
    ``Dispatcher.compile(sig)`` returns the compiled entry point of the very overload the
    dispatcher would pick, so the numbers are identical.  Falls back to ``plant_step`` itself
    when that API is unavailable.
    """
    try:
        sig = tuple(plant_step.typeof_pyval(a) for a in args)
        entry = plant_step.compile(sig)
    except Exception as exc:  # not a numba dispatcher, or another numba: the slow path works
        log.debug("plant_step: no direct entry point (%s); using the dispatcher", exc)
        return plant_step
    return entry


def _spoilt(inj: FaultInjector) -> int:
    """Frames the injector kept from arriving intact (lost, truncated or out of range)."""
    st = inj.stats
    return (
        st["dropped"]
        + st["corrupt_dlc"]
        + st["corrupt_range"]
        + st["silenced"]
        + st["bus_off_dropped"]
        + st["bus_off"]
    )


class SimulatedStageNode:
    """A simulated stage on a CAN bus.

    Parameters
    ----------
    bus : can.BusABC
        The node's own bus handle (owned by the caller; never shut down here).
    surface : Surface
        The sample under the probe.
    node_id : int
        Node id, 1..127 (frame id = DBC base id + node id).
    dt_s : float
        Control period, s.
    plant : PlantConfig or None
        Stage and probe physics (default ``PlantConfig()``).
    seed : int or None
        Seed of the plant's noise (same stream as ``DirectStage``).
    mode : {"lockstep", "realtime"}
        Initial timing mode (a Command set_mode changes it while disabled).
    start_nm : (float, float)
        Initial stage position, nm.
    heartbeat_s : float
        Period of the Status heartbeat, s.
    faults : BusFaults or None
        Faults applied to every frame the node transmits (None: a healthy node).
    """

    def __init__(
        self,
        bus: can.BusABC,
        surface: Surface,
        *,
        node_id: int = 1,
        dt_s: float,
        plant: PlantConfig | None = None,
        seed: int | None = 0,
        mode: str | Mode = "lockstep",
        start_nm: tuple[float, float] = (0.0, 0.0),
        heartbeat_s: float = 0.1,
        faults: BusFaults | None = None,
    ) -> None:
        self._bus = bus
        self.surface = surface
        self.protocol = proto.Protocol(node_id)
        self.node_id = node_id
        self._dt_s = check_positive("dt_s", dt_s)
        self._heartbeat_s = check_positive("heartbeat_s", heartbeat_s)
        self.config = plant if plant is not None else PlantConfig()
        self.seed = seed
        self.mode = Mode.parse(mode)
        self.start_nm = (
            check_finite("start_nm[0]", start_nm[0]),
            check_finite("start_nm[1]", start_nm[1]),
        )
        self.params, self.plant_state = plant_arrays(self.config, self._dt_s, *self.start_nm)
        self.noise = NoiseStream(seed)
        self._out = np.empty(3)
        self._step = _plant_entry(
            (
                self.plant_state.copy(),
                self.params,
                0.0,
                0.0,
                np.zeros(N_NOISE),
                surface.kind,
                surface.data,
                surface.params,
                np.empty(3),
            )
        )
        # warm-up on copies: the first call may still compile (or load) the plant step; a
        # node must answer its first set-point within the driver's deadline
        self._step(
            self.plant_state.copy(),
            self.params.copy(),
            *self.start_nm,
            np.zeros(N_NOISE),
            surface.kind,
            surface.data,
            surface.params,
            np.empty(3),
        )
        self.state = State.DISABLED
        self.parked = False
        #: latched fault code (a FaultCode value), 0 when none
        self.fault_code = 0
        #: control periods executed
        self.tick = 0
        self._on = True
        #: why the node stopped on its own (the bus failed), None while it serves or when stopped
        self.failure: str | None = None
        self._hb_counter = 0
        self._cmd_counter = 0
        self._target = self.start_nm  # real-time: the set-point being held
        self._target_counter: int | None = None
        self._pending: list[tuple[int, int, bool]] = []  # injected faults
        if faults is not None and not isinstance(faults, BusFaults):
            raise ConfigError(f"faults: expected a BusFaults or None, got {faults!r}")
        self.faults = faults
        #: the fault injector on the transmit side (None without faults)
        self.injector = FaultInjector(faults) if faults is not None and faults.active else None
        self._outq: list[tuple[float, int, Emission]] = []  # delayed frames (due, seq, frame)
        self._outseq = 0
        self._last_reply: tuple[int, bytes, bytes] | None = None  # lock-step: counter, payloads
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        ids = self.protocol.ids
        self._id_setpoint = ids[SetPoint]
        self._id_command = ids[Command]
        self._id_position = ids[PositionReadback]
        self._id_height = ids[HeightReadback]
        self._id_status = ids[Status]
        self._id_fault = ids[Fault]
        self.stats: dict[str, int] = {
            "setpoints": 0,
            "readbacks": 0,
            "commands": 0,
            "faults_sent": 0,
            "heartbeats": 0,
            "ignored": 0,
            "error_frames": 0,
            "overruns": 0,
            "send_errors": 0,
            "replies_repeated": 0,
            "readbacks_spoilt": 0,
            "repeats_spoilt": 0,
            "restarts": 0,
        }

    # ----------------------------------------------------------------------------------
    # lifecycle
    # ----------------------------------------------------------------------------------
    @property
    def dt_s(self) -> float:
        """Control period, s."""
        return self._dt_s

    @property
    def running(self) -> bool:
        """True while the node's loop runs (thread or :meth:`run_forever`)."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> SimulatedStageNode:
        """Run the node in a daemon thread; returns ``self``."""
        if self.running:
            return self
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._loop, name=f"stage-node-{self.node_id}", daemon=True
        )
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the loop (and join its thread, up to ``timeout_s``).  Safe from a signal handler."""
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout_s)
            if t.is_alive():
                log.warning("node %d: loop did not stop within %.1f s", self.node_id, timeout_s)

    def run_forever(self) -> None:
        """Run the loop in the calling thread until :meth:`stop` (process mode).

        Returns at once when :meth:`stop` was called before (a signal that arrived while the
        node was being built), or when the bus fails (:attr:`failure`).
        """
        self._thread = threading.current_thread()
        try:
            self._loop()
        finally:
            self._thread = None

    def __enter__(self) -> SimulatedStageNode:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def inject_fault(
        self, code: int = FaultCode.INJECTED, detail: int = 0, *, latch: bool = True
    ) -> None:
        """Make the node report a fault (thread-safe; executed by the node's loop).

        With ``latch`` the node enters the fault state until a Command reset.

        Parameters
        ----------
        code : int
            Fault code, 0..255 (see :class:`~instruments.protocol.FaultCode`).
        detail : int
            Code-specific detail, a signed 32-bit integer.
        latch : bool
            Enter the fault state.
        """
        if not (isinstance(code, int) and 0 <= code <= 255):
            raise ConfigError(f"code: expected an integer 0..255, got {code!r}")
        if not (isinstance(detail, int) and -(2**31) <= detail < 2**31):
            raise ConfigError(f"detail: expected a signed 32-bit integer, got {detail!r}")
        self._pending.append((int(code), int(detail), bool(latch)))

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable description of the node."""
        return {
            "node_id": self.node_id,
            "dt_s": self._dt_s,
            "mode": self.mode.name.lower(),
            "state": self.state.name.lower(),
            "parked": self.parked,
            "tick": self.tick,
            "seed": self.seed,
            "plant": self.config.to_dict(),
            "surface": self.surface.description,
            "frame_ids": self.protocol.id_table(),
            "stats": dict(self.stats),
            "faults": self.faults.to_dict() if self.faults is not None else None,
            "faults_injected": dict(self.injector.stats) if self.injector is not None else None,
        }

    # ----------------------------------------------------------------------------------
    # the loop
    # ----------------------------------------------------------------------------------
    def _loop(self) -> None:
        recv = self._bus.recv
        hb = self._heartbeat_s
        dt = self._dt_s
        monotonic = time.monotonic
        next_hb = monotonic()
        next_tick: float | None = None
        log.info(
            "node %d: running (%s, dt %.6g s) on %s",
            self.node_id,
            self.mode.name.lower(),
            dt,
            getattr(self._bus, "channel_info", self._bus),
        )
        inj = self.injector
        outq = self._outq
        while not self._stop.is_set():
            now = monotonic()
            if inj is not None:
                if inj.restart_pending:
                    inj.take_restart()
                    self._restart()
                    next_hb = now + hb
                    next_tick = None
                if outq:
                    self._flush_due(now)
            if self._pending:
                self._apply_injected()
            if now >= next_hb:
                self._send_status(ack=False)
                next_hb += hb
                if next_hb <= now:
                    next_hb = now + hb
            wake = next_hb
            if self.mode is Mode.REALTIME and self.state is State.ENABLED and not self.parked:
                if next_tick is None:
                    next_tick = now + dt
                elif now >= next_tick:
                    n = int((now - next_tick) / dt) + 1
                    self._realtime_periods(n)
                    next_tick += n * dt
                wake = min(wake, next_tick)
            else:
                next_tick = None
            if inj is not None and outq:
                wake = min(wake, outq[0][0])
            timeout = min(max(wake - monotonic(), 0.0), POLL_S)
            try:
                msg = recv(timeout)
            except (can.CanError, OSError, ValueError) as exc:
                self._lost_bus(f"receive failed: {_one_line(exc)}")
                break
            if msg is not None:
                self._handle(msg)
        log.info("node %d: stopped after %d periods; %s", self.node_id, self.tick, self.stats)

    def _lost_bus(self, why: str) -> None:
        """The bus is gone: record why (the first reason wins) and stop the loop."""
        if self.failure is None:
            self.failure = why
            log.info("node %d: lost the bus: %s; node stops", self.node_id, why)
        self._stop.set()

    def _send_failed(self, arbitration_id: int, exc: BaseException) -> None:
        """A send failed: the bus is gone (stop) or busy (count, warn a few times, go on)."""
        self.stats["send_errors"] += 1
        if _bus_gone(exc):
            self._lost_bus(f"send of frame 0x{arbitration_id:03X} failed: {_one_line(exc)}")
            return
        level = logging.WARNING if self.stats["send_errors"] <= _SEND_WARNINGS else logging.DEBUG
        log.log(
            level,
            "node %d: send of frame 0x%03X failed (%d so far): %s",
            self.node_id,
            arbitration_id,
            self.stats["send_errors"],
            _one_line(exc),
        )

    def _handle(self, msg: can.Message) -> None:
        aid = msg.arbitration_id
        if msg.is_error_frame:
            self.stats["error_frames"] += 1
            return
        if msg.is_extended_id or msg.is_remote_frame or msg.is_fd:
            self.stats["ignored"] += 1
            return
        if aid == self._id_setpoint:
            try:
                sp = proto.decode_payload(SetPoint, msg.data)
            except ProtocolError as exc:
                log.warning("node %d: %s", self.node_id, exc)
                self._fault(FaultCode.BAD_FRAME, FaultSource.SETPOINT, 0, len(msg.data))
                return
            bad = proto.invalid_value(sp)
            if bad is not None:  # refused, not executed: the driver resends
                log.warning("node %d: %s", self.node_id, bad)
                self._fault(FaultCode.BAD_FRAME, FaultSource.SETPOINT, sp.counter, len(msg.data))
                return
            self._on_setpoint(sp)
        elif aid == self._id_command:
            try:
                cmd = proto.decode_payload(Command, msg.data)
            except ProtocolError as exc:
                log.warning("node %d: %s", self.node_id, exc)
                self._fault(FaultCode.BAD_FRAME, FaultSource.COMMAND, 0, len(msg.data))
                return
            self._on_command(cmd)
        else:
            self.stats["ignored"] += 1

    # ----------------------------------------------------------------------------------
    # set-points and the plant
    # ----------------------------------------------------------------------------------
    def _on_setpoint(self, sp: SetPoint) -> None:
        self.stats["setpoints"] += 1
        if self.state is not State.ENABLED:
            if self.state is State.FAULT:
                self._fault(
                    FaultCode.FAULT_ACTIVE, FaultSource.SETPOINT, sp.counter, self.fault_code
                )
            else:
                self._fault(FaultCode.NOT_ENABLED, FaultSource.SETPOINT, sp.counter, 0)
            return
        if self.parked:
            self._fault(FaultCode.PARKED, FaultSource.SETPOINT, sp.counter, 0)
            return
        if self.mode is Mode.REALTIME:
            self._target = (sp.x_set_nm, sp.y_set_nm)
            self._target_counter = sp.counter
            return
        last = self._last_reply
        if last is not None and last[0] == sp.counter:
            # the driver resent: a read-back was lost; answer again, never advance twice
            self.stats["replies_repeated"] += 1
            self._send_reply(last[1], last[2], "repeats_spoilt")
            return
        if self._advance(sp.x_set_nm, sp.y_set_nm):
            self._publish(sp.counter)

    def _advance(self, x_set_nm: float, y_set_nm: float) -> bool:
        """One control period of the plant; False (and a latched fault) if the plant failed."""
        try:
            self._on = plant_period(
                self._step, self.plant_state, self.params, self.surface, x_set_nm, y_set_nm,
                self.noise, self._out,
            )  # fmt: skip
        except Exception as exc:  # a broken plant must not kill the node: report it
            log.error("node %d: plant step failed: %r", self.node_id, exc)
            self._fault(FaultCode.PLANT, FaultSource.NODE, 0, 0, latch=True)
            return False
        self.tick += 1
        return True

    def _realtime_periods(self, n: int) -> None:
        if n > MAX_CATCHUP:
            self.stats["overruns"] += 1
            self._fault(FaultCode.OVERRUN, FaultSource.NODE, 0, min(n - MAX_CATCHUP, 2**31 - 1))
            n = MAX_CATCHUP
        x, y = self._target
        for _ in range(n):
            if not self._advance(x, y):
                return
        if self._target_counter is not None:
            self._publish(self._target_counter)

    def _publish(self, counter: int) -> None:
        out = self._out
        on = self._on
        try:
            pos = proto.encode_payload(PositionReadback(float(out[0]), float(out[1]), counter))
            z = float(out[2]) if on else 0.0
            hgt = proto.encode_payload(HeightReadback(z, counter, int(on), self.tick & _TICK_MASK))
        except ProtocolError as exc:
            log.error("node %d: read-back does not fit the protocol: %s", self.node_id, exc)
            self._fault(FaultCode.READBACK_RANGE, FaultSource.NODE, counter, 0, latch=True)
            return
        self._last_reply = (counter, pos, hgt)
        self._send_reply(pos, hgt, "readbacks_spoilt")
        self.stats["readbacks"] += 1

    def _send_reply(self, pos: bytes, hgt: bytes, spoilt: str) -> None:
        """Both read-backs; counts ``spoilt`` when the injector spoilt either."""
        inj = self.injector
        if inj is None:
            self._send(self._id_position, pos)
            self._send(self._id_height, hgt)
            return
        before = _spoilt(inj)
        self._send(self._id_position, pos)
        self._send(self._id_height, hgt)
        if _spoilt(inj) != before:
            self.stats[spoilt] += 1

    # ----------------------------------------------------------------------------------
    # commands, status, faults
    # ----------------------------------------------------------------------------------
    def _on_command(self, cmd: Command) -> None:
        self.stats["commands"] += 1
        self._cmd_counter = cmd.counter
        code = cmd.command
        if code == CommandCode.ENABLE:
            if self.state is State.FAULT:
                self._fault(
                    FaultCode.FAULT_ACTIVE, FaultSource.COMMAND, cmd.counter, self.fault_code
                )
            else:
                self.state = State.ENABLED
                self.parked = False
                self._target_counter = None
                self._last_reply = None
        elif code == CommandCode.DISABLE:
            if self.state is State.ENABLED:
                self.state = State.DISABLED
        elif code == CommandCode.PARK:
            self.parked = True
            self._target_counter = None
        elif code == CommandCode.RESET:
            if self.state is State.FAULT:
                self.state = State.DISABLED
                self.fault_code = 0
        elif code == CommandCode.SET_MODE:
            mode = Mode(cmd.mode)
            if mode is not self.mode:
                if self.state is State.ENABLED:
                    self._fault(FaultCode.BAD_STATE, FaultSource.COMMAND, cmd.counter, code)
                else:
                    self.mode = mode
        elif code != CommandCode.NOP:
            self._fault(FaultCode.BAD_COMMAND, FaultSource.COMMAND, cmd.counter, code)
        log.debug("node %d: command %d -> %s", self.node_id, code, self.state.name)
        self._send_status(ack=True)

    def _send_status(self, *, ack: bool) -> None:
        st = Status(
            int(self.state),
            int(self.mode),
            int(self.parked),
            int(ack),
            self._hb_counter,
            self._cmd_counter,
            self.fault_code,
            self.tick & _STATUS_TICK_MASK,
        )
        self._hb_counter = proto.next_counter(self._hb_counter)
        self.stats["heartbeats"] += 1
        self._send(self._id_status, proto.encode_payload(st))

    def _fault(
        self, code: int, source: int, ref_counter: int, detail: int, *, latch: bool = False
    ) -> None:
        if latch:
            self.state = State.FAULT
            self.fault_code = int(code)
        f = Fault(int(code), ref_counter, int(self.state), int(latch), int(source), int(detail))
        log.info("node %d: %s", self.node_id, f.describe())
        self.stats["faults_sent"] += 1
        self._send(self._id_fault, proto.encode_payload(f))
        if latch:
            self._send_status(ack=False)

    def _apply_injected(self) -> None:
        while self._pending:
            code, detail, latch = self._pending.pop(0)
            self._fault(code, FaultSource.NODE, 0, detail, latch=latch)

    def _restart(self) -> None:
        """Power-cycle: state, plant, noise and counters as at construction; boot-up Status."""
        log.info("node %d: restarting (injected) after %d periods", self.node_id, self.tick)
        self.stats["restarts"] += 1
        self.state = State.DISABLED
        self.parked = False
        self.fault_code = 0
        self.tick = 0
        self.params, self.plant_state = plant_arrays(self.config, self._dt_s, *self.start_nm)
        self.noise = NoiseStream(self.seed)
        self._on = True
        self._hb_counter = 0
        self._cmd_counter = 0
        self._target = self.start_nm
        self._target_counter = None
        self._last_reply = None
        self._send_status(ack=False)  # counter 0, tick 0: the boot-up Status

    def _send(self, arbitration_id: int, data: bytes) -> None:
        inj = self.injector
        if inj is None:
            try:
                self._bus.send(proto.make_message(arbitration_id, data))
            except (can.CanError, OSError, ValueError) as exc:
                self._send_failed(arbitration_id, exc)
            return
        now = time.monotonic()
        for e in inj.process(arbitration_id, data, now):
            if e.due_s <= now:
                self._put(e.arbitration_id, e.data, e.error)
            else:
                self._outseq += 1
                heapq.heappush(self._outq, (e.due_s, self._outseq, e))

    def _flush_due(self, now: float) -> None:
        outq = self._outq
        while outq and outq[0][0] <= now:
            e = heapq.heappop(outq)[2]
            self._put(e.arbitration_id, e.data, e.error)

    def _put(self, arbitration_id: int, data: bytes, error: bool) -> None:
        if error:
            msg = can.Message(
                arbitration_id=arbitration_id, is_error_frame=True, is_extended_id=True, dlc=0
            )
        else:
            msg = proto.make_message(arbitration_id, data)
        try:
            self._bus.send(msg)
        except (can.CanError, OSError, ValueError) as exc:
            self._send_failed(arbitration_id, exc)


class _PythonCanErrorsToDebug(logging.Filter):
    """python-can logs its own copy of a failing receive at ERROR, with a traceback in the
    message; the node reports the failure itself in one line, so python-can's copy is demoted
    to DEBUG (first line only) and shown only when that logger is enabled for DEBUG."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.ERROR:
            return True
        text = record.getMessage()
        record.msg, record.args = (text.splitlines()[0] if text else ""), ()
        record.levelno, record.levelname = logging.DEBUG, "DEBUG"
        return logging.getLogger(record.name).isEnabledFor(logging.DEBUG)


#: the signals :func:`serve` stops on (like Ctrl-C)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


def serve(
    bus: can.BusABC,
    surface: Surface,
    *,
    on_ready: Callable[[SimulatedStageNode], None] | None = None,
    **node_kwargs: Any,
) -> dict[str, Any]:
    """Run a :class:`SimulatedStageNode` on ``bus`` in the calling thread until a signal.

    SIGTERM and SIGINT (Ctrl-C) stop it alike, cleanly, also while the node is being built
    (the handlers are installed first, only when called from the main thread, and restored on
    return); the signal is returned as ``"stopped_by"``.  A bus that fails (the hub was
    killed, the interface went down) ends it with one :class:`InstrumentError`.

    Parameters
    ----------
    bus : can.BusABC
        The node's bus handle (not shut down here).
    surface : Surface
        The sample.
    on_ready : callable or None
        Called with the node once it is built (plant compiled), before it serves.
    **node_kwargs
        Keyword arguments of :class:`SimulatedStageNode` (``node_id``, ``dt_s``, ...).

    Returns
    -------
    dict
        The node's :meth:`~SimulatedStageNode.describe` at exit (statistics included), plus
        ``stopped_by``: the signal's name (``"SIGTERM"``, ``"SIGINT"``), None otherwise.

    Raises
    ------
    InstrumentError
        The bus failed: ``lost the bus (WHERE): WHY; node N stopped after K periods``.
    """
    stopped: list[int] = []
    built: list[SimulatedStageNode] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stopped.append(signum)
        for n in built:
            n.stop()  # sets an event: safe in a handler

    previous: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for signum in STOP_SIGNALS:
            previous[signum] = signal.signal(signum, on_signal)
    quiet = _PythonCanErrorsToDebug()
    bus_log = logging.getLogger(type(bus).__module__)
    bus_log.addFilter(quiet)
    try:
        node = SimulatedStageNode(bus, surface, **node_kwargs)
        built.append(node)
        if stopped:
            node.stop()
        elif on_ready is not None:
            on_ready(node)
        node.run_forever()
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        bus_log.removeFilter(quiet)
    if node.failure is not None:
        where = getattr(bus, "channel_info", None) or type(bus).__name__
        raise InstrumentError(
            f"lost the bus ({where}): {node.failure}; node {node.node_id} stopped after "
            f"{node.tick} periods"
        )
    out = node.describe()
    out["stopped_by"] = signal.Signals(stopped[0]).name if stopped else None
    if stopped:
        log.info("node %d: stopped by %s", node.node_id, out["stopped_by"])
    return out
