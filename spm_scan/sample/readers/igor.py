"""Igor binary wave ``.ibw`` (Asylum Research) through igor2, after a size check of its header."""

from __future__ import annotations

import hashlib
import io
import logging
import math
import struct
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
    unit_factor,
    z_factor,
)
from spm_scan.sample.topography import Topography

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------
# Igor binary wave .ibw (igor2)
# --------------------------------------------------------------------------------------
_IBW_BIN_HEADER5 = 64  # bytes of a version-5 BinHeader, before the wave header and data


_IBW5_HEADER = struct.Struct("hhiiii4i4iiii")  # BinHeader5: version, checksum, then sizes
_IBW5_HEADER_BYTES = 64


def _ibw_check_sizes(path: Path, blob: bytes) -> None:
    """Check an Igor v5 header's section sizes against the file before igor2 reads it.

    igor2 allocates what the header claims (a 1.4 MB file claiming a 16 MB units string made
    it allocate 680 MB, found by fuzzing); so every size must be >= 0 and their sum, after the
    64-byte BinHeader5, must fit in the file.  Other versions are refused here: they hold
    1-D waves only.
    """
    if len(blob) < _IBW5_HEADER_BYTES:
        raise TopographyError(f"{path}: not a readable Igor binary wave (truncated header)")
    for order in "<>":
        (version,) = struct.unpack(order + "h", blob[:2])
        if version in (1, 2, 3, 5):
            break
    else:
        raise TopographyError(
            f"{path}: not a readable Igor binary wave (version field {blob[:2].hex()})"
        )
    if version != 5:
        raise TopographyError(
            f"{path}: Igor binary wave version {version} holds 1-D data only; an image needs "
            "version 5"
        )
    sizes = struct.unpack(order + _IBW5_HEADER.format, blob[:_IBW5_HEADER_BYTES])[2:]
    claimed = _IBW5_HEADER_BYTES + sum(sizes)
    if min(sizes) < 0 or claimed > len(blob):
        raise TopographyError(
            f"{path}: Igor binary wave is truncated or corrupt: its header claims "
            f"{claimed} bytes (sizes {list(sizes)}), the file holds {len(blob)}"
        )


def _ibw_text(b: Any) -> str:
    if isinstance(b, bytes):
        return b.decode("latin-1").strip("\0 ")
    if isinstance(b, np.ndarray):
        return b"".join(bytes(x) for x in b.ravel()).decode("latin-1").strip("\0 ")
    return str(b).strip()


def _ibw_layer_labels(blob: bytes, wave: dict[str, Any], path: Path) -> list[str]:
    """Labels of the layers (third dimension) of a version-5 wave.

    igor2 joins each 32-byte label field with its NULs dropped, so a short label keeps the
    tail of the longer one written before it in the same buffer (``DeflectionRetracee``).
    The labels are re-read here from their fields (each a NUL-terminated C string, TN003),
    at the offset the bin header gives, and checked against igor2's; if they disagree,
    igor2's are used.
    """
    lib = [_ibw_text(x) for x in wave.get("labels", [[], [], [], []])[2][1:]]
    try:
        bh = wave["bin_header"]
        sizes = [int(s) for s in bh["dimLabelsSize"]]
        start = _IBW_BIN_HEADER5 + sum(
            int(bh[k]) for k in ("wfmSize", "formulaSize", "noteSize", "dataEUnitsSize")
        )
        start += sum(int(s) for s in bh["dimEUnitsSize"]) + sizes[0] + sizes[1]
        raw = blob[start : start + sizes[2]]
    except (KeyError, TypeError, ValueError, IndexError):
        return lib
    if sizes[2] == 0 or len(raw) != sizes[2] or sizes[2] % 32:
        return lib
    fields = [raw[i : i + 32].split(b"\0", 1)[0].decode("latin-1") for i in range(0, len(raw), 32)]
    labels = fields[1:]  # the first field labels the dimension as a whole
    if len(labels) != len(lib) or not all(
        b.startswith(a) for a, b in zip(labels, lib, strict=True)
    ):
        log.warning("%s: layer labels disagree with igor2's; using igor2's", path.name)
        return lib
    return labels


