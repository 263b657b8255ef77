"""The stage's CAN protocol: frames described once in ``spm_stage.dbc``, encoded with cantools.

Frame identifiers
-----------------
Classic CAN, 11-bit identifiers, 8-byte payloads.  The DBC holds one *base* id per message;
on the bus a frame of node ``n`` (1..127) has id ``base + n``, so several stages share a bus.
The bases are CANopen PDO ids used in CANopen's own directions (CiA 301's predefined
connection set): the node sends on TPDO ids and receives on RPDO ids, and no id of NMT, SYNC,
EMCY, TIME, SDO, heartbeat or LSS is used, so on a bus shared with CANopen devices every frame
reads as what it is, a PDO of node ``n`` in its right direction (docs/can_protocol.md; the node
id is then a CANopen node id that no CANopen device on the bus may have).  The priorities keep
the order they had (lower id wins arbitration): faults, commands, data, status.

=================  =======  =====  ==========  ================================================
message            base     PDO    direction   signals
=================  =======  =====  ==========  ================================================
Fault              0x180    TPDO1  node -> c   code, ref_counter, state, latched, source, detail
Command            0x200    RPDO1  c -> node   command, mode, counter
PositionReadback   0x280    TPDO2  node -> c   x_nm, y_nm (28-bit, 1 pm), counter
SetPoint           0x300    RPDO2  c -> node   x_set_nm, y_set_nm (28-bit, 1 pm), counter
HeightReadback     0x380    TPDO3  node -> c   z_nm (32-bit, 1 pm), counter, on_sample,
                                               tick (23 bit)
Status             0x480    TPDO4  node -> c   state, mode, parked, ack, counter, cmd_counter,
                                               fault_code, tick (32 bit)
=================  =======  =====  ==========  ================================================

:func:`canopen_object` names the CANopen object of any 11-bit id; at import every DBC message
is checked to be a PDO in its sender's direction (a DBC edit that breaks the rule is refused).

A bus analyser (cantools, SavvyCAN, CANalyzer) matches frames to a DBC by their exact ids, so
it cannot decode a node's traffic with the base ids: :func:`concrete_dbc` writes the database
of one node (every id base + node id, its comments saying so), ``spm-scan dbc --node-id N``.

Positions are signed 28-bit integers at 1 pm per LSB: +-134.2 um covers 100 um scanners, and
the 1 pm resolution is 50x below a good capacitive sensor's noise (~0.05 nm).  Heights are
signed 32-bit at 1 pm: +-2.1 mm.  Counters are 8-bit and roll over.

Two codecs
----------
:func:`reference_encode` / :func:`reference_decode` go through cantools
(``Database.encode_message(..., strict=True)``): the reference.  The hot path uses
:func:`encode_payload` / :func:`decode_payload`, plain integer code *generated at import from
the same DBC* (start bit, length, sign, scale, range of every signal) that reproduces cantools'
arithmetic and range rule; the tests check both agree bit for bit.  Either raises
:class:`~spm_scan.base.errors.ProtocolError` naming the message, the signal and the value.
"""

from __future__ import annotations

import math
import numbers
from enum import IntEnum
from importlib import resources
from typing import Any, NamedTuple, TypeVar, cast

import can
import cantools
from cantools.database.can.signal import Signal

from spm_scan.base.errors import ConfigError, ProtocolError

__all__ = [
    "BASE_IDS",
    "COUNTER_MODULO",
    "DATABASE",
    "FRAME_TYPES",
    "HEIGHT_RANGE_NM",
    "LSB_NM",
    "NODE_ID_MAX",
    "NODE_ID_MIN",
    "POSITION_RANGE_NM",
    "TICK_MODULO",
    "Command",
    "CommandCode",
    "Fault",
    "FaultCode",
    "FaultSource",
    "Frame",
    "HeightReadback",
    "Mode",
    "PositionReadback",
    "Protocol",
    "SetPoint",
    "State",
    "Status",
    "canopen_object",
    "concrete_dbc",
    "corrupt_range",
    "decode_payload",
    "encode_payload",
    "frame_id",
    "invalid_value",
    "make_message",
    "next_counter",
    "quantise_nm",
    "reference_decode",
    "reference_encode",
]

#: the DBC file, shipped as package data
DBC_NAME = "spm_stage.dbc"


