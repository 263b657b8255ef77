"""Native SPM file formats: readers registered with :func:`spm_scan.sample.readers.register_reader`.

Importing this module registers the readers below (:func:`register_all` does it again, e.g.
after a test replaced the registry).  Each one returns a :class:`~spm_scan.sample.topography.Topography`
with the same metadata keys as the built-in readers (``source``, ``sha256``, ``format``,
``channel``, ``z_units_in_file``, ``xy_units_in_file``, ``processing``, ``units_assumed``,
``pixel_size_in_file_nm``, ``pixel_size_source``) plus ``height_is_length`` and
``orientation``, and raises :class:`~spm_scan.base.errors.TopographyError` naming the file and the
problem for anything it cannot read (empty, truncated, wrong sizes, garbage).  Where a
maintained library does the parsing it is an optional dependency of the ``formats`` extra;
without it the reader raises :class:`~spm_scan.base.errors.FormatNotSupportedError` naming the
package and ``pip install 'spm-scan[formats]'`` (the AFMReader formats: ``spm-scan[afmreader]``,
an extra of its own since AFMReader pulls ~180 MB through pySPM).

========================  ===========================  =========================================
suffix                    format                       read by
========================  ===========================  =========================================
``.sxm``                  Nanonis scan                 ``nanonispy2``
``.ibw``                  Igor binary wave (Asylum)    ``igor2``
``.gwy``                  Gwyddion 2 (``GWYP``)        ``gwyfile`` (the reader in
                                                       :mod:`spm_scan.sample.topography`), after a
                                                       bounds check of the object tree here
``.gwy``                  Gwyddion 1 (``GWYO``)        a small bounds-checked parser here: no
                                                       maintained Python library reads it
``.dat``                  SPIEPy demo raw image        a few lines here (two uint32 + float64)
``.jpk``, ``.jpk-qi-image``  JPK image, QI map image   ``tifffile``, the JPK tags interpreted
                          (TIFF)                       in :mod:`~spm_scan.sample.readers.jpk`
``.spm``, ``.000``-``.009``  Bruker Nanoscope          ``AFMReader`` (through ``pySPM``)
``.asd``                  HS-AFM movie (first frame)   ``AFMReader``
``.stp``, ``.top``        WSxM                         ``AFMReader``
========================  ===========================  =========================================

Orientation: one frame, Gwyddion's.  Every reader returns the image as Gwyddion's import of
the format gives it: row 0 is the row Gwyddion shows at the top, pixel ``(i, j)`` centred at
``x = x0 + (j + 0.5) px``, ``y = y0 + (i + 0.5) px`` (``y`` grows down the rows, as Gwyddion's
coordinates do), with Gwyddion's origin ``(x0, y0)``: a feature read off Gwyddion at (x, y) is
at (x, y) here, for ``--start`` and in every record.  Checked value by value against
``gwyddion --convert-to-gwy`` (Gwyddion 2.62) on every bundled file that Gwyddion reads
(tests/spm_scan/sample/test_gwyddion_frame.py); ``metadata["orientation"]`` says what was
reversed relative to the file's order:

* Nanonis stores each scan line in acquisition order.  Backward channels (right to left) are
  mirrored left-right; a ``SCAN_DIR = up`` frame (its first line at the bottom) is reversed
  top-bottom so that row 0 is the frame's top line, a ``down`` frame is kept (Gwyddion's
  rules).  The origin is ``SCAN_OFFSET`` (the frame centre) minus half the frame; a rotated
  frame (``SCAN_ANGLE`` not 0) is read in its own axes and its origin is taken relative to the
  frame centre (logged, and recorded in ``scan_angle_deg``; no rotated file is bundled to check
  it against Gwyddion).
* Igor waves store ``x`` (fast) as the first index and ``y`` as the second: the layer is
  transposed and its rows reversed (row 0 = the last ``y`` index), and the origin is the wave
  offset ``sfB`` taken as the image corner, as Gwyddion's Igor import does (Igor's own
  scaling ``sfB + i * sfA`` would put the first point's centre there, half a pixel away).
* Gwyddion 1 containers, like Gwyddion 2 files and GSF, store row 0 first: nothing is changed.
* JPK images store the line at the grid origin first: the rows are reversed (row 0 = the last
  line), or kept in file order where ``Grid-Reflect`` says the slow axis runs the other way
  (Gwyddion's JPK rule; no reflected file is bundled to check it); the origin is the grid origin
  (``Grid-x0``, ``Grid-y0``).
* AFMReader returns Bruker images with the top line first (Nanoscope stores the bottom line
  first), as Gwyddion's Nanoscope import orders them: taken as AFMReader returns them.  WSxM
  and ASD images too.  No sample file of these formats ships with spm-scan, so their frame
  is as documented, not tested.
* The SPIEPy raw format records no geometry: rows are taken in file order (Gwyddion does not
  read it).

Units.  Heights and lengths are converted to nm.  A channel whose unit is not a length
(Nanonis ``Frequency_Shift`` in Hz, ``Current`` in A, ...) is still loaded, as a potential
field one can scan: its values stay in the file's unit (``height_nm`` then holds Hz, A, ...),
``metadata["z_units_in_file"]`` names that unit and ``metadata["height_is_length"]`` is
``False`` (it is ``True`` for every length channel).  AFMReader returns heights already in nm
(its documented contract) and gives no unit: those readers record ``z_units_in_file = "nm"``
and ``metadata["units_from"] = "AFMReader"``.
"""

