"""Helpers every reader shares: units to nm, pixel size and dimension checks, the file's
sha256, optional-library imports with a one-line install hint, the finishing of a
:class:`~spm_scan.sample.topography.Topography` with its provenance.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import logging
import math
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from spm_scan.base.errors import (
    FormatNotSupportedError,
    TopographyError,
)
from spm_scan.base.serial import sha256_file as sha256_file  # the readers import it from here
from spm_scan.base.units import length_unit_to_nm
from spm_scan.sample.topography import (
    MAX_PIXELS,
    MIN_SIDE_PX,
    SQUARE_RTOL,
    Topography,
)

log = logging.getLogger(__name__)

SIDECAR_SUFFIXES = (".npy", ".dat")
"""The raw image formats whose reader also reads a JSON sidecar ``<stem>.json`` beside the file
(.npy, SPIEPy .dat): their files store no pixel size."""


def sidecar_of(path: str | Path) -> Path | None:
    """The JSON sidecar ``<stem>.json`` the reader of ``path`` reads beside it, or None when its
    format has none (:data:`SIDECAR_SUFFIXES`): an input of the command as much as the file."""
    p = Path(path)
    return p.with_suffix(".json") if p.suffix.lower() in SIDECAR_SUFFIXES else None


def unit_factor(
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


def pixel_size(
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
                # enough digits that the two differ in print (a value typed from %g output
                # differs from the file's beyond SQUARE_RTOL)
                "%s: using pixel_size_nm=%.10g given by the caller instead of the file's %.10g nm",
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


def check_dims(path: Path, nx: int, ny: int) -> None:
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


def extra_hint(extra: str = "formats") -> str:
    """How to install an optional reader's extra (``formats``; ``afmreader``: its own, ~180 MB)."""
    return f"install spm-scan[{extra}] (pip install 'spm-scan[{extra}]')"


# --------------------------------------------------------------------------------------
# shared helpers
# --------------------------------------------------------------------------------------
def require(module: str, package: str, path: Path, what: str, extra: str = "formats") -> ModuleType:
    """Import an optional dependency or raise :class:`FormatNotSupportedError` naming the extra
    that installs it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise FormatNotSupportedError(
            f"{path}: reading {what} files needs the optional '{package}' library: "
            f"{extra_hint(extra)}"
        ) from None


def lib_version(dist: str) -> str:
    try:
        return f"{dist} {importlib.metadata.version(dist)}"
    except importlib.metadata.PackageNotFoundError:
        return dist


def detail(exc: BaseException) -> str:
    """``": message"`` of a library's exception, cut to 300 characters ("" if empty)."""
    msg = str(exc)
    if len(msg) > 300:
        msg = msg[:300] + "..."
    return f": {msg}" if msg else ""


def read_blob(path: Path) -> bytes:
    """The file's bytes; an empty file is an error."""
    if path.stat().st_size == 0:
        raise TopographyError(f"{path}: file is empty")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise TopographyError(f"{path}: cannot read: {exc}") from None


def z_factor(
    unit: str | None, *, path: Path, what: str, empty_means_metres: bool, assumed: list[str]
) -> tuple[float, bool]:
    """``(factor to nm, is a length)`` for a height unit; non-lengths keep their values (x1)."""
    u = (unit or "").strip()
    if not u and empty_means_metres:
        log.warning("%s: no %s unit in the file; assuming metres", path.name, what)
        assumed.append(f"{what}: m")
        return 1e9, True
    f = length_unit_to_nm(u) if u else None
    if f is None:
        log.warning(
            "%s: %s is in %r, not a length: values are kept in that unit "
            "(metadata height_is_length = False)",
            path.name,
            what,
            u,
        )
        return 1.0, False
    return f, True


def orientation(*, flipped_rows: bool, flipped_cols: bool, note: str) -> dict[str, Any]:
    """``metadata["orientation"]``: the frame every reader returns (Gwyddion's: row 0 is the
    top line of Gwyddion's view, at the smallest y; y grows down the rows, x along them) and
    whether the rows or the columns are in the reverse of the order the file stores them."""
    return {
        "frame": "Gwyddion (row 0 at the top of Gwyddion's view, y increasing downward)",
        "row0": "smallest y",
        "x": "increases with column",
        "flipped_rows": flipped_rows,
        "flipped_cols": flipped_cols,
        "note": note,
    }


def finish(
    path: Path,
    *,
    z: np.ndarray,
    fz: float,
    dx_nm: float | None,
    dy_nm: float | None,
    caller_nm: float | None,
    origin_nm: tuple[float, float],
    meta: dict[str, Any],
) -> Topography:
    """Choose the pixel size (caller's, else the file's) and build the Topography."""
    meta["pixel_size_in_file_nm"] = (dx_nm, dy_nm)
    px = pixel_size(path, dx_nm=dx_nm, dy_nm=dy_nm, caller_nm=caller_nm, meta=meta)
    return Topography(
        height_nm=np.asarray(z, dtype=np.float64) * fz,
        pixel_size_nm=px,
        origin_nm=origin_nm,
        metadata=meta,
    )


def not_found(path: Path, channel: str, available: list[str]) -> TopographyError:
    return TopographyError(
        f"{path}: channel {channel!r} not found; available channels: "
        f"{', '.join(repr(a) for a in available)}"
    )
