"""Nanonis ``.sxm`` scans through nanonispy2: channel selection, backward channels and
``SCAN_DIR = up`` frames put in the project's frame (Gwyddion's).
"""

from __future__ import annotations

import hashlib
import logging
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from spm_scan.base.errors import TopographyError
from spm_scan.sample.readers.common import (
    check_dims,
    detail,
    finish,
    lib_version,
    not_found,
    orientation,
    read_blob,
    require,
    z_factor,
)
from spm_scan.sample.topography import Topography

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------
# Nanonis .sxm (nanonispy2)
# --------------------------------------------------------------------------------------
_SXM_MAGIC = b":NANONIS_VERSION:"
_SXM_END_TAG = b":SCANIT_END:"
_SXM_HEADER_SCAN_BYTES = 16 << 20  # the header must end within 16 MiB
_SXM_TYPES = {"FLOAT": ("float 32", 4), "DOUBLE": ("float 64", 8)}
_SXM_ORDER = {"MSBFIRST": "big endian", "LSBFIRST": "little endian"}
_DIRECTION_SUFFIXES = (("_backward", "backward"), ("_forward", "forward"))


def _sxm_channel(path: Path, names: list[str], channel: str | None) -> tuple[str, str, list[str]]:
    """``(name, direction, selectors)`` for the requested channel (default ``Z`` forward)."""
    selectors = [s for n in names for s in (n, f"{n}_backward")]
    if channel is None:
        return ("Z" if "Z" in names else names[0]), "forward", selectors
    want = channel.strip()
    if want in names:
        return want, "forward", selectors
    direction = "forward"
    for suffix, d in _DIRECTION_SUFFIXES:
        if want.lower().endswith(suffix):
            want, direction = want[: -len(suffix)], d
            break

    def norm(s: str) -> str:
        return s.strip().lower().replace(" ", "_")

    match = [n for n in names if n == want] or [n for n in names if norm(n) == norm(want)]
    if not match:
        raise not_found(path, channel, selectors)
    return match[0], direction, selectors


