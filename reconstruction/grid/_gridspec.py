"""The output grid: :class:`GridSpec`, a regular grid of square pixels."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from spm_scan.base.errors import ConfigError, check_finite, check_positive
from spm_scan.base.units import pixel_to_xy

__all__ = ["GridSpec"]


@dataclass(frozen=True, kw_only=True)
class GridSpec:
    """A regular grid of ``ny`` rows by ``nx`` columns of square pixels.

    Pixel ``(i, j)`` has its centre at ``x = x0_nm + (j + 0.5) * pixel_size_nm``,
    ``y = y0_nm + (i + 0.5) * pixel_size_nm``; ``(x0_nm, y0_nm)`` is the outer corner of pixel
    ``(0, 0)``.

    Attributes
    ----------
    x0_nm, y0_nm : float
        Grid origin (outer pixel corner), nm.
    pixel_size_nm : float
        Pixel pitch, nm (> 0).
    nx, ny : int
        Columns and rows (>= 1).
    """

    x0_nm: float
    y0_nm: float
    pixel_size_nm: float
    nx: int
    ny: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "x0_nm", check_finite("x0_nm", self.x0_nm))
        object.__setattr__(self, "y0_nm", check_finite("y0_nm", self.y0_nm))
        object.__setattr__(
            self, "pixel_size_nm", check_positive("pixel_size_nm", self.pixel_size_nm)
        )
        for name in ("nx", "ny"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise ConfigError(f"{name}: expected an integer >= 1, got {value!r}")
            object.__setattr__(self, name, int(value))

    @classmethod
    def covering(
        cls, x_nm: Any, y_nm: Any, pixel_size_nm: float, *, margin_nm: float = 0.0
    ) -> GridSpec:
        """The smallest grid of ``pixel_size_nm`` whose pixels cover the points plus a margin.

        Parameters
        ----------
        x_nm, y_nm : array_like, shape (n,)
            Point coordinates, nm (finite).
        pixel_size_nm : float
            Pixel pitch, nm.
        margin_nm : float
            Extra border on every side, nm (>= 0).
        """
        px = check_positive("pixel_size_nm", pixel_size_nm)
        margin = check_positive("margin_nm", margin_nm, allow_zero=True)
        x = np.asarray(x_nm, dtype=float).ravel()
        y = np.asarray(y_nm, dtype=float).ravel()
        if x.size == 0 or x.size != y.size or not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise ConfigError("x_nm, y_nm: expected non-empty finite arrays of equal length")
        x0, y0 = float(x.min()) - margin, float(y.min()) - margin
        nx = max(1, math.ceil((float(x.max()) + margin - x0) / px))
        ny = max(1, math.ceil((float(y.max()) + margin - y0) / px))
        return cls(x0_nm=x0, y0_nm=y0, pixel_size_nm=px, nx=nx, ny=ny)

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)``."""
        return (self.ny, self.nx)

    @property
    def origin_nm(self) -> tuple[float, float]:
        """``(x0_nm, y0_nm)``."""
        return (self.x0_nm, self.y0_nm)

    @property
    def extent_nm(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the pixel edges, nm.

        This is matplotlib's ``extent`` for ``imshow(image, origin="lower")``.
        """
        px = self.pixel_size_nm
        return (self.x0_nm, self.x0_nm + self.nx * px, self.y0_nm, self.y0_nm + self.ny * px)

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Meshgrids ``(X, Y)`` of the pixel centres, each shape ``(ny, nx)``, nm."""
        rows, cols = np.mgrid[0 : self.ny, 0 : self.nx]
        x, y = pixel_to_xy(rows, cols, self.pixel_size_nm, self.origin_nm)
        return np.asarray(x, dtype=float), np.asarray(y, dtype=float)

    def _centres_of(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Centres of the given pixels, shape ``(n, 2)``, nm."""
        x, y = pixel_to_xy(rows, cols, self.pixel_size_nm, self.origin_nm)
        return np.column_stack([np.asarray(x, dtype=float), np.asarray(y, dtype=float)])
