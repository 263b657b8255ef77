"""The parameters a sweep may vary (:data:`PARAMETERS`, their aliases and bounds) and how a
``--param NAME=VALUES`` is read (:func:`parse_param`: lists, ranges, log ranges) and a grid of
them checked; the sweep itself is :mod:`spm_scan.jobs.sweep`.
"""

from __future__ import annotations

import math

import numpy as np

from spm_scan.base.errors import ConfigError

__all__ = [
    "MAX_CLIMBS",
    "PARAMETERS",
    "check_grid",
    "parse_param",
]


#: sweepable parameters: canonical name -> (aliases, unit, smallest allowed value, strict)
PARAMETERS: dict[str, tuple[tuple[str, ...], str, float, bool]] = {
    "k1_rad_s": (("k1",), "rad/s", 0.0, True),
    "k2_s_nm": (("k2",), "s/nm", 0.0, True),
    "k1_scale": ((), "x designed K1", 0.0, True),
    "k2_scale": ((), "x designed K2", 0.0, True),
    "noise_nm": (("noise",), "nm", 0.0, False),
    "speed_nm_s": (("speed", "v"), "nm/s", 0.0, True),
    "tau_s": (("tau", "estimator_tau_s"), "s", 0.0, False),
}

_ALIASES = {a: k for k, (al, *_) in PARAMETERS.items() for a in (k, *al)}

MAX_CLIMBS = 10**6
"""Most climbs one sweep may run (grid points x seeds per point): about 50 min at the
benchmark's 340 climbs/s, a 200 MB file.  The same bound as ``--seeds`` alone."""


def _canonical(name: str) -> str:
    key = _ALIASES.get(name.strip().lower())
    if key is None:
        raise ConfigError(
            f"--param {name!r}: unknown parameter; expected one of "
            + ", ".join(f"{k} ({'/'.join(v[0]) or '-'})" for k, v in PARAMETERS.items())
        )
    return key


def _check_value(name: str, v: float) -> float:
    _, unit, low, strict = PARAMETERS[name]
    if not math.isfinite(v) or (v <= low if strict else v < low):
        raise ConfigError(
            f"--param {name}: expected values {'>' if strict else '>='} {low:g} {unit}, got {v!r}"
        )
    return float(v)


def _number(name: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"--param {name}: expected a number, got {text.strip()!r}") from None


def _count(name: str, text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise ConfigError(
            f"--param {name}: expected an integer count >= 1, got {text.strip()!r}"
        ) from None
    if n < 1:
        raise ConfigError(f"--param {name}: expected an integer count >= 1, got {n}")
    if n > MAX_CLIMBS:
        raise ConfigError(
            f"--param {name}: {n:,} values, more than a sweep runs (at most {MAX_CLIMBS:,} "
            "climbs: grid points x seeds)"
        )
    return n


def parse_param(text: str) -> tuple[str, tuple[float, ...]]:
    """Parse ``name=v1,v2,...``, ``name=start:stop:count`` or ``name=log:start:stop:count``.

    Ranges include both ends (``count`` values, linear or geometric spacing).  Names may be
    aliases (``k1`` for ``k1_rad_s``, see :data:`PARAMETERS`).  Returns the canonical name
    and the values, in the given order; every error names the parameter.
    """
    if "=" not in text:
        raise ConfigError(f"--param {text!r}: expected NAME=VALUES (e.g. k1=10,20,40)")
    raw, spec = text.split("=", 1)
    name = _canonical(raw)
    spec = spec.strip()
    if not spec:
        raise ConfigError(f"--param {name}: no values given")
    parts = spec.split(":")
    if parts[0].strip().lower() == "log":
        if len(parts) != 4:
            raise ConfigError(f"--param {name}: expected log:START:STOP:COUNT, got {spec!r}")
        a, b = _number(name, parts[1]), _number(name, parts[2])
        if not (a > 0 and b > 0):
            raise ConfigError(
                f"--param {name}: log spacing needs START and STOP > 0, got {a:g} and {b:g}"
            )
        values = np.geomspace(a, b, _count(name, parts[3])).tolist()
    elif len(parts) == 3:
        a, b = _number(name, parts[0]), _number(name, parts[1])
        values = np.linspace(a, b, _count(name, parts[2])).tolist()
    elif len(parts) == 1:
        values = [_number(name, v) for v in spec.split(",")]
    else:
        raise ConfigError(
            f"--param {name}: expected v1,v2,..., START:STOP:COUNT or log:START:STOP:COUNT, got {spec!r}"
        )
    values = [_check_value(name, v) for v in values]
    if len(set(values)) != len(values):
        raise ConfigError(f"--param {name}: repeated value in {spec!r}")
    return name, tuple(values)


def check_grid(grid: tuple[tuple[str, tuple[float, ...]], ...]) -> None:
    names = [n for n, _ in grid]
    for n, values in grid:
        if n not in PARAMETERS:
            raise ConfigError(
                f"grid: expected canonical parameter names ({', '.join(PARAMETERS)}), got {n!r}"
            )
        if not values:
            raise ConfigError(f"--param {n}: no values given")
        for v in values:
            _check_value(n, v)
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ConfigError(f"--param {sorted(dup)[0]}: given more than once")
    for a, b in (("k1_rad_s", "k1_scale"), ("k2_s_nm", "k2_scale")):
        if a in names and b in names:
            raise ConfigError(f"--param {a} and {b}: give one of them (both set the same gain)")
