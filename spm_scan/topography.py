"""Topography images: load measured SPM height maps into one in-memory type.

A :class:`Topography` is a 2-D height map in nm on square pixels, with the provenance of the
file it came from.  :func:`load_topography` picks a reader by the file's suffix from a small
registry (:func:`register_reader`, :func:`supported_suffixes`); built in are

* ``.gsf`` -- Gwyddion Simple Field, read and written (:func:`write_gsf`) with no extra
  dependency;
* ``.npy`` -- a 2-D numpy array of heights in nm, with the pixel size from the caller or a
  JSON sidecar ``<stem>.json``;
* ``.gwy`` -- Gwyddion's native container, through the optional ``gwyfile`` library
  (``pip install spm-scan[formats]``).

Every problem with a file -- missing, empty, truncated, wrong sizes, non-finite heights, no
pixel size, too small for a bicubic surface, unknown units -- raises
:class:`~spm_scan.errors.TopographyError` whose message names the file and the problem.

Coordinates follow the project convention (see :func:`spm_scan.surface.pixel_to_xy`, the one
place where pixels become nm): pixel ``(i, j)`` has its centre at
``x = x0 + (j + 0.5) * px``, ``y = y0 + (i + 0.5) * px``; row 0 is the first row stored in
the file and has the smallest ``y`` for the built-in readers; native readers
(:mod:`spm_scan.formats`) flip or mirror where a format stores lines in acquisition order
(Nanonis ``SCAN_DIR = down`` frames, backward channels), so that row 0 means the same for
every format.

Units.  Heights and lengths are converted to nm on reading.  Length units accepted (case
sensitive, as written by SPM software): ``m`` with any SI prefix (``km`` ... ``qm``; micro as
``u``, ``µ`` or ``μ``), ``Å``/``Angstrom`` and, for lateral units only, ``A`` (as a height
unit ``A`` is Gwyddion's spelling of ampere -- a current channel -- and is rejected).  When a
GSF or GWY file gives no unit, metres are assumed (the SI base unit SPM software writes;
Gwyddion itself would call the field unitless); the assumption is logged and recorded in
``metadata["units_assumed"]``.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import logging
import math
import os
import re
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Protocol

import numpy as np

from spm_scan.errors import (
    FormatNotSupportedError,
    SpmScanError,
    TopographyError,
    check_positive,
)
from spm_scan.surface import pixel_to_xy

__all__ = [
    "MAX_PIXELS",
    "MIN_SIDE_PX",
    "Reader",
    "Topography",
    "length_unit_to_nm",
    "load_topography",
    "parse_sidecar",
    "register_reader",
    "supported_suffixes",
    "write_gsf",
]

log = logging.getLogger(__name__)

#: Largest image accepted, in pixels (``nx * ny``); guards against absurd header values.
MAX_PIXELS = 2**26
#: Smallest side accepted, in pixels: a bicubic spline surface needs at least 4x4 pixels.
MIN_SIDE_PX = 4
#: Relative tolerance between the x and y pixel sizes for pixels to count as square.
SQUARE_RTOL = 1e-6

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
# units
# --------------------------------------------------------------------------------------
_SI_PREFIX_EXP = {
    "Q": 30, "R": 27, "Y": 24, "Z": 21, "E": 18, "P": 15, "T": 12, "G": 9, "M": 6, "k": 3,
    "h": 2, "da": 1, "": 0, "d": -1, "c": -2, "m": -3, "u": -6, "\u00b5": -6, "\u03bc": -6,
    "n": -9, "p": -12, "f": -15, "a": -18, "z": -21, "y": -24, "r": -27, "q": -30,
}  # fmt: skip
_ANGSTROM_NAMES = ("\u00c5", "\u212b", "Angstrom", "angstrom", "Ang", "AA")


def length_unit_to_nm(unit: str, *, lateral: bool = False) -> float | None:
    """Factor that converts a length in ``unit`` to nm, or ``None`` if it is not a length.

    Parameters
    ----------
    unit : str
        Unit string as written in the file, e.g. ``"m"``, ``"nm"``, ``"µm"``, ``"Å"``.
        Surrounding whitespace is ignored.
    lateral : bool
        Accept a bare ``"A"`` as ångström (sensible for lateral sizes only; as a height
        unit ``"A"`` is ampere).

    Returns
    -------
    float or None
        nm per ``unit`` (``1e9`` for ``"m"``), ``None`` for anything that is not a length.
    """
    u = unit.strip()
    if u in _ANGSTROM_NAMES or (lateral and u == "A"):
        return 0.1
    if u.endswith("m"):
        exp = _SI_PREFIX_EXP.get(u[:-1])
        if exp is not None:
            return 10.0 ** (exp + 9)
    for tail in ("metre", "meter", "metres", "meters"):
        if u.endswith(tail):
            exp = _SI_PREFIX_EXP.get(u[: -len(tail)])
            if exp is not None:
                return 10.0 ** (exp + 9)
    return None


def _unit_factor(
    unit: str | None, *, what: str, path: Path, lateral: bool, assumed: list[str]
) -> float:
    """nm per file unit; ``None``/empty means metres (assumed, logged and recorded)."""
    if unit is None or not unit.strip():
        log.warning("%s: no %s unit in the file; assuming metres", path.name, what)
        assumed.append(f"{what}: m")
        return 1e9
    f = length_unit_to_nm(unit, lateral=lateral)
    if f is None:
        hint = ""
        if not lateral and unit.strip() == "A":
            hint = " ('A' is ampere: this looks like a current channel; write 'Å' for ångström)"
        raise TopographyError(
            f"{path}: unknown {what} unit {unit!r}: expected a length such as m, mm, µm, nm, "
            f"pm or Å{hint}"
        )
    return f


# --------------------------------------------------------------------------------------
# the Topography object
# --------------------------------------------------------------------------------------
def _validate_height(h: Any, name: str) -> np.ndarray:
    """Return ``h`` as a new read-only C-contiguous float64 ``(ny, nx)`` array, or raise."""
    try:
        a = np.asarray(h)
    except Exception as exc:  # an object numpy cannot turn into an array
        raise TopographyError(f"{name}: heights are not an array ({exc})") from None
    if a.dtype.kind not in "iuf":
        raise TopographyError(f"{name}: heights must be real numbers, got dtype {a.dtype}")
    if a.ndim != 2:
        raise TopographyError(
            f"{name}: heights must be a 2-D (ny, nx) array, got {a.ndim}-D shape {a.shape}"
        )
    ny, nx = a.shape
    if ny < MIN_SIDE_PX or nx < MIN_SIDE_PX:
        raise TopographyError(
            f"{name}: image is {ny}x{nx} pixels; a cubic spline surface needs at least "
            f"{MIN_SIDE_PX}x{MIN_SIDE_PX}"
        )
    if a.size > MAX_PIXELS:
        raise TopographyError(
            f"{name}: image is {ny}x{nx} = {a.size} pixels, more than the limit {MAX_PIXELS}"
        )
    out = np.array(a, dtype=np.float64, order="C", copy=True)
    bad = ~np.isfinite(out)
    if bad.any():
        n_nan = int(np.isnan(out).sum())
        n_inf = int(bad.sum()) - n_nan
        raise TopographyError(
            f"{name}: {int(bad.sum())} of {out.size} height values are not finite "
            f"({n_nan} NaN, {n_inf} inf); fill or crop them first"
        )
    out.setflags(write=False)
    return out


@dataclass(frozen=True, kw_only=True, eq=False)
class Topography:
    """A height map in nm on square pixels, with its provenance.

    Attributes
    ----------
    height_nm : ndarray, shape (ny, nx), float64
        Heights in nm, finite, at least 4x4.  Row 0 is the first row in the file and has the
        smallest y.  Stored as a read-only copy.
    pixel_size_nm : float
        Side of a (square) pixel, nm.
    origin_nm : tuple of float
        ``(x0, y0)`` in nm: the corner of the image, so that pixel ``(i, j)`` has its centre
        at ``x0 + (j + 0.5) * px``, ``y0 + (i + 0.5) * px``.
    metadata : Mapping
        Read-only.  Loaded files fill at least ``source`` (path, str), ``sha256`` (of the file
        bytes), ``format``, ``channel``, ``z_units_in_file``, ``xy_units_in_file`` and
        ``processing`` (list of dicts, one per preprocessing step, in order).  ``processing``
        is always present (empty if none is given).
    """

    height_nm: np.ndarray
    pixel_size_nm: float
    origin_nm: tuple[float, float] = (0.0, 0.0)
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        meta = dict(self.metadata)
        name = str(meta.get("source", "topography"))
        h = _validate_height(self.height_nm, name)
        try:
            px = check_positive("pixel_size_nm", self.pixel_size_nm)
        except SpmScanError as exc:
            raise TopographyError(f"{name}: {exc}") from None
        try:
            x0, y0 = (float(v) for v in self.origin_nm)
        except (TypeError, ValueError):
            raise TopographyError(
                f"{name}: origin_nm: expected (x0, y0) in nm, got {self.origin_nm!r}"
            ) from None
        if not (math.isfinite(x0) and math.isfinite(y0)):
            raise TopographyError(f"{name}: origin_nm: expected finite numbers, got {(x0, y0)}")
        meta["processing"] = [dict(s) for s in meta.get("processing", [])]
        object.__setattr__(self, "height_nm", h)
        object.__setattr__(self, "pixel_size_nm", px)
        object.__setattr__(self, "origin_nm", (x0, y0))
        object.__setattr__(self, "metadata", MappingProxyType(meta))

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)`` in pixels."""
        ny, nx = self.height_nm.shape
        return int(ny), int(nx)

    @property
    def extent_nm(self) -> tuple[float, float, float, float]:
        """``(x0, x1, y0, y1)`` of the image rectangle (outer pixel edges), nm."""
        ny, nx = self.shape
        xa, ya = pixel_to_xy(-0.5, -0.5, self.pixel_size_nm, self.origin_nm)
        xb, yb = pixel_to_xy(ny - 0.5, nx - 0.5, self.pixel_size_nm, self.origin_nm)
        return float(xa), float(xb), float(ya), float(yb)

    @property
    def size_nm(self) -> tuple[float, float]:
        """``(width, height)`` of the image rectangle, nm: ``(nx * px, ny * px)``."""
        x0, x1, y0, y1 = self.extent_nm
        return x1 - x0, y1 - y0

    def with_height(self, new_height: np.ndarray, step: Mapping[str, Any]) -> Topography:
        """A new topography on the same pixel grid, with ``step`` appended to the history.

        Parameters
        ----------
        new_height : ndarray, shape (ny, nx)
            The processed heights, nm; same shape as :attr:`height_nm`.
        step : Mapping
            Description of the processing step (by convention ``{"step": name, **params}``);
            copied and appended to ``metadata["processing"]``.

        Returns
        -------
        Topography
            A new object; this one is unchanged.
        """
        if not isinstance(step, Mapping):
            raise TypeError(f"step: expected a mapping describing the step, got {step!r}")
        if np.shape(new_height) != self.shape:
            raise TopographyError(
                f"{self.metadata.get('source', 'topography')}: with_height: expected shape "
                f"{self.shape}, got {np.shape(new_height)}"
            )
        meta = dict(self.metadata)
        meta["processing"] = [*self.metadata["processing"], copy.deepcopy(dict(step))]
        return Topography(
            height_nm=new_height,
            pixel_size_nm=self.pixel_size_nm,
            origin_nm=self.origin_nm,
            metadata=meta,
        )

    def __repr__(self) -> str:
        ny, nx = self.shape
        return (
            f"Topography({ny}x{nx} px, pixel {self.pixel_size_nm:g} nm, origin "
            f"{self.origin_nm}, source={self.metadata.get('source')!r}, "
            f"steps={len(self.metadata['processing'])})"
        )


