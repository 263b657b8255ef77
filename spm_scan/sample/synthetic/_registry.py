"""The registry of generators (:data:`GENERATORS`) and :func:`make`, the one entry by name."""

from __future__ import annotations

from typing import Any

from spm_scan.base.errors import ConfigError
from spm_scan.sample.synthetic._common import Generator, SyntheticSample
from spm_scan.sample.synthetic._lattice import HEXAGONAL_LATTICE
from spm_scan.sample.synthetic._paper import PAPER_FIELD
from spm_scan.sample.synthetic._particles import GAUSSIAN_PARTICLES
from spm_scan.sample.synthetic._profiles import CALIBRATION_GRATING, TERRACES

__all__ = ["GENERATORS", "make"]

#: every generator by name (the ``synthetic:<name>`` of a sample's ``source``)
GENERATORS: dict[str, Generator] = {
    g.name: g
    for g in (GAUSSIAN_PARTICLES, HEXAGONAL_LATTICE, CALIBRATION_GRATING, TERRACES, PAPER_FIELD)
}


def make(name: str, **params: Any) -> SyntheticSample:
    """Run the generator called ``name`` (a key of :data:`GENERATORS`) with ``params``.

    Raises
    ------
    ConfigError
        Unknown generator, unknown parameter, or an invalid value.
    """
    if name not in GENERATORS:
        raise ConfigError(f"name: expected one of {sorted(GENERATORS)}, got {name!r}")
    return GENERATORS[name](**params)
