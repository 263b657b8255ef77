"""``hexagonal_lattice``: atoms on a triangular lattice with isolated vacancies, the target minima."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from spm_scan.base.errors import ConfigError
from spm_scan.sample.fields import GAUSSIAN_CUTOFF_SIGMAS, GaussianSumField
from spm_scan.sample.synthetic._common import (
    Generator,
    Layout,
    SyntheticSample,
    _centre_bounds,
    _image,
    _inside,
    _newton,
    _noise,
    _real,
    _resolved,
    _seed,
    _set,
    _shared_doc,
)
from spm_scan.sample.truth import Extremum

__all__ = [
    "ATOM_SIGMA_FRACTION",
    "HEXAGONAL_LATTICE",
    "MAX_VACANCY_FRACTION",
    "HexagonalLatticeParams",
    "hexagonal_lattice",
]

log = logging.getLogger("spm_scan.sample.synthetic")  # the public face's name, as before the split

#: Width of an atom's Gaussian as a fraction of the lattice constant (hexagonal lattice).
ATOM_SIGMA_FRACTION = 0.3
#: Largest vacancy fraction: vacancies are isolated (no two are nearest neighbours), and
#: random sequential placement of such sites jams near 0.23 on a triangular lattice.
MAX_VACANCY_FRACTION = 0.2


@_shared_doc
@dataclass(frozen=True, kw_only=True)
class HexagonalLatticeParams:
    """Parameters of :func:`hexagonal_lattice`, {validated}

    Attributes
    ----------
    {image}
    lattice_nm : float
        Nearest-neighbour distance, nm (>= 4 px so that atoms are resolved).
    corrugation_nm : float
        Top-to-hollow height of the perfect lattice, nm.
    vacancy_fraction : float
        Fraction of eligible sites left empty, in ``[0, 0.2]``.
    {noise_nm}
    seed : int
        Seed of the layout (rotation, offset, vacancies) and of the noise.
    """

    n_px: int = 256
    pixel_size_nm: float = 0.05
    lattice_nm: float = 0.4
    corrugation_nm: float = 0.05
    vacancy_fraction: float = 0.05
    noise_nm: float = 0.002
    seed: int = 0

    def __post_init__(self) -> None:
        n, px = _image(self.n_px, self.pixel_size_nm)
        a = _resolved("lattice_nm", self.lattice_nm, px, "atoms are")
        _set(
            self,
            n_px=n,
            pixel_size_nm=px,
            lattice_nm=a,
            corrugation_nm=_real("corrugation_nm", self.corrugation_nm, low=0.0, low_open=True),
            vacancy_fraction=_real(
                "vacancy_fraction", self.vacancy_fraction, low=0.0, high=MAX_VACANCY_FRACTION
            ),
            noise_nm=_noise(self.noise_nm),
            seed=_seed(self.seed),
        )


_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, -1), (-1, 1))


def _lattice_sites(
    basis: np.ndarray, offset: np.ndarray, box: tuple[float, float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Integer indices ``(K, 2)`` and positions ``(K, 2)`` of the lattice sites in ``box``."""
    x0, x1, y0, y1 = box
    corners = np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]]) - offset
    mn = np.linalg.solve(basis, corners.T)  # basis columns are a1, a2
    lo = np.floor(mn.min(axis=1)).astype(int) - 1
    hi = np.ceil(mn.max(axis=1)).astype(int) + 1
    m, k = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
    idx = np.column_stack([m.ravel(), k.ravel()])
    pos = offset + idx @ basis.T
    keep = _inside(pos[:, 0], pos[:, 1], box)
    return idx[keep], pos[keep]


