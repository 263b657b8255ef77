"""JPK images (``.jpk``) and QI map images (``.jpk-qi-image``): TIFF files read with
``tifffile`` (extra ``formats``), the JPK tags interpreted here.

A JPK image is a TIFF file whose first page is a thumbnail and whose other pages are the
channels.  The tags used (JPK's TIFF tag numbers, as Gwyddion's ``jpk.c`` and AFMReader's
``jpk.py`` read them):

========  ======================  =============================================================
tag       name                    use
========  ======================  =============================================================
0x8040    Grid-x0                 scan origin x, m (first page)
0x8041    Grid-y0                 scan origin y, m
0x8042    Grid-uLength            scan width (fast axis), m
0x8043    Grid-vLength            scan height (slow axis), m
0x8044    Grid-Theta              scan rotation, rad
0x8045    Grid-Reflect            1: the slow axis runs the other way (rows kept in file order)
0x8046    Grid-iLength            pixels along the fast axis
0x8047    Grid-jLength            pixels along the slow axis
0x8050    Channel                 channel name (``height``, ``measuredHeight``, ...)
0x8051    Channel-retrace         0 trace, 1 retrace
0x8052    Channel-fancy name      human-readable title
0x8080    NrOfSlots               calibration slots of the channel
0x8081    DefaultSlot             name of the slot the instrument shows
0x8090+   slot k (48 tags each)   +0 name, +0x12 unit, +0x13 scaling type (``LinearScaling`` /
                                  ``NullScaling``), +0x14 multiplier, +0x15 offset
========  ======================  =============================================================

Heights are the raw integers times the default slot's multiplier plus its offset (the
calibration the instrument shows, as Gwyddion and AFMReader apply it), in that slot's unit,
converted to nm when it is a length (a force or voltage channel keeps its unit,
``height_is_length = False``).  Grid lengths are metres by the JPK format (no unit tag).

Orientation, in Gwyddion's frame (:mod:`spm_scan.sample.readers`): JPK stores the first scan
line first; with ``Grid-Reflect = 0`` that is the line at the grid origin, and Gwyddion's JPK
import puts the last line in row 0, so the rows are reversed here too; with ``Grid-Reflect = 1``
they are kept in file order (Gwyddion's rule; no such file is bundled to check it).  The
origin is the grid origin ``(Grid-x0, Grid-y0)`` taken as the image corner, as Gwyddion's JPK
import does (checked against ``gwyddion --convert-to-gwy`` on the bundled QI image); a rotated
grid (``Grid-Theta`` not 0) is read in its own axes, the origin still the grid origin, the
angle recorded in ``scan_angle_rad`` (logged).

Channels are named as AFMReader names them, ``<channel>_trace`` / ``<channel>_retrace``
(``height_trace``, ``measuredHeight_trace``, ``adhesion_trace``, ...); a name that occurs on
more than one page (QI images store e.g. two ``measuredHeight`` results of different fit
algorithms) gets ``#2``, ``#3`` ... on its later pages (AFMReader keeps only the last page of
such a name).  Default: ``height_trace``, else the first channel whose name contains
"height", else the first.
"""

from __future__ import annotations

import logging
import math
import warnings
from pathlib import Path
from typing import Any

from spm_scan.base.errors import SpmScanError, TopographyError
from spm_scan.sample.readers.common import (
    check_dims,
    detail,
    finish,
    lib_version,
    not_found,
    orientation,
    require,
    sha256_file,
    z_factor,
)
from spm_scan.sample.topography import Topography

__all__ = ["JPK_SUFFIXES", "read_jpk"]

log = logging.getLogger(__name__)

#: Suffixes read here.
JPK_SUFFIXES = (".jpk", ".jpk-qi-image")
_TIFF_MAGICS = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")
GRID_X0, GRID_Y0, GRID_U, GRID_V, GRID_THETA, GRID_REFLECT, GRID_I, GRID_J = (
    0x8040,
    0x8041,
    0x8042,
    0x8043,
    0x8044,
    0x8045,
    0x8046,
    0x8047,
)
CHANNEL, RETRACE, FANCY_NAME = 0x8050, 0x8051, 0x8052
N_SLOTS, DEFAULT_SLOT, FIRST_SLOT, SLOT_SIZE = 0x8080, 0x8081, 0x8090, 0x30
SLOT_UNIT, SLOT_SCALING, SLOT_MULTIPLY, SLOT_OFFSET = 0x12, 0x13, 0x14, 0x15
_MAX_SLOTS = 64


