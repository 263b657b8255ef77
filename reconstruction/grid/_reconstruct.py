""":func:`reconstruct`: one entry point, the method chosen by name (:data:`METHODS`)."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import numpy as np

from reconstruction.grid._biharmonic import reconstruct_biharmonic
from reconstruction.grid._gridspec import GridSpec
from reconstruction.grid._kriging import reconstruct_kriging
from reconstruction.grid._nearest import reconstruct_nearest
from reconstruction.grid._rbf import reconstruct_rbf
from reconstruction.grid._triangulation import reconstruct_cubic, reconstruct_linear
from spm_scan.base.errors import ConfigError

__all__ = ["METHODS", "reconstruct"]

METHODS: tuple[str, ...] = ("nearest", "linear", "cubic", "rbf", "biharmonic", "kriging")
"""Names accepted by :func:`reconstruct`."""


_FUNCTIONS: dict[str, Callable[..., Any]] = {
    "nearest": reconstruct_nearest,
    "linear": reconstruct_linear,
    "cubic": reconstruct_cubic,
    "rbf": reconstruct_rbf,
    "biharmonic": reconstruct_biharmonic,
    "kriging": reconstruct_kriging,
}


def _options_of(method: str) -> tuple[str, ...]:
    sig = inspect.signature(_FUNCTIONS[method])
    names = [p.name for p in sig.parameters.values() if p.kind is inspect.Parameter.KEYWORD_ONLY]
    return tuple(n for n in names if n != "return_std")


def reconstruct(
    x_nm: Any, y_nm: Any, z_nm: Any, grid: GridSpec, method: str, **options: Any
) -> tuple[np.ndarray, np.ndarray]:
    """Rebuild a height map from scattered samples.

    Parameters
    ----------
    x_nm, y_nm : array_like, shape (n,)
        Measured sample positions, nm (finite, else :class:`ConfigError`).
    z_nm : array_like, shape (n,)
        Measured heights, nm; samples with non-finite height are dropped (warning logged).
    grid : GridSpec
        Output grid.
    method : str
        One of :data:`METHODS`.
    **options
        Keyword options of ``reconstruct_<method>`` (e.g. ``max_gap_nm`` for all).  For the
        kriging standard deviation call :func:`reconstruct_kriging` with ``return_std=True``.

    Returns
    -------
    image_nm : ndarray of float64, shape (ny, nx)
        Heights, nm; NaN outside ``valid_mask``.
    valid_mask : ndarray of bool, shape (ny, nx)
        Pixels supported by data (see the module docstring).

    Raises
    ------
    ConfigError
        Unknown method or option, invalid samples or option values.
    """
    if not isinstance(grid, GridSpec):
        raise ConfigError(f"grid: expected a GridSpec, got {type(grid).__name__}")
    if method not in METHODS:
        raise ConfigError(f"method: expected one of {METHODS}, got {method!r}")
    if "return_std" in options:
        raise ConfigError(
            "return_std: reconstruct() returns (image_nm, valid_mask); call "
            "reconstruct_kriging(..., return_std=True) for the standard-deviation map"
        )
    allowed = _options_of(method)
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(
            f"options: method {method!r} accepts {allowed}, got unknown {tuple(unknown)}"
        )
    result = _FUNCTIONS[method](x_nm, y_nm, z_nm, grid, **options)
    return result[0], result[1]
