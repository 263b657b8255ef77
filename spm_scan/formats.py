"""Native SPM file formats: readers registered with :func:`spm_scan.topography.register_reader`.

Importing this module registers the readers below (:func:`register_all` does it again, e.g.
after a test replaced the registry).  Each one returns a :class:`~spm_scan.topography.Topography`
with the same metadata keys as the built-in readers (``source``, ``sha256``, ``format``,
``channel``, ``z_units_in_file``, ``xy_units_in_file``, ``processing``, ``units_assumed``,
``pixel_size_in_file_nm``, ``pixel_size_source``) plus ``height_is_length`` and
``orientation``, and raises :class:`~spm_scan.errors.TopographyError` naming the file and the
problem for anything it cannot read (empty, truncated, wrong sizes, garbage).  Where a
maintained library does the parsing it is an optional dependency of the ``formats`` extra;
without it the reader raises :class:`~spm_scan.errors.FormatNotSupportedError` naming the
package and ``pip install 'spm-scan[formats]'``.

========================  ===========================  =========================================
suffix                    format                       read by
========================  ===========================  =========================================
``.sxm``                  Nanonis scan                 ``nanonispy2``
``.ibw``                  Igor binary wave (Asylum)    ``igor2``
``.gwy``                  Gwyddion 2 (``GWYP``)        ``gwyfile`` (the reader in
                                                       :mod:`spm_scan.topography`), after a
                                                       bounds check of the object tree here
``.gwy``                  Gwyddion 1 (``GWYO``)        a small bounds-checked parser here: no
                                                       maintained Python library reads it
``.dat``                  SPIEPy demo raw image        a few lines here (two uint32 + float64)
``.spm``, ``.000``-``.009``  Bruker Nanoscope          ``AFMReader`` (through ``pySPM``)
``.jpk``                  JPK image (TIFF)             ``AFMReader`` (through ``tifffile``)
``.asd``                  HS-AFM movie (first frame)   ``AFMReader``
``.stp``, ``.top``        WSxM                         ``AFMReader``
========================  ===========================  =========================================

Orientation.  Every reader returns row 0 = smallest ``y`` and ``x`` increasing with the column
(the project convention, :mod:`spm_scan.surface`), in the frame of the format's own axes;
``metadata["orientation"]`` says what was flipped and why:

* Nanonis stores each scan line in acquisition order: backward channels run right to left,
  and a ``SCAN_DIR = down`` frame starts with its top line (largest ``y`` of the Nanonis scan
  frame, whose ``y`` points up).  Backward channels are therefore mirrored left-right and
  ``down`` frames top-bottom, so that forward and backward images of one frame coincide and
  row 0 is the bottom line (Gwyddion's own Nanonis import makes the opposite choice, row 0 at
  the top, because it displays row 0 at the top).  The origin comes from ``SCAN_OFFSET`` (the
  frame centre); a rotated frame (``SCAN_ANGLE`` not 0) is read in its own axes and its origin
  is taken relative to the frame centre (logged, and recorded in ``scan_angle_deg``).
* Igor waves store ``x`` (fast) as the first index and ``y`` as the second, both increasing with
  the index: the layer is transposed, not flipped.  Igor scaling ``sfB + i * sfA`` places point
  centres, so the origin (the image corner) is ``sfB - sfA / 2``.
* Gwyddion 1 containers, like Gwyddion 2 files, store row 0 first (Gwyddion's ``y`` points down
  the screen): nothing is flipped.
* AFMReader flips Bruker and JPK images so that row 0 is at the top (the vendors' display);
  that flip is undone here, giving the rows in file order (these instruments store the bottom
  line first).  WSxM and ASD images are taken as AFMReader returns them.  No sample file of
  these formats ships with spm-scan, so their orientation is as documented, not tested.
* The SPIEPy raw format records no geometry: rows are taken in file order.

Units.  Heights and lengths are converted to nm.  A channel whose unit is not a length
(Nanonis ``Frequency_Shift`` in Hz, ``Current`` in A, ...) is still loaded, as a potential
field one can scan: its values stay in the file's unit (``height_nm`` then holds Hz, A, ...),
``metadata["z_units_in_file"]`` names that unit and ``metadata["height_is_length"]`` is
``False`` (it is ``True`` for every length channel).  AFMReader returns heights already in nm
(its documented contract) and gives no unit: those readers record ``z_units_in_file = "nm"``
and ``metadata["units_from"] = "AFMReader"``.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import io
import logging
import math
import re
import struct
import warnings
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from spm_scan import topography as _topo
from spm_scan.errors import FormatNotSupportedError, SpmScanError, TopographyError
from spm_scan.topography import Topography, length_unit_to_nm, register_reader

__all__ = [
    "AFMREADER_SUFFIXES",
    "NATIVE_SUFFIXES",
    "register_all",
]

log = logging.getLogger(__name__)

_EXTRA = "install spm-scan[formats] (pip install 'spm-scan[formats]')"

#: Suffixes read by the readers of this module (besides ``.gwy``, shared with gwyfile).
NATIVE_SUFFIXES = (".sxm", ".ibw", ".gwy", ".dat")
#: Suffixes read through AFMReader.
AFMREADER_SUFFIXES = (".spm", *(f".{n:03d}" for n in range(10)), ".jpk", ".asd", ".stp", ".top")


# --------------------------------------------------------------------------------------
# shared helpers
# --------------------------------------------------------------------------------------
def _require(module: str, package: str, path: Path, what: str) -> ModuleType:
    """Import an optional dependency or raise :class:`FormatNotSupportedError`."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise FormatNotSupportedError(
            f"{path}: reading {what} files needs the optional '{package}' library: {_EXTRA}"
        ) from None


