"""Drift profiles: the measured sample displacement a simulated plant replays.

A profile is a tuple of breakpoints ``(t_s, dx_nm, dy_nm)``, times >= 0 strictly increasing, at
most :data:`MAX_DRIFT_POINTS` of them (the compiled plant holds them in a fixed-length slot of
its parameter vector, :mod:`instruments.sim.kernels`).  :func:`check_drift_profile` validates
one (the ``drift_profile`` field of :class:`~instruments.sim.plant.PlantConfig`),
:func:`load_drift_profile` reads one from a CSV or JSON file (``--drift-profile FILE``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from spm_scan.base.errors import ConfigError, check_finite
from spm_scan.base.serial import parse_json

__all__ = ["MAX_DRIFT_POINTS", "check_drift_profile", "check_drift_velocity", "load_drift_profile"]

#: most breakpoints of a piecewise-linear drift profile
MAX_DRIFT_POINTS = 64


def check_drift_velocity(value: Any) -> tuple[float, float]:
    """``drift_nm_s`` as a pair of finite floats ``(vx, vy)``, nm/s."""
    try:
        vx, vy = value
    except (TypeError, ValueError):
        raise ConfigError(f"drift_nm_s: expected (vx, vy) in nm/s, got {value!r}") from None
    return check_finite("drift_nm_s[0]", vx), check_finite("drift_nm_s[1]", vy)


def check_drift_profile(value: Any) -> tuple[tuple[float, float, float], ...]:
    """Breakpoints ``(t_s, dx_nm, dy_nm)`` as a tuple of float triples, validated."""
    try:
        rows = [tuple(r) for r in value]
    except TypeError:
        raise ConfigError(
            f"drift_profile: expected a sequence of (t_s, dx_nm, dy_nm), got {value!r}"
        ) from None
    if len(rows) > MAX_DRIFT_POINTS:
        raise ConfigError(
            f"drift_profile: expected at most {MAX_DRIFT_POINTS} breakpoints, got {len(rows)}"
        )
    out: list[tuple[float, float, float]] = []
    for k, r in enumerate(rows):
        if len(r) != 3:
            raise ConfigError(f"drift_profile[{k}]: expected (t_s, dx_nm, dy_nm), got {r!r}")
        t, dx, dy = (check_finite(f"drift_profile[{k}]", v) for v in r)
        if t < 0 or (out and not t > out[-1][0]):
            prev = f" > {out[-1][0]!r}" if out else " >= 0"
            raise ConfigError(
                f"drift_profile[{k}]: expected a time{prev} (times >= 0, strictly increasing), got {t!r}"
            )
        out.append((t, dx, dy))
    return tuple(out)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


_MAX_PROFILE_BYTES = 1 << 20
"""Largest drift-profile file read (MAX_DRIFT_POINTS breakpoints take a few KiB)."""


def load_drift_profile(path: str | Path) -> tuple[tuple[float, float, float], ...]:
    """Read drift breakpoints ``(t_s, dx_nm, dy_nm)`` from a CSV or JSON file.

    CSV: three columns per line, comma-separated, optional header line (``t_s,dx_nm,dy_nm``),
    ``#`` comments.  JSON: ``{"t_s": [...], "dx_nm": [...], "dy_nm": [...]}`` or a list of
    triples.  Errors name the file and the line or key.
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:  # bounded: /dev/zero or a huge file is refused, not read
            raw = fh.read(_MAX_PROFILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"drift profile {p}: cannot read ({exc.strerror or exc})") from None
    if len(raw) > _MAX_PROFILE_BYTES:
        raise ConfigError(
            f"drift profile {p}: larger than {_MAX_PROFILE_BYTES >> 20} MiB; expected at most "
            f"{MAX_DRIFT_POINTS} breakpoints as CSV or JSON"
        )
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"drift profile {p}: not a text file (byte {exc.start} is not UTF-8); "
            "expected CSV or JSON"
        ) from None
    rows: list[Any]
    if p.suffix.lower() == ".json":
        obj = parse_json(text, what=f"drift profile {p}")
        if isinstance(obj, dict):
            try:
                cols = [list(obj[k]) for k in ("t_s", "dx_nm", "dy_nm")]
            except (KeyError, TypeError) as exc:
                raise ConfigError(
                    f"drift profile {p}: expected keys t_s, dx_nm, dy_nm (lists), missing or bad {exc}"
                ) from None
            if len({len(c) for c in cols}) != 1:
                raise ConfigError(
                    f"drift profile {p}: expected t_s, dx_nm, dy_nm of equal length, "
                    f"got {[len(c) for c in cols]}"
                )
            rows = list(zip(*cols, strict=True))
        elif isinstance(obj, list):
            rows = obj
        else:
            raise ConfigError(
                f"drift profile {p}: expected an object or a list, got {type(obj).__name__}"
            )
    else:
        rows = []
        header = False
        for n, line in enumerate(text.splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            parts = [v.strip() for v in line.replace(";", ",").split(",")]
            try:
                if len(parts) != 3:
                    raise ValueError
                rows.append(tuple(float(v) for v in parts))
            except ValueError:
                if not rows and not header and not all(map(_is_number, parts)):  # the header
                    header = True
                    continue
                raise ConfigError(
                    f"drift profile {p}, line {n}: expected three numbers t_s, dx_nm, dy_nm, got {line!r}"
                ) from None
    if not rows:
        raise ConfigError(f"drift profile {p}: expected at least one breakpoint, got none")
    try:
        return check_drift_profile(rows)
    except ConfigError as exc:
        raise ConfigError(f"drift profile {p}: {exc}") from None
