"""``.npy``: a 2-D numpy array of heights in nm, with the pixel size from the caller or a JSON
sidecar ``<stem>.json``.
"""

from __future__ import annotations

import hashlib
import io
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spm_scan.base.errors import (
    SpmScanError,
    TopographyError,
    check_positive,
)
from spm_scan.base.serial import parse_json, read_text
from spm_scan.sample.readers.common import check_dims, pixel_size, sha256_file, unit_factor
from spm_scan.sample.topography import Topography

__all__ = [
    "parse_sidecar",
]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------
# numpy (.npy) with an optional JSON sidecar
# --------------------------------------------------------------------------------------
def _npy_header(path: Path) -> tuple[tuple[int, ...], np.dtype[Any], int]:
    """``(shape, dtype, data offset)`` of an .npy file, read without loading the data."""
    fmt = np.lib.format
    with path.open("rb") as f:
        try:
            version = fmt.read_magic(f)
            if version == (1, 0):
                shape, _, dtype = fmt.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, _, dtype = fmt.read_array_header_2_0(f)
            else:
                raise TopographyError(f"{path}: unsupported .npy format version {version}")
        except TopographyError:
            raise
        except Exception as exc:
            raise TopographyError(f"{path}: not a valid .npy file ({exc})") from None
        return tuple(int(s) for s in shape), dtype, f.tell()


def read_sidecar(path: Path, sidecar: Path) -> dict[str, Any]:
    what = f"{path}: its sidecar {sidecar.name}"
    try:
        doc = parse_json(read_text(sidecar, what=what, limit=1 << 20), what=what)
    except SpmScanError as exc:
        raise TopographyError(str(exc)) from None
    if not isinstance(doc, dict):
        raise TopographyError(f"{path}: sidecar {sidecar.name} must hold a JSON object")
    return doc


@dataclass(frozen=True)
class Sidecar:
    """The validated keys of a JSON sidecar (``<stem>.json``) beside a raw image file."""

    pixel_size_nm: float | None
    origin_nm: tuple[float, float] | None
    z_units: str | None
    channel: str | None
    description: str | None


SIDECAR_KEYS = ("pixel_size_nm", "origin_nm", "z_units", "channel", "description")


def parse_sidecar(path: Path, sidecar: Path, side: Mapping[str, Any]) -> Sidecar:
    """Validate a sidecar's keys; errors name the image file, the sidecar and the key."""
    extra = sorted(set(side) - set(SIDECAR_KEYS))
    if extra:
        log.warning("%s: ignoring unknown sidecar keys %s", sidecar.name, extra)
    px = None
    if "pixel_size_nm" in side:
        v = side["pixel_size_nm"]
        try:
            if isinstance(v, bool) or not isinstance(v, int | float):  # true, "1.0": not a size
                raise TopographyError(f"pixel_size_nm: expected a number in nm, got {v!r}")
            px = check_positive("pixel_size_nm", v)
        except SpmScanError as exc:
            raise TopographyError(f"{path}: sidecar {sidecar.name}: {exc}") from None
    origin = None
    if "origin_nm" in side:
        o = side["origin_nm"]
        ok = isinstance(o, list | tuple) and len(o) == 2
        ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) for v in o)
        if not ok or not all(math.isfinite(v) for v in o):
            raise TopographyError(
                f"{path}: sidecar {sidecar.name}: origin_nm: expected [x0, y0] in nm, got {o!r}"
            )
        origin = (float(o[0]), float(o[1]))
    zu = None
    if "z_units" in side:
        zu = side["z_units"]
        if not isinstance(zu, str):
            raise TopographyError(
                f"{path}: sidecar {sidecar.name}: z_units: expected a string, got {zu!r}"
            )
    return Sidecar(
        pixel_size_nm=px,
        origin_nm=origin,
        z_units=zu,
        channel=str(side["channel"]) if "channel" in side else None,
        description=str(side["description"]) if "description" in side else None,
    )


def read_npy(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """Reader for ``.npy`` height arrays (nm, unless the sidecar's ``z_units`` says otherwise).

    The pixel size comes from the caller or from a JSON sidecar ``<stem>.json`` beside the
    file with keys ``pixel_size_nm`` (required), ``origin_nm`` (``[x0, y0]``), ``z_units``
    (default ``"nm"``), ``channel`` and ``description``.
    """
    size = path.stat().st_size
    if size == 0:
        raise TopographyError(f"{path}: file is empty")
    shape, dtype, offset = _npy_header(path)
    if dtype.hasobject:
        raise TopographyError(f"{path}: array holds Python objects; expected real numbers")
    if dtype.kind not in "iuf":
        raise TopographyError(f"{path}: array dtype {dtype} is not real numbers")
    if len(shape) != 2:
        raise TopographyError(
            f"{path}: expected a 2-D (ny, nx) array, got {len(shape)}-D shape {shape}"
        )
    ny, nx = shape
    check_dims(path, nx, ny)
    expected = offset + nx * ny * dtype.itemsize
    if size < expected:
        raise TopographyError(
            f"{path}: data is truncated: shape {shape} of {dtype} needs {expected} bytes, "
            f"the file has {size}"
        )
    blob = path.read_bytes()
    try:
        arr = np.load(io.BytesIO(blob), allow_pickle=False)
    except Exception as exc:
        raise TopographyError(f"{path}: cannot load the array: {exc}") from None

    sidecar = path.with_suffix(".json")
    side: dict[str, Any] = read_sidecar(path, sidecar) if sidecar.is_file() else {}
    meta: dict[str, Any] = {
        "source": str(path),
        "sha256": hashlib.sha256(blob).hexdigest(),
        "format": "npy",
        "channel": None,
        "z_units_in_file": "nm",
        "xy_units_in_file": "nm",
        "processing": [],
    }
    side_px = None
    x0 = y0 = 0.0
    fz = 1.0
    if side:
        meta["sidecar"] = str(sidecar)
        meta["sidecar_sha256"] = sha256_file(sidecar)
        sc = parse_sidecar(path, sidecar, side)
        side_px = sc.pixel_size_nm
        if sc.origin_nm is not None:
            x0, y0 = sc.origin_nm
        if sc.z_units is not None:
            zu = sc.z_units
            fz = unit_factor(zu, what="height (z_units)", path=path, lateral=False, assumed=[])
            meta["z_units_in_file"] = zu
        if sc.channel is not None:
            meta["channel"] = sc.channel
        if sc.description is not None:
            meta["description"] = sc.description
    if channel is not None and channel != meta["channel"]:
        raise TopographyError(
            f"{path}: channel {channel!r} not found; a .npy file holds one channel: "
            f"{meta['channel']!r}"
        )
    if pixel_size_nm is None and side_px is None:
        raise TopographyError(
            f"{path}: no pixel size: pass pixel_size_nm=... (--pixel-size-nm) or write a "
            f'sidecar {sidecar.name} beside it holding {{"pixel_size_nm": <nm>}}'
        )
    px = pixel_size(path, dx_nm=side_px, dy_nm=side_px, caller_nm=pixel_size_nm, meta=meta)
    if pixel_size_nm is None:
        meta["pixel_size_source"] = "sidecar"
    return Topography(
        height_nm=np.asarray(arr, dtype=np.float64) * fz,
        pixel_size_nm=px,
        origin_nm=(x0, y0),
        metadata=meta,
    )
