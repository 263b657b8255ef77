"""The project's exceptions.

Every error raised on purpose by spm-scan derives from :class:`SpmScanError` and from the
builtin it refines, so callers may catch either.  The CLI turns any ``SpmScanError`` into a
one-line message and exit code 2.
"""

from __future__ import annotations


class SpmScanError(Exception):
    """Base of every error raised on purpose by spm-scan."""


class ConfigError(SpmScanError, ValueError):
    """A configuration value is invalid (the message names the field, expected and given)."""


class TopographyError(SpmScanError, ValueError):
    """A topography file cannot be read or holds unusable data (the message names the file)."""


class FormatNotSupportedError(TopographyError):
    """No reader is registered for a file's format, or its optional extra is not installed."""


class RecordingError(SpmScanError, OSError):
    """An HDF5 scan record cannot be created, written or read."""


class InstrumentError(SpmScanError, RuntimeError):
    """The instrument (stage, bus, node) failed or answered wrongly."""


class InstrumentTimeout(InstrumentError, TimeoutError):
    """The instrument did not answer within its time budget."""


class InstrumentFault(InstrumentError):
    """The stage node reported a fault."""


class ProtocolError(InstrumentError):
    """A frame on the bus is malformed, out of range, stale or out of sequence."""


def check_positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    """Validate a finite positive number; raise :class:`ConfigError` naming the field."""
    import math

    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{name}: expected a finite number {bound}, got {value!r}")
    return v


def check_finite(name: str, value: float) -> float:
    """Validate a finite number; raise :class:`ConfigError` naming the field."""
    import math

    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{name}: expected a finite number, got {value!r}")
    return v


MAX_SEED = 2**63 - 1
"""The largest random seed (numpy's generators take any non-negative integer; the command
line's ``--seed`` takes [0, 2^63 - 1], and so does every configuration)."""


def check_seed(name: str, value: object) -> int:
    """Validate a random seed, an integer in [0, :data:`MAX_SEED`]; ConfigError naming the
    field (a replayed configuration's ``seed: -1`` reached numpy: exit 1)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEED:
        raise ConfigError(f"{name}: expected an integer in [0, 2^63 - 1], got {value!r}")
    return value


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) as :mod:`spm_scan.base.signals` raises it: a ``KeyboardInterrupt``,
    of its own class because CPython (3.11) marks the process for death by SIGINT at exit
    when a plain ``KeyboardInterrupt`` lands in an ``eval`` of a string (``namedtuple``'s,
    at import), even once it is caught: ``spm-scan`` then died with -2 after saying
    "interrupted" and returning 130 (5 of 25 trials 0.35-0.8 s into a scan)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM (``timeout``, systemd, a batch scheduler, a container stop): handled like Ctrl-C
    (the stage parked, the record closed with ``exit_status = abort``), exit code 143."""


def raise_terminated(signum: int, frame: object) -> None:
    """A SIGTERM handler that raises :class:`Terminated` where the signal lands."""
    raise Terminated