# --------------------------------------------------------------------------------------
# registry and the front door
# --------------------------------------------------------------------------------------
class Reader(Protocol):
    """A file reader: ``reader(path, *, pixel_size_nm, channel) -> Topography``."""

    def __call__(
        self, path: Path, *, pixel_size_nm: float | None, channel: str | None
    ) -> Topography: ...


_READERS: dict[str, Callable[..., Topography]] = {}


def _norm_suffix(suffix: str) -> str:
    s = str(suffix).strip().lower()
    if not s or s == ".":
        raise ValueError(f"suffix: expected a file suffix such as '.gsf', got {suffix!r}")
    return s if s.startswith(".") else "." + s


def register_reader(suffix: str, reader: Callable[..., Topography]) -> None:
    """Register (or replace) the reader used for files ending in ``suffix``.

    Parameters
    ----------
    suffix : str
        File suffix, case-insensitive, with or without the dot (``".gsf"`` or ``"gsf"``).
    reader : callable
        ``reader(path: Path, *, pixel_size_nm: float | None, channel: str | None)``
        returning a :class:`Topography`.
    """
    if not callable(reader):
        raise TypeError(f"reader: expected a callable, got {reader!r}")
    _READERS[_norm_suffix(suffix)] = reader


def supported_suffixes() -> list[str]:
    """Registered suffixes, lower case with the dot, sorted (e.g. ``['.gsf', '.gwy', '.npy']``)."""
    return sorted(_READERS)


