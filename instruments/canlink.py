"""``NodeLink``: the frame and command half of :class:`~instruments.can.CanStage`.

:class:`~instruments.can.CanStage` (module :mod:`instruments.can`) is the Stage driver: the
set-point/read-back step, settling, the run's clock, park and describe.  What it does with the
frames on the bus between those is here, in its base class :class:`NodeLink`:

- sending and receiving frames (a failing bus is an
  :class:`~spm_scan.base.errors.InstrumentError`), each written to the optional python-can log;
- tracking Status heartbeats (last state, time, missed, stale and duplicated heartbeats) and
  a node's restart (its boot-up Status: counter 0, tick 0);
- decoding Fault frames and raising them as :class:`~spm_scan.base.errors.InstrumentFault`
  (latched faults disable the stage);
- counting CAN error frames against ``error_frame_budget`` and reporting bus-off;
- the command handshake: a Command with the next 8-bit command counter, the Status that acks
  that counter, resends of the same counter every ``retry_s`` within ``timeout_s``, a
  command the node refused as corrupted resent at once.

:class:`NodeLink` holds no state of its own: :meth:`CanStage.__init__
<instruments.can.CanStage>` validates the configuration and sets every attribute declared
below.  It is not used alone.

Its log records go to the driver's logger, ``instruments.can``, as before the split (one
logger for one driver: filters and levels set on it see every record).
"""

from __future__ import annotations

import logging
import time
from typing import NoReturn

import can

from instruments import protocol as proto
from instruments.canlog import FrameLog
from instruments.faults import CAN_ERR_BUSOFF
from instruments.protocol import (
    Command,
    CommandCode,
    Fault,
    FaultCode,
    FaultSource,
    Mode,
    Status,
)
from spm_scan.base.errors import (
    InstrumentError,
    InstrumentFault,
    InstrumentTimeout,
    ProtocolError,
)

__all__ = ["COMMAND_DLC", "NodeLink"]

log = logging.getLogger("instruments.can")  # the driver's logger, as before the split

#: payload length of a Command (a node's BAD_FRAME detail is the length it received)
COMMAND_DLC = proto.DATABASE.get_message_by_name("Command").length
#: most frames drained (read and dropped) before a command
_DRAIN_LIMIT = 100_000


