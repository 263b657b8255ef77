"""Gwyddion Simple Field ``.gsf``: read and written with no extra dependency."""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from spm_scan.base.errors import (
    TopographyError,
)
from spm_scan.base.files import atomic_path
from spm_scan.sample.readers.common import check_dims, pixel_size, unit_factor
from spm_scan.sample.topography import Topography

__all__ = [
    "write_gsf",
    "write_gsf_mask",
]

log = logging.getLogger(__name__)

GSF_MAGIC = b"Gwyddion Simple Field 1.0"
_GSF_HEADER_SCAN_BYTES = 1 << 20  # the NUL that ends a GSF header must come within 1 MiB
_GSF_STANDARD_KEYS = (
    "XRes",
    "YRes",
    "XReal",
    "YReal",
    "XOffset",
    "YOffset",
    "XYUnits",
    "ZUnits",
    "Title",
)


# --------------------------------------------------------------------------------------
# Gwyddion Simple Field (.gsf)
# --------------------------------------------------------------------------------------
def _gsf_int(path: Path, hdr: Mapping[str, str], key: str) -> int:
    if key not in hdr:
        raise TopographyError(f"{path}: GSF header has no {key} (it is mandatory)")
    try:
        v = int(hdr[key])
    except ValueError:
        raise TopographyError(
            f"{path}: GSF header {key} = {hdr[key]!r} is not an integer"
        ) from None
    return v


def _gsf_float(path: Path, hdr: Mapping[str, str], key: str) -> float | None:
    if key not in hdr:
        return None
    try:
        v = float(hdr[key])
    except ValueError:
        raise TopographyError(f"{path}: GSF header {key} = {hdr[key]!r} is not a number") from None
    if not math.isfinite(v):
        raise TopographyError(f"{path}: GSF header {key} = {hdr[key]!r} is not finite")
    return v