from __future__ import annotations

import importlib
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

from spm_scan.base.errors import (
    FormatNotSupportedError,
    SpmScanError,
    TopographyError,
    check_positive,
)
from spm_scan.sample.readers import plugins
from spm_scan.sample.readers.common import sha256_file
from spm_scan.sample.topography import Topography

__all__ = [
    "ENTRY_POINT_GROUP",
    "READERS",
    "Reader",
    "load_topography",
    "reader_for",
    "register_reader",
    "supported_suffixes",
]

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = plugins.ENTRY_POINT_GROUP

_GSF, _NPY, _GWY, _JPK = (f"spm_scan.sample.readers.{m}" for m in ("gsf", "npy", "gwy", "jpk"))
_NANONIS, _IGOR, _SPIEPY, _AFM = (
    f"spm_scan.sample.readers.{m}" for m in ("nanonis", "igor", "spiepy", "afmreader")
)

#: Suffix -> ``(module, function)`` of its reader, imported when a file of that kind is read
#: (as python-can keeps its interfaces): reading a ``.gsf`` never imports an optional library.
READERS: dict[str, tuple[str, str]] = {
    ".gsf": (_GSF, "read_gsf"),
    ".npy": (_NPY, "read_npy"),
    ".gwy": (_GWY, "read_gwy"),
    ".sxm": (_NANONIS, "read_sxm"),
    ".ibw": (_IGOR, "read_ibw"),
    ".dat": (_SPIEPY, "read_spiepy_dat"),
    **{s: (_AFM, "read_bruker") for s in (".spm", *(f".{n:03d}" for n in range(10)))},
    ".jpk": (_JPK, "read_jpk"),
    ".jpk-qi-image": (_JPK, "read_jpk"),
    ".asd": (_AFM, "read_asd"),
    ".stp": (_AFM, "read_wsxm_stp"),
    ".top": (_AFM, "read_wsxm_top"),
}


def reader_for(suffix: str, path: Path | None = None) -> Callable[..., Topography] | None:
    """The reader for a suffix (lower case, with the dot): a registered one, else the table's,
    else an installed plug-in's (:mod:`spm_scan.sample.readers.plugins`, imported now).

    ``path`` only names the file in a plug-in's errors.
    """
    if suffix in _REGISTERED:
        return _REGISTERED[suffix]
    entry = READERS.get(suffix)
    if entry is None:
        eps = plugins.reader_plugins(set(READERS)).get(suffix)
        if not eps:
            return None
        return plugins.load_reader_plugin(path or Path(f"*{suffix}"), suffix, eps)
    plugins.warn_shadowed(suffix)  # a plug-in claiming a built-in suffix is said, not used
    module, name = entry
    reader: Callable[..., Topography] = getattr(importlib.import_module(module), name)
    return reader


class Reader(Protocol):
    """A file reader: ``reader(path, *, pixel_size_nm, channel) -> Topography``."""

    def __call__(
        self, path: Path, *, pixel_size_nm: float | None, channel: str | None
    ) -> Topography: ...


_REGISTERED: dict[str, Callable[..., Topography]] = {}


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
    _REGISTERED[_norm_suffix(suffix)] = reader


def supported_suffixes() -> list[str]:
    """Readable suffixes, lower case with the dot, sorted (e.g. ``['.gsf', '.gwy', '.npy']``):
    the built-in and registered ones and those of installed plug-ins (not imported)."""
    return sorted({*READERS, *_REGISTERED, *plugins.reader_plugins(set(READERS))})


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
    reader = reader_for(suffix, p)
    if reader is None:
        raise FormatNotSupportedError(
            f"{p}: no reader for suffix {p.suffix or '(none)'!r}; supported: "
            f"{', '.join(supported_suffixes())} (more with a reader plug-in: entry-point "
            f"group {ENTRY_POINT_GROUP!r}, docs/readers.md)"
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
        meta.setdefault("sha256", sha256_file(p))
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