def _lib_version(dist: str) -> str:
    try:
        return f"{dist} {importlib.metadata.version(dist)}"
    except importlib.metadata.PackageNotFoundError:
        return dist


def _detail(exc: BaseException) -> str:
    """``": message"`` of a library's exception, cut to 300 characters ("" if empty)."""
    msg = str(exc)
    if len(msg) > 300:
        msg = msg[:300] + "..."
    return f": {msg}" if msg else ""


def _read_blob(path: Path) -> bytes:
    """The file's bytes; an empty file is an error."""
    if path.stat().st_size == 0:
        raise TopographyError(f"{path}: file is empty")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise TopographyError(f"{path}: cannot read: {exc}") from None


def _z_factor(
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


def _orientation(*, flipped_rows: bool, flipped_cols: bool, note: str) -> dict[str, Any]:
    return {
        "row0": "smallest y",
        "x": "increases with column",
        "flipped_rows": flipped_rows,
        "flipped_cols": flipped_cols,
        "note": note,
    }


def _finish(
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
    px = _topo._pixel_size(path, dx_nm=dx_nm, dy_nm=dy_nm, caller_nm=caller_nm, meta=meta)
    return Topography(
        height_nm=np.asarray(z, dtype=np.float64) * fz,
        pixel_size_nm=px,
        origin_nm=origin_nm,
        metadata=meta,
    )


def _not_found(path: Path, channel: str, available: list[str]) -> TopographyError:
    return TopographyError(
        f"{path}: channel {channel!r} not found; available channels: "
        f"{', '.join(repr(a) for a in available)}"
    )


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
        raise _not_found(path, channel, selectors)
    return match[0], direction, selectors


def _read_sxm(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """Reader for Nanonis ``.sxm`` scans (``nanonispy2``; see the module docstring).

    ``channel`` is a name from the header's DATA_INFO table (``Z``, ``Current``,
    ``Frequency_Shift``; case and ``_``/space are forgiven), forward by default; append
    ``_backward`` (or ``_forward``) for a direction: ``channel="Z_backward"``.
    """
    nread = _require("nanonispy2.read", "nanonispy2", path, "Nanonis .sxm")
    blob = _read_blob(path)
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
            f"{path}: {what} (nanonispy2 failed with {type(exc).__name__}{_detail(exc)})"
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
    _topo._check_dims(path, nx, ny)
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
    flip_rows = scan_dir == "down"
    z = raw[:, ::-1] if flip_cols else raw
    z = z[::-1, :] if flip_rows else z
    unit = units[names.index(name)]
    assumed: list[str] = []
    fz, is_length = _z_factor(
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
        "orientation": _orientation(
            flipped_rows=flip_rows,
            flipped_cols=flip_cols,
            note=(
                "Nanonis scan frame (y up); lines stored in acquisition order: backward "
                "channels mirrored left-right, SCAN_DIR=down frames top-bottom"
            ),
        ),
        "reader": _lib_version("nanonispy2"),
        "header": {
            k: str(hdr[k]).strip()
            for k in ("rec_date", "rec_time", "bias", "scan_time", "comment", "scan_file")
            if k in hdr
        },
    }
    return _finish(
        path,
        z=z,
        fz=fz,
        dx_nm=w_nm / nx,
        dy_nm=h_nm / ny,
        caller_nm=pixel_size_nm,
        origin_nm=origin,
        meta=meta,
    )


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


def _read_ibw(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """Reader for Igor binary waves (Asylum Research ``.ibw``) through ``igor2``.

    ``channel`` is a layer label (``HeightRetrace``, ``AmplitudeRetrace``, ...); default
    ``HeightRetrace``, else the first layer whose label contains "height", else layer 0.
    """
    binarywave = _require("igor2.binarywave", "igor2", path, "Igor .ibw")
    blob = _read_blob(path)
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
            f"{type(exc).__name__}{_detail(exc)})"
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
    _topo._check_dims(path, nx, ny)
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
            raise _not_found(path, channel, layers)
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
    fxy = _topo._unit_factor(
        dim_units[0] or None,
        what="lateral (x dimension)",
        path=path,
        lateral=True,
        assumed=assumed,
    )
    fxy_y = _topo._unit_factor(
        dim_units[1] or None,
        what="lateral (y dimension)",
        path=path,
        lateral=True,
        assumed=[],
    )
    fz, is_length = _z_factor(
        data_units,
        path=path,
        what=f"layer {layers[k]!r}",
        empty_means_metres=True,
        assumed=assumed,
    )
    z = data[:, :, k].T  # Igor: first index x (fast), second y; both increase with the index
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
        "orientation": _orientation(
            flipped_rows=False,
            flipped_cols=False,
            note="Igor wave: first index x, second y, both increasing; layer transposed",
        ),
        "reader": _lib_version("igor2"),
        "wave_name": _ibw_text(wh.get("bname", b"")),
    }
    return _finish(
        path,
        z=z,
        fz=fz,
        dx_nm=dx,
        dy_nm=dy,
        caller_nm=pixel_size_nm,
        origin_nm=(sfb[0] * fxy - dx / 2, sfb[1] * fxy_y - dy / 2),
        meta=meta,
    )


# --------------------------------------------------------------------------------------
# Gwyddion 1 container (GWYO)
# --------------------------------------------------------------------------------------
# Why a parser here: gwyfile (and pycroscopy-gwyfile, AFMReader's .gwy reader) read only the
# Gwyddion 2 layout (magic GWYP).  Gwyddion 1 wrote the top-level GwyContainer differently:
# each item is (uint32 GType, key string, value) instead of (key, type char, value); the
# objects inside (GwyDataField, GwySIUnit) already use the Gwyddion 2 component layout.  The
# parser below reads exactly that, checks every length against the bytes that are there, and
# caps nesting, so a corrupt file gives a TopographyError, never a crash, a hang or a huge
# allocation.  The same walk checks Gwyddion 2 files before gwyfile (which can hang on a
# truncated one) reads them.
_GWYO_MAGIC = b"GWYO"
_GWYP_MAGIC = b"GWYP"
_GTYPE = {20: "b", 16: "c", 24: "i", 40: "q", 60: "d", 64: "s", 80: "o"}  # GType << 2 ids
_GWY_SCALAR = {"b": (1, "<?"), "c": (1, "<B"), "i": (4, "<i"), "q": (8, "<q"), "d": (8, "<d")}
_GWY_ARRAY = {"C": "<u1", "I": "<i4", "Q": "<i8", "D": "<f8"}
_GWY_MAX_DEPTH = 16


class _GwyoError(Exception):
    """A structural problem in a GWYO file (turned into a TopographyError)."""


class _Cursor:
    """Bounds-checked reading of ``buf[pos:end]``."""

    def __init__(self, buf: bytes, pos: int, end: int) -> None:
        self.buf, self.pos, self.end = buf, pos, end

    def take(self, n: int, what: str) -> bytes:
        if n < 0 or self.pos + n > self.end:
            raise _GwyoError(f"{what} runs past the end of its data (at byte {self.pos})")
        b = self.buf[self.pos : self.pos + n]
        self.pos += n
        return b

    def u32(self, what: str) -> int:
        return int(struct.unpack("<I", self.take(4, what))[0])

    def cstr(self, what: str) -> str:
        nul = self.buf.find(b"\0", self.pos, self.end)
        if nul < 0:
            raise _GwyoError(f"{what} has no terminating NUL (at byte {self.pos})")
        raw = self.buf[self.pos : nul]
        self.pos = nul + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            return raw.decode("latin-1")  # Gwyddion 1 wrote 'µ' as latin-1 0xb5


def _gwy_object(cur: _Cursor, depth: int) -> dict[str, Any]:
    """A serialised Gwyddion object: name, uint32 size, then typed components."""
    if depth > _GWY_MAX_DEPTH:
        raise _GwyoError(f"objects nested deeper than {_GWY_MAX_DEPTH}")
    name = cur.cstr("object name")
    size = cur.u32(f"size of {name}")
    inner = _Cursor(cur.buf, cur.pos, cur.pos + size)
    if inner.end > cur.end:
        raise _GwyoError(f"object {name} claims {size} bytes, more than the file holds")
    obj: dict[str, Any] = {"__type__": name}
    while inner.pos < inner.end:
        key = inner.cstr(f"component name in {name}")
        kind = inner.take(1, f"type of {name}.{key}").decode("latin-1")
        obj[key] = _gwy_value(inner, kind, f"{name}.{key}", depth)
    cur.pos = inner.end
    return obj


def _gwy_value(cur: _Cursor, kind: str, what: str, depth: int) -> Any:
    if kind in _GWY_SCALAR:
        n, fmt = _GWY_SCALAR[kind]
        return struct.unpack(fmt, cur.take(n, what))[0]
    if kind == "s":
        return cur.cstr(what)
    if kind == "o":
        return _gwy_object(cur, depth + 1)
    if kind in _GWY_ARRAY:
        count = cur.u32(f"length of {what}")
        dt = np.dtype(_GWY_ARRAY[kind])
        return np.frombuffer(cur.take(count * dt.itemsize, what), dtype=dt).copy()
    if kind in ("S", "O"):
        count = cur.u32(f"length of {what}")
        if count > cur.end - cur.pos:
            raise _GwyoError(f"{what} claims {count} items, more than the bytes left")
        if kind == "S":
            return [cur.cstr(what) for _ in range(count)]
        return [_gwy_object(cur, depth + 1) for _ in range(count)]
    raise _GwyoError(f"{what} has unknown component type {kind!r}")


def _gwyo_container(blob: bytes) -> dict[str, Any]:
    """The items of a Gwyddion 1 top-level GwyContainer, key -> value."""
    cur = _Cursor(blob, len(_GWYO_MAGIC), len(blob))
    name = cur.cstr("container name")
    if name != "GwyContainer":
        raise _GwyoError(f"the top object is {name!r}, not a GwyContainer")
    size = cur.u32("container size")
    if cur.pos + size > len(blob):
        raise _GwyoError(
            f"container claims {size} bytes, the file has {len(blob) - cur.pos} (truncated)"
        )
    inner = _Cursor(blob, cur.pos, cur.pos + size)
    items: dict[str, Any] = {}
    while inner.pos < inner.end:
        gtype = inner.u32("item type")
        key = inner.cstr("item key")
        kind = _GTYPE.get(gtype)
        if kind is None:
            raise _GwyoError(f"item {key!r} has unknown GType {gtype}")
        items[key] = _gwy_value(inner, kind, f"item {key!r}", 0)
    return items


def _gwyo_unit(obj: Any) -> str | None:
    if isinstance(obj, dict):
        s = obj.get("unitstr")
        return str(s) if s else None
    return None


def _read_gwyo(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """Reader for old Gwyddion 1 ``.gwy`` containers (magic ``GWYO``).

    Values are in base SI units whatever SI prefix the unit string shows: Gwyddion 1 stored
    the unit string for display only, and Gwyddion 2 drops the prefix when it imports such a
    file (``GwyddionReader_bipm.gwy`` says ``µm``/``nm`` for values stored in metres).
    """
    blob = _read_blob(path)
    if blob[:4] != _GWYO_MAGIC:
        raise TopographyError(f"{path}: not an old Gwyddion 1 container (magic {blob[:4]!r})")
    try:
        items = _gwyo_container(blob)
    except _GwyoError as exc:
        raise TopographyError(f"{path}: corrupt old Gwyddion 1 container (GWYO): {exc}") from None
    fields: list[tuple[int, str, dict[str, Any]]] = []
    for key, v in items.items():
        m = _topo._GWY_CHANNEL_KEY.match(key)
        if m and isinstance(v, dict) and v.get("__type__") == "GwyDataField":
            n = int(m.group(1))
            fields.append((n, str(items.get(f"/{n}/data/title", f"channel {n}")), v))
    if not fields:
        raise TopographyError(
            f"{path}: the old Gwyddion 1 container (GWYO) holds no image (data field)"
        )
    fld = _topo.gwy_data_field(path, fields, channel)
    num, title, df, titles = fld.index, fld.title, fld.field, fld.titles
    nx, ny, xreal, yreal, xoff, yoff = fld.nx, fld.ny, fld.xreal, fld.yreal, fld.xoff, fld.yoff
    assumed: list[str] = []
    xy_units = _gwyo_unit(df.get("si_unit_xy"))
    z_units = _gwyo_unit(df.get("si_unit_z"))
    # base SI: any prefixed metre means metres; the prefix is display-only (see docstring)
    if xy_units is None:
        log.warning("%s: no lateral unit in the file; assuming metres", path.name)
        assumed.append(f"lateral (channel {title!r}): m")
    elif length_unit_to_nm(xy_units, lateral=True) is None:
        raise TopographyError(
            f"{path}: unknown lateral unit {xy_units!r} of channel {title!r}: expected a length"
        )
    fz, is_length = _z_factor(
        None if z_units is None else ("m" if length_unit_to_nm(z_units) else z_units),
        path=path,
        what=f"height (channel {title!r})",
        empty_means_metres=True,
        assumed=assumed,
    )
    meta: dict[str, Any] = {
        "source": str(path),
        "sha256": hashlib.sha256(blob).hexdigest(),
        "format": "gwy",
        "container": "GWYO (Gwyddion 1)",
        "channel": title,
        "channel_index": num,
        "channels_in_file": titles,
        "z_units_in_file": z_units,
        "xy_units_in_file": xy_units,
        "units_prefix_ignored": True,
        "processing": [],
        "units_assumed": assumed,
        "height_is_length": is_length,
        "orientation": _orientation(
            flipped_rows=False, flipped_cols=False, note="Gwyddion: row 0 first in the file"
        ),
        "reader": "spm_scan.formats (GWYO parser)",
    }
    if "/filename" in items:
        meta["original_filename"] = str(items["/filename"])
    return _finish(
        path,
        z=fld.data.astype(np.float64),
        fz=fz,
        dx_nm=xreal * 1e9 / nx,
        dy_nm=yreal * 1e9 / ny,
        caller_nm=pixel_size_nm,
        origin_nm=(xoff * 1e9, yoff * 1e9),
        meta=meta,
    )


def _read_gwy_any(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """``.gwy``: Gwyddion 1 (``GWYO``) here, anything else by the gwyfile reader."""
    with path.open("rb") as f:
        magic = f.read(4)
    if magic == _GWYO_MAGIC:
        return _read_gwyo(path, pixel_size_nm=pixel_size_nm, channel=channel)
    if magic == _GWYP_MAGIC:
        _require("gwyfile", "gwyfile", path, ".gwy")
        _check_gwyp(path)
    return _topo._read_gwy(path, pixel_size_nm=pixel_size_nm, channel=channel)


def _check_gwyp(path: Path) -> None:
    """Walk a Gwyddion 2 file's object tree with bounds checks before gwyfile reads it.

    gwyfile trusts every size and terminator: on a truncated file it can loop for ever
    (a missing NUL makes a component of size 0).  The same bounds-checked walk as for GWYO
    (Gwyddion 2 objects have the component layout parsed above) rejects such files first.
    """
    blob = _read_blob(path)
    try:
        cur = _Cursor(blob, len(_GWYP_MAGIC), len(blob))
        _gwy_object(cur, 0)
    except _GwyoError as exc:
        raise TopographyError(
            f"{path}: not a readable Gwyddion 2 .gwy file (truncated or corrupt: {exc})"
        ) from None


# --------------------------------------------------------------------------------------
# SPIEPy demo raw image (.dat)
# --------------------------------------------------------------------------------------
def _read_spiepy_dat(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """Reader for SPIEPy's raw demo images: ``uint32 ny, uint32 nx`` (little-endian), then
    ``ny * nx`` little-endian float64 heights, row 0 first, in metres (assumed: the format
    records no unit; a sidecar's ``z_units`` overrides).

    The format stores no pixel size: pass ``pixel_size_nm`` or put a JSON sidecar
    ``<stem>.json`` beside the file (keys as for ``.npy``: ``pixel_size_nm``, ``origin_nm``,
    ``z_units``, ``channel``, ``description``).
    """
    size = path.stat().st_size
    if size == 0:
        raise TopographyError(f"{path}: file is empty")
    if size < 8:
        raise TopographyError(
            f"{path}: too short for a SPIEPy raw image ({size} bytes; the shape alone takes 8)"
        )
    with path.open("rb") as f:
        head = f.read(8)
    ny, nx = (int(v) for v in np.frombuffer(head, dtype="<u4", count=2))
    if ny * nx > _topo.MAX_PIXELS or ny < 1 or nx < 1:
        raise TopographyError(
            f"{path}: not a SPIEPy raw image: the shape {ny}x{nx} read from the first 8 bytes "
            "is not a plausible image (the format is two little-endian uint32, then float64)"
        )
    _topo._check_dims(path, nx, ny)
    expected = 8 + nx * ny * 8
    if size != expected:
        what = "data is truncated" if size < expected else "wrong sizes"
        raise TopographyError(
            f"{path}: {what}: a SPIEPy raw image of {ny}x{nx} float64 takes {expected} bytes, "
            f"the file has {size}"
        )
    blob = _read_blob(path)
    z = np.frombuffer(blob, dtype="<f8", count=nx * ny, offset=8).reshape(ny, nx)
    sidecar = path.with_suffix(".json")
    side = _topo._read_sidecar(path, sidecar) if sidecar.is_file() else {}
    assumed: list[str] = []
    meta: dict[str, Any] = {
        "source": str(path),
        "sha256": hashlib.sha256(blob).hexdigest(),
        "format": "spiepy-dat",
        "channel": None,
        "z_units_in_file": "m",
        "xy_units_in_file": None,
        "processing": [],
        "units_assumed": assumed,
        "height_is_length": True,
        "orientation": _orientation(
            flipped_rows=False, flipped_cols=False, note="as stored (the format records none)"
        ),
        "reader": "spm_scan.formats (SPIEPy raw)",
    }
    side_px: float | None = None
    x0 = y0 = 0.0
    z_units = None
    if side:
        meta["sidecar"] = str(sidecar)
        meta["sidecar_sha256"] = _topo._sha256_file(sidecar)
        sc = _topo.parse_sidecar(path, sidecar, side)
        side_px = sc.pixel_size_nm
        if sc.origin_nm is not None:
            x0, y0 = sc.origin_nm
        z_units = sc.z_units
        if sc.channel is not None:
            meta["channel"] = sc.channel
        if sc.description is not None:
            meta["description"] = sc.description
    if z_units is None:
        log.info("%s: SPIEPy raw image: heights assumed to be in metres", path.name)
        assumed.append("height: m")
        fz, is_length = 1e9, True
    else:
        meta["z_units_in_file"] = z_units
        fz, is_length = _z_factor(
            z_units, path=path, what="height (z_units)", empty_means_metres=True, assumed=assumed
        )
    meta["height_is_length"] = is_length
    if channel is not None and channel != meta["channel"]:
        raise TopographyError(
            f"{path}: channel {channel!r} not found; a SPIEPy raw image holds one channel: "
            f"{meta['channel']!r}"
        )
    if pixel_size_nm is None and side_px is None:
        raise TopographyError(
            f"{path}: no pixel size (a SPIEPy raw image stores none): pass pixel_size_nm=... "
            f'(--pixel-size-nm) or write a sidecar {sidecar.name} holding {{"pixel_size_nm": <nm>}}'
        )
    topo = _finish(
        path,
        z=z,
        fz=fz,
        dx_nm=side_px,
        dy_nm=side_px,
        caller_nm=pixel_size_nm,
        origin_nm=(x0, y0),
        meta=meta,
    )
    if pixel_size_nm is None:
        m = dict(topo.metadata)
        m["pixel_size_source"] = "sidecar"
        topo = Topography(
            height_nm=topo.height_nm,
            pixel_size_nm=topo.pixel_size_nm,
            origin_nm=topo.origin_nm,
            metadata=m,
        )
    return topo


# --------------------------------------------------------------------------------------
# AFMReader: Bruker .spm/.00N, JPK .jpk, HS-AFM .asd, WSxM .stp/.top
# --------------------------------------------------------------------------------------
_BRUKER_MAGIC = b"\\*File list"
_BRUKER_END = b"\\*File list end"
_BRUKER_HEADER_SCAN_BYTES = 4 << 20
_TIFF_MAGICS = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")


def _afmreader(module: str, path: Path, what: str) -> ModuleType:
    """Import ``AFMReader.<module>`` and silence its loguru output (it logs every step)."""
    mod = _require(f"AFMReader.{module}", "AFMReader", path, what)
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
            f"{type(exc).__name__}{_detail(exc)})"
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
    try:
        z = np.asarray(image, dtype=np.float64)
        px = float(px_nm)
    except (TypeError, ValueError) as exc:
        raise TopographyError(f"{path}: AFMReader returned no usable image ({exc})") from None
    if z.ndim != 2:
        raise TopographyError(f"{path}: AFMReader returned a {z.ndim}-D array, not an image")
    ny, nx = z.shape
    _topo._check_dims(path, nx, ny)
    if not (math.isfinite(px) and px > 0):
        raise TopographyError(f"{path}: AFMReader gave pixel size {px!r} nm; expected > 0")
    if flipped_rows:
        z = z[::-1, :]
    meta: dict[str, Any] = {
        "source": str(path),
        "sha256": _topo._sha256_file(path),
        "format": fmt,
        "channel": channel,
        "z_units_in_file": "nm",
        "xy_units_in_file": "nm",
        "units_from": "AFMReader",
        "processing": [],
        "units_assumed": [],
        "height_is_length": True,
        "orientation": _orientation(flipped_rows=flipped_rows, flipped_cols=False, note=note),
        "reader": _lib_version("AFMReader"),
        **(extra or {}),
    }
    return _finish(
        path,
        z=z,
        fz=1.0,
        dx_nm=px,
        dy_nm=px,
        caller_nm=caller_nm,
        origin_nm=(0.0, 0.0),
        meta=meta,
    )


def _read_bruker(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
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
        note="AFMReader's top-first flip undone: rows in file order (Nanoscope: bottom first)",
    )


def _read_jpk(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
    """JPK ``.jpk`` images (TIFF) through AFMReader; default channel ``height_trace``."""
    jpk = _afmreader("jpk", path, "JPK .jpk")
    if path.stat().st_size == 0:
        raise TopographyError(f"{path}: file is empty")
    with path.open("rb") as f:
        if f.read(4) not in _TIFF_MAGICS:
            raise TopographyError(f"{path}: not a JPK image (not a TIFF file)")
    ch = channel or "height_trace"
    image, px = _afm_call(path, lambda: jpk.load_jpk(path, ch, flip_image=False), "JPK .jpk")
    return _afm_topography(
        path,
        image=image,
        px_nm=px,
        fmt="jpk",
        channel=ch,
        caller_nm=pixel_size_nm,
        flipped_rows=False,
        note="rows in file order (AFMReader's display flip not applied)",
    )


def _read_asd(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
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


def _wsxm_reader(kind: str) -> Callable[..., Topography]:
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

    read.__name__ = read.__qualname__ = f"_read_wsxm_{kind}"
    read.__doc__ = f"WSxM ``.{kind}`` images through AFMReader (one channel)."
    return read


# --------------------------------------------------------------------------------------
# registration
# --------------------------------------------------------------------------------------
def register_all() -> None:
    """Register every reader of this module with :func:`spm_scan.topography.register_reader`.

    Idempotent; called when the module is imported.  ``.gwy`` is taken over by a dispatcher
    that reads Gwyddion 1 (``GWYO``) files here and hands every other ``.gwy`` to the gwyfile
    reader of :mod:`spm_scan.topography`.
    """
    register_reader(".sxm", _read_sxm)
    register_reader(".ibw", _read_ibw)
    register_reader(".gwy", _read_gwy_any)
    register_reader(".dat", _read_spiepy_dat)
    for s in (".spm", *(f".{n:03d}" for n in range(10))):
        register_reader(s, _read_bruker)
    register_reader(".jpk", _read_jpk)
    register_reader(".asd", _read_asd)
    register_reader(".stp", _wsxm_reader("stp"))
    register_reader(".top", _wsxm_reader("top"))


register_all()