def _lattice_corrugation_per_amplitude(a: float, w: float) -> float:
    """Top-site minus hollow-site height of a perfect lattice of unit-amplitude atoms."""
    basis = a * np.array([[1.0, 0.5], [0.0, math.sqrt(3.0) / 2.0]])
    r = GAUSSIAN_CUTOFF_SIGMAS * w + 2 * a
    _, pos = _lattice_sites(basis, np.zeros(2), (-r, r, -r, r))
    f = GaussianSumField(
        centres_nm=pos,
        amplitudes_nm=np.ones(len(pos)),
        sigmas_nm=np.full(len(pos), w),
        cutoff_sigmas=GAUSSIAN_CUTOFF_SIGMAS,
    )
    hollow = basis @ np.array([1.0, 1.0]) / 3.0
    top, bottom = f.height_nm(np.array([0.0, hollow[0]]), np.array([0.0, hollow[1]]))
    return float(top - bottom)


def _layout(p: HexagonalLatticeParams, rng: np.random.Generator | None) -> Layout:
    assert rng is not None  # a seeded generator
    n, px, a = p.n_px, p.pixel_size_nm, p.lattice_nm
    corr, frac = p.corrugation_nm, p.vacancy_fraction
    w = ATOM_SIGMA_FRACTION * a
    phi = float(rng.uniform(0.0, math.pi / 3.0))
    u, v = rng.random(2)
    a1 = a * np.array([math.cos(phi), math.sin(phi)])
    a2 = a * np.array([math.cos(phi + math.pi / 3.0), math.sin(phi + math.pi / 3.0)])
    basis = np.column_stack([a1, a2])
    origin = (0.0, 0.0)
    bounds = _centre_bounds(n, px, origin)
    xc, yc = 0.5 * (bounds[0] + bounds[1]), 0.5 * (bounds[2] + bounds[3])
    offset = np.array([xc, yc]) + u * a1 + v * a2
    margin = GAUSSIAN_CUTOFF_SIGMAS * w + a
    box = (bounds[0] - margin, bounds[1] + margin, bounds[2] - margin, bounds[3] + margin)
    idx, pos = _lattice_sites(basis, offset, box)
    inner = (bounds[0] + 2 * a, bounds[1] - 2 * a, bounds[2] + 2 * a, bounds[3] - 2 * a)
    eligible = np.flatnonzero(_inside(pos[:, 0], pos[:, 1], inner))
    n_vac = math.floor(frac * eligible.size + 0.5)
    chosen: list[int] = []
    taken: set[tuple[int, int]] = set()
    for k in rng.permutation(eligible):
        if len(chosen) == n_vac:
            break
        m, q = (int(t) for t in idx[k])
        if any((m + dm, q + dq) in taken for dm, dq in _NEIGHBOURS):
            continue
        chosen.append(int(k))
        taken.add((m, q))
    if len(chosen) < n_vac:
        raise ConfigError(
            f"vacancy_fraction: expected a fraction at which {n_vac} isolated vacancies fit "
            f"among {eligible.size} eligible sites; only {len(chosen)} placed at {frac:g}"
        )
    vac = np.array(sorted(chosen), dtype=int)
    atoms = np.setdiff1d(np.arange(len(pos)), vac)
    amp = corr / _lattice_corrugation_per_amplitude(a, w)
    fld = GaussianSumField(
        centres_nm=pos[atoms],
        amplitudes_nm=np.full(atoms.size, amp),
        sigmas_nm=np.full(atoms.size, w),
        cutoff_sigmas=GAUSSIAN_CUTOFF_SIGMAS,
        bounds_nm=bounds,
        description=(f"hexagonal lattice a={a:g} nm, {atoms.size} atoms, {vac.size} vacancies"),
    )
    extrema: list[Extremum] = []
    listed: list[bool] = []
    if vac.size:
        sx, sy = pos[vac, 0], pos[vac, 1]
        x, y, ok = _newton(fld, sx, sy, kind="min", cap_nm=0.1 * a, scale_nm=a)
        ok &= np.hypot(x - sx, y - sy) < 0.25 * a
        z = fld.height_nm(x, y)
        # the six saddles between consecutive ring atoms, at sqrt(3)/2 a from the site
        ang = phi + math.pi / 6.0 + np.arange(6) * math.pi / 3.0
        bx = (sx[:, None] + 0.5 * math.sqrt(3.0) * a * np.cos(ang)[None, :]).ravel()
        by = (sy[:, None] + 0.5 * math.sqrt(3.0) * a * np.sin(ang)[None, :]).ravel()
        qx, qy, qok = _newton(fld, bx, by, kind="saddle", cap_nm=0.05 * a, scale_nm=a)
        qok &= np.hypot(qx - bx, qy - by) < 0.25 * a
        qz = np.where(qok, fld.height_nm(qx, qy), np.nan).reshape(-1, 6)
        barrier = np.nanmin(np.where(np.isnan(qz), np.inf, qz), axis=1)
        for k in range(vac.size):
            good = bool(ok[k] and math.isfinite(barrier[k]))
            listed.append(good)
            if not good:
                log.warning("vacancy at (%g, %g) nm: no isolated minimum found", sx[k], sy[k])
                continue
            extrema.append(
                Extremum(
                    x_nm=float(x[k]),
                    y_nm=float(y[k]),
                    z_nm=float(z[k]),
                    prominence_nm=float(barrier[k] - z[k]),
                    kind="min",
                )
            )
    features = {
        "lattice_vectors_nm": [a1.tolist(), a2.tolist()],
        "lattice_offset_nm": offset.tolist(),
        "rotation_rad": phi,
        "atom_sigma_nm": w,
        "atom_amplitude_nm": amp,
        "n_sites": len(pos),
        "n_eligible": int(eligible.size),
        "n_vacancies": int(vac.size),
        "vacancies_nm": pos[vac].tolist(),
        "vacancy_listed": listed,
    }
    return Layout(field=fld, origin_nm=origin, extrema=extrema, features=features)