def read_gsf(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """Reader for Gwyddion Simple Field files (see the module docstring for units)."""
    size = path.stat().st_size
    if size == 0:
        raise TopographyError(f"{path}: file is empty")
    with path.open("rb") as f:
        head = f.read(min(size, _GSF_HEADER_SCAN_BYTES))
    first_line, _, _ = head.partition(b"\n")
    if first_line.rstrip(b"\r") != GSF_MAGIC:
        raise TopographyError(
            f"{path}: not a Gwyddion Simple Field file (the first line is not "
            f"{GSF_MAGIC.decode()!r})"
        )
    nul = head.find(b"\0")
    if nul < 0:
        if size <= _GSF_HEADER_SCAN_BYTES:
            raise TopographyError(f"{path}: GSF header is truncated (no NUL terminator)")
        raise TopographyError(
            f"{path}: GSF header has no NUL terminator within the first "
            f"{_GSF_HEADER_SCAN_BYTES} bytes"
        )
    data_start = nul + 4 - nul % 4
    raw_header = head[len(first_line) + 1 : nul]
    try:
        text = raw_header.decode("utf-8")
    except UnicodeDecodeError:
        text = raw_header.decode("latin-1")
    hdr: dict[str, str] = {}
    for lineno, line in enumerate(text.splitlines(), start=2):
        if not line.strip():
            continue
        key, eq, value = line.partition("=")
        if not eq or not key.strip():
            raise TopographyError(
                f"{path}: GSF header line {lineno} is not 'Key = Value': {line[:60]!r}"
            )
        hdr[key.strip()] = value.strip()

    nx = _gsf_int(path, hdr, "XRes")
    ny = _gsf_int(path, hdr, "YRes")
    check_dims(path, nx, ny)
    expected = nx * ny * 4
    found = size - data_start
    if found < expected:
        raise TopographyError(
            f"{path}: data is truncated: XRes*YRes = {nx}*{ny} needs {expected} bytes of "
            f"float32, the file has {max(found, 0)} after the header"
        )
    if found > expected:
        raise TopographyError(
            f"{path}: wrong sizes: XRes*YRes = {nx}*{ny} needs {expected} bytes of float32, "
            f"the file has {found} after the header"
        )
    blob = path.read_bytes()
    if len(blob) != size:
        raise TopographyError(f"{path}: file changed while being read")
    pad = blob[nul:data_start]
    if pad.strip(b"\0"):
        raise TopographyError(
            f"{path}: GSF header padding holds non-NUL bytes before the data at offset {data_start}"
        )

    assumed: list[str] = []
    xy_units = hdr.get("XYUnits")
    z_units = hdr.get("ZUnits")
    fxy = unit_factor(xy_units, what="lateral (XYUnits)", path=path, lateral=True, assumed=assumed)
    fz = unit_factor(z_units, what="height (ZUnits)", path=path, lateral=False, assumed=assumed)
    xreal = _gsf_float(path, hdr, "XReal")
    yreal = _gsf_float(path, hdr, "YReal")
    for key, v in (("XReal", xreal), ("YReal", yreal)):
        if v is not None and v <= 0:
            raise TopographyError(f"{path}: GSF header {key} = {v!r} must be > 0")
    meta: dict[str, Any] = {
        "source": str(path),
        "sha256": hashlib.sha256(blob).hexdigest(),
        "format": "gsf",
        "channel": hdr.get("Title"),
        "z_units_in_file": z_units,
        "xy_units_in_file": xy_units,
        "processing": [],
        "units_assumed": assumed,
        "pixel_size_in_file_nm": (
            None if xreal is None else xreal * fxy / nx,
            None if yreal is None else yreal * fxy / ny,
        ),
        "header": {k: v for k, v in hdr.items() if k not in _GSF_STANDARD_KEYS},
    }
    if channel is not None and channel != hdr.get("Title"):
        raise TopographyError(
            f"{path}: channel {channel!r} not found; a GSF file holds one channel: "
            f"{hdr.get('Title')!r}"
        )
    px = pixel_size(
        path,
        dx_nm=None if xreal is None else xreal * fxy / nx,
        dy_nm=None if yreal is None else yreal * fxy / ny,
        caller_nm=pixel_size_nm,
        meta=meta,
    )
    x0 = (_gsf_float(path, hdr, "XOffset") or 0.0) * fxy
    y0 = (_gsf_float(path, hdr, "YOffset") or 0.0) * fxy
    z = np.frombuffer(blob, dtype="<f4", count=nx * ny, offset=data_start).reshape(ny, nx)
    return Topography(
        height_nm=z.astype(np.float64) * fz,
        pixel_size_nm=px,
        origin_nm=(x0, y0),
        metadata=meta,
    )


def _header_value(v: Any) -> str:
    """One GSF header value: a single line without NULs."""
    s = v if isinstance(v, str) else json.dumps(v, default=str)
    return s.replace("\0", " ").replace("\r", " ").replace("\n", " ").strip()


def write_gsf(path: str | os.PathLike[str], topo: Topography) -> None:
    """Write a topography as a Gwyddion Simple Field file (heights and lengths in metres).

    The header holds ``XRes``, ``YRes``, ``XReal``, ``YReal``, ``XOffset``, ``YOffset``
    (metres, full double precision), ``XYUnits = m``, ``ZUnits = m``, ``Title`` (the
    channel, else ``Height``) and the provenance as extra keys ``spm_scan_source`` (file name
    only), ``spm_scan_sha256`` and ``spm_scan_processing`` (JSON).  Heights are stored as
    little-endian float32, row 0 first.  The file is written to a temporary name and renamed,
    so a failed write leaves no partial file.

    Parameters
    ----------
    path : str or path-like
        Destination (conventionally ending in ``.gsf``); overwritten if it exists.
    topo : Topography
        The image; heights in nm (float32 keeps ~7 significant digits).

    Raises
    ------
    TopographyError
        The file cannot be written, or a height overflows float32.
    """
    p = Path(path)
    ny, nx = topo.shape
    z_m = topo.height_nm * 1e-9
    if np.abs(z_m).max() > np.finfo(np.float32).max:
        raise TopographyError(f"{p}: heights overflow float32; cannot write GSF")
    meta = topo.metadata
    lines = _geometry_lines(nx, ny, topo.pixel_size_nm, topo.origin_nm)
    lines += ["ZUnits = m", f"Title = {_header_value(meta.get('channel') or 'Height')}"]
    _write(p, lines + _provenance_lines(meta), z_m)
    log.info("wrote %s: %dx%d px, pixel %.6g nm", p, ny, nx, topo.pixel_size_nm)


def write_gsf_mask(
    path: str | os.PathLike[str],
    mask: np.ndarray,
    *,
    pixel_size_nm: float,
    origin_nm: tuple[float, float],
    metadata: Mapping[str, Any] | None = None,
) -> None:
    """Write a validity mask as a Gwyddion Simple Field file: values 0 and 1, unitless.

    The header is :func:`write_gsf`'s without ``ZUnits`` (Gwyddion reads a GSF without
    ``ZUnits`` as a dimensionless field, and writes dimensionless fields so), with
    ``Title = Mask``, and the same geometry as the map it masks: thresholded at 0.5 in
    Gwyddion it becomes that map's mask.

    Parameters
    ----------
    path : str or path-like
        Destination (conventionally ``<map>.mask.gsf``); overwritten if it exists.
    mask : ndarray of bool, shape (ny, nx)
        True where the map is valid (row 0 first, as the map).
    pixel_size_nm, origin_nm
        The map's pixel and outer corner of pixel (0, 0), nm.
    metadata : mapping, optional
        Provenance (``source``, ``sha256``, ``processing``), as for :func:`write_gsf`.
    """
    p = Path(path)
    m = np.asarray(mask)
    if m.ndim != 2 or m.dtype != np.bool_:
        raise TopographyError(f"{p}: a mask is a 2-D boolean array, got {m.dtype} {m.shape}")
    ny, nx = m.shape
    lines = [*_geometry_lines(nx, ny, pixel_size_nm, origin_nm), "Title = Mask"]
    _write(p, lines + _provenance_lines(metadata or {}), m.astype(np.float32))
    log.info("wrote %s: %dx%d px mask, %d valid", p, ny, nx, int(m.sum()))


def _geometry_lines(
    nx: int, ny: int, pixel_size_nm: float, origin_nm: tuple[float, float]
) -> list[str]:
    x0, y0 = origin_nm
    return [
        GSF_MAGIC.decode(),
        f"XRes = {nx}",
        f"YRes = {ny}",
        f"XReal = {nx * pixel_size_nm * 1e-9!r}",
        f"YReal = {ny * pixel_size_nm * 1e-9!r}",
        f"XOffset = {x0 * 1e-9!r}",
        f"YOffset = {y0 * 1e-9!r}",
        "XYUnits = m",
    ]


def _provenance_lines(meta: Mapping[str, Any]) -> list[str]:
    lines = []
    if meta.get("source"):
        lines.append(f"spm_scan_source = {_header_value(Path(str(meta['source'])).name)}")
    if meta.get("sha256"):
        lines.append(f"spm_scan_sha256 = {_header_value(meta['sha256'])}")
    lines.append(f"spm_scan_processing = {_header_value(list(meta.get('processing', [])))}")
    return lines


def _write(p: Path, lines: list[str], values: np.ndarray) -> None:
    """The header lines, NUL padding to a multiple of 4, then ``values`` as little-endian
    float32, written to a temporary name and renamed (a failed write leaves no file)."""
    header = ("\n".join(lines) + "\n").encode("utf-8")
    header += b"\0" * (4 - len(header) % 4)
    data = np.ascontiguousarray(values, dtype="<f4").tobytes()
    with atomic_path(p, what="GSF", error=TopographyError) as tmp, tmp.open("wb") as f:
        f.write(header)
        f.write(data)
