"""The transport of the scan commands: which stage, which bus, which node, how the driver waits
and what faults an embedded node injects -- one description, the stage config file.

``--stage-config FILE`` (TOML, schema :data:`SETTINGS`, docs/stage_config.md) describes the
transport.  A few shortcuts override it on the command line: ``--stage``, ``--stage-option``,
``--can-interface``, ``--can-channel``, ``--can-config`` and ``--can-log`` (what a SocketCAN
user and the hub's three-process run need there).  Each setting comes from the first place
that has it: the command line, the file, python-can's own configuration (the bus only:
environment, ``~/.canrc``, :func:`instruments.busconfig.resolve_bus`), the default; where each
came from is kept with the stage (``StageConfig.sources``) and recorded
(``/entry/instrument/stage_config``).

Faults are injected on purpose: ``stage-sim`` and ``can-hub`` take the fault flags
(:func:`add_fault_args`); the node a stage config file describes (an embedded node, or
``stage-sim --stage-config FILE``) injects its ``[faults]``.

The options that moved into the file stay on the parser hidden: given, each is one error line
saying where it went (:class:`Moved`).  Nothing here imports python-can at parse time; the bus
is resolved when a command that takes one runs.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, cast

from spm_scan.base.errors import ConfigError
from spm_scan.cli.argtypes import (
    MAX_CAN_RETRIES,
    MAX_CAN_WAIT_S,
    at_most,
    bitrate_int,
    frames_int,
    int_in,
    json_object,
    key_value,
    nonnegative,
    one_of,
    positive,
    probability,
    seed_int,
    stage_name,
)

log = logging.getLogger("spm_scan")

__all__ = [
    "FAULTS",
    "SETTINGS",
    "Moved",
    "Setting",
    "StageFile",
    "add_can_args",
    "add_fault_args",
    "add_stage_args",
    "bus_faults",
    "bus_settings",
    "file_settings",
    "read_stage_file",
    "stage_document",
    "stage_settings",
]

MAX_STAGE_FILE_BYTES = 1 << 20
"""The largest stage config file read (a real one is a few lines)."""


# -- the schema ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Setting:
    """One setting of the stage config file.

    Attributes
    ----------
    key : str
        Its key: ``section.name`` (``driver.timeout_s``) or a top-level name (``stage``).
    kind : str
        What TOML value it takes: ``number``, ``integer``, ``string``, ``boolean``,
        ``channel`` (a string or an integer) or ``table``.
    check : callable or None
        The argparse type of the same setting on the command line (:mod:`.argtypes`): the
        bound and its wording, one for both.
    help : str
        What it means (the docs and ``--help`` say it).
    entries : str
        For a table: the kind of its values (``integer``, ``string``, ``scalar``).
    """

    key: str
    kind: str
    check: Callable[[str], Any] | None
    help: str
    entries: str = ""

    @property
    def name(self) -> str:
        """The key within its section (the field of :class:`~instruments.faults.BusFaults`
        for a fault)."""
        return self.key.rpartition(".")[2]


FAULTS: tuple[Setting, ...] = (
    Setting("faults.drop_p", "number", probability, "probability a frame is lost"),
    Setting("faults.duplicate_p", "number", probability, "probability a frame arrives twice"),
    Setting(
        "faults.reorder_p", "number", probability, "probability a frame is overtaken by the next"
    ),
    Setting(
        "faults.corrupt_dlc_p", "number", probability, "probability a frame is truncated (DLC)"
    ),
    Setting(
        "faults.corrupt_range_p",
        "number",
        probability,
        "probability a frame's first signal gets its reserved code",
    ),
    Setting(
        "faults.error_frame_p",
        "number",
        probability,
        "probability a frame is preceded by a CAN error frame",
    ),
    Setting("faults.delay_s", "number", nonnegative, "added latency, s"),
    Setting("faults.jitter_s", "number", nonnegative, "extra uniform latency, s"),
    Setting("faults.bus_off_after_frames", "integer", frames_int, "go bus-off once after N frames"),
    Setting("faults.bus_off_s", "number", positive, "bus-off duration, s (default 0.1)"),
    Setting("faults.silence_after_frames", "integer", frames_int, "fall silent after N frames"),
    Setting(
        "faults.restart_after_frames", "integer", frames_int, "restart after N frames (node only)"
    ),
    Setting("faults.seed", "integer", seed_int, "seed of the fault generator (default 0)"),
)
"""What goes wrong on the bus (:class:`instruments.faults.BusFaults`): the ``[faults]`` of the
file, and the flags of ``stage-sim`` and ``can-hub`` (``--drop-p``, ..., ``--fault-seed``)."""

#: python-can's bit-timing keys (``can.BitTiming``, ``can.BitTimingFd``)
TIMING_KEYS = (
    "f_clock",
    "brp",
    "tseg1",
    "tseg2",
    "sjw",
    "nof_samples",
    "nom_brp",
    "nom_tseg1",
    "nom_tseg2",
    "nom_sjw",
    "data_brp",
    "data_tseg1",
    "data_tseg2",
    "data_sjw",
)

SETTINGS: tuple[Setting, ...] = (
    Setting(
        "stage",
        "string",
        stage_name,
        "direct (the plant in-process), can (the CAN driver and a stage node over a bus) or a "
        "stage plug-in (docs/own_stage.md); default direct",
    ),
    Setting(
        "bus.interface",
        "string",
        None,
        "python-can interface: virtual (in-process), socketcand (spm-scan can-hub), socketcan "
        "(Linux), pcan, kvaser, ...; default: python-can's configuration, else virtual",
    ),
    Setting(
        "bus.channel",
        "channel",
        None,
        "channel: vcan0, can0, PCAN_USBBUS1, a virtual bus name (default: python-can's "
        "configuration, else vcan0 for socket(can|cand), a fresh virtual bus)",
    ),
    Setting(
        "bus.bitrate",
        "integer",
        bitrate_int,
        "bitrate, bit/s (socketcan takes its bitrate from `ip link`; recorded either way)",
    ),
    Setting(
        "bus.fd",
        "boolean",
        None,
        "open the bus in CAN FD mode (an interface without it is an error; the stage's frames "
        "stay classic)",
    ),
    Setting("bus.data_bitrate", "integer", bitrate_int, "CAN FD data-phase bitrate, bit/s"),
    Setting(
        "bus.timing",
        "table",
        int_in(0, 10**9),
        "bit timing, python-can's keys: {f_clock, brp, tseg1, tseg2, sjw, nof_samples} "
        "(classic) or {f_clock, nom_*, data_*} (CAN FD)",
        entries="integer",
    ),
    Setting(
        "bus.kwargs",
        "table",
        None,
        'further can.Bus keyword arguments, e.g. {host = "127.0.0.1", port = 29536} for '
        "socketcand (--can-config JSON adds to them)",
        entries="scalar",
    ),
    Setting("node.id", "integer", int_in(1, 127), "the stage node's id, 1..127 (default 1)"),
    Setting(
        "node.mode",
        "string",
        one_of("lockstep", "realtime"),
        "lockstep (default: one period per set-point, deterministic) or realtime (the node's "
        "own clock)",
    ),
    Setting(
        "node.embedded",
        "boolean",
        None,
        "run the simulated node in this process, with the sample (default: on a virtual bus "
        "only; elsewhere the node is external: spm-scan stage-sim, hardware)",
    ),
    Setting(
        "driver.timeout_s",
        "number",
        at_most(positive, MAX_CAN_WAIT_S),
        f"deadline per step, resends included, s (default 0.5; at most {MAX_CAN_WAIT_S:g})",
    ),
    Setting(
        "driver.retries",
        "integer",
        int_in(0, MAX_CAN_RETRIES),
        f"resends of a set-point whose read-backs are missing (default 3; at most "
        f"{MAX_CAN_RETRIES})",
    ),
    Setting(
        "driver.retry_s",
        "number",
        at_most(positive, MAX_CAN_WAIT_S),
        f"wait before a resend, s (default timeout_s / (retries + 1); at most {MAX_CAN_WAIT_S:g})",
    ),
    Setting(
        "driver.can_log",
        "string",
        None,
        "log every frame (.asc, .blf, .log: python-can's loggers), relative to the working "
        "directory; replaced only with --overwrite",
    ),
    *FAULTS,
    Setting(
        "options",
        "table",
        None,
        "a plug-in stage's own settings (as --stage-option KEY=VALUE: strings; a number is "
        "handed over as its text)",
        entries="string",
    ),
)
"""The stage config file's settings, in the order the docs list them."""

