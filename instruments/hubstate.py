"""What :class:`~instruments.hub.CanHub` keeps: one connection's state and the hub's counters.

- ``_State``: where a connection is in the socketcand handshake (``< hi >`` sent, bus open,
  raw mode, closing);
- ``_Client``: one connection's state (socket, protocol state, bus, input and output
  buffers, its frame-rate token bucket), owned by the hub's loop thread;
- ``_Counters``: the hub's mutable counters, and :meth:`_Counters.snapshot`, their public,
  frozen snapshot :class:`HubStats` (:attr:`CanHub.stats <instruments.hub.CanHub.stats>`).

``_State``, ``_Client`` and ``_Counters`` are the hub's internals (re-exported by
:mod:`instruments.hub`, whose fuzz driver builds a ``_Client``); :class:`HubStats` is public and
imported from :mod:`instruments.hub`.
"""

from __future__ import annotations

import enum
import math
import socket
from dataclasses import dataclass, field

__all__ = ["HubStats"]


@dataclass(frozen=True, slots=True)
class HubStats:
    """A snapshot of the hub's counters (see :attr:`~instruments.hub.CanHub.stats`).

    Attributes
    ----------
    clients : int
        Clients connected now (any protocol state).
    clients_total : int
        Clients accepted since start.
    clients_rejected : int
        Connections refused because ``max_clients`` were connected.
    clients_dropped : int
        Clients the hub disconnected (overlong line, garbage bytes, slow reader, handshake
        timeout).
    frames_received : int
        Valid ``send`` commands accepted (before faults).
    frames_relayed : int
        Frames queued to receivers (one per receiver and copy).
    frames_dropped_fault : int
        Frames lost on purpose by the fault model (dropped, silenced, during bus-off).
    frames_duplicated : int
        Frames duplicated on purpose by the fault model.
    frames_rate_limited : int
        Frames discarded because their sender exceeded its rate limit.
    bad_lines : int
        Rejected lines (answered with ``< error ... >``).
    faults_injected : dict of str to int
        Every counter of the hub's :class:`~instruments.faults.FaultInjector` (empty
        without faults).
    handshake_timeouts : int
        Clients disconnected because they had not reached raw mode within
        ``handshake_timeout_s`` (also counted in ``clients_dropped``).
    """

    clients: int
    clients_total: int
    clients_rejected: int
    clients_dropped: int
    frames_received: int
    frames_relayed: int
    frames_dropped_fault: int
    frames_duplicated: int
    frames_rate_limited: int
    bad_lines: int
    faults_injected: dict[str, int] = field(default_factory=dict)
    handshake_timeouts: int = 0

    @property
    def frames_dropped(self) -> int:
        """Frames not relayed: fault-injected drops plus rate-limited frames."""
        return self.frames_dropped_fault + self.frames_rate_limited


class _State(enum.Enum):
    HANDSHAKE = "handshake"  # "< hi >" sent, waiting for "< open BUS >"
    OPEN = "open"  # bus chosen, waiting for "< rawmode >"
    RAW = "raw"  # member of its bus: sends and receives frames
    CLOSING = "closing"  # our last message is draining; input is discarded


@dataclass(eq=False)
class _Client:
    """Per-connection state (owned by the hub's loop thread)."""

    sock: socket.socket
    peer: str
    tokens: float
    refill_t: float
    state: _State = _State.HANDSHAKE
    bus: str | None = None
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    hold_until: float = 0.0  # frames are held until then after "< rawmode >"
    want_write: bool = False
    write_shut: bool = False
    closed: bool = False
    bad_lines: int = 0
    in_garbage: bool = False  # the last input ended inside text outside a message
    limited: int = 0
    limit_log_t: float = -math.inf


@dataclass(slots=True)
class _Counters:
    """Mutable counters behind :class:`HubStats` (written by the loop thread only)."""

    clients_total: int = 0
    clients_rejected: int = 0
    clients_dropped: int = 0
    frames_received: int = 0
    frames_relayed: int = 0
    frames_dropped_fault: int = 0
    frames_duplicated: int = 0
    frames_rate_limited: int = 0
    bad_lines: int = 0
    handshake_timeouts: int = 0

    def snapshot(self, clients: int, faults_injected: dict[str, int]) -> HubStats:
        """The counters as a :class:`HubStats`, with ``clients`` connected now and the fault
        injector's counters (empty without faults)."""
        return HubStats(
            clients=clients,
            clients_total=self.clients_total,
            clients_rejected=self.clients_rejected,
            clients_dropped=self.clients_dropped,
            frames_received=self.frames_received,
            frames_relayed=self.frames_relayed,
            frames_dropped_fault=self.frames_dropped_fault,
            frames_duplicated=self.frames_duplicated,
            frames_rate_limited=self.frames_rate_limited,
            bad_lines=self.bad_lines,
            faults_injected=faults_injected,
            handshake_timeouts=self.handshake_timeouts,
        )
