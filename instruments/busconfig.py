"""Which CAN bus: what the command line and the stage config file name, then python-can's own
environment and configuration files, then a fresh ``virtual`` bus.

:func:`resolve_bus` decides the bus, each setting from the first place that has it:

1. what is given: ``interface``, ``channel``, ``bitrate``, ``fd``, ``data_bitrate``,
   ``timing`` and further ``can.Bus`` keyword arguments (spm-scan's ``--can-interface``,
   ``--can-channel``, ``--can-config`` over the ``[bus]`` of a stage config file,
   :mod:`spm_scan.cli.transport`), each with a label saying where it came from;
2. python-can's configuration, read as :func:`can.util.load_config` reads it: ``can.rc``, the
   environment (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG`` a JSON
   object), then the ``[default]`` section of the configuration files
   (``can.util.CONFIG_FILES``: ``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc`` on
   Linux and macOS, a later file overriding an earlier one);
3. the built-in default: python-can's ``virtual`` interface (a fresh in-process bus).

python-can's configuration describes *one* bus: when what is given names another interface
(``--can-interface socketcan`` while ``~/.canrc`` says ``pcan``) none of it is used, so an
adapter's channel is never handed to another interface.  :class:`BusChoice` keeps where each
setting came from (``source``, ``sources``), which the scan records with the bus.

The configuration files are read here, not by python-can's loader: a malformed file (no
section, a section twice, a bad ``%(...)s`` interpolation, bytes that are not UTF-8, a FIFO)
is one :class:`~spm_scan.base.errors.ConfigError` naming it, and, when the interface is
given, only a warning (the files are not used then).  The bus is then opened with what
:func:`resolve_bus` chose and nothing else (:func:`bus_kwargs`, ``can.Bus(...,
ignore_config=True)``): python-can's own loader read the files again for every bus, so a
malformed ``~/.canrc`` failed even ``spm-scan demo`` (exit 1).

This module imports python-can only (``can.util``), not the protocol.
"""

from __future__ import annotations

import configparser
import logging
import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import can
import can.typechecking
import can.util

from spm_scan.base.errors import ConfigError

__all__ = [
    "BUS_FLAGS",
    "DEFAULT_INTERFACE",
    "BusChoice",
    "bus_kwargs",
    "check_port",
    "python_can_config",
    "resolve_bus",
]

log = logging.getLogger(__name__)

#: the interface when neither the command line nor python-can's configuration names one
DEFAULT_INTERFACE = "virtual"
#: the bus settings :func:`resolve_bus` takes as ``given``, by ``can.Bus`` keyword
BUS_FLAGS = ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing")
_ENV = {"interface": "CAN_INTERFACE", "channel": "CAN_CHANNEL", "bitrate": "CAN_BITRATE"}


@dataclass(frozen=True)
class BusChoice:
    """The bus to open: ``can.Bus(interface=interface, channel=channel, **config)``.

    Attributes
    ----------
    interface : str
        python-can interface name.
    channel : str or None
        Channel as given (python-can casts ``"0"`` to 0 itself); None: the interface's default
        (for ``virtual``: a fresh private bus).
    config : dict
        Further ``can.Bus`` keyword arguments (``bitrate``, ``fd``, ``data_bitrate``, bit-timing
        keys, ``host``/``port`` ...), JSON-serialisable.
    source : str
        Where the interface and the channel came from, e.g. ``"interface: CAN_INTERFACE;
        channel: CAN_CHANNEL"`` or ``"interface: ~/.canrc; channel: ~/.canrc"``.
    sources : dict
        Every setting's source, by keyword.
    """

    interface: str
    channel: str | None
    config: dict[str, Any] = field(default_factory=dict)
    source: str = ""
    sources: dict[str, str] = field(default_factory=dict)


def _cast(value: Any) -> Any:
    return can.util.cast_from_string(value) if isinstance(value, str) else value


MAX_CONFIG_BYTES = 1 << 20
"""The largest python-can configuration file read (a real one is a few lines)."""


