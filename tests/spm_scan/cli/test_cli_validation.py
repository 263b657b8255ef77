"""Every numeric option of every subcommand, found by walking the argparse tree.

The walker is generic: a subcommand or option added later is covered without editing this
file.  An option is numeric when its ``type`` turns "1", "2", "0.5" or "10" into a number.

* No numeric option uses bare ``int`` or ``float`` (they accept NaN, negatives, 10^20).
* NaN, +-inf, 1e400, text and an empty string are refused at parse time by every numeric
  option: exit 2, the error line names the option, no traceback.
* Integer options also refuse -1, 1.5 and 10^20 (counts, sizes, ids and seeds are bounded).
* Slow: each float option of ``scan``, ``gains`` and ``raster`` set to 1e300 (and to the
  smallest value its validator accepts) on a working invocation ends within a bound with
  exit 0 or 2 and never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from spm_scan.cli import build_parser, main
from spm_scan.cli import options as cli_options

PROBES = ("1", "2", "0.5", "10")


def _accepts(fn: Callable[[str], Any], text: str) -> Any:
    try:
        return fn(text)
    except (argparse.ArgumentTypeError, ValueError, TypeError):
        return None


def _is_numeric(action: argparse.Action) -> bool:
    fn = action.type
    if fn is None or fn is str or not callable(fn):
        return False
    for probe in PROBES:
        v = _accepts(fn, probe)  # type: ignore[arg-type]
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return True
    return False


def _is_int(action: argparse.Action) -> bool:
    return any(
        type(_accepts(action.type, p)) is int  # type: ignore[arg-type]
        for p in PROBES
    )


def _walk(
    parser: argparse.ArgumentParser, path: tuple[str, ...] = ()
) -> Iterator[tuple[tuple[str, ...], argparse.Action]]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, (*path, name))
        elif action.option_strings and _is_numeric(action):
            yield path, action


OPTIONS = sorted(
    {(path, a.option_strings[-1]): a for path, a in _walk(build_parser())}.items(),
    key=lambda kv: kv[0],
)
IDS = [f"{' '.join(p)} {o}" for (p, o), _ in OPTIONS]
INT_OPTIONS = [(k, a) for k, a in OPTIONS if _is_int(a)]
INT_IDS = [f"{' '.join(p)} {o}" for (p, o), _ in INT_OPTIONS]


def _values(action: argparse.Action, text: str) -> list[str]:
    n = action.nargs
    return [text] * (n if isinstance(n, int) else 1)


PARSER = build_parser()


def _parse_error(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Parse only (a value that wrongly parses must not start a hub or a scan)."""
    with pytest.raises(SystemExit) as info:
        PARSER.parse_args(args)
    assert info.value.code == 2, args
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]


def test_the_walker_finds_the_options() -> None:
    found = {i for i in IDS}
    for must in (
        "scan --k1",
        "scan --dt-s",
        "scan --seed",
        "raster --lines",
        "batch --jobs",
        "stage-sim --drop-p",
        "stage-sim --fault-seed",
        "can-hub --bus-off-after-frames",
    ):
        assert must in found
    assert len(OPTIONS) > 50


@pytest.mark.parametrize(("key", "action"), OPTIONS, ids=IDS)
def test_no_bare_int_or_float(key: tuple, action: argparse.Action) -> None:
    assert action.type not in (int, float), (
        f"{' '.join(key[0])} {key[1]}: bare {action.type.__name__} accepts NaN, negatives "
        "or absurd sizes; use a validator from spm_scan.cli.options"
    )


@pytest.mark.parametrize(("key", "action"), OPTIONS, ids=IDS)
def test_non_numbers_are_refused_naming_the_option(
    key: tuple, action: argparse.Action, capsys: pytest.CaptureFixture[str]
) -> None:
    path, option = key
    for bad in ("nan", "inf", "-inf", "1e400", "abc", ""):
        line = _parse_error([*path, option, *_values(action, bad)], capsys)
        if bad.startswith("-") and action.nargs == "*":
            # argparse takes "-inf" for an unknown option: the list of values ends before it
            # and the parse fails on that (or first on the missing required options)
            continue
        assert option in line or any(o in line for o in action.option_strings), (bad, line)
        assert "error" in line


@pytest.mark.parametrize(("key", "action"), INT_OPTIONS, ids=INT_IDS)
def test_integer_options_are_bounded(
    key: tuple, action: argparse.Action, capsys: pytest.CaptureFixture[str]
) -> None:
    path, option = key
    for bad in ("-1", "1.5", "100000000000000000000"):
        line = _parse_error([*path, option, *_values(action, bad)], capsys)
        assert option in line or any(o in line for o in action.option_strings), (bad, line)


# -- absurd values that parse: the run must still end cleanly --------------------------------


