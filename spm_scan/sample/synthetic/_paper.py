"""``paper_field``: the paper's field (26), ``S = -r + 5 sin(r/7)``; one maximum, no noise."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from spm_scan.sample.surface import RadialSurface
from spm_scan.sample.synthetic._common import (
    Generator,
    Layout,
    SyntheticSample,
    _centre_bounds,
    _image,
    _set,
    _shared_doc,
)
from spm_scan.sample.truth import Extremum

__all__ = ["PAPER_FIELD", "PaperFieldParams", "paper_field"]


@_shared_doc
@dataclass(frozen=True, kw_only=True)
class PaperFieldParams:
    """Parameters of :func:`paper_field`, {validated}

    Attributes
    ----------
    {image}
    """

    n_px: int = 256
    pixel_size_nm: float = 0.5
    #: the paper's ideal setting: no noise, so nothing is seeded
    noise_nm: ClassVar[float] = 0.0
    seed: ClassVar[int | None] = None

    def __post_init__(self) -> None:
        n, px = _image(self.n_px, self.pixel_size_nm)
        _set(self, n_px=n, pixel_size_nm=px)


def _layout(p: PaperFieldParams, rng: np.random.Generator | None) -> Layout:
    n, px = p.n_px, p.pixel_size_nm
    half = 0.5 * n * px
    origin = (-half, -half)
    fld = RadialSurface("paper26", half_width_nm=half)
    bounds = _centre_bounds(n, px, origin)
    r_corner = math.hypot(bounds[0], bounds[2])
    z_corner = -r_corner + 5.0 * math.sin(r_corner / 7.0)
    top = Extremum(x_nm=0.0, y_nm=0.0, z_nm=0.0, prominence_nm=-z_corner, kind="max")
    features = {"profile": "paper26", "equation": "S = -r + 5 sin(r/7)", "centre_nm": [0, 0]}
    return Layout(field=fld, origin_nm=origin, extrema=[top], features=features)


#: the generator (:data:`~spm_scan.sample.synthetic.GENERATORS` ``["paper_field"]``)
PAPER_FIELD = Generator(name="paper_field", params=PaperFieldParams, layout=_layout)


def paper_field(**params: Any) -> SyntheticSample:
    """The paper's field (26), ``S(r) = -r + 5 sin(r / 7)`` (r and S in nm), centred.

    The origin is placed so that the field's centre ``r = 0`` is the image centre and the
    coordinates are the paper's (``origin_nm = -n_px * pixel_size_nm / 2`` on both axes).
    ``dS/dr = -1 + (5/7) cos(r/7) < 0`` everywhere, so the centre is the single maximum
    (a cone tip: ``|grad S| -> 2/7`` there).  No noise: this is the paper's ideal setting.
    The field is :func:`spm_scan.sample.surface.RadialSurface` ``("paper26")``, the project's one
    implementation of eq. (26).

    Parameters
    ----------
    **params
        The fields of :class:`PaperFieldParams` (their defaults and meaning are there).

    Returns
    -------
    SyntheticSample
        One ``max`` at ``(0, 0)`` nm, ``z = 0``; ``prominence_nm`` is its height above the
        lowest pixel centre (a corner), ``-S(r_corner)``.
    """
    return PAPER_FIELD(**params)