BY_KEY = {s.key: s for s in SETTINGS}
SECTIONS = tuple(dict.fromkeys(s.key.partition(".")[0] for s in SETTINGS if "." in s.key))
#: the sections that describe the CAN stage (not used by the direct stage or a plug-in)
CAN_SECTIONS = ("bus", "node", "driver", "faults")


# -- reading the file --------------------------------------------------------------------------
def _shown(value: Any) -> str:
    """A value as TOML writes it (a string in double quotes, ``true``, ``1e+300``, ``nan``)."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float) and not math.isfinite(value):
        text = repr(value)
    elif isinstance(value, str | int | float):
        text = json.dumps(value)
    elif isinstance(value, dict):
        text = "a table {" + ", ".join(value)[:40] + "}"
    elif isinstance(value, list):
        text = "an array"
    else:  # dates and times
        text = str(value)
    return text if len(text) <= 60 else text[:57] + "..."


_KIND_WORDS = {
    "number": "a number",
    "integer": "an integer",
    "string": "a string",
    "boolean": "true or false",
    "channel": "a string or an integer",
    "table": "a table",
    "scalar": "a string, a number or true/false",
}


@dataclass(frozen=True)
class StageFile:
    """A stage config file, read and checked: each setting it gives, by key.

    Attributes
    ----------
    path : str
        The file as the command line names it (what messages and sources say).
    values : dict
        Setting key (:data:`SETTINGS`) -> its value: numbers as their argparse type makes
        them, a channel as a string, tables as dicts.
    """

    path: str
    values: Mapping[str, Any]

    def label(self, key: str) -> str:
        """Where the setting ``key`` came from: ``FILE: key``."""
        return f"{self.path}: {key}"

    def section(self, name: str) -> dict[str, Any]:
        """The settings of one section given in the file, by name within it."""
        return {k.partition(".")[2]: v for k, v in self.values.items() if k.startswith(name + ".")}


def _value(path: str, key: str, kind: str, check: Callable[[str], Any] | None, value: Any) -> Any:
    """``value`` of ``key`` checked as ``kind`` and by ``check`` (an argparse type): the value
    to use, or one ConfigError naming the file, the key, what was expected and what was
    given."""
    where = f"{path}: {key}"
    number = isinstance(value, int | float) and not isinstance(value, bool)
    ok = {
        "number": number,
        "integer": number,  # a float is refused by the check (its bound in the message)
        "string": isinstance(value, str),
        "boolean": isinstance(value, bool),
        "channel": isinstance(value, str) or (number and isinstance(value, int)),
        "scalar": isinstance(value, str) or number or isinstance(value, bool),
    }[kind]
    if not ok:
        raise ConfigError(f"{where}: expected {_KIND_WORDS[kind]}, got {_shown(value)}")
    if kind in ("string", "channel") and isinstance(value, str) and not value.strip():
        raise ConfigError(f"{where}: expected a non-empty string, got {_shown(value)}")
    if kind == "channel":
        return str(value)
    if check is None:
        return value
    text = repr(value) if number else str(value)
    try:
        return check(text)
    except argparse.ArgumentTypeError as exc:
        expected = str(exc).rsplit(", got ", 1)[0]  # the type's words, the file's value
        raise ConfigError(f"{where}: {expected}, got {_shown(value)}") from None


def _setting(path: str, s: Setting, value: Any) -> Any:
    if s.kind != "table":
        return _value(path, s.key, s.kind, s.check, value)
    if not isinstance(value, dict):
        raise ConfigError(f"{path}: {s.key}: expected a table, got {_shown(value)}")
    out: dict[str, Any] = {}
    for name, v in value.items():
        if s.key == "bus.timing" and name not in TIMING_KEYS:
            raise ConfigError(
                f"{path}: {s.key}.{name}: unknown bit-timing key (python-can's are "
                f"{', '.join(TIMING_KEYS)})"
            )
        checked = _value(path, f"{s.key}.{name}", s.entries, s.check, v)
        if s.key == "options" and not isinstance(checked, str):
            checked = "true" if checked is True else "false" if checked is False else repr(v)
        out[name] = checked
    return out


def read_stage_file(path: str) -> StageFile:
    """Read and check a stage config file (TOML, :data:`SETTINGS`).

    Raises
    ------
    ConfigError
        One line naming the file: it cannot be read or is not TOML (too large, not UTF-8,
        nested too deeply, a number of thousands of digits), a key that is not a setting
        (with the known ones), or a value of the wrong kind or out of its bounds (naming
        the key, what was expected and what was given).
    """
    from spm_scan.base.serial import read_text

    text = read_text(path, what="--stage-config", limit=MAX_STAGE_FILE_BYTES)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not TOML this program reads (nested too deeply)") from None
    except ValueError as exc:  # a number of more than 4,300 digits
        what = " ".join(str(exc).split(";")[0].split())
        raise ConfigError(f"{path}: not TOML this program reads ({what})") from None
    return stage_document(doc, path)


def stage_document(doc: Mapping[str, Any], path: str) -> StageFile:
    """Check the settings of a stage config file already read (``doc``: its TOML as a
    mapping, e.g. the ``stage=`` of :mod:`spm_scan.api`), ``path`` naming it in messages.

    Raises
    ------
    ConfigError
        As :func:`read_stage_file`: a key that is not a setting, a value of the wrong kind or
        out of its bounds.
    """
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{path}: expected a table of settings, got {_shown(doc)}")
    values: dict[str, Any] = {}
    top = [s.key for s in SETTINGS if "." not in s.key]
    for name, value in doc.items():
        if name in BY_KEY:
            values[name] = _setting(path, BY_KEY[name], value)
            continue
        if name not in SECTIONS:
            raise ConfigError(
                f"{path}: {name}: not a setting of the stage config file (expected "
                f"{', '.join(top)} or a section [{'], ['.join(SECTIONS)}]; docs/stage_config.md)"
            )
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: {name}: expected a section [{name}], got {_shown(value)}")
        for sub, v in value.items():
            key = f"{name}.{sub}"
            if key not in BY_KEY:
                known = [s.name for s in SETTINGS if s.key.startswith(name + ".")]
                raise ConfigError(
                    f"{path}: {key}: not a setting of [{name}] (expected one of {', '.join(known)})"
                )
            values[key] = _setting(path, BY_KEY[key], v)
    return StageFile(path=path, values=values)


# -- the options on the command line ---------------------------------------------------------
class Moved(argparse.Action):
    """An option that moved (into the stage config file, to another command) or went: kept
    on the parser, hidden from ``--help``, so that giving it is one error line saying what
    to use instead, not "unrecognized arguments"."""

    def __init__(self, option_strings: list[str], dest: str, *, to: str, **kwargs: Any) -> None:
        kwargs.update(nargs="*", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        super().__init__(option_strings, dest, **kwargs)
        self.to = to

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        parser.error(f"{option_string}: {self.to}")


def add_moved(p: argparse.ArgumentParser, moved: Mapping[str, str]) -> None:
    """Hidden :class:`Moved` options on ``p``: flag -> where it went."""
    for flag, to in moved.items():
        p.add_argument(flag, action=Moved, to=to)


def _in_file(line: str) -> str:
    return f"set it in the stage config file ({line}) and give --stage-config FILE (docs/stage_config.md)"


MOVED_BUS = {
    "--can-bitrate": _in_file("[bus] bitrate = BPS"),
    "--can-fd": _in_file("[bus] fd = true"),
    "--can-data-bitrate": _in_file("[bus] data_bitrate = BPS"),
    "--can-timing": _in_file("[bus] timing = {f_clock = ..., brp = ..., ...}"),
    "--can-bus-kwargs": _in_file("[bus] kwargs = {KEY = VALUE, ...}") + ", or --can-config JSON",
    "--node-id": _in_file("[node] id = N"),
    "--mode": _in_file('[node] mode = "realtime"'),
}
"""The bus and node options that moved into the file (scan commands and ``stage-sim``)."""

MOVED_DRIVER = {
    "--external-node": _in_file("[node] embedded = false")
    + "; a node on a bus other than virtual is external by default",
    "--can-timeout-s": _in_file("[driver] timeout_s = T"),
    "--can-retries": _in_file("[driver] retries = N"),
    "--can-retry-s": _in_file("[driver] retry_s = T"),
}
"""The driver's options that moved into the file (scan commands)."""