@contextlib.contextmanager
def _within(seconds: float) -> Iterator[None]:
    def alarm(signum: int, frame: object) -> None:
        raise TimeoutError(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


BASE: dict[str, list[str]] = {
    "scan": ["scan", "pto-particles", "--start", "9674", "4132", "--max-path-nm", "20000"],
    "gains": ["gains", "pto-particles", "--region", "9160", "3740", "9950", "4520"],
    "raster": [
        "raster", "pto-particles", "--region", "9500", "4000", "9800", "4300", "--lines", "4",
    ],
}  # fmt: skip
SKIP_RUN: set[str] = set()
"""Options parsed and not used by these commands (none since the CAN settings moved into the
stage config file: its values are walked by tests/spm_scan/cli/test_stage_config.py)."""


def _smallest(action: argparse.Action) -> str | None:
    for text in ("0", "1e-300", "1"):
        if _accepts(action.type, text) is not None:  # type: ignore[arg-type]
            return text
    return None


RUN_CASES = [
    (cmd, a, value)
    for (path, option), a in OPTIONS
    if len(path) == 1 and (cmd := path[0]) in BASE and option not in SKIP_RUN
    and not option.endswith("-p") and option not in {"--delay-s", "--jitter-s"}
    for value in ("1e300", _smallest(a))
    if value is not None and _accepts(a.type, value) is not None  # type: ignore[arg-type]
]  # fmt: skip


def _run_absurd(cmd: str, action: argparse.Action, value: str, tmp_path: Path, capsys) -> None:
    args = list(BASE[cmd])
    option = action.option_strings[-1]
    if option in args:  # replace the base's own value(s)
        i = args.index(option)
        n = action.nargs if isinstance(action.nargs, int) else 1
        del args[i : i + 1 + n]
    args += [option, *_values(action, value)]
    if cmd != "gains":
        args += ["--out", str(tmp_path / "out.h5"), "--overwrite"]
    try:
        with _within(60.0):
            rc = main(args)
    except SystemExit as exc:  # argparse refused it: fine
        rc = exc.code  # type: ignore[assignment]
    err = capsys.readouterr().err
    assert rc in (0, 2), (args, rc, err)
    assert "Traceback" not in err
    if rc == 2:
        assert len([ln for ln in err.splitlines() if ": error: " in ln]) == 1, err


@pytest.mark.slow
@pytest.mark.parametrize(
    ("cmd", "action", "value"),
    RUN_CASES,
    ids=[f"{c} {a.option_strings[-1]}={v}" for c, a, v in RUN_CASES],
)
def test_absurd_values_end_cleanly(cmd, action, value, tmp_path, capsys) -> None:
    _run_absurd(cmd, action, value, tmp_path, capsys)


FAST_RUN = {("scan", "--speed-nm-s"), ("scan", "--dt-s"), ("scan", "--noise-nm"), ("gains", "--k1")}


@pytest.mark.parametrize(
    ("cmd", "action", "value"),
    [c for c in RUN_CASES if (c[0], c[1].option_strings[-1]) in FAST_RUN and c[2] == "1e300"],
)
def test_absurd_values_end_cleanly_sample(cmd, action, value, tmp_path, capsys) -> None:
    _run_absurd(cmd, action, value, tmp_path, capsys)


def test_validators_are_in_cli() -> None:
    """The validators the walker relies on exist (a rename would silently weaken it)."""
    for name in ("finite", "positive", "nonnegative", "count_int", "seed_int", "int_in"):
        assert callable(getattr(cli_options, name))


# -- configuration dataclasses: every float field refuses NaN, inf and (mostly) negatives ----

SIGNED = {
    ("PlantConfig", "travel_min_nm"),
    ("PlantConfig", "travel_max_nm"),
    ("PlantConfig", "hysteresis_gamma_per_nm"),  # Bouc-Wen gamma: either sign
    ("PlantConfig", "drift_turn_rad_s"),
    ("CalibrationGratingParams", "angle_rad"),  # a direction: either sign
    ("TerracesParams", "angle_rad"),
}
"""Float fields where a negative value is meaningful."""
INFINITE_OK = {("PlantConfig", "f0_hz"), ("PlantConfig", "z_bandwidth_hz")}
"""Float fields where ``inf`` is documented ("ideal": no resonance, no lag)."""


def _config_classes() -> list[type]:
    import dataclasses
    import importlib
    import pkgutil

    import instruments
    import spm_scan

    found = []
    for pkg in (spm_scan, instruments):
        for m in pkgutil.walk_packages(pkg.__path__, f"{pkg.__name__}."):
            if m.name.endswith("__main__"):
                continue
            mod = importlib.import_module(m.name)
            for obj in vars(mod).values():
                if (
                    isinstance(obj, type)
                    and dataclasses.is_dataclass(obj)
                    and obj.__module__ == mod.__name__
                    and not obj.__name__.startswith("_")
                ):
                    try:
                        obj()
                    except Exception:
                        continue  # needs arguments: covered by its own module's tests
                    found.append(obj)
    return sorted(found, key=lambda c: c.__name__)


FLOAT_FIELDS = [
    (cls, f.name)
    for cls in _config_classes()
    for f in __import__("dataclasses").fields(cls)
    if f.type in ("float", "float | None")
]


def test_the_config_walker_finds_the_configs() -> None:
    names = {cls.__name__ for cls, _ in FLOAT_FIELDS}
    assert {"PlantConfig", "ControllerConfig", "LockConfig", "CompareConfig"} <= names


@pytest.mark.parametrize(
    ("cls", "field"), FLOAT_FIELDS, ids=[f"{c.__name__}.{f}" for c, f in FLOAT_FIELDS]
)
def test_config_float_fields_are_validated(cls: type, field: str) -> None:
    import dataclasses
    import math

    from spm_scan.base.errors import ConfigError

    bad = [math.nan, -math.inf]
    if (cls.__name__, field) not in INFINITE_OK:
        bad.append(math.inf)
    if (cls.__name__, field) not in SIGNED:
        bad.append(-1.0)
    for value in bad:
        with pytest.raises(ConfigError) as info:
            dataclasses.replace(cls(), **{field: value})
        assert field in str(info.value), (value, str(info.value))