def read_config_file(path: str, section: str = "default") -> dict[str, str]:
    """The ``[section]`` of a python-can configuration file, as :func:`can.util.load_file_config`
    reads it (keys keep their case, ``%(name)s`` interpolation), or a ConfigError naming the
    file and what is wrong with it (not a regular file, too large, not UTF-8, not INI)."""
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{path}: not a regular file (python-can configuration)")
        if st.st_size > MAX_CONFIG_BYTES:
            raise ConfigError(f"{path}: {st.st_size} B; not a python-can configuration file")
        with open(path, "rb") as fh:
            text = fh.read(MAX_CONFIG_BYTES + 1).decode("utf-8")
        parser = configparser.ConfigParser()
        parser.optionxform = lambda option: option  # type: ignore[assignment,method-assign]
        parser.read_string(text, source=path)
        return dict(parser.items(section)) if parser.has_section(section) else {}
    except ConfigError:
        raise
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a text file (byte {exc.start} is not UTF-8)") from None
    except configparser.Error as exc:
        what = " ".join(str(exc).split())
        raise ConfigError(f"{path}: not a python-can configuration file ({what})") from None


def python_can_config(*, files_needed: bool = True) -> tuple[dict[str, Any], dict[str, str]]:
    """python-can's configuration outside the command line: (settings, source by setting).

    The sources in :func:`can.util.load_config`'s order, the first that has a setting giving
    it: ``can.rc``, the environment, the configuration files (a later file in
    ``can.util.CONFIG_FILES`` overriding an earlier one, as ``ConfigParser.read`` does).
    Strings are cast as python-can casts them (``"500000"`` -> 500000).  The legacy key
    ``bustype`` counts as ``interface``.

    A malformed file is a ConfigError naming it; with ``files_needed`` false (the command
    line names the interface) it is skipped with a warning instead.
    """
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}

    def add(cfg: Mapping[str, Any], source: Any) -> None:
        cfg = dict(cfg)
        if "bustype" in cfg:
            cfg.setdefault("interface", cfg["bustype"])
            del cfg["bustype"]
        for key, value in cfg.items():
            if key not in values and value is not None and value != "":
                values[key] = _cast(value)
                sources[key] = source(key) if callable(source) else source

    add(can.rc, "can.rc")
    try:
        env = can.util.load_environment_config()
    except (ValueError, RecursionError):  # JSONDecodeError, 5000-digit numbers, deep nesting
        text = os.environ.get("CAN_CONFIG", "")
        shown = text if len(text) <= 60 else text[:57] + "..."
        raise ConfigError(f"CAN_CONFIG: expected a JSON object, got {shown!r}") from None
    if not isinstance(env, dict):
        raise ConfigError(f"CAN_CONFIG: expected a JSON object, got {env!r}")
    add(env, lambda key: _ENV[key] if os.environ.get(_ENV.get(key, "")) else "CAN_CONFIG")
    for path in reversed(can.util.CONFIG_FILES):
        full = os.path.expanduser(path)
        if not os.path.lexists(full):
            continue
        try:
            add(read_config_file(full), path)
        except ConfigError as exc:
            if files_needed:
                raise
            log.warning("%s (not used: the command line names the bus)", exc)
    return values, sources


def check_port(value: Any, where: str) -> int:
    """A TCP port, 1..65535 (an integer, or a string of one, as python-can takes it)."""
    v = value
    if isinstance(v, str) and v.strip().isdigit():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int) or not 0 < v < 65536:
        raise ConfigError(f"{where}: port: expected an integer in 1..65535, got {value!r}")
    return v


def bus_kwargs(config: Mapping[str, Any]) -> dict[str, Any]:
    """``can.Bus``'s keyword arguments for a bus config :func:`resolve_bus` chose, built as
    python-can's own loader builds them (a port as an integer, ``fd`` as a bool, the bit
    timing's keys also as a :class:`can.BitTiming`/:class:`can.BitTimingFd`), for
    ``can.Bus(..., ignore_config=True)``: python-can then reads no configuration file."""
    kw = dict(config)
    if "port" in kw:
        kw["port"] = check_port(kw["port"], "bus config")
    if "fd" in kw:
        kw["fd"] = kw["fd"] not in (0, False)
    if "timing" not in kw:
        for cls, keys in (
            (can.BitTimingFd, can.typechecking.BitTimingFdDict.__annotations__),
            (can.BitTiming, can.typechecking.BitTimingDict.__annotations__),
        ):
            if set(keys) <= set(kw):
                try:
                    kw["timing"] = cls(**{k: int(kw[k]) for k in keys}, strict=False)
                except (ValueError, TypeError) as exc:
                    raise ConfigError(f"bus config: bit timing: {exc}") from None
                break
    return kw