def _load_database() -> cantools.database.can.Database:
    text = resources.files("instruments").joinpath(DBC_NAME).read_text(encoding="utf-8")
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    return cast("cantools.database.can.Database", db)  # a DBC always loads as a CAN database


#: the cantools database, loaded once
DATABASE: cantools.database.can.Database = _load_database()

NODE_ID_MIN = 1
NODE_ID_MAX = 127
COUNTER_MODULO = 256
#: HeightReadback.tick carries the low 23 bits of the node's period count
TICK_MODULO = 1 << 23
#: one position/height LSB, nm
LSB_NM = 0.001
POSITION_RANGE_NM = (-134217.728, 134217.727)
HEIGHT_RANGE_NM = (-2147483.648, 2147483.647)


# --------------------------------------------------------------------------------------
# enumerations (values as in the DBC's VAL_ tables)
# --------------------------------------------------------------------------------------
class State(IntEnum):
    """Node state."""

    DISABLED = 0
    ENABLED = 1
    FAULT = 2


class Mode(IntEnum):
    """Node timing: one period per set-point (lock-step) or its own clock (real-time)."""

    LOCKSTEP = 0
    REALTIME = 1

    @classmethod
    def parse(cls, value: str | int | Mode) -> Mode:
        """``"lockstep"``/``"realtime"`` (any case), 0/1 or a :class:`Mode`; ConfigError else."""
        if isinstance(value, str):
            try:
                return cls[value.strip().upper().replace("-", "")]
            except KeyError:
                pass
        else:
            try:
                return cls(value)
            except ValueError:
                pass
        raise ConfigError(f"mode: expected 'lockstep' or 'realtime', got {value!r}")


class CommandCode(IntEnum):
    """``Command.command`` values."""

    NOP = 0
    ENABLE = 1
    DISABLE = 2
    PARK = 3
    RESET = 4
    SET_MODE = 5


class FaultCode(IntEnum):
    """``Fault.code`` values."""

    NONE = 0
    NOT_ENABLED = 1  # set-point while disabled
    PARKED = 2  # set-point while parked
    FAULT_ACTIVE = 3  # set-point or enable while a fault is latched (detail: latched code)
    BAD_COMMAND = 4  # unknown command (detail: its value)
    BAD_STATE = 5  # command not allowed in this state (detail: command)
    BAD_FRAME = 6  # malformed frame on one of the node's ids (detail: its length)
    READBACK_RANGE = 7  # a measurement does not fit its signal (latched)
    PLANT = 8  # the plant failed (latched)
    INJECTED = 9  # fault injected on purpose (tests, demos; latched)
    OVERRUN = 10  # real-time loop fell behind (detail: periods skipped)


class FaultSource(IntEnum):
    """``Fault.source``: what raised the fault."""

    SETPOINT = 0
    COMMAND = 1
    NODE = 2


def _enum_name(enum: type[IntEnum], value: int) -> str:
    try:
        return enum(value).name.lower()
    except ValueError:
        return f"unknown({value})"


# --------------------------------------------------------------------------------------
# frames: one NamedTuple per DBC message, fields = DBC signals (checked at import)
# --------------------------------------------------------------------------------------
class Fault(NamedTuple):
    """Fault report.  ``detail`` is code-specific (see :class:`FaultCode`)."""

    code: int
    ref_counter: int
    state: int
    latched: int
    source: int
    detail: int

    def describe(self) -> str:
        """Human-readable one-liner."""
        return (
            f"fault {_enum_name(FaultCode, self.code)} (code {self.code}, detail {self.detail}, "
            f"source {_enum_name(FaultSource, self.source)}, ref counter {self.ref_counter}, "
            f"node state {_enum_name(State, self.state)}{', latched' if self.latched else ''})"
        )


class Command(NamedTuple):
    """Command to the node; ``mode`` matters for ``SET_MODE`` only."""

    command: int
    mode: int
    counter: int


class SetPoint(NamedTuple):
    """Position set-point, nm."""

    x_set_nm: float
    y_set_nm: float
    counter: int


class PositionReadback(NamedTuple):
    """Measured stage position, nm, echoing the set-point's counter."""

    x_nm: float
    y_nm: float
    counter: int


class HeightReadback(NamedTuple):
    """Measured height, nm (0 when off the sample), counter echo, on-sample flag, tick (23 bit)."""

    z_nm: float
    counter: int
    on_sample: int
    tick: int