def fault_flag(s: Setting) -> str:
    """The flag of a fault (``--drop-p``; the seed's is ``--fault-seed``)."""
    return "--fault-seed" if s.name == "seed" else "--" + s.name.replace("_", "-")


MOVED_FAULTS = {
    fault_flag(s): (
        "faults are injected by spm-scan stage-sim and can-hub (their flags), or by an "
        f"embedded node: set it in the stage config file ([faults] {s.name} = ...; "
        "--stage-config FILE, docs/stage_config.md)"
    )
    for s in FAULTS
}
"""The fault flags, gone from the scan commands."""


def _add_bus_shortcuts(g: Any) -> None:
    g.add_argument(
        "--can-interface",
        metavar="INTERFACE",
        help="python-can interface: virtual (in-process), socketcand (our hub: spm-scan "
        "can-hub), socketcan (vcan0/can0 on Linux), pcan, kvaser, ... (over the file's "
        "[bus] interface; default: python-can's configuration, else virtual)",
    )
    g.add_argument(
        "--can-channel",
        metavar="CHANNEL",
        help="channel (vcan0, can0, a virtual bus name; over the file's [bus] channel)",
    )
    g.add_argument(
        "--can-config",
        type=json_object,
        metavar="JSON",
        help='further can.Bus keyword arguments, e.g. \'{"host": "127.0.0.1", "port": '
        "29536}' for the hub (over the file's [bus] kwargs)",
    )