def _tag(page: Any, code: int) -> Any:
    tag = page.tags.get(code)
    return None if tag is None else tag.value


def _number(path: Path, page: Any, code: int, what: str) -> float:
    v = _tag(page, code)
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise TopographyError(
            f"{path}: JPK tag 0x{code:04X} ({what}) is missing or not a number ({v!r})"
        ) from None
    if not math.isfinite(x):
        raise TopographyError(f"{path}: JPK tag 0x{code:04X} ({what}) is not finite ({x!r})")
    return x


def _channels(path: Path, tif: Any) -> dict[str, int]:
    """Channel selector -> page index (pages after the thumbnail that carry a channel name)."""
    found: dict[str, int] = {}
    for i, page in enumerate(tif.pages):
        if i == 0:
            continue
        name = _tag(page, CHANNEL)
        if not isinstance(name, str) or not name.strip():
            continue
        base = f"{name.strip()}_{'retrace' if _tag(page, RETRACE) == 1 else 'trace'}"
        sel, n = base, 1
        while sel in found:
            n += 1
            sel = f"{base}#{n}"
        found[sel] = i
    if not found:
        raise TopographyError(
            f"{path}: not a JPK image, or truncated (no page after the first carries a JPK "
            "channel tag)"
        )
    return found


def _default_channel(names: list[str]) -> str:
    if "height_trace" in names:
        return "height_trace"
    return next((n for n in names if "height" in n.lower()), names[0])


def _calibration(path: Path, page: Any, sel: str) -> tuple[float, float, str | None, str]:
    """``(multiplier, offset, unit, slot name)`` of the page's default calibration slot."""
    try:
        n_slots = int(_tag(page, N_SLOTS))
    except (TypeError, ValueError):
        raise TopographyError(f"{path}: channel {sel!r}: no JPK calibration slot count") from None
    default = _tag(page, DEFAULT_SLOT)
    if not (0 < n_slots <= _MAX_SLOTS) or not isinstance(default, str):
        raise TopographyError(
            f"{path}: channel {sel!r}: JPK calibration slots garbled "
            f"(count {n_slots}, default {default!r})"
        )
    for k in range(n_slots):
        base = FIRST_SLOT + k * SLOT_SIZE
        if _tag(page, base) != default:
            continue
        scaling = _tag(page, base + SLOT_SCALING)
        unit = _tag(page, base + SLOT_UNIT)
        unit = unit.strip() if isinstance(unit, str) else None
        if scaling == "NullScaling":
            return 1.0, 0.0, unit, default
        if scaling == "LinearScaling":
            mult = _number(path, page, base + SLOT_MULTIPLY, f"slot {default!r} multiplier")
            off = _number(path, page, base + SLOT_OFFSET, f"slot {default!r} offset")
            return mult, off, unit, default
        raise TopographyError(
            f"{path}: channel {sel!r}: slot {default!r} has scaling {scaling!r}; expected "
            "LinearScaling or NullScaling"
        )
    raise TopographyError(
        f"{path}: channel {sel!r}: the default calibration slot {default!r} is not among "
        f"its {n_slots} slots"
    )


