"""The argument types of the command line (``type=`` of ``add_argument``).

They refuse NaN, infinities, out-of-range numbers and unbounded integers at parse time, so a bad
value is one argparse error line naming the option (tests/spm_scan/cli/test_cli_validation.py
walks every numeric option).  The stage config file's values go through the same types
(:mod:`spm_scan.cli.transport`): one bound, one wording, whether a value comes from the command
line or from the file.

A number is read with surrounding white space ignored: :func:`spm_scan.cli.app.main` hands
argparse the negative numbers its own matcher misses (``-1e9``, ``-inf``) with a space
appended, which makes them values (argparse takes an argument with a space for a value).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

from spm_scan.base.errors import ConfigError


def finite(text: str) -> float:
    """A finite number (no NaN, no infinity)."""
    text = text.strip()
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
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text.strip()!r}")
    return v


def nonnegative(text: str) -> float:
    """A finite number >= 0."""
    v = finite(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text.strip()!r}")
    return v


def at_most(base: Callable[[str], float], hi: float) -> Callable[[str], float]:
    """An argparse type: a number ``base`` takes (:func:`positive`, :func:`nonnegative`), at
    most ``hi`` (a time or a size with a physical bound)."""
    lo = "(0" if base is positive else "[0"

    def parse(text: str) -> float:
        v = base(text)
        if v > hi:
            raise argparse.ArgumentTypeError(
                f"expected a number in {lo}, {hi:g}], got {text.strip()!r}"
            )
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
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text.strip()!r}")
    return v


def fraction(text: str) -> float:
    """A fraction strictly between 0 and 1."""
    v = finite(text)
    if not 0 < v < 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text.strip()!r}")
    return v


def refine_factor(text: str) -> float:
    """An orbit shrink factor, in (1, 8]."""
    v = finite(text)
    if not 1.0 < v <= 8.0:
        raise argparse.ArgumentTypeError(f"expected a factor in (1, 8], got {text.strip()!r}")
    return v


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi] (counts, sizes, ids and seeds are bounded)."""

    def parse(text: str) -> int:
        text = text.strip()
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected an integer in [{lo}, {hi}], got {text!r}")
        return v

    parse.__name__ = f"int_in_{lo}_{hi}"
    return parse


def anchor_locks(text: str) -> int:
    """An argparse type: explore's ``--anchor-locks``, 0 or an integer in [2, 20]."""
    v = int_in(0, 20)(text)
    if v == 1:
        raise argparse.ArgumentTypeError(
            "expected 0 or an integer in [2, 20], got '1' (one lock measures no drift)"
        )
    return v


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


#: ``bus.bitrate`` and ``bus.data_bitrate`` of the stage config file, bit/s
bitrate_int = int_in(1, 20_000_000)


def one_of(*choices: str) -> Callable[[str], str]:
    """An argparse type: one of ``choices`` (for the stage config file's words, e.g. the node's
    mode; on the command line ``choices=`` says the same)."""

    def parse(text: str) -> str:
        if text not in choices:
            raise argparse.ArgumentTypeError(f"expected one of {', '.join(choices)}, got {text!r}")
        return text

    parse.__name__ = "one_of_" + "_".join(choices)
    return parse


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
