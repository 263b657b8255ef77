"""The socketcand protocol's raw-mode messages, as :class:`~instruments.hub.CanHub` speaks them.

What a message is (ASCII, ``< ... >``, no line terminator needed), what a client may send and
what the hub sends back::

    hub  -> client   < hi >                      on connect
    client -> hub    < open BUS >                -> < ok >   (BUS: 1-15 of [A-Za-z0-9_.-])
    client -> hub    < rawmode >                 -> < ok >   (joins BUS)
    client -> hub    < send ID DLC B0 B1 ... >   relayed to every other raw client on BUS
    hub  -> client   < frame ID SEC.USEC HEX >   e.g. < frame 123 1700000000.000042 DEADBEEF >
    client -> hub    < echo >                    -> < echo >
    hub  -> client   < error TEXT >              a rejected command (TEXT never starts with hex)

``ID`` is 1-3 hex digits for an 11-bit id (<= 0x7FF) or exactly 8 for a 29-bit id
(<= 0x1FFFFFFF); frames are sent out with 3 or 8 digits, which is how python-can's client
tells standard from extended ids.  ``DLC`` is 0-8 and must equal the number of data bytes
(1-2 hex digits each).  No CAN FD, RTR or error frames from clients; no BCM, ISO-TP or
control mode (:data:`UNSUPPORTED` names what is answered "unsupported").

Input is only ever parsed (regular expressions, ``int(..., 16)``): never evaluated or executed.
A message that breaks these rules raises :class:`BadMessage`, whose text is the reason the
hub sends back in ``< error ... >``.
"""

from __future__ import annotations

import re
import time

from spm_scan.base.errors import InstrumentError

__all__ = [
    "ALLOWED_BYTES",
    "BUS_NAME",
    "MIN_LINE_BYTES",
    "UNSUPPORTED",
    "BadMessage",
    "error_frame_line",
    "error_line",
    "frame_line",
    "message_tokens",
    "parse_send",
]

#: Bytes a client may send: printable ASCII plus tab, CR and LF (whitespace between messages).
ALLOWED_BYTES = bytes(range(0x20, 0x7F)) + b"\t\r\n"
WHITESPACE = frozenset(b" \t\r\n")
LT = ord("<")
_STD_ID = re.compile(r"[0-9A-Fa-f]{1,3}")
_EXT_ID = re.compile(r"[0-9A-Fa-f]{8}")
_HEX_BYTE = re.compile(r"[0-9A-Fa-f]{1,2}")
#: a bus name: a Linux interface name (IFNAMSIZ - 1)
BUS_NAME = re.compile(r"[A-Za-z0-9_.\-]{1,15}")
_DLC_DIGITS = "012345678"
#: socketcand commands this hub knows but does not implement (answered "unsupported").
UNSUPPORTED = frozenset(
    {
        "add", "update", "delete", "filter", "subscribe", "unsubscribe", "bcmmode",
        "controlmode", "isotpmode", "isotpconf", "sendpdu", "fdsend", "statistics",
    }
)  # fmt: skip
#: the shortest line limit a hub may set: "< send 1FFFFFFF 8 ff ff ff ff ff ff ff ff >" is 43 bytes
MIN_LINE_BYTES = 64


class BadMessage(InstrumentError):
    """A client's message the hub rejects; the text is the reason sent back."""


def message_tokens(line: bytes) -> list[str]:
    """The words of one ``< ... >`` message (printable ASCII, checked before).

    Raises
    ------
    BadMessage
        Not of the form ``< WORD ... >``, or empty.
    """
    text = line.decode("ascii")
    if len(text) < 5 or not text.startswith("< ") or not text.endswith(" >") or "<" in text[1:]:
        raise BadMessage("syntax: malformed message")
    tokens = text[2:-2].split()
    if not tokens:
        raise BadMessage("syntax: empty message")
    return tokens


def parse_send(tokens: list[str]) -> tuple[str, str]:
    """The frame of a ``send ID DLC B0 ...`` message: ``(ID, DATA)`` as the hub relays them.

    ``ID`` is 3 upper-case hex digits (standard) or 8 (extended), ``DATA`` the bytes as upper-case
    hex, two digits each.

    Raises
    ------
    BadMessage
        A malformed or out-of-range id, a bad DLC, a DLC that does not match the data bytes.
    """
    if len(tokens) < 3:
        raise BadMessage("syntax: expected send ID DLC B0 ...")
    id_tok, dlc_tok = tokens[1], tokens[2]
    if _STD_ID.fullmatch(id_tok):
        can_id = int(id_tok, 16)
        if can_id > 0x7FF:
            raise BadMessage(f"id out of range: standard id {id_tok} exceeds 7FF")
        id_str = f"{can_id:03X}"
    elif _EXT_ID.fullmatch(id_tok):
        can_id = int(id_tok, 16)
        if can_id > 0x1FFFFFFF:
            raise BadMessage(f"id out of range: extended id {id_tok} exceeds 1FFFFFFF")
        id_str = f"{can_id:08X}"
    else:
        raise BadMessage("syntax: id must be 1-3 hex digits (standard) or 8 (extended)")
    if len(dlc_tok) != 1 or dlc_tok not in _DLC_DIGITS:
        raise BadMessage("syntax: dlc must be a digit 0-8")
    dlc = int(dlc_tok)
    data = tokens[3:]
    if len(data) != dlc:
        raise BadMessage(f"length mismatch: dlc {dlc} but {len(data)} data bytes")
    for tok in data:
        if not _HEX_BYTE.fullmatch(tok):
            raise BadMessage("syntax: data bytes must be 1-2 hex digits")
    return id_str, "".join(tok.zfill(2) for tok in data).upper()


def error_line(text: str) -> bytes:
    """An ``< error TEXT >`` message.

    ``<``/``>`` are removed from TEXT and TEXT never starts with a hex word: python-can's
    client parses ``< error ID SEC.USEC >`` as a CAN error frame, so a hex first word
    (``bad``, ``dlc``...) would be read as an id.
    """
    clean = re.sub(r"[<>\s]+", " ", text).strip()[:160] or "error"
    first = clean.split(" ", 1)[0]
    if re.fullmatch(r"[0-9A-Fa-f]+", first):
        clean = "hub: " + clean
    return f"< error {clean} >".encode("ascii", "replace")


def _stamp() -> tuple[int, int]:
    sec, nsec = divmod(time.time_ns(), 1_000_000_000)
    return sec, nsec // 1000


def frame_line(id_str: str, data_hex: str) -> bytes:
    """A ``< frame ID SEC.USEC DATA >`` message stamped now."""
    sec, usec = _stamp()
    return f"< frame {id_str} {sec}.{usec:06d} {data_hex} >".encode("ascii")


def error_frame_line(can_id: int) -> bytes:
    """A CAN error frame stamped now: ``< error ID SEC.USEC >``, as python-can's client reads it."""
    sec, usec = _stamp()
    return f"< error {can_id:08X} {sec}.{usec:06d} >".encode("ascii")
