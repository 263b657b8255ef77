"""What several subcommands share: argument types, option groups, and their conversion.

The argument types (``type=`` of ``add_argument``) refuse NaN, infinities, out-of-range numbers
and unbounded integers at parse time, so a bad value is one argparse error line naming the
option (tests/spm_scan/cli/test_cli_validation.py walks every numeric option).  The ``add_*``
functions add an option group to a subcommand's parser; ``sample_spec``, ``plant_config``,
``stage_config`` and ``bus_faults`` turn the parsed groups into the configuration objects the
jobs take.

python-can's bus options (:func:`add_can_args`) are added to a subcommand's parser when that
parser is first used (:class:`LazyOptions`): building the whole parser, ``spm-scan --version``
and the commands without a bus do not import python-can.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from spm_scan.base.errors import ConfigError

Subparsers = argparse._SubParsersAction
"""The ``add_subparsers()`` object a command group registers its subcommands on."""

_LATER = "_options_later"
"""LazyOptions attribute: the option adders :func:`add_later` deferred, with where they stand."""


class LazyOptions(argparse.ArgumentParser):
    """A parser some of whose options are added when it is first used: parsed with it, its
    help or usage formatted (:func:`add_later`; :func:`complete_options` adds them at once)."""

    def parse_known_args(  # type: ignore[override]
        self, args: Any = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        _run_later(self)
        return super().parse_known_args(args, namespace)

    def format_usage(self) -> str:
        _run_later(self)
        return super().format_usage()

    def format_help(self) -> str:
        _run_later(self)
        return super().format_help()


def add_later(p: argparse.ArgumentParser, add: Callable[[argparse.ArgumentParser], None]) -> None:
    """``add(p)`` when ``p`` is first used (at once when ``p`` is not a :class:`LazyOptions`).

    What it adds takes the place it would have taken now, among ``p``'s options and option
    groups: the help, the usage, the namespace and the abbreviations are those of adding it now.
    """
    if not isinstance(p, LazyOptions):
        add(p)
        return
    later = p.__dict__.setdefault(_LATER, [])
    later.append((add, len(p._actions), len(p._action_groups)))


def _run_later(p: argparse.ArgumentParser) -> None:
    later = p.__dict__.pop(_LATER, [])
    if not later:
        return
    moved_actions = moved_groups = 0
    for add, at_action, at_group in later:
        n_actions, n_groups = len(p._actions), len(p._action_groups)
        add(p)
        # what add appended goes back to where it stood (the lists are shared with the groups)
        new_actions = p._actions[n_actions:]
        del p._actions[n_actions:]
        p._actions[at_action + moved_actions : at_action + moved_actions] = new_actions
        new_groups = p._action_groups[n_groups:]
        del p._action_groups[n_groups:]
        p._action_groups[at_group + moved_groups : at_group + moved_groups] = new_groups
        moved_actions += len(new_actions)
        moved_groups += len(new_groups)
    # option strings in the order of the actions, as adding them in place would have made them
    # (an ambiguous abbreviation's error lists its matches in this order)
    strings = {s: a for a in p._actions for s in a.option_strings}
    p._option_string_actions.clear()
    p._option_string_actions.update(strings)


def complete_options(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``p`` with every option :func:`add_later` deferred added, in its subcommands' parsers
    too (for what reads the options without parsing: a walk over every option); returns ``p``."""
    _run_later(p)
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                complete_options(sub)
    return p


# -- the paths a subcommand reads and writes ---------------------------------------------------
@dataclass(frozen=True)
class Paths:
    """What a subcommand reads and writes, by namespace attribute: checked by
    :func:`check_paths_of` (``spm_scan.base.files.check_paths``) before the command runs.

    Attributes
    ----------
    inputs : tuple of str
        Attributes holding files the command reads (``sample``: a registry name counts as its
        file).
    outputs : tuple of str
        Attributes holding files it writes (replaced only with ``--overwrite``).
    folders : tuple of str
        Attributes holding folders it writes into.
    more : callable or None
        ``more(a)``: further outputs derived from the options (companions, the files written
        into an output folder).
    """

    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    folders: tuple[str, ...] = ()
    more: Callable[[argparse.Namespace], Sequence[Any]] | None = None