_REQUIRED_META = ("source", "sha256", "format", "channel", "z_units_in_file", "xy_units_in_file")


def load_topography(
    path: str | os.PathLike[str],
    *,
    pixel_size_nm: float | None = None,
    channel: str | None = None,
) -> Topography:
    """Read a topography image from a file, heights and lengths in nm.

    Parameters
    ----------
    path : str or path-like
        The file; its (case-insensitive) suffix selects the reader.
    pixel_size_nm : float, optional
        Pixel size in nm.  Required where the file stores none (``.npy`` without sidecar);
        where the file has one, this value overrides it (logged, and recorded as
        ``metadata["pixel_size_source"] = "caller"``).
    channel : str, optional
        Channel (data field title) to read from multi-channel files; default: the first
        whose title contains "height", else the first.

    Returns
    -------
    Topography

    Raises
    ------
    TopographyError
        The file is missing or unusable; the message names the file and the problem.
    FormatNotSupportedError
        No reader for the suffix (the message lists the supported ones), or the reader's
        optional dependency is not installed.
    ConfigError
        ``pixel_size_nm`` is not a finite positive number.
    """
    p = Path(path)
    if pixel_size_nm is not None:
        pixel_size_nm = check_positive("pixel_size_nm", pixel_size_nm)
    if not p.exists():
        raise TopographyError(f"{p}: file not found")
    if not p.is_file():
        raise TopographyError(f"{p}: not a regular file")
    suffix = p.suffix.lower()
    reader = _READERS.get(suffix)
    if reader is None:
        raise FormatNotSupportedError(
            f"{p}: no reader for suffix {p.suffix or '(none)'!r}; supported: "
            f"{', '.join(supported_suffixes())}"
        )
    try:
        topo = reader(p, pixel_size_nm=pixel_size_nm, channel=channel)
    except SpmScanError:
        raise
    except Exception as exc:  # a reader's bug or a library's surprise: never leak it raw
        raise TopographyError(f"{p}: cannot read: {type(exc).__name__}: {exc}") from exc
    if not isinstance(topo, Topography):
        raise TopographyError(
            f"{p}: the reader for {suffix!r} returned {type(topo).__name__}, not a Topography"
        )
    missing = [k for k in _REQUIRED_META if k not in topo.metadata]
    if missing:  # a third-party reader that left provenance out: fill it in
        meta = dict(topo.metadata)
        meta.setdefault("source", str(p))
        meta.setdefault("sha256", _sha256_file(p))
        meta.setdefault("format", suffix.lstrip("."))
        for k in ("channel", "z_units_in_file", "xy_units_in_file"):
            meta.setdefault(k, None)
        topo = Topography(
            height_nm=topo.height_nm,
            pixel_size_nm=topo.pixel_size_nm,
            origin_nm=topo.origin_nm,
            metadata=meta,
        )
    ny, nx = topo.shape
    log.info(
        "loaded %s: %dx%d px, pixel %.6g nm, heights %.6g..%.6g nm",
        p.name,
        ny,
        nx,
        topo.pixel_size_nm,
        float(topo.height_nm.min()),
        float(topo.height_nm.max()),
    )
    return topo


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _pixel_size(
    path: Path,
    *,
    dx_nm: float | None,
    dy_nm: float | None,
    caller_nm: float | None,
    meta: dict[str, Any],
) -> float:
    """Choose the pixel size: the caller's, else the file's (which must be square)."""
    if caller_nm is not None:
        if dx_nm is not None and not math.isclose(dx_nm, caller_nm, rel_tol=SQUARE_RTOL):
            log.warning(
                "%s: using pixel_size_nm=%g given by the caller instead of the file's %g nm",
                path.name,
                caller_nm,
                dx_nm,
            )
        meta["pixel_size_source"] = "caller"
        return caller_nm
    if dx_nm is None or dy_nm is None:
        raise TopographyError(
            f"{path}: no pixel size in the file; pass pixel_size_nm=... "
            "(on the command line: --pixel-size-nm)"
        )
    if not math.isclose(dx_nm, dy_nm, rel_tol=SQUARE_RTOL):
        raise TopographyError(
            f"{path}: pixels are not square ({dx_nm:.6g} nm in x, {dy_nm:.6g} nm in y); "
            "resample the image to square pixels first (e.g. in Gwyddion) or pass "
            "pixel_size_nm to override"
        )
    meta["pixel_size_source"] = "file"
    return dx_nm