class Status(NamedTuple):
    """Status / heartbeat."""

    state: int
    mode: int
    parked: int
    ack: int
    counter: int
    cmd_counter: int
    fault_code: int
    tick: int

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly view with enum names."""
        return {
            "state": _enum_name(State, self.state),
            "mode": _enum_name(Mode, self.mode),
            "parked": bool(self.parked),
            "fault_code": _enum_name(FaultCode, self.fault_code),
            "tick": self.tick,
        }


Frame = Fault | Command | SetPoint | PositionReadback | HeightReadback | Status
#: one frame type (``decode_payload(Status, data)`` is a :class:`Status`)
FrameT = TypeVar("FrameT", bound=Frame)

#: frame class by DBC message name
FRAME_TYPES: dict[str, type[Frame]] = {
    "Fault": Fault,
    "Command": Command,
    "SetPoint": SetPoint,
    "PositionReadback": PositionReadback,
    "HeightReadback": HeightReadback,
    "Status": Status,
}

#: base frame id (node 0) by frame class, from the DBC
BASE_IDS: dict[type, int] = {}


# --------------------------------------------------------------------------------------
# the generated codec
# --------------------------------------------------------------------------------------
def _conv(sig: Signal) -> tuple[float, float, bool]:
    """(scale, offset, identity) of a signal, refusing what the generator does not handle."""
    conv = sig.conversion
    if conv.is_float:
        raise ConfigError(f"{DBC_NAME}: signal {sig.name}: float signals are not supported")
    if sig.byte_order != "little_endian":
        raise ConfigError(f"{DBC_NAME}: signal {sig.name}: only little-endian signals supported")
    scale, offset = conv.scale, conv.offset
    return scale, offset, bool(scale == 1 and offset == 0)


def _range_error(message: str, signal: str, value: Any) -> ProtocolError:
    sig = DATABASE.get_message_by_name(message).get_signal_by_name(signal)
    unit = f" {sig.unit}" if sig.unit else ""
    return ProtocolError(
        f"{message}.{signal}: value {value!r} outside the encodable range "
        f"[{sig.minimum}, {sig.maximum}]{unit}"
    )


def _type_error(message: str, frame: Any) -> ProtocolError:
    for name, value in zip(frame._fields, frame, strict=True):
        if not isinstance(value, numbers.Real):
            return ProtocolError(f"{message}.{name}: expected a number, got {value!r}")
    return ProtocolError(f"{message}: cannot encode {frame!r}")


def _generate(msg: Any, cls: type[Frame]) -> tuple[Any, Any]:
    """Source-generate ``encode(frame) -> bytes`` and ``decode(data) -> frame`` for one message."""
    signals = list(msg.signals)
    names = [s.name for s in signals]
    if sorted(names) != sorted(cls._fields):
        raise ConfigError(f"{DBC_NAME}: {msg.name} has signals {names}, code expects {cls._fields}")
    by_name = {s.name: s for s in signals}
    ns: dict[str, Any] = {"_cls": cls, "_err": _range_error, "_terr": _type_error, "round": round}
    enc = ["def encode(f):", f"    {', '.join(cls._fields)}, = f", "    try:"]
    dec = ["def decode(data):", "    v = int.from_bytes(data, 'little')"]
    pack = []
    for k, name in enumerate(cls._fields):
        s = by_name[name]
        scale, offset, ident = _conv(s)
        lo_raw = -(1 << (s.length - 1)) if s.is_signed else 0
        hi_raw = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
        # the physical range check, with cantools' own tolerance (message.py, strict=True)
        lo = s.minimum - abs(scale) * 1e-6 if s.minimum is not None else None
        hi = s.maximum + abs(scale) * 1e-6 if s.maximum is not None else None
        phys_lo = lo_raw * scale + offset
        phys_hi = hi_raw * scale + offset
        if lo is None or lo < phys_lo - abs(scale) or hi is None or hi > phys_hi + abs(scale):
            raise ConfigError(
                f"{DBC_NAME}: {msg.name}.{name}: range [{s.minimum}, {s.maximum}] must be given "
                f"and fit the {s.length}-bit field [{phys_lo}, {phys_hi}]"
            )
        ns[f"_lo{k}"], ns[f"_hi{k}"] = lo, hi
        ns[f"_s{k}"], ns[f"_o{k}"] = scale, offset
        mask = (1 << s.length) - 1
        enc.append(f"        if not (_lo{k} <= {name} <= _hi{k}):")
        enc.append(f"            raise _err({msg.name!r}, {name!r}, {name})")
        if ident:
            enc.append(f"        r{k} = round({name})")
        elif offset == 0:
            enc.append(f"        r{k} = round({name} / _s{k})")
        else:
            enc.append(f"        r{k} = round(({name} - _o{k}) / _s{k})")
        pack.append(f"((r{k} & {mask:#x}) << {s.start})" if s.start else f"(r{k} & {mask:#x})")
        field = f"((v >> {s.start}) & {mask:#x})" if s.start else f"(v & {mask:#x})"
        if s.is_signed:
            sign = 1 << (s.length - 1)
            dec.append(f"    r{k} = {field}")
            dec.append(f"    r{k} -= (r{k} & {sign:#x}) << 1")
            raw = f"r{k}"
        else:
            raw = field
        if ident:
            dec.append(f"    a{k} = {raw}")
        elif offset == 0:
            dec.append(f"    a{k} = {raw} * _s{k}")
        else:
            dec.append(f"    a{k} = {raw} * _s{k} + _o{k}")
    enc.append("    except TypeError:")
    enc.append(f"        raise _terr({msg.name!r}, f) from None")
    enc.append(f"    return ({' | '.join(pack)}).to_bytes({msg.length}, 'little')")
    dec.append(f"    return _cls({', '.join(f'a{k}' for k in range(len(cls._fields)))})")
    exec(
        compile("\n".join(enc) + "\n\n" + "\n".join(dec) + "\n", f"<codec {msg.name}>", "exec"), ns
    )
    return ns["encode"], ns["decode"]


# --------------------------------------------------------------------------------------
# CANopen's predefined connection set (CiA 301): what a CANopen device reads an 11-bit id as
# --------------------------------------------------------------------------------------
#: function code (id >> 7) -> (object, who sends it: "node" for the device of the id's node
#: id, "other" for a master or another device); the PDOs' directions are the device's
_CANOPEN_FUNCTIONS: dict[int, tuple[str, str]] = {
    0x1: ("EMCY", "node"),  # 0x080 itself is SYNC
    0x2: ("restricted", "other"),  # 0x100 itself is TIME; 0x101-0x180 restricted
    0x3: ("TPDO1", "node"),
    0x4: ("RPDO1", "other"),
    0x5: ("TPDO2", "node"),
    0x6: ("RPDO2", "other"),
    0x7: ("TPDO3", "node"),
    0x8: ("RPDO3", "other"),
    0x9: ("TPDO4", "node"),
    0xA: ("RPDO4", "other"),
    0xB: ("SDO (tx)", "node"),
    0xC: ("SDO (rx)", "other"),
    0xD: ("unassigned", "other"),  # 0x6E0-0x6FF restricted
    0xE: ("NMT error control (heartbeat, boot-up)", "node"),
    0xF: ("restricted", "other"),  # LSS 0x7E4/0x7E5
}


def canopen_object(frame_id: int) -> tuple[str, str, int]:
    """How a CANopen device reads the 11-bit id ``frame_id``: (object, sender, node id).

    ``object`` is CiA 301's predefined connection set: ``"TPDO1"`` ... ``"RPDO4"``,
    ``"EMCY"``, ``"SDO (tx)"`` ..., ``"NMT"`` (0x000), ``"SYNC"`` (0x080), ``"TIME"`` (0x100),
    or ``"restricted"``/``"unassigned"``; ``sender`` is ``"node"`` when the device of that node
    id sends it (TPDOs, EMCY, SDO tx, heartbeat), ``"other"`` when it receives it (RPDOs ...).
    """
    if not 0 <= frame_id <= 0x7FF:
        raise ValueError(f"not an 11-bit CAN id: {frame_id!r}")
    function, node = frame_id >> 7, frame_id & 0x7F
    if frame_id == 0x000:
        return "NMT", "other", 0
    if frame_id == 0x080:
        return "SYNC", "other", 0
    if frame_id == 0x100:
        return "TIME", "other", 0
    if function == 0:
        return "restricted", "other", node
    name, sender = _CANOPEN_FUNCTIONS[function]
    return name, sender, node


def _check_canopen(msg: Any) -> None:
    """A message's ids are PDOs in CANopen's direction for every node id (else ConfigError)."""
    sender = "node" if list(msg.senders) == ["StageNode"] else "other"
    for node in (NODE_ID_MIN, NODE_ID_MAX):
        name, who, _ = canopen_object(msg.frame_id + node)
        if "PDO" not in name or who != sender:
            raise ConfigError(
                f"{DBC_NAME}: {msg.name} (base {msg.frame_id:#05x}, sent by "
                f"{'/'.join(msg.senders)}) would read as CANopen {name} sent by {who!r} at node "
                f"{node}: the ids must be PDOs in CANopen's direction (docs/can_protocol.md)"
            )
    if msg.frame_id & 0x7F:
        raise ConfigError(f"{DBC_NAME}: {msg.name}: a base id has node id 0 (low 7 bits 0)")
    pdo = msg.dbc.attributes.get("CANopenPDO") if msg.dbc is not None else None
    if pdo is not None and pdo.value != canopen_object(msg.frame_id + 1)[0]:
        raise ConfigError(f"{DBC_NAME}: {msg.name}: attribute CANopenPDO {pdo.value!r} is wrong")


_ENCODERS: dict[type, Any] = {}
_DECODERS: dict[type, Any] = {}
_NAMES: dict[type, str] = {}
_LENGTHS: dict[type, int] = {}

for _name, _cls in FRAME_TYPES.items():
    _msg = DATABASE.get_message_by_name(_name)
    if _msg.length > 8 or _msg.is_extended_frame:
        raise ConfigError(f"{DBC_NAME}: {_name} must be a classic 11-bit frame of <= 8 bytes")
    _check_canopen(_msg)
    BASE_IDS[_cls] = _msg.frame_id
    _ENCODERS[_cls], _DECODERS[_cls] = _generate(_msg, _cls)
    _NAMES[_cls] = _name
    _LENGTHS[_cls] = _msg.length
del _name, _cls, _msg


_BY_BASE: dict[int, type] = {base: cls for cls, base in BASE_IDS.items()}
_FIRST_SIGNAL: dict[type, Signal] = {
    cls: min(DATABASE.get_message_by_name(name).signals, key=lambda s: s.start)
    for name, cls in FRAME_TYPES.items()
}


def encode_payload(frame: Frame) -> bytes:
    """Payload bytes of a frame (generated codec; bit-identical to :func:`reference_encode`).

    Raises
    ------
    ProtocolError
        A value is outside its signal's range (the message names message, signal, value).
    """
    try:
        enc = _ENCODERS[type(frame)]
    except KeyError:
        raise ProtocolError(f"not a protocol frame: {frame!r}") from None
    return enc(frame)


def decode_payload(frame_type: type[FrameT], data: bytes | bytearray) -> FrameT:
    """Frame of type ``frame_type`` from its payload (generated codec).

    Raises
    ------
    ProtocolError
        The payload length is not the DBC's.
    """
    n = _LENGTHS[frame_type]
    if len(data) != n:
        raise ProtocolError(
            f"{_NAMES[frame_type]}: expected {n} data bytes, got {len(data)} ({bytes(data).hex()})"
        )
    return _DECODERS[frame_type](data)


def reference_encode(frame: Frame) -> bytes:
    """Payload bytes through cantools ``Database.encode_message(..., strict=True)``.

    Raises
    ------
    ProtocolError
        A value is missing, not a number, or outside its signal's range.
    """
    name = _NAMES.get(type(frame))
    if name is None:
        raise ProtocolError(f"not a protocol frame: {frame!r}")
    values = frame._asdict()
    try:
        return DATABASE.encode_message(name, values, strict=True)
    except (cantools.database.EncodeError, ValueError, OverflowError, TypeError, KeyError) as exc:
        for sig in DATABASE.get_message_by_name(name).signals:
            v = values.get(sig.name)
            if not isinstance(v, numbers.Real):
                raise ProtocolError(f"{name}.{sig.name}: expected a number, got {v!r}") from exc
            tol = abs(sig.conversion.scale) * 1e-6
            # minimum/maximum are given (checked by _generate); typeshed's Real lacks float's
            # comparisons, hence the casts
            lo, hi = cast(float, sig.minimum), cast(float, sig.maximum)
            if not (math.isfinite(v) and lo - tol <= cast(float, v) <= hi + tol):
                raise _range_error(name, sig.name, v) from exc
        raise ProtocolError(f"{name}: cannot encode {values}: {exc!r}") from exc


def reference_decode(frame_type: type[FrameT], data: bytes | bytearray) -> FrameT:
    """Frame of type ``frame_type`` decoded by cantools (raw enum values, no choice names)."""
    name = _NAMES[frame_type]
    try:
        # a plain message (decode_containers=False): a signal -> value dict
        values = cast(
            "dict[str, Any]", DATABASE.decode_message(name, bytes(data), decode_choices=False)
        )
    except (cantools.database.DecodeError, ValueError) as exc:
        raise ProtocolError(f"{name}: cannot decode {bytes(data).hex()}: {exc}") from exc
    return frame_type(**values)


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------
def quantise_nm(value_nm: float) -> float:
    """The value a receiver decodes after ``value_nm`` went through a 1 pm signal, nm."""
    return round(value_nm / LSB_NM) * LSB_NM


def next_counter(counter: int) -> int:
    """The 8-bit rolling counter after ``counter``."""
    return (counter + 1) % COUNTER_MODULO


def make_message(arbitration_id: int, data: bytes, *, timestamp: float = 0.0) -> can.Message:
    """A classic, standard-id, transmit :class:`can.Message` carrying ``data``.

    The payload is kept as immutable ``bytes`` rather than python-can's usual ``bytearray``:
    every interface and log writer only reads it (``bytes(...)``, ``.hex()``, iteration), and
    the virtual bus, which deep-copies each frame for every receiver, copies ``bytes`` for
    free -- half the cost of a virtual send.
    """
    msg = can.Message(
        timestamp=timestamp,
        arbitration_id=arbitration_id,
        is_extended_id=False,
        is_rx=False,
        dlc=len(data),
        data=None,
    )
    msg.data = bytes(data)  # type: ignore[assignment]  # bytes on purpose, see above
    return msg


#: the most negative position code: reserved as "invalid / sensor saturated", never a value
POSITION_INVALID_NM = POSITION_RANGE_NM[0]
#: the most negative height code: reserved likewise
HEIGHT_INVALID_NM = HEIGHT_RANGE_NM[0]
_STATES = frozenset(int(s) for s in State)


def invalid_value(frame: Frame) -> str | None:
    """Why a decoded frame carries a value no healthy node or controller sends; None if none.

    The codec accepts every bit pattern (every raw value lies inside its DBC range), so the
    *meaning* is checked here, in one place: positions and heights at their reserved most
    negative code (``POSITION_INVALID_NM``, ``HEIGHT_INVALID_NM``: a saturated or corrupted
    reading, far outside any scanner's travel), a height that is not 0 while ``on_sample`` is
    0 (the DBC's rule), and a Status whose state is not a :class:`State`.

    Parameters
    ----------
    frame : Frame
        A decoded frame.

    Returns
    -------
    str or None
        A one-line reason naming the message and the signal, or None for a valid frame.
    """
    t = type(frame)  # exact types, cheapest first: this runs for every read-back
    if t is PositionReadback or t is SetPoint:
        if frame[0] > POSITION_INVALID_NM and frame[1] > POSITION_INVALID_NM:
            return None
        for name, v in zip(frame._fields[:2], frame[:2], strict=True):
            if v <= POSITION_INVALID_NM:
                return f"{_NAMES[t]}.{name}: reserved invalid code {v!r} nm"
    elif t is HeightReadback:
        z = frame[0]
        if z > HEIGHT_INVALID_NM and (frame[2] or z == 0.0):
            return None
        if z <= HEIGHT_INVALID_NM:
            return f"HeightReadback.z_nm: reserved invalid code {z!r} nm"
        return f"HeightReadback.z_nm: {z!r} nm while on_sample is 0 (must be 0)"
    elif t is Status and frame[0] not in _STATES:
        return f"Status.state: {frame[0]} is not a node state"
    return None


def corrupt_range(arbitration_id: int, data: bytes) -> bytes:
    """``data`` with its first signal set to the field's reserved extreme code (fault injection).

    Signed first signals (positions, heights) get their most negative code, unsigned ones
    (state, code, command) their largest; the frame type is found from the id's DBC base
    (``id & ~0x7F``).  Unknown ids get their first byte set to 0xFF.
    """
    if not data:
        return data
    cls = _BY_BASE.get(arbitration_id & ~0x7F)
    if cls is None:
        return b"\xff" + bytes(data[1:])
    sig = _FIRST_SIGNAL[cls]
    mask = (1 << sig.length) - 1
    code = 1 << (sig.length - 1) if sig.is_signed else mask
    v = int.from_bytes(data, "little")
    v = (v & ~(mask << sig.start)) | (code << sig.start)
    return (v & ((1 << (8 * len(data))) - 1)).to_bytes(len(data), "little")


def check_node_id(node_id: int) -> int:
    """Validate a node id; raise :class:`ConfigError` naming the field."""
    if isinstance(node_id, bool) or not isinstance(node_id, int):
        raise ConfigError(
            f"node_id: expected an integer {NODE_ID_MIN}..{NODE_ID_MAX}, got {node_id!r}"
        )
    if not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise ConfigError(f"node_id: expected {NODE_ID_MIN}..{NODE_ID_MAX}, got {node_id}")
    return node_id


def concrete_dbc(node_id: int) -> str:
    """The DBC of node ``node_id``: :data:`DATABASE` with every frame id base + node id, the
    text a bus analyser decodes that node's frames with (the signals, scales, ranges, value
    tables and the CANopenPDO attributes as in the base DBC).

    Raises
    ------
    ConfigError
        ``node_id`` is not 1..127.
    """
    import copy

    from cantools.database.can import Bus

    check_node_id(node_id)
    db = copy.deepcopy(DATABASE)
    for msg in db.messages:
        msg.frame_id = msg.frame_id + node_id
    base = str(db.buses[0].comment or "") if db.buses else ""
    ids = ", ".join(f"{m.name} {m.frame_id:#05x}" for m in db.messages)
    text = base.replace(
        "The frame ids below are the BASE ids: on the bus every frame id is base + node_id "
        "(node_id 1..127), so one bus carries several stages.",
        f"This database is node {node_id}'s: every frame id below is the base id + "
        f"{node_id} ({ids}); `spm-scan dbc --node-id N` writes the one of node N, "
        f"instruments/spm_stage.dbc has the base ids.",
    )
    if text == base:  # the base comment changed: say it here rather than leave a wrong one
        text = (
            f"node {node_id} of the spm-scan stage protocol: frame ids = base + {node_id}. {base}"
        )
    db.buses[:] = [Bus("", comment=text)]
    db.refresh()
    return db.as_dbc_string()


def frame_id(frame_type: type, node_id: int) -> int:
    """11-bit identifier of ``frame_type`` for node ``node_id``: DBC base id + node id."""
    return BASE_IDS[frame_type] + check_node_id(node_id)


class Protocol:
    """The protocol as seen by one node id: ids, frame <-> :class:`can.Message`.

    Parameters
    ----------
    node_id : int
        Node id, 1..127.
    """

    def __init__(self, node_id: int = 1) -> None:
        self.node_id = check_node_id(node_id)
        #: frame id by frame class
        self.ids: dict[type, int] = {cls: base + node_id for cls, base in BASE_IDS.items()}
        self._types: dict[int, type] = {i: cls for cls, i in self.ids.items()}

    def id_table(self) -> dict[str, int]:
        """``{message name: frame id}`` for this node."""
        return {_NAMES[cls]: i for cls, i in self.ids.items()}

    def message(self, frame: Frame, *, timestamp: float = 0.0) -> can.Message:
        """The python-can message carrying ``frame`` (standard id, classic CAN)."""
        return make_message(self.ids[type(frame)], encode_payload(frame), timestamp=timestamp)

    def frame_type(self, msg: can.Message) -> type | None:
        """Frame class of a message on one of this node's ids, else None."""
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
            return None
        return self._types.get(msg.arbitration_id)

    def decode(self, msg: can.Message) -> Frame | None:
        """Decode a message on one of this node's ids; None for any other frame.

        Raises
        ------
        ProtocolError
            The frame is on one of this node's ids but malformed.
        """
        cls = self.frame_type(msg)
        if cls is None:
            return None
        return decode_payload(cls, msg.data)
