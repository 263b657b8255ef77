"""Seeded synthetic samples with exact ground truth.

Each generator builds a *height function* ``S(x_nm, y_nm)`` with analytic first and second
derivatives (:attr:`SyntheticSample.field`), samples it at the pixel centres
(:func:`spm_scan.base.units.pixel_to_xy`) and adds seeded Gaussian pixel noise.  The ground
truth (:attr:`SyntheticSample.extrema`) is computed on the noise-free *continuous* function:
every listed extremum is a stationary point of ``S`` found by Newton's method on the
analytic gradient and Hessian, not the nominal feature centre (on a tilted plane, or next to
an overlapping neighbour, a Gaussian's maximum moves away from its centre).

Generators (also in :data:`GENERATORS`, and through :func:`make`); each has a frozen
parameters dataclass (``GaussianParticlesParams``, ...: the defaults, validated with messages
naming the parameter) and runs through one build path (``_common.Generator.build``):

* :func:`gaussian_particles` -- Gaussian particles on a tilted plane; maxima.
* :func:`hexagonal_lattice` -- atoms (Gaussians) on a triangular ("hexagonal close-packed")
  lattice with isolated vacancies; the vacancies are the target minima.
* :func:`calibration_grating` -- a square grating with Gaussian-blurred edges; no isolated
  extrema (its ridges are lines), features described in the metadata.
* :func:`terraces` -- a staircase of straight, blurred atomic steps; no isolated extrema.
* :func:`paper_field` -- the paper's field (26), ``S = -r + 5 sin(r/7)``; one maximum.

Randomness.  ``seed`` feeds a :class:`numpy.random.SeedSequence` that is split into two
independent streams, one for the layout (positions, sizes, vacancies, step jitter) and one
for the pixel noise, so the same seed gives the same sample whatever ``noise_nm`` is.

Metadata.  ``source`` is ``"synthetic:<name>"``, ``sha256`` is the digest of the height
array's bytes (float64, C order), ``processing`` is empty, ``params`` holds every parameter
(JSON-serialisable), ``features`` the derived layout (particle table, lattice vectors,
ridge and step positions).  A sample written with
:func:`spm_scan.sample.readers.gsf.write_gsf` therefore keeps its provenance.

Units: lengths and heights in nm, angles in rad, pixel quantities named ``*_px``.
"""

from spm_scan.sample.fields import EdgeProfileField, GaussianSumField, HeightField
from spm_scan.sample.synthetic._common import MIN_N_PX, Generator, Layout, SyntheticSample
from spm_scan.sample.synthetic._features import (
    FEATURE_KINDS,
    NO_EXTREMUM_KINDS,
    feature_image,
    feature_profile,
)
from spm_scan.sample.synthetic._lattice import (
    ATOM_SIGMA_FRACTION,
    MAX_VACANCY_FRACTION,
    HexagonalLatticeParams,
    hexagonal_lattice,
)
from spm_scan.sample.synthetic._paper import PaperFieldParams, paper_field
from spm_scan.sample.synthetic._particles import (
    DENSE_PARTICLES,
    GaussianParticlesParams,
    gaussian_particles,
)
from spm_scan.sample.synthetic._profiles import (
    CalibrationGratingParams,
    TerracesParams,
    calibration_grating,
    terraces,
)
from spm_scan.sample.synthetic._registry import GENERATORS, make

__all__ = [
    "ATOM_SIGMA_FRACTION",
    "DENSE_PARTICLES",
    "FEATURE_KINDS",
    "GENERATORS",
    "MAX_VACANCY_FRACTION",
    "MIN_N_PX",
    "NO_EXTREMUM_KINDS",
    "CalibrationGratingParams",
    "EdgeProfileField",
    "GaussianParticlesParams",
    "GaussianSumField",
    "Generator",
    "HeightField",
    "HexagonalLatticeParams",
    "Layout",
    "PaperFieldParams",
    "SyntheticSample",
    "TerracesParams",
    "calibration_grating",
    "feature_image",
    "feature_profile",
    "gaussian_particles",
    "hexagonal_lattice",
    "make",
    "paper_field",
    "terraces",
]