def read_ibw(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """Reader for Igor binary waves (Asylum Research ``.ibw``) through ``igor2``.

    ``channel`` is a layer label (``HeightRetrace``, ``AmplitudeRetrace``, ...); default
    ``HeightRetrace``, else the first layer whose label contains "height", else layer 0.
    """
    binarywave = require("igor2.binarywave", "igor2", path, "Igor .ibw")
    blob = read_blob(path)
    _ibw_check_sizes(path, blob)
    igor_log = logging.getLogger("igor2")
    level = igor_log.level
    try:
        # igor2 logs a failed reshape with the whole data buffer in the message: mute it
        igor_log.setLevel(logging.CRITICAL)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            d = binarywave.load(io.BytesIO(blob))
        version = int(d["version"])
        wave = d["wave"]
        wh = wave["wave_header"]
        data = np.asarray(wave["wData"])
    except Exception as exc:
        raise TopographyError(
            f"{path}: not a readable Igor binary wave (igor2 failed with "
            f"{type(exc).__name__}{detail(exc)})"
        ) from None
    finally:
        igor_log.setLevel(level)
    if version != 5:
        raise TopographyError(
            f"{path}: Igor binary wave version {version} holds 1-D data only; an image needs "
            "version 5"
        )
    if data.dtype.kind not in "iuf" or data.ndim not in (2, 3):
        raise TopographyError(
            f"{path}: the wave is not an image: {data.ndim}-D {data.dtype} data of shape "
            f"{data.shape}"
        )
    try:
        ndim = [int(n) for n in wh["nDim"]]
        sfa = [float(v) for v in wh["sfA"]]
        sfb = [float(v) for v in wh["sfB"]]
        dim_units = [_ibw_text(u) for u in wh["dimUnits"]]
        data_units = _ibw_text(wh["dataUnits"])
    except (KeyError, TypeError, ValueError) as exc:
        raise TopographyError(f"{path}: Igor wave header is malformed ({exc!r})") from None
    ext_data = _ibw_text(wave.get("data_units", b""))
    ext_dims = [_ibw_text(u) for u in (wave.get("dimension_units") or [])]
    data_units = ext_data or data_units
    for i, u in enumerate(ext_dims[:2]):
        if u:
            dim_units[i] = u
    nx, ny = data.shape[0], data.shape[1]
    if ndim[:2] != [nx, ny]:
        raise TopographyError(
            f"{path}: Igor wave header says {ndim[:2]} points, the data holds {[nx, ny]}"
        )
    check_dims(path, nx, ny)
    if data.ndim == 2:
        layers = [_ibw_text(wh.get("bname", b"")) or "layer 0"]
        data = data[:, :, None]
    else:
        layers = _ibw_layer_labels(blob, wave, path)
        if len(layers) != data.shape[2]:
            layers = [f"layer {k}" for k in range(data.shape[2])]
    if channel is not None:
        pick = [k for k, t in enumerate(layers) if t == channel] or [
            k for k, t in enumerate(layers) if t.lower() == channel.strip().lower()
        ]
        if not pick:
            raise not_found(path, channel, layers)
        k = pick[0]
    else:
        cand = [i for i, t in enumerate(layers) if t == "HeightRetrace"] or [
            i for i, t in enumerate(layers) if "height" in t.lower()
        ]
        k = cand[0] if cand else 0
        log.info("%s: reading layer %r (of %s)", path.name, layers[k], layers)
    for name, v in (("sfA x", sfa[0]), ("sfA y", sfa[1])):
        if not (math.isfinite(v) and v > 0):
            raise TopographyError(f"{path}: Igor wave scaling {name} = {v!r} must be > 0")
    if not (math.isfinite(sfb[0]) and math.isfinite(sfb[1])):
        raise TopographyError(f"{path}: Igor wave offset sfB is not finite")
    assumed: list[str] = []
    fxy = unit_factor(
        dim_units[0] or None,
        what="lateral (x dimension)",
        path=path,
        lateral=True,
        assumed=assumed,
    )
    fxy_y = unit_factor(
        dim_units[1] or None,
        what="lateral (y dimension)",
        path=path,
        lateral=True,
        assumed=[],
    )
    fz, is_length = z_factor(
        data_units,
        path=path,
        what=f"layer {layers[k]!r}",
        empty_means_metres=True,
        assumed=assumed,
    )
    # Igor: first index x (fast), second y; Gwyddion's frame puts the last y index in row 0
    z = data[:, :, k].T[::-1, :]
    dx, dy = sfa[0] * fxy, sfa[1] * fxy_y
    meta: dict[str, Any] = {
        "source": str(path),
        "sha256": hashlib.sha256(blob).hexdigest(),
        "format": "ibw",
        "channel": layers[k],
        "channel_index": k,
        "channels_in_file": layers,
        "z_units_in_file": data_units or None,
        "xy_units_in_file": dim_units[0] or None,
        "processing": [],
        "units_assumed": assumed,
        "height_is_length": is_length,
        "orientation": orientation(
            flipped_rows=True,
            flipped_cols=False,
            note=(
                "Igor wave: first index x, second y; layer transposed and its rows reversed "
                "(row 0 = the largest y index), origin at the wave offset sfB, as Gwyddion "
                "reads it"
            ),
        ),
        "reader": lib_version("igor2"),
        "wave_name": _ibw_text(wh.get("bname", b"")),
    }
    return finish(
        path,
        z=z,
        fz=fz,
        dx_nm=dx,
        dy_nm=dy,
        caller_nm=pixel_size_nm,
        origin_nm=(sfb[0] * fxy, sfb[1] * fxy_y),  # Gwyddion's offsets (not sfB - sfA/2)
        meta=meta,
    )
