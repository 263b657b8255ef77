"""Bruker Nanoscope, HS-AFM ``.asd`` and WSxM through AFMReader (optional, extra
``afmreader``: ``pip install 'spm-scan[afmreader]'``), rows as AFMReader returns them.  (JPK images
are read with tifffile alone, :mod:`spm_scan.sample.readers.jpk`, which keeps their origin.)
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from spm_scan.base.errors import SpmScanError, TopographyError
from spm_scan.sample.readers.common import (
    check_dims,
    detail,
    finish,
    lib_version,
    orientation,
    require,
    sha256_file,
)
from spm_scan.sample.topography import Topography

__all__ = [
    "AFMREADER_SUFFIXES",
    "read_asd",
    "read_bruker",
    "read_wsxm_stp",
    "read_wsxm_top",
]
#: Suffixes read through AFMReader.
AFMREADER_SUFFIXES = (".spm", *(f".{n:03d}" for n in range(10)), ".asd", ".stp", ".top")


# --------------------------------------------------------------------------------------
# AFMReader: Bruker .spm/.00N, HS-AFM .asd, WSxM .stp/.top
# --------------------------------------------------------------------------------------
_BRUKER_MAGIC = b"\\*File list"
_BRUKER_END = b"\\*File list end"
_BRUKER_HEADER_SCAN_BYTES = 4 << 20


def _afmreader(module: str, path: Path, what: str) -> ModuleType:
    """Import ``AFMReader.<module>`` and silence its loguru output (it logs every step)."""
    mod = require(f"AFMReader.{module}", "AFMReader", path, what, extra="afmreader")
    try:
        from loguru import logger as _loguru

        _loguru.disable("AFMReader")
    except ImportError:  # pragma: no cover - loguru is an AFMReader dependency
        pass
    return mod


def _afm_call(path: Path, fn: Callable[[], Any], what: str) -> Any:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return fn()
    except SpmScanError:
        raise
    except Exception as exc:
        raise TopographyError(
            f"{path}: not a readable {what} file (AFMReader failed with "
            f"{type(exc).__name__}{detail(exc)})"
        ) from None


def _afm_topography(
    path: Path,
    *,
    image: Any,
    px_nm: Any,
    fmt: str,
    channel: str | None,
    caller_nm: float | None,
    flipped_rows: bool,
    note: str,
    extra: dict[str, Any] | None = None,
) -> Topography:
    """The Topography of AFMReader's image, as it returns it (``flipped_rows``: AFMReader's
    rows are in the reverse of the file's order, recorded in ``metadata["orientation"]``)."""
    try:
        z = np.asarray(image, dtype=np.float64)
        px = float(px_nm)
    except (TypeError, ValueError) as exc:
        raise TopographyError(f"{path}: AFMReader returned no usable image ({exc})") from None
    if z.ndim != 2:
        raise TopographyError(f"{path}: AFMReader returned a {z.ndim}-D array, not an image")
    ny, nx = z.shape
    check_dims(path, nx, ny)
    if not (math.isfinite(px) and px > 0):
        raise TopographyError(f"{path}: AFMReader gave pixel size {px!r} nm; expected > 0")
    meta: dict[str, Any] = {
        "source": str(path),
        "sha256": sha256_file(path),
        "format": fmt,
        "channel": channel,
        "z_units_in_file": "nm",
        "xy_units_in_file": "nm",
        "units_from": "AFMReader",
        "processing": [],
        "units_assumed": [],
        "height_is_length": True,
        "orientation": orientation(flipped_rows=flipped_rows, flipped_cols=False, note=note),
        "reader": lib_version("AFMReader"),
        **(extra or {}),
    }
    return finish(
        path,
        z=z,
        fz=1.0,
        dx_nm=px,
        dy_nm=px,
        caller_nm=caller_nm,
        origin_nm=(0.0, 0.0),
        meta=meta,
    )


def read_bruker(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """Bruker Nanoscope ``.spm``/``.000``-``.009`` through AFMReader (pySPM); default
    channel ``Height``."""
    spm = _afmreader("spm", path, "Bruker Nanoscope")
    size = path.stat().st_size
    if size == 0:
        raise TopographyError(f"{path}: file is empty")
    with path.open("rb") as f:
        head = f.read(_BRUKER_HEADER_SCAN_BYTES)
    if not head.startswith(_BRUKER_MAGIC):
        raise TopographyError(
            f"{path}: not a Bruker Nanoscope file (it does not start with '\\*File list')"
        )
    if _BRUKER_END not in head:  # pySPM would read lines for ever looking for it
        raise TopographyError(
            f"{path}: Bruker header is truncated (no '\\*File list end' within "
            f"{_BRUKER_HEADER_SCAN_BYTES} bytes)"
        )
    ch = channel or "Height"
    image, px = _afm_call(path, lambda: spm.load_spm(path, ch), "Bruker Nanoscope")
    return _afm_topography(
        path,
        image=image,
        px_nm=px,
        fmt="bruker-spm",
        channel=ch,
        caller_nm=pixel_size_nm,
        flipped_rows=True,
        note=(
            "as AFMReader returns them: the top line first (Nanoscope stores the bottom line "
            "first; Gwyddion's Nanoscope import reverses the rows too)"
        ),
    )


def read_asd(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """High-speed AFM ``.asd`` movies through AFMReader: the first frame; default channel
    ``TP`` (topography)."""
    asd = _afmreader("asd", path, "HS-AFM .asd")
    if path.stat().st_size < 4:
        raise TopographyError(f"{path}: file is empty or too short for an .asd header")
    ch = channel or "TP"
    frames, px, _ = _afm_call(path, lambda: asd.load_asd(path, ch), "HS-AFM .asd")
    frames = np.asarray(frames)
    if frames.ndim != 3 or frames.shape[0] < 1:
        raise TopographyError(f"{path}: the .asd file holds no frame")
    return _afm_topography(
        path,
        image=frames[0],
        px_nm=px,
        fmt="asd",
        channel=ch,
        caller_nm=pixel_size_nm,
        flipped_rows=False,
        note="first frame, as AFMReader returns it",
        extra={"frames_in_file": int(frames.shape[0]), "frame": 0},
    )


def wsxm_reader(kind: str) -> Callable[..., Topography]:
    def read(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
        mod = _afmreader(kind, path, f"WSxM .{kind}")
        if path.stat().st_size == 0:
            raise TopographyError(f"{path}: file is empty")
        with path.open("rb") as f:
            head = f.read(150)
        if not re.search(rb"Image header size: \d+", head):
            raise TopographyError(
                f"{path}: not a WSxM image ('Image header size' missing from the first 150 bytes)"
            )
        if channel is not None:
            raise TopographyError(
                f"{path}: channel {channel!r} not found; a WSxM .{kind} file holds one channel"
            )
        fn = mod.load_stp if kind == "stp" else mod.load_top
        image, px = _afm_call(path, lambda: fn(path), f"WSxM .{kind}")
        extra = {}
        if kind == "top":
            extra["heights_rescaled"] = "AFMReader maps the int16 range onto [0, Z Amplitude]"
        return _afm_topography(
            path,
            image=image,
            px_nm=px,
            fmt=f"wsxm-{kind}",
            channel=None,
            caller_nm=pixel_size_nm,
            flipped_rows=False,
            note="rows in file order",
            extra=extra,
        )

    read.__name__ = read.__qualname__ = f"read_wsxm_{kind}"
    read.__doc__ = f"WSxM ``.{kind}`` images through AFMReader (one channel)."
    return read


read_wsxm_stp = wsxm_reader("stp")
read_wsxm_top = wsxm_reader("top")
