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
:class:`~spm_scan.base.errors.TopographyError` whose message names the file and the problem.

Coordinates follow the project convention (see :func:`spm_scan.base.units.pixel_to_xy`, the one
place where pixels become nm): pixel ``(i, j)`` has its centre at
``x = x0 + (j + 0.5) * px``, ``y = y0 + (i + 0.5) * px``, in Gwyddion's frame: row 0 is the
row Gwyddion shows at the top (the smallest ``y``; ``y`` grows down the rows), so a position
read off Gwyddion is the same position here.  For ``.gsf``, ``.gwy`` and ``.npy`` that is the
file's first row; the native readers (:mod:`spm_scan.sample.readers`) reverse the rows or
columns where Gwyddion's import of the format does (Nanonis ``SCAN_DIR = up`` frames and
backward channels, Igor waves, JPK grids), checked against ``gwyddion --convert-to-gwy`` on
every bundled file (tests/spm_scan/sample/test_gwyddion_frame.py).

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
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from spm_scan.base.errors import (
    SpmScanError,
    TopographyError,
    check_positive,
)
from spm_scan.base.units import pixel_to_xy

__all__ = [
    "MAX_PIXELS",
    "MIN_SIDE_PX",
    "Topography",
]

log = logging.getLogger(__name__)

#: Largest image accepted, in pixels (``nx * ny``); guards against absurd header values.
MAX_PIXELS = 2**26
#: Smallest side accepted, in pixels: a bicubic spline surface needs at least 4x4 pixels.
MIN_SIDE_PX = 4
#: Relative tolerance between the x and y pixel sizes for pixels to count as square.
SQUARE_RTOL = 1e-6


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
    k = int(np.argmax(np.abs(out)))
    if abs(float(out.flat[k])) > MAX_HEIGHT_NM:
        r, c = np.unravel_index(k, out.shape)
        raise TopographyError(
            f"{name}: a height of {out[r, c]:.3g} nm (row {r}, column {c}); more than "
            f"{MAX_HEIGHT_NM:.0e} nm is no surface a probe reaches: a corrupt value or the "
            "wrong unit"
        )
    out.setflags(write=False)
    return out


MAX_HEIGHT_NM = 1e12
"""The largest height magnitude read, nm (a kilometre: a piezo's z range is micrometres).  A
single corrupt 1e300 made the slope infinite and the error blamed the designed gain."""

MAX_ORIGIN_PX = float(2**32)
"""How far from 0 an image's origin may lie, in pixels: float64 positions there still resolve
a millionth of a pixel (a 10^20 nm origin made every width 0 nm, and the errors blamed it)."""


@dataclass(frozen=True, kw_only=True, eq=False)
class Topography:
    """A height map in nm on square pixels, with its provenance.

    Attributes
    ----------
    height_nm : ndarray, shape (ny, nx), float64
        Heights in nm, finite, at least 4x4.  Row 0 has the smallest y: the top row of
        Gwyddion's view of the file.  Stored as a read-only copy.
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
        far = max(abs(x0), abs(y0))
        if far > MAX_ORIGIN_PX * px:  # x0 + 64 px == x0: every size and position breaks
            raise TopographyError(
                f"{name}: origin_nm: ({x0:g}, {y0:g}) nm is {far / px:.3g} pixels from 0; "
                f"positions that far lose the pixel to rounding (at most {MAX_ORIGIN_PX:.3g} "
                "pixels)"
            )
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