def declare_paths(p: argparse.ArgumentParser, **paths: Any) -> None:
    """Declare what ``p``'s command reads and writes (:class:`Paths`)."""
    p.set_defaults(paths=Paths(**paths))


def _label(dest: str) -> str:
    return {"sample": "SAMPLE", "scan": "SCAN.h5", "file": "FILE"}.get(
        dest, "--" + dest.replace("_", "-")
    )


def input_path(dest: str, value: str) -> str:
    """The file an input argument names (a bundled dataset's name gives its file)."""
    if dest == "sample":
        from spm_scan.sample.registry import resolve_sample

        return os.fspath(resolve_sample(value)[0])
    return value


def in_folder(
    a: argparse.Namespace, dest: str, names: Sequence[str], *, replace: bool = True
) -> list[Any]:
    """The files ``names`` a command writes into the folder ``a.<dest>`` (if given)."""
    from spm_scan.base.files import Output

    folder = getattr(a, dest, None)
    if folder is None:
        return []
    return [
        Output(os.path.join(folder, n), f"{_label(dest)}'s {n}", replace=replace) for n in names
    ]


def check_paths_of(a: argparse.Namespace, extra_inputs: Sequence[tuple[str, str]] = ()) -> None:
    """Check the paths the parsed command ``a`` declared (:func:`declare_paths`) before it
    runs: :func:`spm_scan.base.files.check_paths` (one line, exit 2, nothing touched)."""
    from spm_scan.base.files import Input, Output, check_paths

    paths: Paths | None = getattr(a, "paths", None)
    if paths is None:
        return
    overwrite = bool(getattr(a, "overwrite", False))
    inputs = [
        Input(input_path(d, v), _label(d))
        for d in paths.inputs
        if isinstance(v := getattr(a, d, None), str) and v != "-"
    ]
    inputs += [Input(path, label) for label, path in extra_inputs]
    outputs = [
        Output(v, _label(d), replace=overwrite)
        for d in paths.outputs
        if (v := getattr(a, d, None)) is not None
    ]
    outputs += [
        Output(v, _label(d), folder=True)
        for d in paths.folders
        if (v := getattr(a, d, None)) is not None
    ]
    if paths.more is not None:
        outputs += list(paths.more(a))
    check_paths(outputs, inputs)