def resolve_bus(
    given: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
    *,
    labels: Mapping[str, str] | None = None,
) -> BusChoice:
    """The bus what is given, python-can's configuration and the default make up.

    Parameters
    ----------
    given : mapping or None
        The bus settings given (the command line, a stage config file), by ``can.Bus``
        keyword (``interface``, ``channel``, ``bitrate``, ``fd``, ``data_bitrate``,
        ``timing``: a mapping of python-can's bit-timing keys).
    extra : mapping or None
        Further keyword arguments given (``--can-config``, a stage config file's
        ``[bus] kwargs``).
    labels : mapping or None
        Where each key of ``given`` and ``extra`` came from (``--can-interface``,
        ``lab.toml: bus.bitrate``): its source in :attr:`BusChoice.sources` and the name an
        error about it starts with.  Without one: ``command line`` (named ``--can-KEY`` for
        a key of ``given``, ``--can-config`` for one of ``extra``).

    Raises
    ------
    ConfigError
        An unknown interface, a bitrate that is not a positive integer, a bad port, naming
        where it came from (``CAN_INTERFACE: ...``, ``~/.canrc: ...``, ``lab.toml:
        bus.bitrate: ...``).
    """
    labels = dict(labels or {})
    cli = {k: v for k, v in dict(extra or {}).items() if v is not None}
    cli.update({k: v for k, v in dict(given or {}).items() if v is not None})
    conf, where = python_can_config(files_needed="interface" not in cli)
    named = cli.get("interface")
    if named is not None and conf.get("interface") not in (None, named):
        log.info(
            "python-can's configuration (%s: interface %s) not used: interface %s given (%s)",
            where["interface"],
            conf["interface"],
            named,
            labels.get("interface", "command line"),
        )
        conf, where = {}, {}
    merged = {**conf, **cli}
    sources = {k: (labels.get(k, "command line") if k in cli else where[k]) for k in merged}
    interface = merged.pop("interface", None)
    if interface is None:
        interface, sources["interface"] = DEFAULT_INTERFACE, "default"
    channel = merged.pop("channel", None)
    what = {"interface": sources["interface"], "channel": sources.get("channel", "default")}

    flags = {k for k in dict(given or {}) if k in BUS_FLAGS}

    def name(key: str) -> str:
        src = sources[key]
        if src != "command line":
            return src
        return f"--can-{key.replace('_', '-')}" if key in flags else "--can-config"

    if not isinstance(interface, str) or interface not in can.VALID_INTERFACES:
        raise ConfigError(
            f"{name('interface')}: unknown python-can interface {interface!r} "
            f"(known: {', '.join(sorted(can.VALID_INTERFACES))})"
        )
    for key in ("bitrate", "data_bitrate"):
        v = merged.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v <= 0):
            raise ConfigError(
                f"{name(key)}: expected a bitrate in bit/s (an integer > 0), got {v!r}"
            )
    if "port" in merged:
        merged["port"] = check_port(merged["port"], name("port"))
    if "fd" in merged:
        merged["fd"] = merged["fd"] not in (0, False, "0", "false", "False", "no")
    timing = merged.pop("timing", None)
    if timing is not None:  # a BitTiming(Fd) is a mapping of its keys: recorded as such, and
        # can.Bus rebuilds it from them (can.util._create_bus_config)
        for key, value in dict(timing).items():
            merged[key] = value
            sources[key] = sources["timing"]
        del sources["timing"]
    return BusChoice(
        interface=interface,
        channel=None if channel is None else str(channel),
        config=merged,
        source="; ".join(f"{k}: {v}" for k, v in what.items()),
        sources=sources,
    )