def read_sxm(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """Reader for Nanonis ``.sxm`` scans (``nanonispy2``; see the module docstring).

    ``channel`` is a name from the header's DATA_INFO table (``Z``, ``Current``,
    ``Frequency_Shift``; case and ``_``/space are forgiven), forward by default; append
    ``_backward`` (or ``_forward``) for a direction: ``channel="Z_backward"``.
    """
    nread = require("nanonispy2.read", "nanonispy2", path, "Nanonis .sxm")
    blob = read_blob(path)
    if not blob.startswith(_SXM_MAGIC):
        raise TopographyError(
            f"{path}: not a Nanonis .sxm file (it does not start with {_SXM_MAGIC.decode()!r})"
        )
    end = blob.find(_SXM_END_TAG, 0, _SXM_HEADER_SCAN_BYTES)
    if end < 0:
        raise TopographyError(f"{path}: Nanonis header is truncated (no :SCANIT_END: tag)")
    eol = blob.find(b"\n", end)
    # nanonispy2 takes the data to start 4 bytes after the :SCANIT_END: line ("\n\n\x1a\x04")
    data_start = eol + 1 + 4
    if eol < 0 or blob[data_start - 2 : data_start] != b"\x1a\x04":
        raise TopographyError(
            f"{path}: Nanonis header is truncated or malformed (no data start marker "
            "\\x1a\\x04 right after the :SCANIT_END: line)"
        )
    if path.suffix != ".sxm":
        raise TopographyError(
            f"{path}: nanonispy2 reads only names ending in lower-case '.sxm'; rename the file"
        )

    class _HeaderOnly(nread.Scan):  # type: ignore[name-defined]
        """nanonispy2's Scan without the data load: the header is checked first."""

        def _load_data(self) -> dict[str, Any]:
            return {}

    def lib_error(exc: Exception, what: str) -> TopographyError:
        return TopographyError(
            f"{path}: {what} (nanonispy2 failed with {type(exc).__name__}{detail(exc)})"
        )

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            hdr = _HeaderOnly(str(path)).header
        except Exception as exc:
            raise lib_error(exc, "not a readable Nanonis .sxm header") from None
    for w in caught:
        log.warning("%s: nanonispy2: %s", path.name, w.message)
    try:
        nx, ny = (int(v) for v in hdr["scan_pixels"])
        width_m, height_m = (float(v) for v in hdr["scan_range"])
        cx_m, cy_m = (float(v) for v in hdr["scan_offset"])
        angle = float(str(hdr.get("scan_angle", "0")).split()[0])
        scan_dir = str(hdr.get("scan_dir", "")).strip().lower()
        kind = str(hdr["scanit_type"]).split()
        info = hdr["data_info"]
        names = [str(n) for n in info["Name"]]
        units = [str(u) for u in info["Unit"]]
        dirs = [str(d).strip().lower() for d in info["Direction"]]
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise TopographyError(
            f"{path}: Nanonis header lacks or garbles a mandatory entry "
            f"(SCAN_PIXELS, SCAN_RANGE, SCAN_OFFSET, SCANIT_TYPE, DATA_INFO): {exc!r}"
        ) from None
    check_dims(path, nx, ny)
    if not names or not (len(names) == len(units) == len(dirs)):
        raise TopographyError(f"{path}: Nanonis DATA_INFO table lists no usable channel")
    for name, v in (("SCAN_RANGE x", width_m), ("SCAN_RANGE y", height_m)):
        if not (math.isfinite(v) and v > 0):
            raise TopographyError(f"{path}: Nanonis header {name} = {v!r} must be > 0")
    if not all(math.isfinite(v) for v in (cx_m, cy_m, angle)):
        raise TopographyError(f"{path}: Nanonis SCAN_OFFSET or SCAN_ANGLE is not finite")
    if len(kind) != 2 or kind[0] not in _SXM_TYPES or kind[1] not in _SXM_ORDER:
        raise TopographyError(
            f"{path}: unsupported Nanonis SCANIT_TYPE {' '.join(kind)!r} "
            "(expected FLOAT or DOUBLE, MSBFIRST or LSBFIRST)"
        )
    type_name, itemsize = _SXM_TYPES[kind[0]]
    data_format = f"{_SXM_ORDER[kind[1]]} {type_name}"
    if any(d != "both" for d in dirs):
        raise TopographyError(
            f"{path}: channels recorded in one direction only "
            f"({', '.join(n for n, d in zip(names, dirs, strict=True) if d != 'both')}) "
            "are not supported: nanonispy2 reads files whose channels are all recorded "
            "forward and backward"
        )
    expected = len(names) * 2 * nx * ny * itemsize
    found = len(blob) - data_start
    if found != expected:
        what = "data is truncated" if found < expected else "wrong sizes"
        raise TopographyError(
            f"{path}: {what}: {len(names)} channels x 2 directions x {ny}x{nx} pixels need "
            f"{expected} bytes, the file has {max(found, 0)} after the header"
        )
    name, direction, selectors = _sxm_channel(path, names, channel)
    if channel is None:
        log.info("%s: reading channel %r forward (of %s)", path.name, name, selectors)
    try:
        scan = nread.Scan(str(path), data_format=data_format)
        raw = np.asarray(scan.signals[name][direction], dtype=np.float64)
    except Exception as exc:
        raise lib_error(exc, "cannot read the scan data") from None
    if raw.shape != (ny, nx):
        raise TopographyError(
            f"{path}: channel {name!r} has shape {raw.shape}, expected {(ny, nx)}"
        )
    flip_cols = direction == "backward"
    if scan_dir not in ("up", "down"):
        log.warning("%s: SCAN_DIR is %r, not up/down: rows kept in file order", path.name, scan_dir)
    # Gwyddion's frame: its Nanonis import mirrors backward channels left-right and SCAN_DIR=up
    # frames top-bottom (the line scanned last, at the top of the frame, becomes row 0)
    flip_rows = scan_dir == "up"
    z = raw[:, ::-1] if flip_cols else raw
    z = z[::-1, :] if flip_rows else z
    unit = units[names.index(name)]
    assumed: list[str] = []
    fz, is_length = z_factor(
        unit, path=path, what=f"channel {name!r}", empty_means_metres=False, assumed=assumed
    )
    w_nm, h_nm = width_m * 1e9, height_m * 1e9
    if angle != 0.0:
        log.warning(
            "%s: the scan frame is rotated by %g deg: coordinates are the frame's own axes, "
            "origin relative to the frame centre",
            path.name,
            angle,
        )
        origin = (-w_nm / 2, -h_nm / 2)
    else:
        origin = (cx_m * 1e9 - w_nm / 2, cy_m * 1e9 - h_nm / 2)
    selector = name if direction == "forward" else f"{name}_backward"
    meta: dict[str, Any] = {
        "source": str(path),
        "sha256": hashlib.sha256(blob).hexdigest(),
        "format": "sxm",
        "channel": selector,
        "direction": direction,
        "channels_in_file": selectors,
        "z_units_in_file": unit,
        "xy_units_in_file": "m",
        "processing": [],
        "units_assumed": assumed,
        "height_is_length": is_length,
        "scan_dir": scan_dir,
        "scan_angle_deg": angle,
        "orientation": orientation(
            flipped_rows=flip_rows,
            flipped_cols=flip_cols,
            note=(
                "lines stored in acquisition order: backward channels mirrored left-right, "
                "SCAN_DIR=up frames top-bottom (row 0 = the frame's top line), as Gwyddion "
                "reads them; y = SCAN_OFFSET y - height/2 at row 0, increasing down the rows"
            ),
        ),
        "reader": lib_version("nanonispy2"),
        "header": {
            k: str(hdr[k]).strip()
            for k in ("rec_date", "rec_time", "bias", "scan_time", "comment", "scan_file")
            if k in hdr
        },
    }
    return finish(
        path,
        z=z,
        fz=fz,
        dx_nm=w_nm / nx,
        dy_nm=h_nm / ny,
        caller_nm=pixel_size_nm,
        origin_nm=origin,
        meta=meta,
    )
