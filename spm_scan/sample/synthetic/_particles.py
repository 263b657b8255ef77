"""``gaussian_particles``: Gaussian particles on a tilted plane; the maxima are the targets."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from spm_scan.base.errors import ConfigError
from spm_scan.base.units import pixel_to_xy
from spm_scan.sample.fields import GAUSSIAN_CUTOFF_SIGMAS, GaussianSumField
from spm_scan.sample.synthetic._common import (
    Generator,
    Layout,
    SyntheticSample,
    _centre_bounds,
    _image,
    _inside,
    _int,
    _newton,
    _noise,
    _pair,
    _real,
    _seed,
    _set,
    _shared_doc,
)
from spm_scan.sample.truth import Extremum

__all__ = ["DENSE_PARTICLES", "GAUSSIAN_PARTICLES", "GaussianParticlesParams", "gaussian_particles"]

log = logging.getLogger("spm_scan.sample.synthetic")  # the public face's name, as before the split

#: Up to this many particles every Gaussian is summed everywhere; beyond, within
#: ``GAUSSIAN_CUTOFF_SIGMAS`` of its centre.
DENSE_PARTICLES = 256


@_shared_doc
@dataclass(frozen=True, kw_only=True)
class GaussianParticlesParams:
    """Parameters of :func:`gaussian_particles`, {validated}

    Attributes
    ----------
    {image}
    n_particles : int
        Number of particles (>= 0).  Beyond ``DENSE_PARTICLES`` each Gaussian is summed
        within ``GAUSSIAN_CUTOFF_SIGMAS`` sigmas of its centre (error < 1.3e-14 of its
        amplitude); below, everywhere.
    height_nm : float or (float, float)
        Range of the amplitudes ``A_k``, nm.
    sigma_px : float or (float, float)
        Range of the Gaussian standard deviations, px.
    tilt_nm_per_px : (float, float)
        Plane slope along x (columns) and y (rows), nm per px.
    {noise_nm}
    min_separation_px : float or None
        Smallest distance between centres, px; ``None`` means ``4 * max(sigma_px)``, at
        which every particle keeps its own maximum and a neighbour moves it by less than
        0.05 px for the default ranges.  Pass 0 for free overlap (a swallowed particle
        then has no maximum of its own).
    border_px : float
        Margin between the centres and the image's outer pixel centres, px.
    seed : int
        Seed of the layout and of the noise.
    """

    n_px: int = 256
    pixel_size_nm: float = 10.0
    n_particles: int = 12
    height_nm: tuple[float, float] = (10.0, 60.0)
    sigma_px: tuple[float, float] = (2.0, 5.0)
    tilt_nm_per_px: tuple[float, float] = (0.05, -0.03)
    noise_nm: float = 0.2
    min_separation_px: float | None = None
    border_px: float = 10.0
    seed: int = 0

    def __post_init__(self) -> None:
        n, px = _image(self.n_px, self.pixel_size_nm)
        n_part = _int("n_particles", self.n_particles, minimum=0)
        height = _pair("height_nm", self.height_nm, positive=True)
        sigma = _pair("sigma_px", self.sigma_px, positive=True)
        tilt = _pair("tilt_nm_per_px", self.tilt_nm_per_px, positive=False)
        noise = _noise(self.noise_nm)
        border = _real("border_px", self.border_px, low=0.0)
        if not n - 1 - 2 * border > 0:
            raise ConfigError(
                f"border_px: expected < (n_px - 1) / 2 = {(n - 1) / 2:g} so that particles have "
                f"room, got {self.border_px!r}"
            )
        min_sep = self.min_separation_px
        if min_sep is not None:
            min_sep = _real("min_separation_px", min_sep, low=0.0)
        _set(
            self,
            n_px=n,
            pixel_size_nm=px,
            n_particles=n_part,
            height_nm=height,
            sigma_px=sigma,
            tilt_nm_per_px=tilt,
            noise_nm=noise,
            min_separation_px=min_sep,
            border_px=border,
            seed=_seed(self.seed),
        )

    @property
    def separation_px(self) -> float:
        """The smallest distance between centres in use, px (``4 * max(sigma_px)`` if None)."""
        return 4.0 * self.sigma_px[1] if self.min_separation_px is None else self.min_separation_px


def _place_centres(
    rng: np.random.Generator, n: int, lo: float, hi: float, min_sep: float
) -> np.ndarray:
    """``n`` points uniform in the square ``[lo, hi]^2`` (px) at least ``min_sep`` apart.

    Random sequential placement with a bounded number of attempts; raises ConfigError
    instead of looping forever when the points do not fit.
    """
    side = hi - lo
    if n and min_sep > 0:
        # densest packing of discs of diameter min_sep whose centres lie in the square
        limit = (side + min_sep) ** 2 / (math.sqrt(3.0) / 2.0 * min_sep**2) + 2 * (
            side / min_sep + 1
        )
        if n > limit:
            raise ConfigError(
                f"min_separation_px: expected a separation at which {n} particles fit in the "
                f"{side:g} px square inside the border (at most ~{int(limit)} fit at "
                f"{min_sep:g} px), got {min_sep:g}"
            )
    pts = np.empty((0, 2))
    attempts = 0
    max_attempts = 2000 * max(n, 1)
    while len(pts) < n:
        cand = lo + side * rng.random((256, 2))
        for p in cand:
            attempts += 1
            if len(pts) == 0 or np.min(np.hypot(*(pts - p).T)) >= min_sep:
                pts = np.vstack([pts, p])
                if len(pts) == n:
                    break
        if len(pts) < n and attempts >= max_attempts:
            raise ConfigError(
                f"min_separation_px: expected a separation at which {n} particles can be "
                f"placed at random in the {side:g} px square inside the border, got "
                f"{min_sep:g} (only {len(pts)} placed after {attempts} attempts)"
            )
    return pts


def _layout(p: GaussianParticlesParams, rng: np.random.Generator | None) -> Layout:
    assert rng is not None  # a seeded generator
    n, px, n_part = p.n_px, p.pixel_size_nm, p.n_particles
    h_lo, h_hi = p.height_nm
    s_lo, s_hi = p.sigma_px
    tx, ty = p.tilt_nm_per_px
    border, min_sep = p.border_px, p.separation_px
    rc = _place_centres(rng, n_part, border, n - 1 - border, min_sep)  # (row, col) px
    amp = rng.uniform(h_lo, h_hi, n_part)
    sig_px = rng.uniform(s_lo, s_hi, n_part)
    origin = (0.0, 0.0)
    cx, cy = pixel_to_xy(rc[:, 0], rc[:, 1], px, origin)
    centres = np.column_stack([cx, cy]).reshape(-1, 2)
    xc, yc = pixel_to_xy((n - 1) / 2, (n - 1) / 2, px, origin)
    bounds = _centre_bounds(n, px, origin)
    fld = GaussianSumField(
        centres_nm=centres,
        amplitudes_nm=amp,
        sigmas_nm=sig_px * px,
        slope=(tx / px, ty / px),
        reference_nm=(float(xc), float(yc)),
        cutoff_sigmas=None if n_part <= DENSE_PARTICLES else GAUSSIAN_CUTOFF_SIGMAS,
        bounds_nm=bounds,
        description=f"{n_part} Gaussian particles on a plane tilted ({tx:g}, {ty:g}) nm/px",
    )
    extrema: list[Extremum] = []
    owner: list[int | None] = [None] * n_part
    if n_part:
        x, y, ok = _newton(
            fld,
            centres[:, 0],
            centres[:, 1],
            kind="max",
            cap_nm=0.25 * s_lo * px,
            scale_nm=s_lo * px,
        )
        dist = np.hypot(x - centres[:, 0], y - centres[:, 1])
        ok &= (dist < sig_px * px) & _inside(x, y, bounds)
        z = fld.height_nm(x, y)
        own = amp * np.exp(-0.5 * (dist / (sig_px * px)) ** 2)
        for k in np.argsort(-own):
            if not ok[k]:
                log.debug("particle %d has no maximum of its own; not listed", k)
                continue
            dup = [
                owner[m]
                for m in range(n_part)
                if owner[m] is not None and math.hypot(x[k] - x[m], y[k] - y[m]) < 1e-6 * px
            ]
            if dup:
                owner[k] = dup[0]
                continue
            owner[k] = len(extrema)
            extrema.append(
                Extremum(
                    x_nm=float(x[k]),
                    y_nm=float(y[k]),
                    z_nm=float(z[k]),
                    prominence_nm=float(own[k]),
                    kind="max",
                )
            )
    features = {
        "min_separation_px": min_sep,
        "plane_reference_nm": [float(xc), float(yc)],
        "particles": [
            {
                "x_nm": float(centres[k, 0]),
                "y_nm": float(centres[k, 1]),
                "row_px": float(rc[k, 0]),
                "col_px": float(rc[k, 1]),
                "height_nm": float(amp[k]),
                "sigma_px": float(sig_px[k]),
                "extremum": owner[k],
            }
            for k in range(n_part)
        ],
    }
    return Layout(field=fld, origin_nm=origin, extrema=extrema, features=features)


#: the generator (:data:`~spm_scan.sample.synthetic.GENERATORS` ``["gaussian_particles"]``)
GAUSSIAN_PARTICLES = Generator(
    name="gaussian_particles", params=GaussianParticlesParams, layout=_layout
)


def gaussian_particles(**params: Any) -> SyntheticSample:
    """Gaussian particles on a tilted plane: the maxima are the targets.

    ``S(p) = sum_k A_k exp(-|p - c_k|^2 / (2 s_k^2)) + t_x (x - x_c)/px + t_y (y - y_c)/px``
    with ``(x_c, y_c)`` the image centre.  Centres are uniform in the square of pixel
    coordinates ``[border_px, n_px - 1 - border_px]^2``, at least ``min_separation_px``
    apart; amplitudes and widths are uniform in their ranges.

    Parameters
    ----------
    **params
        The fields of :class:`GaussianParticlesParams` (their defaults and meaning are there).

    Returns
    -------
    SyntheticSample
        ``extrema``: one ``max`` per particle that has its own maximum (found by Newton on
        the analytic function from the centre; a particle swallowed by a neighbour or a
        steep tilt has none and is left out, as is a maximum outside the pixel-centre
        rectangle).  ``prominence_nm`` is the particle's own Gaussian at its maximum, i.e.
        its height above the rest of the surface there (close to ``A_k``; not the 2-D
        topological dynamic).  ``metadata["features"]["particles"]`` lists every particle
        (centre nm and px, amplitude, sigma, and the index of its extremum or ``None``).
    """
    return GAUSSIAN_PARTICLES(**params)