def read_jpk(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """JPK ``.jpk`` and ``.jpk-qi-image`` files; default channel ``height_trace``."""
    tifffile = require("tifffile", "tifffile", path, "JPK")
    size = path.stat().st_size
    if size == 0:
        raise TopographyError(f"{path}: file is empty")
    with path.open("rb") as f:
        if f.read(4) not in _TIFF_MAGICS:
            raise TopographyError(f"{path}: not a JPK image (not a TIFF file)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            logging.getLogger("tifffile").disabled = True
            try:
                with tifffile.TiffFile(path) as tif:
                    return _read(path, tif, size, pixel_size_nm, channel)
            finally:
                logging.getLogger("tifffile").disabled = False
    except SpmScanError:
        raise
    except Exception as exc:  # tifffile on a damaged file: one line, never a traceback
        raise TopographyError(
            f"{path}: not a readable JPK TIFF file (tifffile failed with "
            f"{type(exc).__name__}{detail(exc)})"
        ) from None


def _read(
    path: Path, tif: Any, size: int, caller_nm: float | None, channel: str | None
) -> Topography:
    if len(tif.pages) == 0:
        raise TopographyError(f"{path}: the TIFF file holds no page (truncated?)")
    head = tif.pages[0]
    chans = _channels(path, tif)
    names = list(chans)
    sel = channel if channel is not None else _default_channel(names)
    if sel not in chans:
        raise not_found(path, sel, names)
    page = tif.pages[chans[sel]]
    x0 = _number(path, head, GRID_X0, "Grid-x0")
    y0 = _number(path, head, GRID_Y0, "Grid-y0")
    u = _number(path, head, GRID_U, "Grid-uLength")
    v = _number(path, head, GRID_V, "Grid-vLength")
    theta = _number(path, head, GRID_THETA, "Grid-Theta") if GRID_THETA in head.tags else 0.0
    reflect = _tag(head, GRID_REFLECT) == 1
    ni = int(_number(path, head, GRID_I, "Grid-iLength"))
    nj = int(_number(path, head, GRID_J, "Grid-jLength"))
    check_dims(path, ni, nj)
    if not (u > 0 and v > 0):
        raise TopographyError(f"{path}: JPK scan size {u!r} x {v!r} m must be > 0")
    if tuple(page.shape) != (nj, ni):
        raise TopographyError(
            f"{path}: channel {sel!r} has {page.shape} pixels, the grid says {(nj, ni)}"
        )
    for k, pg in enumerate(tif.pages):  # the whole file, not only the channel asked for
        ends = [int(o) + int(n) for o, n in zip(pg.dataoffsets, pg.databytecounts, strict=True)]
        if not ends or max(ends) > size:
            raise TopographyError(
                f"{path}: data is truncated: page {k} needs {max(ends, default=0)} bytes, "
                f"the file has {size}"
            )
    mult, off, unit, slot = _calibration(path, page, sel)
    raw = page.asarray()
    z = raw.astype("float64") * mult + off
    assumed: list[str] = []
    fz, is_length = z_factor(
        unit, path=path, what=f"channel {sel!r}", empty_means_metres=False, assumed=assumed
    )
    if not reflect:  # Gwyddion's frame: the last line scanned (the grid's top) in row 0
        z = z[::-1, :]
    if theta != 0.0:
        log.warning(
            "%s: the scan grid is rotated by %g rad: coordinates are the grid's own axes",
            path.name,
            theta,
        )
    meta: dict[str, Any] = {
        "source": str(path),
        "sha256": sha256_file(path),
        "format": "jpk-qi-image" if path.name.lower().endswith(".jpk-qi-image") else "jpk",
        "channel": sel,
        "channels_in_file": names,
        "channel_title": _tag(page, FANCY_NAME),
        "calibration_slot": slot,
        "z_units_in_file": unit,
        "xy_units_in_file": "m",
        "xy_units_from": "JPK TIFF format (grid lengths in m)",
        "processing": [],
        "units_assumed": assumed,
        "height_is_length": is_length,
        "scan_angle_rad": theta,
        "grid_origin_m": (x0, _number(path, head, GRID_Y0, "Grid-y0")),
        "orientation": orientation(
            flipped_rows=not reflect,
            flipped_cols=False,
            note=(
                "JPK grid: rows reversed (row 0 = the last line scanned), origin (Grid-x0, "
                "Grid-y0), as Gwyddion reads it"
                if not reflect
                else "JPK Grid-Reflect = 1: rows in file order, origin (Grid-x0, Grid-y0), "
                "as Gwyddion's JPK import orders them (the origin not checked against "
                "Gwyddion: no such file is bundled)"
            ),
        ),
        "reader": lib_version("tifffile"),
    }
    return finish(
        path,
        z=z,
        fz=fz,
        dx_nm=u * 1e9 / ni,
        dy_nm=v * 1e9 / nj,
        caller_nm=caller_nm,
        origin_nm=(x0 * 1e9, y0 * 1e9),
        meta=meta,
    )