class NodeLink:
    """Frames to and from one stage node: send/receive, heartbeats, faults, error frames,
    commands.  The base of :class:`~instruments.can.CanStage`, which sets every attribute
    below in its constructor (see its Parameters)."""

    _bus: can.BusABC
    _protocol: proto.Protocol
    _node_id: int
    _timeout_s: float
    _retries: int
    _retry_s: float
    _error_budget: int
    _error_run: int  # error frames since the last completed step
    _bus_off_s: float
    _restart_seen: str | None  # why the node lost its state (a boot-up Status), if it did
    _enabled: bool
    _silent: bool  # the node missed a deadline: park without awaiting its answer
    _id_status: int
    _id_fault: int
    _id_position: int
    _id_height: int
    _cmd_counter: int
    _tick: int | None  # node tick, unwrapped
    _log: FrameLog | None
    last_status: Status | None
    _last_status_t: float | None
    stats: dict[str, int]

    @property
    def heartbeat_age_s(self) -> float | None:
        """Seconds since the last Status frame was seen, None before the first."""
        if self._last_status_t is None:
            return None
        return time.monotonic() - self._last_status_t

    # ----------------------------------------------------------------------------------
    # commands
    # ----------------------------------------------------------------------------------
    def _command(self, code: CommandCode, mode: Mode = Mode.LOCKSTEP) -> Status:
        k, msg = self._send_command(code, mode)
        return self._await_ack(k, code, msg)

    def _send_command(
        self, code: CommandCode, mode: Mode = Mode.LOCKSTEP
    ) -> tuple[int, can.Message]:
        k = (self._cmd_counter + 1) & 0xFF
        self._cmd_counter = k
        msg = self._protocol.message(Command(int(code), int(mode), k), timestamp=time.time())
        self._send(msg)
        return k, msg

    def _await_ack(self, k: int, code: CommandCode, msg: can.Message | None = None) -> Status:
        """The Status answering command counter ``k``; raise on a fault or after timeout_s.

        With ``msg`` (the command frame) and ``retries`` > 0 a missing answer is resent, same
        counter, every ``retry_s`` until ``timeout_s`` (commands are idempotent on the node, and
        a node still starting up must not exhaust a count).
        """
        t0 = time.monotonic()
        deadline = t0 + self._timeout_s
        attempt_end = min(t0 + self._retry_s, deadline) if msg is not None else deadline
        resends = 0
        skip_acks = 0
        what = f"answering command {code.name.lower()}"
        while True:
            now = time.monotonic()
            if now >= attempt_end:
                if now >= deadline or msg is None or self._retries == 0:
                    raise InstrumentTimeout(
                        f"node {self._node_id}: no Status answering command {code.name.lower()} "
                        f"(command counter {k}) within {self._timeout_s:g} s "
                        f"(waited {now - t0:.3f} s, {resends} resends) on "
                        f"{getattr(self._bus, 'channel_info', self._bus)}"
                    )
                resends += 1
                self.stats["command_retries"] += 1
                self._send(msg)
                attempt_end = min(now + self._retry_s, deadline)
                continue
            frame = self._recv(attempt_end - now)
            if frame is None:
                continue
            if frame.is_error_frame or frame.is_extended_id or frame.is_remote_frame:
                if self._odd_frame(frame, f"waiting for the answer to command {code.name.lower()}"):
                    deadline = max(deadline, time.monotonic() + self._bus_off_s)
                continue
            aid = frame.arbitration_id
            if aid == self._id_status:
                st = self._status_frame(frame)
                if st is not None and st.ack and st.cmd_counter == k:
                    if skip_acks:
                        skip_acks -= 1
                        continue
                    self._error_run = 0
                    return st
            elif aid == self._id_fault:
                f = self._fault_frame(frame)
                if f is None:
                    continue
                if f.source == FaultSource.COMMAND and (
                    (f.ref_counter == k and f.code == FaultCode.BAD_COMMAND)
                    or (f.code == FaultCode.BAD_FRAME and f.detail != COMMAND_DLC)
                ):
                    self.stats["refused"] += 1  # the command arrived corrupted: resend now
                    attempt_end = time.monotonic()
                    if f.code == FaultCode.BAD_COMMAND:
                        skip_acks += 1  # the node acks the corrupted command too: not ours
                elif (f.source == FaultSource.COMMAND and f.ref_counter == k) or (
                    f.source == FaultSource.NODE
                ):
                    self._raise_fault(f, what)
                else:
                    log.debug("node %d: ignored %s", self._node_id, f.describe())
            elif aid in (self._id_position, self._id_height):
                self.stats["stale"] += 1
            else:
                self.stats["foreign"] += 1

    def _drain(self) -> None:
        """Read and drop frames already queued (left by an earlier user of the bus)."""
        for _ in range(_DRAIN_LIMIT):
            msg = self._recv(0.0)
            if msg is None:
                return
            if msg.arbitration_id == self._id_status and not (
                msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame
            ):
                self._status_frame(msg)

    # ----------------------------------------------------------------------------------
    # frames
    # ----------------------------------------------------------------------------------
    def _status_frame(self, msg: can.Message) -> Status | None:
        """Decode and track a Status; None when malformed, out of range or older than the last."""
        try:
            st = proto.decode_payload(Status, msg.data)
        except ProtocolError as exc:
            self.stats["malformed"] += 1
            log.debug("node %d: %s", self._node_id, exc)
            return None
        problem = proto.invalid_value(st)
        if problem is not None:
            self.stats["out_of_range"] += 1
            log.debug("node %d: %s", self._node_id, problem)
            return None
        last = self.last_status
        if st.counter == 0 and st.tick == 0 and last is not None:
            # the boot-up Status of a restarted node: its plant and counters are gone
            self.stats["node_restarts"] += 1
            self._restart_seen = (
                f"the node restarted (boot-up Status; the driver was at node tick {self._tick}): "
                "its plant lost its state"
            )
            log.info("node %d: %s", self._node_id, self._restart_seen)
        elif last is not None:
            gap = (st.counter - last.counter) & 0xFF
            if gap == 0 or gap >= 128 or st.tick < last.tick:
                self.stats["stale_status"] += 1  # duplicated or overtaken: keep the newer one
                return None
            if gap > 1:
                self.stats["heartbeats_missed"] += gap - 1
        self.last_status = st
        self._last_status_t = time.monotonic()
        self.stats["heartbeats"] += 1
        return st

    def _fault_frame(self, msg: can.Message) -> Fault | None:
        """Decode a Fault frame; None (counted) when malformed."""
        try:
            return proto.decode_payload(Fault, msg.data)
        except ProtocolError as exc:
            self.stats["malformed"] += 1
            log.debug("node %d: %s", self._node_id, exc)
            return None

    def _node_lost_state(self, st: Status, when: str) -> NoReturn:
        self.stats["faults"] += 1
        self._enabled = False
        self._silent = True  # do not wait for a node that forgot us
        why = self._restart_seen or "the node left the enabled state"
        raise InstrumentFault(
            f"node {self._node_id}: {why} {when} (status {st.as_dict()}); stopping safely"
        )

    def _raise_fault(self, f: Fault, when: str) -> NoReturn:
        self.stats["faults"] += 1
        if f.latched:
            self._enabled = False
        err = InstrumentFault(f"node {self._node_id}: {f.describe()} {when}")
        err.fault = f  # type: ignore[attr-defined]
        err.code = f.code  # type: ignore[attr-defined]
        err.detail = f.detail  # type: ignore[attr-defined]
        raise err

    def _odd_frame(self, msg: can.Message, when: str) -> bool:
        """Count an error, extended or remote frame; True for a bus-off error frame.

        Raises
        ------
        InstrumentError
            More than ``error_frame_budget`` error frames without a completed step.
        """
        if not msg.is_error_frame:
            self.stats["foreign"] += 1  # extended or remote frames are not ours
            return False
        self.stats["error_frames"] += 1
        self._error_run += 1
        where = getattr(self._bus, "channel_info", self._bus)
        if msg.arbitration_id & CAN_ERR_BUSOFF:
            self.stats["bus_off"] += 1
            log.info("node %d: bus-off reported on %s %s; recovering", self._node_id, where, when)
            return True
        if self._error_run > self._error_budget:
            raise InstrumentError(
                f"node {self._node_id}: {self._error_run} CAN error frames on {where} without a "
                f"completed step (budget {self._error_budget}) {when}; last error class "
                f"0x{msg.arbitration_id:08X}"
            )
        log.info("node %d: CAN error frame on %s %s", self._node_id, where, when)
        return False

    def _send(self, msg: can.Message) -> None:
        try:
            self._bus.send(msg)
        except (can.CanError, OSError, ValueError) as exc:
            raise InstrumentError(
                f"node {self._node_id}: cannot send frame 0x{msg.arbitration_id:03X} on "
                f"{getattr(self._bus, 'channel_info', self._bus)}: {exc}"
            ) from exc
        if self._log is not None:
            self._log.write(msg)

    def _recv(self, timeout_s: float) -> can.Message | None:
        try:
            msg = self._bus.recv(timeout_s)
        except (can.CanError, OSError, ValueError) as exc:
            raise InstrumentError(f"node {self._node_id}: bus receive failed: {exc}") from exc
        if msg is not None and self._log is not None:
            self._log.write(msg)
        return msg