def _check_dims(path: Path, nx: int, ny: int) -> None:
    if nx < 1 or ny < 1:
        raise TopographyError(f"{path}: image size {ny}x{nx} pixels is not positive")
    if nx * ny > MAX_PIXELS:
        raise TopographyError(
            f"{path}: image size {ny}x{nx} = {nx * ny} pixels exceeds the limit {MAX_PIXELS}"
        )
    if nx < MIN_SIDE_PX or ny < MIN_SIDE_PX:
        raise TopographyError(
            f"{path}: image is {ny}x{nx} pixels; a cubic spline surface needs at least "
            f"{MIN_SIDE_PX}x{MIN_SIDE_PX}"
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


def _read_gsf(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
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
    _check_dims(path, nx, ny)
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
    fxy = _unit_factor(xy_units, what="lateral (XYUnits)", path=path, lateral=True, assumed=assumed)
    fz = _unit_factor(z_units, what="height (ZUnits)", path=path, lateral=False, assumed=assumed)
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
    px = _pixel_size(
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
    x0, y0 = topo.origin_nm
    lines = [
        GSF_MAGIC.decode(),
        f"XRes = {nx}",
        f"YRes = {ny}",
        f"XReal = {nx * topo.pixel_size_nm * 1e-9!r}",
        f"YReal = {ny * topo.pixel_size_nm * 1e-9!r}",
        f"XOffset = {x0 * 1e-9!r}",
        f"YOffset = {y0 * 1e-9!r}",
        "XYUnits = m",
        "ZUnits = m",
        f"Title = {_header_value(meta.get('channel') or 'Height')}",
    ]
    if meta.get("source"):
        lines.append(f"spm_scan_source = {_header_value(Path(str(meta['source'])).name)}")
    if meta.get("sha256"):
        lines.append(f"spm_scan_sha256 = {_header_value(meta['sha256'])}")
    lines.append(f"spm_scan_processing = {_header_value(list(meta['processing']))}")
    header = ("\n".join(lines) + "\n").encode("utf-8")
    header += b"\0" * (4 - len(header) % 4)
    data = np.ascontiguousarray(z_m, dtype="<f4").tobytes()
    # a unique temporary name beside the target (created with the umask's permissions)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp")
    done = False
    try:
        with tmp.open("xb") as f:
            f.write(header)
            f.write(data)
        os.replace(tmp, p)
        done = True
    except OSError as exc:
        raise TopographyError(f"{p}: cannot write GSF: {exc}") from exc
    finally:
        if not done:
            tmp.unlink(missing_ok=True)
    log.info("wrote %s: %dx%d px, pixel %.6g nm", p, ny, nx, topo.pixel_size_nm)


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


def _read_sidecar(path: Path, sidecar: Path) -> dict[str, Any]:
    try:
        doc = json.loads(sidecar.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TopographyError(f"{path}: cannot read its sidecar {sidecar.name}: {exc}") from None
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
        try:
            px = check_positive("pixel_size_nm", side["pixel_size_nm"])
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


def _read_npy(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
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
    _check_dims(path, nx, ny)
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
    side: dict[str, Any] = _read_sidecar(path, sidecar) if sidecar.is_file() else {}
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
        meta["sidecar_sha256"] = _sha256_file(sidecar)
        sc = parse_sidecar(path, sidecar, side)
        side_px = sc.pixel_size_nm
        if sc.origin_nm is not None:
            x0, y0 = sc.origin_nm
        if sc.z_units is not None:
            zu = sc.z_units
            fz = _unit_factor(zu, what="height (z_units)", path=path, lateral=False, assumed=[])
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
    px = _pixel_size(path, dx_nm=side_px, dy_nm=side_px, caller_nm=pixel_size_nm, meta=meta)
    if pixel_size_nm is None:
        meta["pixel_size_source"] = "sidecar"
    return Topography(
        height_nm=np.asarray(arr, dtype=np.float64) * fz,
        pixel_size_nm=px,
        origin_nm=(x0, y0),
        metadata=meta,
    )


# --------------------------------------------------------------------------------------
# Gwyddion native (.gwy) through gwyfile (optional extra "formats")
# --------------------------------------------------------------------------------------
_GWY_CHANNEL_KEY = re.compile(r"^/(\d+)/data$")


@dataclass(frozen=True)
class GwyField:
    """A Gwyddion data field picked from a container (GWYP or the old GWYO), checked."""

    index: int
    title: str
    field: Any
    titles: list[str]
    nx: int
    ny: int
    xreal: float
    yreal: float
    xoff: float
    yoff: float
    data: np.ndarray


def gwy_data_field(path: Path, fields: list[tuple[int, str, Any]], channel: str | None) -> GwyField:
    """Pick a channel among a Gwyddion container's ``(index, title, field)`` data fields.

    By title (exact, else case-insensitive), default the first whose title holds "height",
    else the first; its sizes, extents and offsets are validated, its data shaped (ny, nx).
    """
    fields = sorted(fields, key=lambda t: t[0])
    titles = [t for _, t, _ in fields]
    if channel is not None:
        pick = [f for f in fields if f[1] == channel] or [
            f for f in fields if f[1].lower() == channel.strip().lower()
        ]
        if not pick:
            raise TopographyError(
                f"{path}: channel {channel!r} not found; available channels: "
                f"{', '.join(repr(t) for t in titles)}"
            )
    else:
        pick = [f for f in fields if "height" in f[1].lower()] or fields
        log.info("%s: reading channel %r (of %s)", path.name, pick[0][1], titles)
    num, title, df = pick[0]
    try:
        nx, ny = int(df["xres"]), int(df["yres"])
        xreal, yreal = float(df["xreal"]), float(df["yreal"])
        xoff, yoff = float(df.get("xoff", 0.0)), float(df.get("yoff", 0.0))
        raw = np.asarray(df["data"])
    except (KeyError, TypeError, ValueError) as exc:
        raise TopographyError(f"{path}: channel {title!r} is malformed ({exc!r})") from None
    _check_dims(path, nx, ny)
    if raw.size != nx * ny:
        raise TopographyError(
            f"{path}: channel {title!r}: {raw.size} data values do not match "
            f"yres x xres = {ny}x{nx}"
        )
    for name, v in (("xreal", xreal), ("yreal", yreal)):
        if not (math.isfinite(v) and v > 0):
            raise TopographyError(f"{path}: channel {title!r}: {name} = {v!r} must be > 0")
    if not (math.isfinite(xoff) and math.isfinite(yoff)):
        raise TopographyError(f"{path}: channel {title!r}: xoff/yoff are not finite")
    return GwyField(
        index=num,
        title=title,
        field=df,
        titles=titles,
        nx=nx,
        ny=ny,
        xreal=xreal,
        yreal=yreal,
        xoff=xoff,
        yoff=yoff,
        data=raw.reshape(ny, nx),
    )  # stored flat, row 0 first


def _gwy_unit(obj: Any) -> str | None:
    """The unit string of a GwySIUnit (``None`` if absent or unitless)."""
    if obj is None:
        return None
    try:
        s = obj.get("unitstr")
    except AttributeError:
        s = None
    return str(s) if s else None


def _read_gwy(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """Reader for Gwyddion ``.gwy`` files (needs ``gwyfile``: ``spm-scan[formats]``)."""
    try:
        import gwyfile
    except ImportError:
        raise FormatNotSupportedError(
            f"{path}: reading .gwy files needs the optional 'gwyfile' library: "
            "install spm-scan[formats] (pip install 'spm-scan[formats]')"
        ) from None
    size = path.stat().st_size
    if size == 0:
        raise TopographyError(f"{path}: file is empty")
    blob = path.read_bytes()
    if blob[:4] == b"GWYO":
        raise TopographyError(
            f"{path}: old Gwyddion 1 container (magic 'GWYO'), which gwyfile cannot read; "
            "re-save it with Gwyddion 2 or export the channel to .gsf"
        )
    if blob[:4] != b"GWYP":
        raise TopographyError(
            f"{path}: not a Gwyddion .gwy file (the magic is {blob[:4]!r}, expected b'GWYP')"
        )
    try:
        obj = gwyfile.load(str(path))
    except Exception as exc:
        detail = f": {exc}" if str(exc) else ""
        raise TopographyError(
            f"{path}: not a readable Gwyddion 2 .gwy file (gwyfile failed with "
            f"{type(exc).__name__}{detail})"
        ) from None
    if not isinstance(obj, gwyfile.objects.GwyContainer):
        raise TopographyError(
            f"{path}: not a Gwyddion .gwy data container (top object is {type(obj).__name__})"
        )
    fields: list[tuple[int, str, Any]] = []
    for key in obj:
        m = _GWY_CHANNEL_KEY.match(str(key))
        if m and isinstance(obj[key], gwyfile.objects.GwyDataField):
            n = int(m.group(1))
            fields.append((n, str(obj.get(f"/{n}/data/title", f"channel {n}")), obj[key]))
    if not fields:
        raise TopographyError(f"{path}: the .gwy file holds no image (data field)")
    fld = gwy_data_field(path, fields, channel)
    num, title, df, titles = fld.index, fld.title, fld.field, fld.titles
    nx, ny, xreal, yreal, xoff, yoff = fld.nx, fld.ny, fld.xreal, fld.yreal, fld.xoff, fld.yoff
    data = fld.data
    assumed: list[str] = []
    xy_units = _gwy_unit(df.get("si_unit_xy"))
    z_units = _gwy_unit(df.get("si_unit_z"))
    fxy = _unit_factor(
        xy_units, what=f"lateral (channel {title!r})", path=path, lateral=True, assumed=assumed
    )
    fz = _unit_factor(
        z_units, what=f"height (channel {title!r})", path=path, lateral=False, assumed=assumed
    )
    meta: dict[str, Any] = {
        "source": str(path),
        "sha256": hashlib.sha256(blob).hexdigest(),
        "format": "gwy",
        "channel": title,
        "channel_index": num,
        "channels_in_file": titles,
        "z_units_in_file": z_units,
        "xy_units_in_file": xy_units,
        "processing": [],
        "units_assumed": assumed,
        "pixel_size_in_file_nm": (xreal * fxy / nx, yreal * fxy / ny),
    }
    px = _pixel_size(
        path, dx_nm=xreal * fxy / nx, dy_nm=yreal * fxy / ny, caller_nm=pixel_size_nm, meta=meta
    )
    return Topography(
        height_nm=data.astype(np.float64) * fz,
        pixel_size_nm=px,
        origin_nm=(xoff * fxy, yoff * fxy),
        metadata=meta,
    )


register_reader(".gsf", _read_gsf)
register_reader(".npy", _read_npy)
register_reader(".gwy", _read_gwy)


import spm_scan.formats  # noqa: E402, F401  (registers the native readers; keep last)
