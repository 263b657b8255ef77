"""Opening a python-can bus: :func:`open_bus`, and the interface name of an open one.

Which bus (interface, channel, bitrate, the configuration files) is :mod:`instruments.busconfig`'s
decision; this module opens it, with the checks python-can leaves to the caller: a quick
reachability probe for socketcand (its client would retry for 10 s), TCP tuning, CAN FD
confirmed, and one :class:`~spm_scan.base.errors.InstrumentError` naming the bus for whatever
fails.  Used by the driver (:mod:`instruments.can`), the node and the command line.
"""

from __future__ import annotations

import socket
import sys
from typing import Any

import can

from instruments.busconfig import bus_kwargs
from spm_scan.base.errors import ConfigError, InstrumentError, check_positive

__all__ = ["interface_name", "open_bus"]


def _probe_tcp(host: str, port: int, timeout_s: float) -> None:
    """Fail fast when nothing listens (python-can's socketcand client retries for 10 s)."""
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise InstrumentError(
            f"CAN bus: socketcand server {host}:{port} is unreachable ({exc}); "
            "is the hub (or socketcand) running?"
        ) from exc


def open_bus(
    interface: str, channel: str | None = None, config: dict[str, Any] | None = None
) -> can.BusABC:
    """Open a python-can bus: ``can.Bus(interface=interface, channel=channel, **config)``.

    Parameters
    ----------
    interface : str
        python-can interface name (``virtual``, ``socketcand``, ``socketcan``, ...).
    channel : str or None
        Channel (``vcan0``, a virtual channel name, the socketcand CAN interface ...).
    config : dict or None
        Further keyword arguments of the interface (``host``/``port`` for socketcand,
        ``bitrate``, ``fd``, ``data_bitrate``, ``receive_own_messages`` ...).  With ``fd`` the
        bus must come up in CAN FD (``bus.protocol``; the ``virtual`` bus is told so), else
        :class:`ConfigError`: the interface has no CAN FD.  The protocol's own frames stay
        classic 8-byte frames, which a CAN FD bus carries.  For socketcand the optional key
        ``connect_timeout_s`` (default 2) bounds a quick reachability probe of host:port
        (python-can's client would retry for 10 s), and ``tcp_tune`` defaults to True
        (TCP_NODELAY: 20 -> ~5,000 lock-step cycles/s on loopback; not on Windows).

    Returns
    -------
    can.BusABC
        The open bus; the caller shuts it down.

    Raises
    ------
    InstrumentError
        The interface is unknown or unavailable here (e.g. no kernel SocketCAN), the server
        is unreachable, or the bus cannot be initialised; the message says which.
    """
    if not isinstance(interface, str) or not interface:
        raise ConfigError(f"interface: expected a python-can interface name, got {interface!r}")
    kwargs = bus_kwargs(config or {})  # as python-can's loader builds them, files unread
    where = f"{interface}:{channel}" if channel is not None else interface
    if interface == "socketcand":
        timeout_s = check_positive("connect_timeout_s", kwargs.pop("connect_timeout_s", 2.0))
        if "host" not in kwargs or "port" not in kwargs:
            raise ConfigError(
                f"CAN bus {where}: socketcand needs 'host' and 'port' in the bus config, "
                f"got {sorted(kwargs)}"
            )
        _probe_tcp(kwargs["host"], kwargs["port"], timeout_s)
        # TCP_NODELAY/QUICKACK: without them Nagle + delayed ACKs cap a lock-step loop at
        # ~20 cycles/s on loopback (measured); python-can offers them off Windows only
        kwargs.setdefault("tcp_tune", sys.platform != "win32")
    fd = bool(kwargs.get("fd"))
    if fd and interface == "virtual":
        # python-can's virtual bus carries any frame, CAN FD ones too; it reports the protocol
        # it is told (classic unless told otherwise)
        kwargs.setdefault("protocol", can.CanProtocol.CAN_FD)
    try:
        # what resolve_bus chose and nothing else: python-can reads no configuration file
        bus = can.Bus(interface=interface, channel=channel, ignore_config=True, **kwargs)
    except NotImplementedError as exc:  # python-can's CanInterfaceNotImplementedError too
        raise InstrumentError(
            f"CAN bus {where}: interface {interface!r} is not available here ({exc})"
        ) from exc
    except OSError as exc:
        hint = ""
        if interface == "socketcan":
            hint = (
                "; this kernel may lack SocketCAN, or the interface is missing "
                "(ip link add dev vcan0 type vcan && ip link set up vcan0)"
            )
        raise InstrumentError(f"CAN bus {where}: cannot open ({exc}){hint}") from exc
    except (can.CanError, ValueError, TypeError, ImportError) as exc:
        raise InstrumentError(f"CAN bus {where}: cannot open ({exc})") from exc
    if fd and bus.protocol not in (can.CanProtocol.CAN_FD, can.CanProtocol.CAN_FD_NON_ISO):
        bus.shutdown()
        raise ConfigError(
            f"CAN bus {where}: CAN FD asked for (--can-fd), but the {interface} interface "
            f"opened a {bus.protocol.name} bus: it has no CAN FD"
        )
    return bus


def interface_name(bus: can.BusABC) -> str:
    """The python-can interface name of an open bus (``socketcand``, ``virtual``, ...)."""
    cls = type(bus).__name__
    for name, (_module, class_name) in can.interfaces.BACKENDS.items():
        if class_name == cls:
            return name
    return cls
