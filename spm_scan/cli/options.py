"""What several subcommands share: option groups, and their conversion.

The argument types live in :mod:`.argtypes` (re-exported here), the transport's options in
:mod:`.transport` (``add_stage_args``, ``add_can_args``, ``add_fault_args``,
``bus_settings``, ``bus_faults``; re-exported).  The ``add_*`` functions add an option group
to a subcommand's parser; ``sample_spec``, ``prepared_sample``, ``plant_config`` and
``stage_config`` turn the parsed groups into what the jobs take.

A subcommand that scans a sample declares its options with :func:`add_sample_args` (SAMPLE
and its preparation), its own options, then :func:`add_record_and_stage_args` (``--out``,
``--overwrite``, ``--json``, the simulated instrument, the transport), and builds its job
from :func:`sample_spec`, :func:`stage_config` and the sample :func:`prepared_sample` read
once (the job's ``prepared=``).  Building the parser imports neither python-can nor numpy.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from spm_scan.base.errors import ConfigError
from spm_scan.cli.argtypes import (
    MAX_CAN_RETRIES,
    MAX_CAN_WAIT_S,
    MAX_COUNT,
    MAX_NOISE_NM,
    at_most,
    bitrate_int,
    count_int,
    finite,
    fraction,
    frames_int,
    int_in,
    json_object,
    key_value,
    nonnegative,
    one_of,
    parse_features,
    positive,
    probability,
    refine_factor,
    seed_int,
    stage_name,
)
from spm_scan.cli.transport import (
    Moved,
    add_can_args,
    add_fault_args,
    add_stage_args,
    bus_faults,
    bus_settings,
)

__all__ = [
    "MAX_CAN_RETRIES",
    "MAX_CAN_WAIT_S",
    "MAX_COUNT",
    "MAX_NOISE_NM",
    "Moved",
    "Paths",
    "Subparsers",
    "add_can_args",
    "add_climb_args",
    "add_drift_args",
    "add_fault_args",
    "add_plant_args",
    "add_record_and_stage_args",
    "add_region_arg",
    "add_sample_args",
    "add_speed_arg",
    "add_stage_args",
    "at_most",
    "bitrate_int",
    "bus_faults",
    "bus_settings",
    "check_paths_of",
    "climb_settings",
    "count_int",
    "declare_paths",
    "finite",
    "fraction",
    "frames_int",
    "given_options",
    "in_folder",
    "input_path",
    "int_in",
    "json_object",
    "key_value",
    "nonnegative",
    "one_of",
    "parse_features",
    "plant_config",
    "positive",
    "prepared_sample",
    "probability",
    "refine_factor",
    "sample_spec",
    "seed_int",
    "stage_config",
    "stage_name",
]


class Subparsers(Protocol):
    """The ``add_subparsers()`` object a command group registers its subcommands on."""

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser: ...


class OptionGroup(Protocol):
    """A parser or one of its argument groups: what takes ``add_argument``."""

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action: ...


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


def progress_off(a: argparse.Namespace) -> bool:
    """No progress bar: ``-q``/``--quiet`` (``spm-scan``'s own), ``--json``, or stderr is not
    a terminal."""
    return bool(getattr(a, "quiet", False) or getattr(a, "json", False) or not sys.stderr.isatty())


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


TRANSPORT_PATHS = Paths(inputs=("stage_config",), outputs=("can_log",))
"""The transport's own paths (:func:`~spm_scan.cli.transport.add_stage_args`): checked for
every command that has the options, declared or not."""


def check_paths_of(
    a: argparse.Namespace,
    extra_inputs: Sequence[tuple[str, str]] = (),
    extra_outputs: Sequence[Any] = (),
) -> None:
    """Check the paths the parsed command ``a`` declared (:func:`declare_paths`) and the
    transport's (``--stage-config``, ``--can-log``), with ``extra_inputs`` (label, path: further
    samples, a replay's recorded one) and ``extra_outputs``
    (:class:`~spm_scan.base.files.Output`), before it runs:
    :func:`spm_scan.base.files.check_paths` (one line, exit 2, nothing touched).  A sample's
    JSON sidecar (``x.npy``'s ``x.json``), where it exists, is an input too."""
    from spm_scan.base.files import Input, Output, check_paths

    paths: Paths | None = getattr(a, "paths", None)
    if paths is None:
        return
    overwrite = bool(getattr(a, "overwrite", False))
    inputs_of = tuple(dict.fromkeys((*paths.inputs, *TRANSPORT_PATHS.inputs)))
    outputs_of = tuple(dict.fromkeys((*paths.outputs, *TRANSPORT_PATHS.outputs)))
    for d in (*inputs_of, *outputs_of, *paths.folders):  # '' is the current folder to pathlib
        if getattr(a, d, None) == "":
            raise ConfigError(f"{_label(d)}: an empty name; expected a path")
    inputs = [
        Input(input_path(d, v), _label(d))
        for d in inputs_of
        if isinstance(v := getattr(a, d, None), str) and v != "-"
    ]
    extra = [Input(path, label) for label, path in extra_inputs]
    samples = [i for i in inputs if i.label == _label("sample")] + extra
    inputs += extra + _sidecars(samples)
    outputs = [
        Output(v, _label(d), replace=overwrite)
        for d in outputs_of
        if (v := getattr(a, d, None)) is not None
    ]
    outputs += [
        Output(v, _label(d), folder=True)
        for d in paths.folders
        if (v := getattr(a, d, None)) is not None
    ]
    if paths.more is not None:
        outputs += list(paths.more(a))
    check_paths([*outputs, *extra_outputs], inputs)


def _sidecars(samples: Sequence[Any]) -> list[Any]:
    """The JSON sidecars the samples' readers read beside them (``x.npy``'s ``x.json``), where
    they exist: inputs too (``scan x.npy --out x.json --overwrite`` replaced it with the
    record)."""
    from spm_scan.base.files import Input
    from spm_scan.sample.readers.common import sidecar_of

    return [
        Input(side, f"{s.label}'s sidecar")
        for s in samples
        if (side := sidecar_of(s.path)) is not None and os.path.isfile(side)
    ]


def given_options(a: argparse.Namespace) -> set[str]:
    """The options given on the command line of the command ``a`` was parsed for, by
    destination (``seed``, ``max_path_nm``; a positional too when its value is given).

    The command's own words (after the command's name, :func:`spm_scan.cli.app.main` keeps
    them as ``a.argv``) are parsed again by its parser over a namespace in which every option
    is already set to a marker: defaults are then not applied, and an option given with its
    default value still counts as given.  Without ``a.argv`` (a namespace not made by
    ``main``): the options whose value is not their default."""
    parser = getattr(a, "command_parser", None)
    words = getattr(a, "argv", None)
    if parser is None:
        return set()
    options = {d for d in vars(a) if d not in NOT_OPTIONS}
    if words is None:
        return {d for d in options if getattr(a, d) != parser.get_default(d)}
    first = next((i for i, w in enumerate(words) if not w.startswith("-")), len(words))
    marks = {d: _Unset() for d in options}
    again = argparse.Namespace(**marks)
    parser.parse_known_args(list(words[first + 1 :]), again)
    return {d for d, mark in marks.items() if getattr(again, d) is not mark}


class _Unset(list[Any]):
    """:func:`given_options`' marker: a list, so that an ``append`` option given copies it
    into a new value (identity tells)."""


NOT_OPTIONS = frozenset(
    {
        "argv",
        "command",
        "command_parser",
        "func",
        "paths",
        "prepared_sample",
        "quiet",
        "quiet_after",
        "verbose",
        "verbose_after",
    }
)
"""What a parsed namespace holds besides the command's options (the command, its parser and
words, its function and paths, the sample read once, ``-v``/``-q``)."""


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


def prepared_sample(a: argparse.Namespace) -> Any:
    """The sample of the parsed options (:func:`sample_spec`) read and prepared once per
    command: a :class:`~spm_scan.jobs.common.PreparedSample`, kept on ``a`` for what else
    needs it (``--plant auto``: the scanner for its size; the job: ``prepared=``); None
    without one (``-``, or an external node that carries it)."""
    if "prepared_sample" not in vars(a):
        sample = getattr(a, "sample", None)
        if sample is None or sample == "-":
            a.prepared_sample = None
        else:
            from spm_scan.jobs.common import prepare_sample

            a.prepared_sample = prepare_sample(sample_spec(a))
    return a.prepared_sample


def add_speed_arg(p: OptionGroup) -> None:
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


def plant_config(a: argparse.Namespace, *, noise: bool = True) -> Any:
    """The :class:`~instruments.sim.PlantConfig` of ``--plant`` (``auto``: the scanner class
    matched to the sample's size, :func:`instruments.sim.scanner_for`, the sample read once:
    :func:`prepared_sample`), with the drift options and (``noise``) ``--noise-nm`` applied."""
    from dataclasses import replace

    from instruments.sim import PlantConfig, scanner_for

    name = getattr(a, "plant", "auto")
    if name == "auto":
        ps = prepared_sample(a)
        # no one image here (an external node carries it, or a batch of images): the 100 um
        # class, as before the classes existed
        plant = PlantConfig.named("flexure-100um") if ps is None else scanner_for(ps.topography)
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
    given = getattr(a, "noise_nm", None) if noise else None
    return replace(plant, height_noise_nm=given) if given is not None else plant


def add_record_and_stage_args(
    p: argparse.ArgumentParser, *, out_help: str = "HDF5 scan record to create"
) -> None:
    """What a run that writes one record ends its options with (``scan``, ``track``):
    ``--out`` (described by ``out_help``), ``--overwrite``, ``--json``, then the simulated
    instrument (:func:`add_plant_args`) and the transport (:func:`add_stage_args`:
    ``--stage-config FILE`` and its shortcuts)."""
    p.add_argument("--out", required=True, metavar="FILE.h5", help=out_help)
    p.add_argument("--overwrite", action="store_true", help="replace FILE.h5 if it exists")
    p.add_argument("--json", action="store_true", help="print one JSON object with the result")
    add_plant_args(p)
    add_stage_args(p)


def stage_config(a: argparse.Namespace) -> Any:
    """The :class:`~instruments.factory.StageConfig` of the transport options
    (:func:`spm_scan.cli.transport.stage_settings`: ``--stage-config FILE`` and the shortcuts
    over it, each setting's source kept) and the plant (:func:`plant_config`).

    The transport is decided before the sample is read (``--can-log`` without the can stage
    is said first); a CAN log the file names is checked as ``--can-log`` is (with every
    other output, before any is touched).
    """
    from instruments.factory import StageConfig
    from spm_scan.base.files import Output
    from spm_scan.cli.transport import stage_settings

    settings = stage_settings(a)
    where = settings["sources"].get("can_log", "--can-log")
    if settings.get("can_log") is not None and where != "--can-log":
        log = Output(
            settings["can_log"], f"{where} =", replace=bool(getattr(a, "overwrite", False))
        )
        check_paths_of(a, extra_outputs=[log])
    return StageConfig(plant=plant_config(a), **settings)


def add_climb_args(p: argparse.ArgumentParser, *, lock_prominence: bool = True) -> None:
    """The climb's options (:class:`spm_scan.jobs.climb.ClimbSettings`)."""
    p.add_argument(
        "--gains",
        action=Moved,
        to="gone: the gains are designed from the probe at the seed (docs/climb.md) unless "
        "--k1 and --k2 give them",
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
        default=None,
        metavar="F",
        help="the lock's test and estimate orbit is r0/F (default: the test's r0/2, the "
        "estimate's r0/3 where the top departs from a quadratic at that scale: docs/climb.md)",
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