# -- argument types -----------------------------------------------------------------------
def finite(text: str) -> float:
    """A finite number (no NaN, no infinity)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def positive(text: str) -> float:
    """A finite number > 0."""
    v = finite(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def nonnegative(text: str) -> float:
    """A finite number >= 0."""
    v = finite(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def at_most(base: Callable[[str], float], hi: float) -> Callable[[str], float]:
    """An argparse type: a number ``base`` takes (:func:`positive`, :func:`nonnegative`), at
    most ``hi`` (a time or a size with a physical bound)."""
    lo = "(0" if base is positive else "[0"

    def parse(text: str) -> float:
        v = base(text)
        if v > hi:
            raise argparse.ArgumentTypeError(f"expected a number in {lo}, {hi:g}], got {text!r}")
        return v

    parse.__name__ = f"{base.__name__}_at_most_{hi:g}"
    return parse


MAX_CAN_WAIT_S = 3600.0
"""``--can-timeout-s`` and ``--can-retry-s`` at most (``instruments.factory.MAX_TIMEOUT_S``;
not imported here: the parser is built without the instrument)."""
MAX_CAN_RETRIES = 1000
"""``--can-retries`` at most (``instruments.factory.MAX_RETRIES``)."""

MAX_NOISE_NM = 1e6
"""``--noise-nm`` at most: a millimetre of height noise (10^300 overflowed the design's squares
and the error blamed ``k2_s_nm``)."""


def probability(text: str) -> float:
    """A probability, in [0, 1]."""
    v = finite(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text!r}")
    return v


def fraction(text: str) -> float:
    """A fraction strictly between 0 and 1."""
    v = finite(text)
    if not 0 < v < 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text!r}")
    return v


def refine_factor(text: str) -> float:
    """An orbit shrink factor, in (1, 8]."""
    v = finite(text)
    if not 1.0 < v <= 8.0:
        raise argparse.ArgumentTypeError(f"expected a factor in (1, 8], got {text!r}")
    return v


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi] (counts, sizes, ids and seeds are bounded)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected an integer in [{lo}, {hi}], got {text!r}")
        return v

    parse.__name__ = f"int_in_{lo}_{hi}"
    return parse


MAX_COUNT = 10**6
"""Upper bound of counts given on the command line (seeds, batch sizes)."""

seed_int = int_in(0, 2**63 - 1)
"""A random seed."""
count_int = int_in(1, MAX_COUNT)
"""A count of things to do (climbs per point, batch size)."""
frames_int = int_in(0, 10**12)
"""A count of CAN frames (fault triggers, resends)."""


def json_object(text: str) -> dict[str, Any]:
    """A JSON object (``--can-config``)."""
    from spm_scan.base.serial import parse_json

    try:
        v = parse_json(text, what="JSON")
    except ConfigError as exc:
        shown = text if len(text) <= 60 else text[:57] + "..."
        raise argparse.ArgumentTypeError(
            f"expected a JSON object, got {shown!r} ({str(exc).removeprefix('JSON: ')})"
        ) from None
    if not isinstance(v, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return v


def parse_features(text: str) -> int | None:
    """``--features``: 'auto' (None: every prominent target) or a count."""
    if text == "auto":
        return None
    try:
        return int(text)
    except ValueError:
        raise ConfigError(f"--features: expected 'auto' or an integer >= 1, got {text!r}") from None


# -- option groups and what they build -----------------------------------------------------
def add_sample_args(p: argparse.ArgumentParser, *, required: bool = True) -> None:
    p.add_argument(
        "sample",
        metavar="SAMPLE",
        nargs=None if required else "?",
        help="topography file (.gsf, .npy, .gwy)",
    )
    g = p.add_argument_group(
        "sample preparation (default none: the file is the sample; what is asked for is "
        "recorded in the scan file)"
    )
    g.add_argument(
        "--pixel-size-nm", type=positive, help="pixel size for files that store none (.npy)"
    )
    g.add_argument(
        "--channel", help="channel of a multi-channel file (default: the height channel)"
    )
    g.add_argument(
        "--level",
        default="none",
        help="levelling: none (default), plane, or polyN (e.g. poly2)",
    )
    g.add_argument(
        "--align-rows",
        choices=["none", "median", "mean", "median_diff"],
        default="none",
        help="row alignment before levelling (default none)",
    )
    g.add_argument(
        "--level-mask",
        choices=["features", "none"],
        default="features",
        help="what --level and --align-rows fit on: features (default: the background, features "
        "above a robust height threshold masked, so they are not distorted) or none (every pixel)",
    )
    g.add_argument(
        "--tip-radius-nm",
        type=nonnegative,
        default=0.0,
        help="image the sample through a paraboloid tip of this radius (default 0: ideal tip)",
    )
    g.add_argument(
        "--smooth-px",
        type=nonnegative,
        default=0.0,
        help="Gaussian smoothing of the image, pixels (default 0: none)",
    )


def sample_spec(a: argparse.Namespace) -> Any:
    from spm_scan.sample.levelling import Preprocessing
    from spm_scan.sample.spec import SampleSpec

    level = str(getattr(a, "level", "none")).strip().lower()
    plane, order = False, 0
    if level == "plane":
        plane = True
    elif level.startswith("poly"):
        try:
            order = int(level[4:])
        except ValueError:
            raise ConfigError(f"--level: expected none, plane or polyN, got {a.level!r}") from None
    elif level != "none":
        raise ConfigError(f"--level: expected none, plane or polyN, got {a.level!r}")
    rows = getattr(a, "align_rows", "none")
    pre = Preprocessing(
        plane=plane,
        polynomial_order=order,
        align_rows=None if rows in (None, "none") else rows,
        tip_radius_nm=getattr(a, "tip_radius_nm", 0.0),
        smooth_sigma_px=getattr(a, "smooth_px", 0.0),
        mask_features=getattr(a, "level_mask", "features") == "features",
    )
    return SampleSpec(
        path=a.sample, pixel_size_nm=a.pixel_size_nm, channel=a.channel, preprocessing=pre
    )


def add_speed_arg(p: argparse._ActionsContainer) -> None:
    p.add_argument(
        "--speed-nm-s",
        type=positive,
        default=None,
        metavar="V",
        help="tip speed, nm/s (default: 25 image pixels per second)",
    )


def add_region_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--region",
        nargs=4,
        type=finite,
        metavar=("X0", "Y0", "X1", "Y1"),
        required=True,
        help="region, nm",
    )


def add_plant_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("simulated instrument")
    g.add_argument(
        "--plant",
        # instruments.sim.PLANT_CHOICES (not imported here: it loads numba)
        choices=["auto", "realistic", "ideal", "flexure-100um", "flexure-10um", "tube-1um"],
        default="auto",
        help="scanner class (docs/instruments.md): auto (default: the smallest whose travel "
        "covers the image 5 times over), flexure-100um (= realistic: closed-loop 100 um flexure, "
        "0.3 nm sensors), flexure-10um (closed-loop 10 um flexure, 0.03 nm sensors), tube-1um "
        "(open-loop STM tube, pm noise), or ideal (the paper's: exact, noise-free)",
    )
    g.add_argument(
        "--noise-nm",
        type=at_most(nonnegative, MAX_NOISE_NM),
        metavar="SIGMA",
        help=f"RMS height noise, nm (default: the plant's; at most {MAX_NOISE_NM:g})",
    )
    g.add_argument("--seed", type=seed_int, default=0, help="noise seed")
    g.add_argument(
        "--dt-s",
        type=positive,
        default=1e-3,
        metavar="DT",
        help="control period, s (default 0.001)",
    )


def add_drift_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("sample drift (simulated; the controller does not see it)")
    g.add_argument(
        "--drift-nm-s",
        nargs=2,
        type=finite,
        default=[0.0, 0.0],
        metavar=("VX", "VY"),
        help="drift velocity of the sample, nm/s (default 0 0)",
    )
    g.add_argument(
        "--drift-turn-rad-s",
        type=finite,
        default=0.0,
        metavar="W",
        help="turn rate of the drift velocity, rad/s (the paper's omega_t; default 0)",
    )
    g.add_argument(
        "--drift-profile",
        metavar="FILE",
        help="measured drift displacement t_s,dx_nm,dy_nm (CSV or JSON), added to the velocity",
    )


def plant_config(a: argparse.Namespace) -> Any:
    """The :class:`~instruments.sim.PlantConfig` of ``--plant`` (``auto``: the scanner class
    matched to the sample's size, :func:`instruments.sim.scanner_for`), with ``--noise-nm``
    and the drift options applied."""
    from dataclasses import replace

    from instruments.sim import PlantConfig, scanner_for

    name = getattr(a, "plant", "auto")
    if name == "auto":
        sample = getattr(a, "sample", None)
        if sample is None or sample == "-":
            # no one image here (an external node carries it, or a batch of images): the 100 um
            # class, as before the classes existed
            plant = PlantConfig.named("flexure-100um")
        else:
            import logging

            from spm_scan.sample.spec import read_sample

            # read for its size only: the job reads it again and reports what the reader says
            before = logging.root.manager.disable
            logging.disable(logging.WARNING)
            try:
                topo = read_sample(sample_spec(a))
            finally:
                logging.disable(before)
            plant = scanner_for(topo)
    else:
        plant = PlantConfig.named(name)
    if getattr(a, "drift_nm_s", None) is not None:  # track, stage-sim: the sample drifts
        from instruments.sim import load_drift_profile

        plant = replace(
            plant,
            drift_nm_s=(a.drift_nm_s[0], a.drift_nm_s[1]),
            drift_turn_rad_s=a.drift_turn_rad_s,
            drift_profile=load_drift_profile(a.drift_profile) if a.drift_profile else (),
        )
    noise = getattr(a, "noise_nm", None)
    return replace(plant, height_noise_nm=noise) if noise is not None else plant


def add_record_and_stage_args(
    p: argparse.ArgumentParser, *, out_help: str = "HDF5 scan record to create"
) -> None:
    """What a run that writes one record ends its options with (``scan``, ``track``):
    ``--out`` (described by ``out_help``), ``--overwrite``, ``--json``, then the simulated
    instrument (:func:`add_plant_args`) and the stage (:func:`add_stage_args`)."""
    p.add_argument("--out", required=True, metavar="FILE.h5", help=out_help)
    p.add_argument("--overwrite", action="store_true", help="replace FILE.h5 if it exists")
    p.add_argument("--json", action="store_true", help="print one JSON object with the result")
    add_plant_args(p)
    add_stage_args(p)


def stage_name(text: str) -> str:
    """``--stage``: ``direct``, ``can`` or an installed stage plug-in (entry-point group
    ``spm_scan.stages``; only the names are read here, the plug-in loads when it is used)."""
    if text in ("direct", "can"):
        return text
    from instruments.factory import check_stage_kind

    try:
        return check_stage_kind(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("stage: ")) from None


def key_value(text: str) -> tuple[str, str]:
    """``--stage-option KEY=VALUE``."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key.strip(), value


def add_stage_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("stage")
    g.add_argument(
        "--stage",
        type=stage_name,
        default="direct",
        metavar="direct|can|PLUGIN",
        help="direct: the plant in-process (fast); can: the CAN driver and a stage node over a "
        "bus; or a stage plug-in installed under the entry-point group spm_scan.stages "
        "(docs/own_stage.md)",
    )
    g.add_argument(
        "--stage-option",
        type=key_value,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting of a plug-in stage (repeatable; handed to it as strings)",
    )
    g.add_argument(
        "--external-node",
        action="store_true",
        help="the node runs elsewhere (spm-scan stage-sim, hardware); default for non-virtual buses",
    )
    g.add_argument(
        "--can-timeout-s",
        type=at_most(positive, MAX_CAN_WAIT_S),
        default=0.5,
        help=f"driver deadline per step, s (at most {MAX_CAN_WAIT_S:g})",
    )
    g.add_argument(
        "--can-retries",
        type=int_in(0, MAX_CAN_RETRIES),
        default=3,
        help="resends of a set-point whose read-backs are missing (default 3, at most "
        f"{MAX_CAN_RETRIES})",
    )
    g.add_argument(
        "--can-retry-s",
        type=at_most(positive, MAX_CAN_WAIT_S),
        default=None,
        help=f"wait before a resend, s (default: timeout / (retries + 1); at most "
        f"{MAX_CAN_WAIT_S:g})",
    )
    g.add_argument(
        "--can-log",
        metavar="FILE",
        help="log all CAN traffic (.blf, .asc, .log: python-can loggers); needs --stage can",
    )
    add_can_args(p)
    add_fault_args(p, who="an embedded stage node (--stage can on virtual)")


def bus_settings(a: argparse.Namespace) -> dict[str, Any]:
    """``interface``, ``channel``, ``bus_config`` and ``bus_source`` of a
    :class:`~instruments.factory.StageConfig` from the CAN bus options, python-can's
    environment and configuration files, or the default (a fresh ``virtual`` bus):
    :func:`instruments.busconfig.resolve_bus`."""
    from instruments.busconfig import bus_from_namespace

    choice = bus_from_namespace(a, extra=getattr(a, "can_config", None) or {})
    return {
        "interface": choice.interface,
        "channel": choice.channel,
        "bus_config": choice.config,
        "bus_source": choice.source,
    }


def stage_config(a: argparse.Namespace) -> Any:
    """The :class:`~instruments.factory.StageConfig` of the stage options.

    ``--can-log`` without ``--stage can`` is an error (there is no CAN traffic to log), said
    before anything is read.  The bus (``--stage can`` only) comes from :func:`bus_settings`.
    """
    from instruments.factory import StageConfig

    if a.can_log is not None and a.stage != "can":
        raise ConfigError(
            f"--can-log: there is no CAN traffic to log with --stage {a.stage} (give --stage can)"
        )
    options = dict(getattr(a, "stage_option", None) or [])
    if options and a.stage in ("direct", "can"):
        raise ConfigError(f"--stage-option: the {a.stage} stage takes none (plug-in stages do)")
    bus = bus_settings(a) if a.stage == "can" else {}
    return StageConfig(
        kind=a.stage,
        plant=plant_config(a),
        **bus,
        node_id=a.node_id,
        embedded_node=None if not a.external_node else False,
        mode=a.mode,
        timeout_s=a.can_timeout_s,
        retries=a.can_retries,
        retry_s=a.can_retry_s,
        node_faults=bus_faults(a),
        can_log=a.can_log,
        stage_options=options,
    )


#: ``--can-bitrate`` and ``--can-data-bitrate`` (python-can's options take a bare int)
bitrate_int = int_in(1, 20_000_000)


def add_can_args(p: argparse.ArgumentParser) -> None:
    """python-can's bus options (:func:`can.cli.add_bus_arguments`, prefix ``can``:
    ``--can-interface``, ``--can-channel``, ``--can-bitrate``, ``--can-fd``,
    ``--can-data-bitrate``, ``--can-timing``, ``--can-bus-kwargs``), ``--can-config JSON``,
    and the stage node's id and timing.

    Added when ``p`` is first used (:func:`add_later`): python-can (~0.1-0.3 s to import) is
    imported by the commands that take a bus, not by building the parser."""
    add_later(p, _add_can_args)


#: our help for python-can's bus options (its own texts do not say what spm-scan does with them)
_CAN_HELP = {
    "can_interface": (
        "python-can interface: virtual (in-process), socketcand (our hub: spm-scan "
        "can-hub), socketcan (vcan0/can0 on Linux), pcan, kvaser, ... (default: "
        "python-can's configuration, else virtual)"
    ),
    "can_channel": (
        "channel (vcan0, can0, a virtual bus name; default: python-can's "
        "configuration, else vcan0 for socket(can|cand), a fresh virtual bus)"
    ),
    "can_bitrate": (
        "bitrate, bit/s (e.g. 1000000; socketcan takes its bitrate from `ip link`, "
        "virtual has none: recorded either way)"
    ),
    "can_data_bitrate": "CAN FD data-phase bitrate, bit/s (with --can-fd)",
    "can_timing": (
        "bit timing, python-can's keys: f_clock=8000000 tseg1=5 tseg2=2 sjw=2 brp=2 "
        "nof_samples=1 (classic), or f_clock, nom_* and data_* (CAN FD)"
    ),
    "can_bus_kwargs": "further can.Bus keyword arguments, KEY=VALUE ... (like --can-config)",
    "can_fd": (
        "open the bus in CAN FD mode (interfaces that have it: socketcan, virtual, "
        "pcan, ...; an interface without it is an error); the stage's frames stay "
        "classic 8-byte frames"
    ),
}


def _add_can_args(p: argparse.ArgumentParser) -> None:
    from instruments.busconfig import add_bus_options

    g = add_bus_options(
        p,
        title="CAN bus (python-can's options; without --can-interface: CAN_INTERFACE, "
        "CAN_CHANNEL, CAN_BITRATE, CAN_CONFIG, then ~/.canrc and python-can's other config "
        "files, else a fresh virtual bus)",
    )
    for action in g._group_actions:
        if action.dest in ("can_bitrate", "can_data_bitrate"):
            action.type = bitrate_int  # python-can's bare int takes -1 and 10**20
        if action.dest == "can_interface":
            action.metavar = "INTERFACE"
        if action.dest in _CAN_HELP:
            action.help = _CAN_HELP[action.dest]
    g.add_argument(
        "--can-config",
        type=json_object,
        default={},
        metavar="JSON",
        help='extra keyword arguments for can.Bus, e.g. \'{"host": "127.0.0.1", "port": 29536}\'',
    )
    n = p.add_argument_group("stage node")
    n.add_argument(
        "--node-id", type=int_in(1, 127), default=1, help="stage node id, 1..127 (default 1)"
    )
    n.add_argument(
        "--mode",
        choices=["lockstep", "realtime"],
        default="lockstep",
        help="node timing: one period per set-point (deterministic) or its own clock",
    )


def add_fault_args(p: argparse.ArgumentParser, *, who: str, node: bool = True) -> None:
    """Bus-fault injection flags (instruments.faults.BusFaults); see README "Bus faults"."""
    g = p.add_argument_group(f"fault injection (every frame {who} sends; default: none)")
    for flag, what in (
        ("--drop-p", "probability a frame is lost"),
        ("--duplicate-p", "probability a frame arrives twice"),
        ("--reorder-p", "probability a frame is overtaken by the next ones"),
        ("--corrupt-dlc-p", "probability a frame is truncated (wrong DLC)"),
        ("--corrupt-range-p", "probability a frame's first signal gets its reserved code"),
        ("--error-frame-p", "probability a frame is preceded by a CAN error frame"),
    ):
        g.add_argument(flag, type=probability, default=0.0, metavar="P", help=what)
    g.add_argument("--delay-s", type=nonnegative, default=0.0, help="added latency, s")
    g.add_argument("--jitter-s", type=nonnegative, default=0.0, help="extra uniform latency, s")
    g.add_argument(
        "--bus-off-after-frames",
        type=frames_int,
        metavar="N",
        help="go bus-off once after N frames",
    )
    g.add_argument("--bus-off-s", type=positive, default=0.1, help="bus-off duration, s")
    g.add_argument(
        "--silence-after-frames", type=frames_int, metavar="N", help="fall silent after N frames"
    )
    if node:
        g.add_argument(
            "--restart-after-frames", type=frames_int, metavar="N", help="restart after N frames"
        )
    g.add_argument("--fault-seed", type=seed_int, default=0, help="seed of the fault generator")


def bus_faults(a: argparse.Namespace) -> Any:
    """The BusFaults the flags ask for, or None when they ask for none."""
    from instruments.faults import BusFaults

    faults = BusFaults(
        drop_p=a.drop_p,
        duplicate_p=a.duplicate_p,
        reorder_p=a.reorder_p,
        delay_s=a.delay_s,
        jitter_s=a.jitter_s,
        corrupt_dlc_p=a.corrupt_dlc_p,
        corrupt_range_p=a.corrupt_range_p,
        error_frame_p=a.error_frame_p,
        bus_off_after_frames=a.bus_off_after_frames,
        bus_off_s=a.bus_off_s,
        silence_after_frames=a.silence_after_frames,
        restart_after_frames=getattr(a, "restart_after_frames", None),
        seed=a.fault_seed,
    )
    return faults if faults.active else None


def add_climb_args(p: argparse.ArgumentParser, *, lock_prominence: bool = True) -> None:
    """The climb's options (:class:`spm_scan.jobs.climb.ClimbSettings`)."""
    p.add_argument(
        "--gains",
        default="auto",
        help="'auto' (default): design K2 and the estimator from the probe at the seed "
        "(docs/climb.md); or give --k1 and --k2",
    )
    p.add_argument(
        "--k1", type=positive, metavar="RAD_S", help="K1 in rad/s (orbit radius V/K1); with --k2"
    )
    p.add_argument(
        "--k2",
        type=positive,
        metavar="S_NM",
        help="K2 in s/nm (climb regulated to dS/dt = 1/K2); with --k1",
    )
    p.add_argument(
        "--orbit-radius-nm",
        type=positive,
        help="climbing orbit radius r0 = V/K1 (default: 1 pixel of the sample)",
    )
    add_speed_arg(p)
    p.add_argument(
        "--tau-s",
        type=nonnegative,
        default=None,
        help="dS/dt low-pass time constant, s (default: designed, 0.25/K1; 0: raw difference)",
    )
    p.add_argument(
        "--refine",
        type=refine_factor,
        default=2.0,
        metavar="F",
        help="the lock's test and estimate orbit is r0/F (default 2)",
    )
    p.add_argument(
        "--precision-nm",
        type=positive,
        metavar="S",
        help="per-axis precision asked of the estimate: its loops are chosen for it after the "
        "extremum test (a warning says when the budget or the noise cannot reach it)",
    )
    if lock_prominence:  # explore's --min-prominence-nm is its features' (its map's saddles)
        p.add_argument(
            "--min-prominence-nm",
            dest="lock_min_prominence_nm",
            type=positive,
            metavar="H",
            help="refuse a lock on an extremum the climb saw rise (fall) less than H nm above "
            "(below) the lowest (highest) height it met: a substrate bump, not a feature; the "
            "run ends with 'no lock' (exit 3 with --require-lock)",
        )
    p.add_argument(
        "--law",
        choices=["ascend", "descend"],
        default="ascend",
        help="climb to a maximum or a minimum",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="given gains outside Theorem 1's bounds are an error, not a warning",
    )


def climb_settings(a: argparse.Namespace) -> Any:
    """The :class:`~spm_scan.jobs.climb.ClimbSettings` of parsed climb options."""
    from spm_scan.jobs.climb import ClimbSettings

    return ClimbSettings(
        law=a.law,
        speed_nm_s=a.speed_nm_s,
        dt_s=a.dt_s,
        orbit_radius_nm=a.orbit_radius_nm,
        k1_rad_s=a.k1,
        k2_s_nm=a.k2,
        estimator_tau_s=a.tau_s,
        refine=a.refine,
        precision_nm=a.precision_nm,
        min_prominence_nm=getattr(a, "lock_min_prominence_nm", None),
        strict=a.strict,
    )