#: the generator (:data:`~spm_scan.sample.synthetic.GENERATORS` ``["hexagonal_lattice"]``)
HEXAGONAL_LATTICE = Generator(
    name="hexagonal_lattice", params=HexagonalLatticeParams, layout=_layout
)


def hexagonal_lattice(**params: Any) -> SyntheticSample:
    """Atoms on a hexagonal (triangular Bravais) lattice with vacancies: the target minima.

    Every atom is a Gaussian of standard deviation ``ATOM_SIGMA_FRACTION * lattice_nm``
    and one amplitude, chosen so that the perfect lattice's top-site to hollow-site height
    is ``corrugation_nm``; each atom has six nearest neighbours at ``lattice_nm``.  The
    lattice is rotated by a seeded angle in ``[0, pi/3)`` and shifted by a seeded offset,
    and fills the image and a margin around it (no edge effects).  A vacancy is a missing
    atom.  Vacancies are drawn among the *eligible* sites (atoms at least ``2 * lattice_nm``
    inside the pixel-centre rectangle): ``round(vacancy_fraction * n_eligible)`` of them
    (half rounds up), placed at random one after another with no two nearest neighbours
    (isolated point defects).

    Parameters
    ----------
    **params
        The fields of :class:`HexagonalLatticeParams` (their defaults and meaning are there).

    Returns
    -------
    SyntheticSample
        ``extrema``: one ``min`` per vacancy (Newton on the analytic function from the
        vacancy site).  ``prominence_nm`` is the depth below the lowest saddle of the ring
        of its six neighbours (the barrier to leave the vacancy; the 2-D dynamic differs by
        the small height difference between that saddle and the lattice's ordinary bridge
        sites).  The atoms (maxima) are not listed: their positions are
        ``sample.field.centres_nm``; the lattice vectors, vacancy sites and counts are in
        ``metadata["features"]``.  The hollow sites between three atoms are shallow local
        minima too; they are not targets.
    """
    return HEXAGONAL_LATTICE(**params)