def _add_stage_config(g: Any, what: str) -> None:
    g.add_argument(
        "--stage-config",
        metavar="FILE.toml",
        help=f"{what} in one file (TOML, docs/stage_config.md); the options below override it",
    )


def add_can_args(p: argparse.ArgumentParser) -> None:
    """The bus of a process that serves a node (``stage-sim``): ``--stage-config FILE`` (its
    ``[bus]`` and ``[node]``, and ``[faults]`` under the fault flags) and the bus shortcuts
    ``--can-interface``, ``--can-channel``, ``--can-config``."""
    g = p.add_argument_group(
        "CAN bus (the stage config file's [bus] and [node]; without them: CAN_INTERFACE, "
        "CAN_CHANNEL, CAN_BITRATE, CAN_CONFIG, then ~/.canrc and python-can's other config "
        "files, else a fresh virtual bus)"
    )
    _add_stage_config(g, "the node's [bus], [node] and [faults]")
    _add_bus_shortcuts(g)
    add_moved(p, MOVED_BUS)


def add_stage_args(p: argparse.ArgumentParser) -> None:
    """The transport of a scan command: ``--stage-config FILE`` and its shortcuts ``--stage``,
    ``--stage-option``, ``--can-interface``, ``--can-channel``, ``--can-config``,
    ``--can-log`` (:func:`stage_settings` turns them into a stage); the options that moved
    into the file, hidden (:data:`MOVED_BUS`, :data:`MOVED_DRIVER`, :data:`MOVED_FAULTS`)."""
    g = p.add_argument_group(
        "stage (the transport; the bus without the file or the options: CAN_INTERFACE, "
        "CAN_CHANNEL, CAN_BITRATE, CAN_CONFIG, ~/.canrc, else a fresh virtual bus with an "
        "embedded node)"
    )
    _add_stage_config(
        g, "the transport: stage, bus, node, driver timing, CAN log, an embedded node's faults"
    )
    g.add_argument(
        "--stage",
        type=stage_name,
        metavar="direct|can|PLUGIN",
        help="direct: the plant in-process (fast); can: the CAN driver and a stage node over a "
        "bus; or a stage plug-in installed under the entry-point group spm_scan.stages "
        "(docs/own_stage.md); default: the file's stage, else direct",
    )
    g.add_argument(
        "--stage-option",
        type=key_value,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting of a plug-in stage (repeatable; handed to it as strings; over the "
        "file's [options])",
    )
    _add_bus_shortcuts(g)
    g.add_argument(
        "--can-log",
        metavar="FILE",
        help="log all CAN traffic (.blf, .asc, .log: python-can loggers); needs the can stage",
    )
    add_moved(p, {**MOVED_BUS, **MOVED_DRIVER, **MOVED_FAULTS})


def add_fault_args(p: argparse.ArgumentParser, *, who: str, node: bool = True) -> None:
    """The fault-injection flags (:data:`FAULTS`; ``node``: ``--restart-after-frames`` too,
    over the stage config file's ``[faults]``) of a process that injects faults on purpose
    (``stage-sim``, ``can-hub``)."""
    over = "over the stage config file's [faults]; " if node else ""
    g = p.add_argument_group(f"fault injection (every frame {who}; {over}default: none)")
    for s in FAULTS:
        if s.name == "restart_after_frames" and not node:
            continue
        metavar = "P" if s.check is probability else "N" if s.kind == "integer" else "S"
        check = cast("Callable[[str], Any]", s.check)  # every fault's is bounded
        g.add_argument(
            fault_flag(s), type=check, dest=f"fault_{s.name}", metavar=metavar, help=s.help
        )


# -- what they make --------------------------------------------------------------------------
def bus_faults(a: argparse.Namespace, base: Mapping[str, Any] | None = None) -> Any:
    """The :class:`~instruments.faults.BusFaults` the fault flags ask for over ``base`` (the
    ``[faults]`` of a stage config file, by name), or None when they ask for none."""
    from instruments.faults import BusFaults

    given = dict(base or {})
    for s in FAULTS:
        v = getattr(a, f"fault_{s.name}", None)
        if v is not None:
            given[s.name] = v
    faults = BusFaults(**given)
    return faults if faults.active else None


def _stage_file(a: argparse.Namespace) -> StageFile | None:
    """``--stage-config FILE`` read (a :class:`StageFile` already read is taken as it is)."""
    given = getattr(a, "stage_config", None)
    return read_stage_file(given) if isinstance(given, str) else given


def _bus(a: argparse.Namespace, file: StageFile | None) -> Any:
    """The bus (:class:`~instruments.busconfig.BusChoice`): the shortcuts over the file's
    ``[bus]`` over python-can's configuration."""
    from instruments.busconfig import resolve_bus

    given: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    labels: dict[str, str] = {}
    flags = {"interface": "--can-interface", "channel": "--can-channel"}
    for key in ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing"):
        value = getattr(a, f"can_{key}", None) if key in flags else None
        if value is not None:
            given[key], labels[key] = value, flags[key]
        elif file is not None and f"bus.{key}" in file.values:
            given[key], labels[key] = file.values[f"bus.{key}"], file.label(f"bus.{key}")
    if file is not None:
        for key, value in file.values.get("bus.kwargs", {}).items():
            extra[key], labels[key] = value, file.label("bus.kwargs")
    for key, value in (getattr(a, "can_config", None) or {}).items():
        extra[key], labels[key] = value, "--can-config"
    return resolve_bus(given, extra, labels=labels)


def bus_settings(a: argparse.Namespace) -> dict[str, Any]:
    """``interface``, ``channel``, ``bus_config`` and ``bus_source`` of a
    :class:`~instruments.factory.StageConfig` from the bus shortcuts, the stage config file,
    python-can's environment and configuration files, or the default (a fresh ``virtual``
    bus): :func:`instruments.busconfig.resolve_bus`."""
    choice = _bus(a, _stage_file(a))
    return {
        "interface": choice.interface,
        "channel": choice.channel,
        "bus_config": choice.config,
        "bus_source": choice.source,
    }


_FIELDS = {
    "node.id": "node_id",
    "node.mode": "mode",
    "node.embedded": "embedded_node",
    "driver.timeout_s": "timeout_s",
    "driver.retries": "retries",
    "driver.retry_s": "retry_s",
}
"""The file's settings that are a field of StageConfig as they are."""


def _check_sections(file: StageFile, kind: str, kind_from: str) -> None:
    """A file that names (or leaves to the default) a stage must not hold another stage's
    settings: the can stage's sections for the direct stage or a plug-in, a plug-in's
    ``options`` for a built-in stage (a stage given by ``--stage`` overrides the file's, and
    the settings of the other stage are then not used)."""
    if kind == "can":
        wrong = ["options"] if "options" in file.values else []
    else:
        wrong = [k for k in file.values if k.partition(".")[0] in CAN_SECTIONS]
        if kind == "direct" and "options" in file.values:
            wrong.append("options")
    if not wrong:
        return
    if kind_from == "default":
        stage = 'direct (the default; add stage = "can" to the file, or give --stage can)'
    else:
        stage = f'{kind} ({kind_from} = "{kind}")'
    whose = "a plug-in stage's setting" if wrong[0] == "options" else "a setting of the can stage"
    raise ConfigError(f"{file.label(wrong[0])}: {whose}, and the stage is {stage}")


def stage_settings(a: argparse.Namespace) -> dict[str, Any]:
    """The :class:`~instruments.factory.StageConfig` keyword arguments (all but the plant) of
    a command's transport options: the shortcuts over ``--stage-config FILE`` over the
    defaults (and, for the bus, python-can's configuration), with ``sources``: where each
    came from (the flag, ``FILE: key``, ``CAN_INTERFACE``, ``~/.canrc``, ``default``).

    A command without ``--stage`` (``stage-sim``) serves the node: the can stage, and the
    fault flags over the file's ``[faults]``.  A scan command's embedded node injects the
    file's ``[faults]``.

    Raises
    ------
    ConfigError
        The file's own errors (:func:`read_stage_file`); a CAN setting for a stage that has
        no bus (``--can-log`` or the bus shortcuts with the direct stage, a file whose own
        stage is not ``can`` with a ``[bus]``, ``[node]``, ``[driver]`` or ``[faults]``);
        plug-in settings for a built-in stage; the bus's errors (named by where they came
        from).
    """
    from instruments.factory import StageConfig

    file = _stage_file(a)
    sources: dict[str, str] = {}
    serving = not hasattr(a, "stage")  # stage-sim: this process is the node
    if serving:
        kind, kind_from = "can", ""
    elif a.stage is not None:
        kind, kind_from = a.stage, "--stage"
    elif file is not None and "stage" in file.values:
        kind, kind_from = file.values["stage"], file.label("stage")
    else:
        kind, kind_from = "direct", "default"
    if not serving:
        sources["kind"] = kind_from
    can_log = getattr(a, "can_log", None)
    if kind != "can":
        if can_log is not None:
            raise ConfigError(
                f"--can-log: there is no CAN traffic to log with --stage {kind} (give --stage can)"
            )
        for flag in ("--can-interface", "--can-channel", "--can-config"):
            if getattr(a, flag[2:].replace("-", "_"), None) is not None:
                raise ConfigError(f"{flag}: the {kind} stage has no CAN bus (give --stage can)")
    options = dict(getattr(a, "stage_option", None) or [])
    file_options = file.values.get("options", {}) if file is not None else {}
    if kind in ("direct", "can") and options:
        raise ConfigError(f"--stage-option: the {kind} stage takes none (plug-in stages do)")
    if file is not None and kind_from != "--stage":  # the file describes its own stage
        _check_sections(file, kind, kind_from)
    if kind == "direct":
        return {"kind": kind, "sources": sources}
    if kind != "can":  # a plug-in: its own settings, the command line's over the file's
        merged = {**file_options, **options}
        for key in merged:
            sources[f"stage_options.{key}"] = (
                "--stage-option" if key in options else f"{file.label('options')}.{key}"  # type: ignore[union-attr]
            )
        return {"kind": kind, "stage_options": merged, "sources": sources}

    defaults = {f: getattr(StageConfig, f) for f in _FIELDS.values()}
    settings: dict[str, Any] = {"kind": "can"}
    for key, name in _FIELDS.items():
        if serving and key.startswith("driver."):
            continue  # the driver's settings: the scan's side of the bus
        if file is not None and key in file.values:
            settings[name], sources[name] = file.values[key], file.label(key)
        else:
            settings[name], sources[name] = defaults[name], "default"
    if can_log is not None:
        settings["can_log"], sources["can_log"] = can_log, "--can-log"
    elif not serving and file is not None and "driver.can_log" in file.values:
        settings["can_log"] = file.values["driver.can_log"]
        sources["can_log"] = file.label("driver.can_log")
    faults = file.section("faults") if file is not None else {}
    node_faults = bus_faults(a, faults)  # the flags: stage-sim's only
    if node_faults is not None:
        flags = any(getattr(a, f"fault_{s.name}", None) is not None for s in FAULTS)
        settings["node_faults"] = node_faults
        sources["node_faults"] = "; ".join(
            w
            for w, used in (
                (file.label("faults") if file else "", bool(faults)),
                ("fault flags", flags),
            )
            if used
        )
    choice = _bus(a, file)
    settings.update(
        interface=choice.interface,
        channel=choice.channel,
        bus_config=choice.config,
        bus_source=choice.source,
    )
    for key, where in choice.sources.items():
        sources[key if key in ("interface", "channel") else f"bus_config.{key}"] = where
    sources.setdefault("channel", "default")
    settings["sources"] = sources
    return settings


def file_settings(file: StageFile) -> dict[str, Any]:
    """:func:`stage_settings` of a stage config file alone, no shortcut over it (the
    ``stage=`` of :mod:`spm_scan.api` given a file or its mapping)."""
    alone = argparse.Namespace(
        stage=None,
        stage_config=file,
        stage_option=[],
        can_interface=None,
        can_channel=None,
        can_config=None,
        can_log=None,
    )
    return stage_settings(alone)
