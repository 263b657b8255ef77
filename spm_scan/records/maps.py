"""Map files: a reconstructed image with its validity mask as NeXus NXdata (``/entry/map``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from spm_scan.base.serial import parse_json
from spm_scan.records.atomic import atomic_h5
from spm_scan.records.nexus import (
    PROGRAM_NAME,
    _decode,
    _program_version,
    nexus_root,
    write_image,
)

__all__ = [
    "read_map",
    "write_map",
]


def _extent(m: dict[str, Any]) -> tuple[float, float, float, float]:
    px = float(m["pixel_size_nm"])
    x0, y0 = float(m["x0_nm"]), float(m["y0_nm"])
    ny, nx = m["image_nm"].shape
    return (x0, x0 + nx * px, y0, y0 + ny * px)


def write_map(
    path: str | Path,
    image_nm: np.ndarray,
    valid: np.ndarray,
    *,
    x0_nm: float,
    y0_nm: float,
    pixel_size_nm: float,
    metadata: dict[str, Any],
    overwrite: bool = False,
) -> Path:
    """A reconstructed map as NeXus: root ``NXroot`` (default ``entry``), ``/entry`` (NXentry,
    default ``map``), ``/entry/map`` (NXdata ``image_nm``, axes ``y_nm``, ``x_nm`` with their
    ``_indices``, ``valid``)."""
    out = Path(path)
    with atomic_h5(out, overwrite, "the map") as f:
        nexus_root(f, "entry")
        e = f.create_group("entry")
        e.attrs["NX_class"] = "NXentry"
        e.attrs["default"] = "map"
        e.create_dataset("program_name", data=PROGRAM_NAME).attrs["version"] = _program_version()
        e.create_dataset("config_json", data=json.dumps(metadata, default=str))
        write_image(e, "map", image_nm, x0_nm, y0_nm, pixel_size_nm, valid=valid.astype(np.uint8))
    return out


def read_map(path: str | Path) -> dict[str, Any]:
    """A map file back: ``image_nm``, ``valid`` (bool), ``x_nm``, ``y_nm`` (pixel centres),
    ``pixel_size_nm`` and ``metadata`` (what made it); :class:`RecordingError` naming the file
    when it is not a map, or not one :func:`write_map` could have written (a missing or
    mis-shaped axis or mask, a non-finite axis or pixel size, metadata that is not a JSON
    object)."""
    import h5py

    from spm_scan.base.errors import RecordingError

    p = Path(path)

    def bad(what: str) -> RecordingError:
        return RecordingError(f"{p}: not a map file spm-scan wrote: {what}")

    def numbers(g: h5py.Group, name: str, ndim: int) -> np.ndarray:
        ds = g.get(name)
        if not isinstance(ds, h5py.Dataset) or ds.ndim != ndim or ds.dtype.kind not in "biuf":
            raise bad(f"/entry/map/{name} is not a {ndim}-D array of numbers")
        return np.asarray(ds[()], dtype=np.float64)

    try:
        with h5py.File(p, "r") as f:
            g = f.get("entry/map")
            if not isinstance(g, h5py.Group) or "image_nm" not in g:
                raise RecordingError(f"{p}: not a map file (no /entry/map/image_nm)")
            image = numbers(g, "image_nm", 2)
            valid = numbers(g, "valid", 2).astype(bool)
            x, y = numbers(g, "x_nm", 1), numbers(g, "y_nm", 1)
            ny, nx = image.shape
            if valid.shape != image.shape or (y.size, x.size) != (ny, nx) or not image.size:
                raise bad(
                    f"image_nm {image.shape}, valid {valid.shape}, y_nm ({y.size},), x_nm "
                    f"({x.size},): expected one non-empty shape (ny, nx) and axes of ny, nx"
                )
            if not (np.isfinite(x).all() and np.isfinite(y).all()):
                raise bad("/entry/map/x_nm or y_nm holds a value that is not finite")
            meta: Any = {}
            if "entry/config_json" in f:
                text = _decode(f["entry/config_json"][()])
                if not isinstance(text, str):
                    raise bad("/entry/config_json is not a string")
                meta = parse_json(text, what=f"{p}: /entry/config_json", nan=True)
                if not isinstance(meta, dict):
                    raise bad("/entry/config_json is not a JSON object")
            px = meta.get("pixel_size_nm", x[1] - x[0] if x.size > 1 else math.nan)
            if isinstance(px, bool) or not isinstance(px, int | float) or not 0 < px < math.inf:
                raise bad(f"the pixel size {px!r} nm is not a finite number > 0")
            return {
                "image_nm": image,
                "valid": valid,
                "x_nm": x,
                "y_nm": y,
                "pixel_size_nm": float(px),
                "metadata": meta,
            }
    except RecordingError:  # an OSError too
        raise
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read the map: {exc}") from None
