"""Which image to scan and how to prepare it (:class:`SampleSpec`), and :func:`load_sample`:
file or bundled name -> prepared :class:`~spm_scan.sample.topography.Topography` ->
continuous :class:`~spm_scan.sample.surface.Surface`.

The file is the sample: by default nothing is prepared (``Preprocessing()``: no levelling, no
row alignment, no tip, no smoothing), so the simulated instrument scans the heights the file
holds; whatever a spec asks for is recorded in ``metadata["processing"]`` (``/entry/sample``).
:func:`read_sample` reads the file alone (its size and pixel choose the scanner:
:func:`instruments.sim.scanner_for`).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

from spm_scan.base.errors import TopographyError
from spm_scan.sample.levelling import Preprocessing, preprocess
from spm_scan.sample.readers import load_topography
from spm_scan.sample.surface import Surface, image_surface
from spm_scan.sample.topography import Topography

__all__ = [
    "ARRAY_SOURCE",
    "IN_MEMORY",
    "SampleSpec",
    "array_topography",
    "load_sample",
    "read_sample",
]

IN_MEMORY = "in memory"
"""The :class:`SampleSpec` ``path`` of a sample given in memory (an array, a topography not read
from a file as it is): there is no file to read again, its ``sha256`` identifies it."""
ARRAY_SOURCE = "in-memory array"
"""The ``source`` of a sample given as an array (:func:`array_topography`)."""


@dataclass(frozen=True, kw_only=True)
class SampleSpec:
    """Which image to scan and how to prepare it.

    Attributes
    ----------
    path : str
        Topography file, or the name of a bundled dataset (``spm-scan datasets list``).
    pixel_size_nm : float or None
        Pixel size for files that do not store one (``.npy`` without sidecar).
    channel : str or None
        Channel of a multi-channel file.
    preprocessing : Preprocessing
        Levelling, row alignment, tip model, smoothing, recorded in the scan file (default:
        none, the file is the sample).
    """

    path: str
    pixel_size_nm: float | None = None
    channel: str | None = None
    preprocessing: Preprocessing = field(default_factory=Preprocessing)


def array_topography(
    height_nm: Any, *, pixel_size_nm: float, origin_nm: tuple[float, float] = (0.0, 0.0)
) -> Topography:
    """A sample given as an array of heights, recorded as what it is.

    Parameters
    ----------
    height_nm : array_like, shape (ny, nx)
        Heights, nm, row 0 at ``y = origin_nm[1]`` (Gwyddion's top row); copied as float64.
    pixel_size_nm : float
        Side of a square pixel, nm.
    origin_nm : (x0, y0)
        The image's corner, nm.

    Returns
    -------
    Topography
        ``metadata``: ``source`` and ``format`` say it is an in-memory array
        (:data:`ARRAY_SOURCE`, ``"array"``), ``sha256`` is the digest of its float64 C-order
        bytes (as for a synthetic sample), ``pixel_size_source`` is ``"caller"``.
    """
    try:
        px = float(pixel_size_nm)
    except (TypeError, ValueError):
        raise TopographyError(
            f"{ARRAY_SOURCE}: pixel_size_nm: expected a number, got {pixel_size_nm!r}"
        ) from None
    first = Topography(
        height_nm=height_nm,
        pixel_size_nm=px,
        origin_nm=origin_nm,
        metadata={"source": ARRAY_SOURCE},
    )  # validated: 2-D, finite, large enough, a pixel > 0, a finite origin
    meta = {
        "source": ARRAY_SOURCE,
        "sha256": hashlib.sha256(first.height_nm.tobytes()).hexdigest(),
        "format": "array",
        "channel": "height",
        "z_units_in_file": "nm",
        "xy_units_in_file": "nm",
        "pixel_size_source": "caller",
        "processing": [],
    }
    return Topography(
        height_nm=first.height_nm,
        pixel_size_nm=first.pixel_size_nm,
        origin_nm=first.origin_nm,
        metadata=meta,
    )


def read_sample(spec: SampleSpec) -> Topography:
    """The sample's topography as the file holds it (no preparation applied)."""
    from spm_scan.sample.registry import close_dataset, resolve_sample

    if spec.path == IN_MEMORY:
        raise TopographyError(
            "sample: it was given in memory (an array, a Topography), which no file holds (its "
            "sha256 is in the record's /entry/sample): save it (numpy.save, write_gsf) and "
            "scan the file to be able to replay it"
        )
    path, channel, px = resolve_sample(spec.path)  # a registry name or a path
    if not path.exists() and (hint := close_dataset(spec.path)) is not None:
        raise TopographyError(
            f"no such file: {spec.path}; did you mean the bundled dataset {hint!r}?"
        )
    return load_topography(
        path, pixel_size_nm=spec.pixel_size_nm or px, channel=spec.channel or channel
    )


def load_sample(spec: SampleSpec) -> tuple[Topography, Surface]:
    """Load, prepare (as ``spec.preprocessing`` asks; by default not at all) and make the
    continuous surface of a sample."""
    topo = preprocess(read_sample(spec), spec.preprocessing)
    return topo, image_surface(topo)
