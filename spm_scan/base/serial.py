"""Values to JSON and files to digests: the one hook, the one conversion, the one file hash.

* :func:`json_default` is the strict ``json.dumps(default=...)`` hook: numpy scalars become
  Python numbers, arrays lists, paths strings, sets sorted lists; anything else is a
  ``TypeError`` (records refuse a value they could not read back).
* :func:`json_default_or_str` is the lenient hook: the same, and ``str(obj)`` for the rest
  (configurations and results, which must always serialise).
* :func:`jsonable` turns a value into plain JSON types (dict with string keys, list, str, int,
  float, bool, None) through the lenient hook.
* :func:`sha256_file` is the hex SHA-256 of a file's bytes.
* :func:`json_text` is the one writer of the JSON a command prints (``--json``): strict JSON,
  non-finite numbers as ``null`` (``NaN`` is not JSON; ``track --json`` printed it).
* :func:`parse_json` and :func:`read_text` are the readers of JSON and text a user hands in
  (``--config``, ``--seeds``, ``--drift-profile``, sidecars, ``--can-config``): bounded, and
  every way the text can be wrong (not UTF-8, not JSON, ``NaN``, a 5,000-digit number, 50,000
  levels of nesting) is one :class:`~spm_scan.base.errors.ConfigError` naming it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from typing import Any

import numpy as np

from spm_scan.base.errors import ConfigError

__all__ = [
    "json_default",
    "json_default_or_str",
    "json_text",
    "jsonable",
    "parse_json",
    "read_text",
    "sha256_file",
]

MAX_TEXT_BYTES = 16 << 20
"""The largest text file a user hands in that is read (/dev/zero or a huge file is refused)."""


def json_default(obj: Any) -> Any:
    """``json.dumps`` hook for numpy values, paths and sets; ``TypeError`` for the rest."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def json_default_or_str(obj: Any) -> Any:
    """``json.dumps`` hook: :func:`json_default`, else ``str(obj)``."""
    try:
        return json_default(obj)
    except TypeError:
        return str(obj)


def jsonable(value: Any) -> Any:
    """``value`` in plain JSON types (what ``json.loads`` of its JSON gives).

    Tuples become lists, mapping keys strings, numpy values Python numbers and lists;
    objects JSON does not know become their ``str``.
    """
    return json.loads(json.dumps(value, default=json_default_or_str))


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of the file's bytes (read in 1 MiB chunks); ``OSError`` if unreadable."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _finite(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None`` (containers walked)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def json_text(value: Any) -> str:
    """``value`` as strict JSON, for a command's printed result: numpy values, paths and
    unknown objects converted as :func:`jsonable` does, NaN and infinities as ``null``."""
    return json.dumps(_finite(jsonable(value)), allow_nan=False)


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def parse_json(text: str, *, what: str, nan: bool = False) -> Any:
    """Parse a user's JSON strictly (no ``NaN``/``Infinity``, unless ``nan``: a file this
    program wrote with them); ConfigError naming ``what``."""
    try:
        return json.loads(text, parse_constant=None if nan else _no_constant)
    except json.JSONDecodeError as exc:
        raise ConfigError(
            f"{what}: not JSON ({exc.msg} at line {exc.lineno} column {exc.colno})"
        ) from None
    except RecursionError:
        raise ConfigError(f"{what}: not JSON this program reads (nested too deeply)") from None
    except ValueError as exc:  # a number of more than 4,300 digits, NaN
        text_ = " ".join(str(exc).split(";")[0].split())
        raise ConfigError(f"{what}: not JSON this program reads ({text_})") from None


def read_text(path: str | os.PathLike[str], *, what: str, limit: int = MAX_TEXT_BYTES) -> str:
    """A user's text file, at most ``limit`` bytes, UTF-8 (a BOM allowed); ConfigError naming
    ``what`` when it cannot be read, is larger, or is not text."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(limit + 1)
    except OSError as exc:
        raise ConfigError(
            f"{what}: cannot read {os.fspath(path)} ({exc.strerror or exc})"
        ) from None
    if len(raw) > limit:
        raise ConfigError(f"{what}: {os.fspath(path)}: larger than {limit >> 20} MiB")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{what}: {os.fspath(path)}: not a text file (byte {exc.start} is not UTF-8)"
        ) from None
