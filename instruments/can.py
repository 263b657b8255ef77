"""``CanStage``: the :class:`~instruments.stage.Stage` driver for a stage node on a CAN bus.

The driver speaks the protocol of :mod:`instruments.protocol` over any python-can bus
(``virtual``, ``socketcand``, ``socketcan``, ...).  One :meth:`CanStage.step` sends a SetPoint
with the next 8-bit rolling counter and waits, with a deadline, for the PositionReadback and
the HeightReadback that echo *that* counter.  On the way it

- discards and counts *stale* read-backs (a counter of an earlier set-point that never
  completed, or anything else that is not the awaited counter) and *duplicates* (a read-back
  already received, for this set-point or for the previous completed one);
- keeps track of Status heartbeats (last state, time, missed heartbeats);
- raises :class:`~spm_scan.base.errors.InstrumentTimeout` when the deadline passes (a *lost*
  read-back), :class:`~spm_scan.base.errors.InstrumentFault` on a Fault frame,
  :class:`~spm_scan.base.errors.InstrumentError` on a CAN error frame or a failing bus, and
  :class:`~spm_scan.base.errors.ProtocolError` on a malformed frame or an unencodable set-point.

Fault handling (README, "Bus faults"): a step whose read-backs do not arrive within
``retry_s`` resends the *same* set-point with the *same* counter, up to ``retries`` times
within ``timeout_s`` (a lock-step node answers a repeated counter with its previous
read-backs, so the plant never advances twice); malformed (wrong DLC) and out-of-range
read-backs (:func:`instruments.protocol.invalid_value`) are counted and treated as lost; a
node refusing a corrupted set-point is answered by a resend; error frames are counted and
fault the stage after ``error_frame_budget`` of them without a completed step; a bus-off
error frame extends the step's deadline by ``bus_off_recovery_s`` and faults the stage if
the bus does not recover; a node that restarted (boot-up Status) or left the enabled state
faults the stage at once: its plant lost its state, the scan cannot continue.

The run's clock: a reading's ``t_s`` is the time since the run started (the
:class:`~instruments.stage.StageReading` contract), not the node's own clock, which runs on
across runs (a second scan on the same node would otherwise start at the first one's end).
:meth:`CanStage.enable` starts it (the first step of a lock-step node reads ``dt_s``) and
:meth:`CanStage.settle` starts it again once the stage has come to rest at the run's first
set-point; :attr:`CanStage.clock_origin_s` (and :meth:`~CanStage.describe`) keep the node's
time of that origin.

Settling (:meth:`CanStage.settle`): an external node is wherever its last user left it,
possibly microns from the next run's start and still moving.  ``settle`` sends the start
set-point every control period until every reading for ``dwell_s`` of node time lay within
``tolerance_nm`` of it, or raises :class:`~spm_scan.base.errors.InstrumentTimeout` saying how
far off the stage still was after ``timeout_s``.

It never waits without a deadline.  Optionally every frame sent and received is written to a
python-can log file (``.asc``, ``.blf``, ``.log``, ... chosen by suffix).

Where things are: this module is the Stage half of the driver (the step and its resends,
settling, the run's clock, park, describe, the handshake's public face ``enable``/``disable``/
``reset``); the frame half (sending and receiving with the log, Status heartbeats and restarts,
Fault frames, error frames and bus-off, the command handshake with its resends) is its base
class :class:`~instruments.canlink.NodeLink` in :mod:`instruments.canlink`.

Module name: this is ``instruments.can``; inside it ``import can`` is python-can (absolute
imports), as everywhere in the package.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from types import TracebackType
from typing import Any, NoReturn

import can

from instruments import protocol as proto
from instruments.bus import interface_name, open_bus
from instruments.canlink import COMMAND_DLC as COMMAND_DLC  # re-exported: defined there now
from instruments.canlink import NodeLink
from instruments.canlog import FrameLog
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
from instruments.stage import StageReading
from spm_scan.base.errors import (
    ConfigError,
    InstrumentError,
    InstrumentFault,
    InstrumentTimeout,
    ProtocolError,
    check_finite,
    check_positive,
)

__all__ = ["CanStage"]

log = logging.getLogger(__name__)

#: payload length of a SetPoint (a node's BAD_FRAME detail is the length it received); the
#: Command's, ``COMMAND_DLC``, is :mod:`instruments.canlink`'s
SETPOINT_DLC = proto.DATABASE.get_message_by_name("SetPoint").length
#: :meth:`CanStage.settle` defaults: node time the stage must stay within the tolerance, s
#: (ten periods of a 1 kHz flexure resonance, :mod:`instruments.sim`), and the wall-clock limit
SETTLE_DWELL_S = 0.01
SETTLE_TIMEOUT_S = 10.0
_HALF_TICK = proto.TICK_MODULO // 2


# --------------------------------------------------------------------------------------
# the driver
# --------------------------------------------------------------------------------------
class CanStage(NodeLink):
    """A stage node driven over a python-can bus; implements :class:`~instruments.stage.Stage`.

    The constructor does not talk to the node: call :meth:`enable` (handshake, timing mode)
    before the first :meth:`step`.  A set-point sent to a node that is not enabled is
    answered by a Fault frame, raised here as :class:`InstrumentFault`.

    Statistics (:attr:`stats`, also in :meth:`describe`): ``stale``, ``duplicate``, ``lost``
    (steps abandoned) as above, ``retries`` (set-points resent), ``recovered`` (steps that
    completed after a resend: the lost cycles of a scan), ``malformed`` (wrong DLC),
    ``out_of_range`` (reserved codes), ``refused`` (set-points or commands the node refused
    as corrupted), ``command_retries``, ``faults``, ``error_frames``, ``bus_off``,
    ``node_restarts``, ``heartbeats``/``heartbeats_missed`` (gaps in the Status counter),
    ``stale_status`` (a Status older than the last one), ``foreign`` (frames of other nodes
    or kinds).  In real-time mode the node
    repeats its read-backs every period until the next set-point arrives, so ``duplicate``
    grows there by design; in lock-step mode any nonzero stale/duplicate count is a transport
    anomaly.

    Parameters
    ----------
    bus : can.BusABC
        An open bus (see :func:`open_bus`); not shut down by the driver unless ``owns_bus``.
    node_id : int
        The node's id, 1..127.
    dt_s : float
        Control period of the node, s (instrument time = node tick * dt_s).
    timeout_s : float
        Deadline of one step / one command handshake, s (resends included).
    retries : int
        Resends of a set-point (or command) whose answer is missing, >= 0.
    retry_s : float or None
        Wait for an answer before resending, s; None: ``timeout_s / (retries + 1)``.
    error_frame_budget : int
        CAN error frames tolerated without a completed step in between, >= 0; one more
        raises :class:`InstrumentError`.
    bus_off_recovery_s : float
        After a bus-off error frame, how long the step keeps resending before
        :class:`InstrumentFault`, s.
    can_log : str, Path or None
        python-can log file for every frame sent and received (suffix picks the format:
        ``.asc``, ``.blf``, ``.log``, ...); closed by :meth:`park` / :meth:`close`.
    owns_bus : bool
        Shut the bus down in :meth:`close`.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        node_id: int = 1,
        dt_s: float,
        timeout_s: float = 0.5,
        retries: int = 3,
        retry_s: float | None = None,
        error_frame_budget: int = 8,
        bus_off_recovery_s: float = 1.0,
        can_log: str | Path | None = None,
        owns_bus: bool = False,
    ) -> None:
        if not isinstance(bus, can.BusABC):
            raise ConfigError(f"bus: expected a python-can bus (can.BusABC), got {bus!r}")
        self._bus = bus
        self._protocol = proto.Protocol(node_id)
        self._node_id = node_id
        self._dt_s = check_positive("dt_s", dt_s)
        self._timeout_s = check_positive("timeout_s", timeout_s)
        for name, value in (("retries", retries), ("error_frame_budget", error_frame_budget)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"{name}: expected an int >= 0, got {value!r}")
        self._retries = retries
        self._retry_s = (
            check_positive("retry_s", retry_s)
            if retry_s is not None
            else self._timeout_s / (retries + 1)
        )
        self._error_budget = error_frame_budget
        self._error_run = 0  # error frames since the last completed step
        self._bus_off_s = check_positive("bus_off_recovery_s", bus_off_recovery_s)
        self._restart_seen: str | None = None
        self._enabled = False  # enable() succeeded and no park/disable since
        self._owns_bus = owns_bus
        ids = self._protocol.ids
        self._id_setpoint = ids[SetPoint]
        self._id_command = ids[Command]
        self._id_position = ids[PositionReadback]
        self._id_height = ids[HeightReadback]
        self._id_status = ids[Status]
        self._id_fault = ids[Fault]
        self._counter = 0  # last set-point counter sent
        self._done: int | None = None  # counter of the last completed step
        self._cmd_counter = 0
        self._tick: int | None = None  # node tick, unwrapped
        self._origin = 0  # node tick at which the run's clock reads 0 (enable, settle)
        self._settled: dict[str, Any] | None = None  # the last settle, for describe()
        self._parked = False
        self._closed = False
        self._silent = False  # the node missed a deadline: park without awaiting its answer
        self.last_status: Status | None = None
        self._last_status_t: float | None = None
        self.stats: dict[str, int] = {
            "setpoints": 0,
            "readings": 0,
            "stale": 0,
            "duplicate": 0,
            "lost": 0,
            "retries": 0,
            "recovered": 0,
            "malformed": 0,
            "out_of_range": 0,
            "refused": 0,
            "command_retries": 0,
            "faults": 0,
            "error_frames": 0,
            "bus_off": 0,
            "node_restarts": 0,
            "heartbeats": 0,
            "heartbeats_missed": 0,
            "stale_status": 0,
            "foreign": 0,
            "settle_setpoints": 0,
        }
        self._log = FrameLog(can_log) if can_log is not None else None

    @classmethod
    def open(
        cls,
        interface: str,
        channel: str | None = None,
        bus_config: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> CanStage:
        """Open a bus with :func:`open_bus` and drive it (the stage owns and closes it)."""
        bus = open_bus(interface, channel, bus_config)
        try:
            return cls(bus, owns_bus=True, **kwargs)
        except BaseException:
            bus.shutdown()
            raise

    # ----------------------------------------------------------------------------------
    # Stage protocol
    # ----------------------------------------------------------------------------------
    @property
    def dt_s(self) -> float:
        """Control period, s."""
        return self._dt_s

    @property
    def node_id(self) -> int:
        """The node's id."""
        return self._node_id

    @property
    def clock_origin_s(self) -> float:
        """The node's time at which this run's clock reads 0, s (``t_s`` of a reading is the
        node's time minus this)."""
        return self._origin * self._dt_s

    def step(self, x_set_nm: float, y_set_nm: float) -> StageReading:
        """Send one set-point and return the reading that echoes it.

        Parameters
        ----------
        x_set_nm, y_set_nm : float
            Position set-point, nm (within +-134217.727 nm; sent at 1 pm resolution).

        Returns
        -------
        StageReading
            Time since the run's start (node ticks since :meth:`enable` or :meth:`settle`,
            times ``dt_s``), measured position and height (NaN off the sample).

        Raises
        ------
        InstrumentTimeout
            No matching read-backs within ``timeout_s``.
        InstrumentFault
            The node answered with a Fault frame.
        ProtocolError
            The set-point is out of range, or a malformed frame arrived on the node's ids.
        InstrumentError
            A CAN error frame was received, or the bus failed.
        """
        c = (self._counter + 1) & 0xFF
        sp = SetPoint(x_set_nm, y_set_nm, c)
        data = proto.encode_payload(sp)
        bad = proto.invalid_value(sp)
        if bad is not None:
            raise ProtocolError(f"node {self._node_id}: set-point not sent: {bad}")
        self._counter = c
        out = proto.make_message(self._id_setpoint, data, timestamp=time.time())
        self._send(out)
        stats = self.stats
        stats["setpoints"] += 1
        retries0 = stats["retries"]
        monotonic = time.monotonic
        t0 = monotonic()
        deadline = t0 + self._timeout_s
        retry_s = self._retry_s
        attempt_end = min(t0 + retry_s, deadline)
        resends = 0
        bus_off_until = -math.inf
        pos: PositionReadback | None = None
        hgt: HeightReadback | None = None
        bad_seen: str | None = None  # the last malformed / out-of-range read-back
        recv = self._bus.recv
        frame_log = self._log
        done = self._done
        id_pos, id_hgt = self._id_position, self._id_height
        decode, invalid = proto.decode_payload, proto.invalid_value
        while pos is None or hgt is None:
            now = monotonic()
            if now >= attempt_end:
                in_bus_off = now < bus_off_until
                if now >= deadline or (resends >= self._retries and not in_bus_off):
                    self._lost(c, t0, pos, hgt, bad_seen, bus_off=bus_off_until > t0)
                # same set-point, same counter: a lock-step node answers it again from memory
                if not in_bus_off:
                    resends += 1
                stats["retries"] += 1
                out.timestamp = time.time()
                self._send(out)
                attempt_end = min(now + retry_s, deadline)
                continue
            try:
                msg = recv(attempt_end - now)
            except (can.CanError, OSError, ValueError) as exc:
                raise InstrumentError(
                    f"node {self._node_id}: bus receive failed waiting for set-point {c}: {exc}"
                ) from exc
            if msg is None:
                continue
            if frame_log is not None:
                frame_log.write(msg)
            aid = msg.arbitration_id
            if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
                if self._odd_frame(msg, f"waiting for set-point {c}"):
                    bus_off_until = monotonic() + self._bus_off_s
                    deadline = max(deadline, bus_off_until)
                continue
            if aid == id_pos or aid == id_hgt:
                try:
                    if aid == id_pos:
                        r: PositionReadback | HeightReadback = decode(PositionReadback, msg.data)
                    else:
                        r = decode(HeightReadback, msg.data)
                except ProtocolError as exc:  # wrong DLC: as good as lost
                    stats["malformed"] += 1
                    bad_seen = str(exc)
                    continue
                problem = invalid(r)
                if problem is not None:  # out of range: as good as lost
                    stats["out_of_range"] += 1
                    bad_seen = problem
                elif r.counter == c:
                    if aid == id_pos:
                        if pos is None:
                            pos = r  # type: ignore[assignment]
                        else:
                            stats["duplicate"] += 1
                    elif hgt is None:
                        hgt = r  # type: ignore[assignment]
                    else:
                        stats["duplicate"] += 1
                elif r.counter == done:
                    stats["duplicate"] += 1
                else:
                    stats["stale"] += 1
            elif aid == self._id_status:
                st = self._status_frame(msg)
                if st is not None and self._enabled and (st.state != State.ENABLED or st.parked):
                    self._node_lost_state(st, f"at set-point counter {c}")
            elif aid == self._id_fault:
                f = self._fault_frame(msg)
                if f is None:
                    continue
                if (
                    f.source == FaultSource.SETPOINT
                    and f.code == FaultCode.BAD_FRAME
                    and (f.ref_counter == c or f.detail != SETPOINT_DLC)
                ):
                    # our set-point arrived corrupted (out of range, or truncated: counter
                    # unknown to the node): resend now
                    stats["refused"] += 1
                    attempt_end = monotonic()
                elif f.source == FaultSource.SETPOINT and f.ref_counter != c:
                    stats["stale"] += 1
                    log.debug("node %d: stale %s", self._node_id, f.describe())
                elif f.source == FaultSource.COMMAND:
                    log.info("node %d: %s (while stepping)", self._node_id, f.describe())
                else:
                    hint = ""
                    if f.code == FaultCode.NOT_ENABLED:
                        hint = "; " + (self._restart_seen or "the node left the enabled state")
                    self._raise_fault(f, f"at set-point counter {c}{hint}")
            else:
                stats["foreign"] += 1
        if stats["retries"] != retries0:
            stats["recovered"] += 1  # a lost cycle, made good by resending
        self._error_run = 0
        self._done = c
        stats["readings"] += 1
        raw = hgt.tick
        if self._tick is None:
            self._tick = raw
        else:
            delta = (raw - self._tick) % proto.TICK_MODULO
            self._tick += delta - proto.TICK_MODULO if delta >= _HALF_TICK else delta
        on = bool(hgt.on_sample)
        return StageReading(
            (self._tick - self._origin) * self._dt_s,
            pos.x_nm,
            pos.y_nm,
            hgt.z_nm if on else math.nan,
            on,
        )

    def _lost(
        self,
        c: int,
        t0: float,
        pos: PositionReadback | None,
        hgt: HeightReadback | None,
        bad: str | None = None,
        *,
        bus_off: bool = False,
    ) -> NoReturn:
        self.stats["lost"] += 1
        self._silent = True
        missing = [n for n, v in (("PositionReadback", pos), ("HeightReadback", hgt)) if v is None]
        hb = self.heartbeat_age_s
        hb_txt = f"last heartbeat {hb:.3f} s ago" if hb is not None else "no heartbeat seen"
        waited = time.monotonic() - t0
        where = getattr(self._bus, "channel_info", self._bus)
        if bus_off:
            raise InstrumentFault(
                f"node {self._node_id}: bus-off on {where}: no recovery within "
                f"{self._bus_off_s:g} s (set-point counter {c}, waited {waited:.3f} s); "
                "stopping safely"
            )
        if bad is not None:
            raise ProtocolError(
                f"node {self._node_id}: no valid {' and '.join(missing)} for set-point counter "
                f"{c} within {self._timeout_s:g} s and {self._retries} resends; last bad frame: "
                f"{bad}"
            )
        raise InstrumentTimeout(
            f"node {self._node_id}: no {' and '.join(missing)} for set-point counter {c} "
            f"within {self._timeout_s:g} s and {self._retries} resends (waited {waited:.3f} s; "
            f"{hb_txt}) on {where}"
        )

    def settle(
        self,
        x_nm: float,
        y_nm: float,
        *,
        tolerance_nm: float,
        dwell_s: float = SETTLE_DWELL_S,
        timeout_s: float = SETTLE_TIMEOUT_S,
    ) -> StageReading:
        """Move the stage to ``(x_nm, y_nm)``, wait until it has settled there, restart the clock.

        The set-point is sent every control period (a lock-step node executes one period per
        set-point; a real-time node runs on its own clock) until every measured position for
        ``dwell_s`` of node time lay within ``tolerance_nm`` (Euclidean) of the set-point.  Then
        the run's clock starts at that reading: the next :meth:`step` of a lock-step node reads
        ``t_s = dt_s``, as the first step of a fresh stage does.  These set-points are counted in
        ``stats["settle_setpoints"]`` (and in ``setpoints``/``readings``); the settle is
        described by :meth:`describe` (``settle``, ``clock_origin_s``).

        Parameters
        ----------
        x_nm, y_nm : float
            The run's first set-point, nm.
        tolerance_nm : float
            Largest distance of a settled reading from the set-point, nm; it must exceed the
            position sensor's noise by a margin (5 sigma: one reading in 10^5 outside).
        dwell_s : float
            Node time the readings must stay within the tolerance, s (at least one period).
        timeout_s : float
            Wall-clock limit, s.

        Returns
        -------
        StageReading
            The settled reading (its ``t_s`` is on the previous clock).

        Raises
        ------
        InstrumentTimeout
            Not settled within ``timeout_s``: the message says how far off the stage was
            and whether it was still moving.
        InstrumentError, InstrumentFault, ProtocolError
            As :meth:`step` (a set-point out of range, a fault, a lost node).
        """
        x = check_finite("settle x_nm", x_nm)
        y = check_finite("settle y_nm", y_nm)
        tol = check_positive("tolerance_nm", tolerance_nm)
        dwell = check_positive("dwell_s", dwell_s)
        limit = check_positive("timeout_s", timeout_s)
        need = max(1, math.ceil(dwell / self._dt_s - 1e-9))  # periods within the tolerance
        t0 = time.monotonic()
        deadline = t0 + limit
        first = None if self._tick is None else self._tick
        since: int | None = None  # node tick of the first reading of the current run inside
        recent: list[tuple[float, float]] = []  # the last readings, for the error message
        periods = 0
        while True:
            r = self.step(x, y)
            self.stats["settle_setpoints"] += 1
            periods += 1
            tick = self._tick
            assert tick is not None
            err = math.hypot(r.x_nm - x, r.y_nm - y)
            recent.append((r.x_nm, r.y_nm))
            if len(recent) > need + 1:
                del recent[0]
            if err <= tol:
                if since is None:
                    since = tick
                if tick - since >= need:
                    break
            else:
                since = None
            if time.monotonic() >= deadline:
                raise InstrumentTimeout(self._unsettled(x, y, tol, dwell, limit, periods, recent))
        self._origin = tick
        self._settled = {
            "x_nm": x,
            "y_nm": y,
            "tolerance_nm": tol,
            "dwell_s": dwell,
            "periods": periods,
            "node_time_s": (tick - first) * self._dt_s if first is not None else None,
            "wall_s": time.monotonic() - t0,
            "error_nm": err,
        }
        log.info("node %d: settled at (%g, %g) nm: %s", self._node_id, x, y, self._settled)
        return r

    def _unsettled(
        self,
        x: float,
        y: float,
        tol: float,
        dwell: float,
        limit: float,
        periods: int,
        recent: list[tuple[float, float]],
    ) -> str:
        """The one-line reason a settle gave up: how far off, moving or at rest."""
        xs = [p[0] for p in recent]
        ys = [p[1] for p in recent]
        mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
        spread = max(math.hypot(a - mx, b - my) for a, b in recent)
        off = math.hypot(mx - x, my - y)
        last = recent[-1]
        why = (
            "still moving"
            if spread > tol
            else "at rest away from the set-point (outside the travel? hysteresis or creep?)"
            if off > tol
            else "at the set-point but the readings scatter more than the tolerance"
        )
        return (
            f"node {self._node_id}: the stage did not settle at ({x:.6g}, {y:.6g}) nm within "
            f"{limit:g} s ({periods} periods): last position ({last[0]:.6g}, {last[1]:.6g}) nm, "
            f"{math.hypot(last[0] - x, last[1] - y):.6g} nm off; over the last {len(recent)} "
            f"readings {off:.6g} nm off on average, spread {spread:.4g} nm: {why} (tolerance "
            f"{tol:g} nm for {dwell:g} s)"
        )

    def park(self) -> None:
        """Command park, then disable; close the CAN log.  Idempotent; never raises.

        Failures (dead bus, silent node) are logged as warnings: park runs in ``finally``
        blocks and must not mask the error that brought the scan down.
        """
        if self._parked:
            return
        self._parked = True
        self._enabled = False
        try:
            self._send_command(CommandCode.PARK)
            k, msg = self._send_command(CommandCode.DISABLE)
            if self._silent:  # a node that missed a deadline gets no second one to wait for
                log.info(
                    "node %d: park sent to a silent node; not waiting for its answer", self._node_id
                )
                return
            st = self._await_ack(k, CommandCode.DISABLE, msg)
            log.info("node %d: parked (%s)", self._node_id, st.as_dict())
        except Exception as exc:  # the safe-state path never raises (see docstring)
            log.warning("node %d: park incomplete: %s", self._node_id, exc)
        finally:
            if self._log is not None:
                self._log.close()

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable description: transport, node, timing, protocol, statistics."""
        st = self.last_status
        return {
            "stage": "can",
            "transport": {
                "interface": interface_name(self._bus),
                "channel_info": str(getattr(self._bus, "channel_info", "")),
            },
            # the bus as opened (a scan record's "transport" is the configured interface)
            "bus": {
                "interface": interface_name(self._bus),
                "channel_info": str(getattr(self._bus, "channel_info", "")),
                "can_protocol": self._bus.protocol.name,
            },
            "node_id": self._node_id,
            "dt_s": self._dt_s,
            "timeout_s": self._timeout_s,
            "retries": self._retries,
            "retry_s": self._retry_s,
            "error_frame_budget": self._error_budget,
            "bus_off_recovery_s": self._bus_off_s,
            "protocol": {
                "dbc": proto.DBC_NAME,
                "version": proto.DATABASE.version,
                "frame_ids": self._protocol.id_table(),
                "lsb_nm": proto.LSB_NM,
            },
            "last_status": st.as_dict() if st is not None else None,
            "clock_origin_s": self.clock_origin_s,
            "settle": dict(self._settled) if self._settled is not None else None,
            "stats": dict(self.stats),
            "can_log": str(self._log.path) if self._log is not None else None,
        }

    # ----------------------------------------------------------------------------------
    # handshake (the Command/Status exchange itself: NodeLink._command)
    # ----------------------------------------------------------------------------------
    def enable(self, mode: str | Mode | None = None) -> Status:
        """Connect: select the timing mode (if given), enable the node, await its Status.

        Parameters
        ----------
        mode : {"lockstep", "realtime"} or None
            Timing mode; None keeps the node's.  Switching mode disables the node first.

        Returns
        -------
        Status
            The node's answer to the enable command.

        Raises
        ------
        InstrumentTimeout
            The node did not answer within ``timeout_s``.
        InstrumentFault
            The node refused (e.g. a latched fault: call :meth:`reset` first).
        """
        self._drain()
        if mode is not None:
            m = Mode.parse(mode)
            st = self.last_status
            if st is not None and st.state == State.ENABLED and st.mode != m:
                self._command(CommandCode.DISABLE)
            st = self._command(CommandCode.SET_MODE, m)
            if st.mode != m:
                raise InstrumentFault(
                    f"node {self._node_id}: mode {m.name.lower()} refused; status {st.as_dict()}"
                )
        st = self._command(CommandCode.ENABLE)
        if st.state != State.ENABLED:
            raise InstrumentFault(f"node {self._node_id}: not enabled; status {st.as_dict()}")
        self._parked = False
        self._silent = False
        self._restart_seen = None
        self._enabled = True
        self._tick = st.tick
        self._origin = st.tick  # the run's clock starts here (settle() restarts it)
        self._settled = None
        log.info("node %d: enabled (%s)", self._node_id, st.as_dict())
        return st

    def disable(self) -> Status:
        """Disable the node's outputs (Command disable); returns its Status."""
        self._enabled = False
        return self._command(CommandCode.DISABLE)

    def reset(self) -> Status:
        """Clear a latched fault (Command reset; the node returns to ``disabled``)."""
        self._drain()
        return self._command(CommandCode.RESET)

    def close(self) -> None:
        """Park, close the CAN log, and shut the bus down if the stage owns it."""
        if self._closed:
            return
        self.park()
        self._closed = True
        if self._owns_bus:
            try:
                self._bus.shutdown()
            except (can.CanError, OSError) as exc:
                log.warning("node %d: bus shutdown failed: %s", self._node_id, exc)

    def __enter__(self) -> CanStage:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
