"""``feature_image``: one feature (or a field without an extremum) at the image centre, noise-free.

Not a :class:`~spm_scan.sample.synthetic._common.Generator`: it returns a bare
:class:`~spm_scan.sample.topography.Topography` (the truth is the continuous surface's own
extremum), for the robustness benchmark's classes.
"""

from __future__ import annotations

import math

import numpy as np

from spm_scan.base.errors import ConfigError
from spm_scan.sample.synthetic._common import MAX_N_PX, MIN_N_PX, _int, _real, _seed
from spm_scan.sample.topography import Topography

__all__ = ["FEATURE_KINDS", "NO_EXTREMUM_KINDS", "feature_image", "feature_profile"]

#: the single-feature classes of :func:`feature_image` (maxima) and the fields without any
FEATURE_KINDS = ("gauss2.5", "gauss4", "ellip", "skew", "lorentz")

NO_EXTREMUM_KINDS = ("flat", "tilt", "ridge", "saddle")


def feature_profile(kind: str, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Height (peak 1) at offsets ``dx, dy`` (px) from the feature's centre."""
    r2 = dx * dx + dy * dy
    if kind == "gauss2.5":
        return np.exp(-r2 / (2 * 2.5**2))
    if kind == "gauss4":
        return np.exp(-r2 / (2 * 4.0**2))
    if kind == "ellip":  # 2 x 4 px, rotated 30 degrees
        c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
        u, v = c * dx + s * dy, -s * dx + c * dy
        return np.exp(-(u * u) / (2 * 2.0**2) - (v * v) / (2 * 4.0**2))
    if kind == "skew":  # widths 2 px and 4 px on either side, blended smoothly
        w = 3.0 + np.tanh(dx / 2.0)
        return np.exp(-r2 / (2 * w * w))
    if kind == "lorentz":  # sharp top, heavy tails
        return (1.0 + r2 / 3.0**2) ** -1.5
    if kind == "flat":
        return np.zeros_like(dx)
    if kind == "tilt":  # 0.05 per px
        return 0.05 * (0.8 * dx + 0.6 * dy)
    if kind == "ridge":  # a straight, level ridge along x: no maximum on it
        return np.exp(-(dy * dy) / (2 * 2.5**2))
    if kind == "saddle":
        return 0.02 * (dx * dx - dy * dy)
    raise ConfigError(
        f"kind: expected one of {', '.join(FEATURE_KINDS + NO_EXTREMUM_KINDS)}, got {kind!r}"
    )


def feature_image(
    kind: str,
    *,
    n_px: int = 48,
    pixel_size_nm: float = 1.0,
    height_px: float = 1.0,
    seed: int = 0,
) -> Topography:
    """One feature (or a field without an extremum) at the image's centre, noise-free.

    The shapes are defined in pixels and the height is ``height_px`` pixels, so a class is the
    same picture at every pixel size (only the instrument's resolution changes against it):
    ``gauss2.5``, ``gauss4`` (isotropic Gaussians of these widths, px), ``ellip`` (2 x 4 px,
    rotated 30 degrees), ``skew`` (2 px on one side, 4 px on the other), ``lorentz`` (a sharp
    top with heavy tails); ``flat``, ``tilt``, ``ridge`` (straight and level), ``saddle``.  The
    centre is offset from the image's centre by a seeded sub-pixel amount.  The instrument
    adds the noise; the truth is the continuous surface's own extremum
    (:func:`spm_scan.sample.truth.prominent_extrema`).
    """
    n = _int("n_px", n_px, minimum=MIN_N_PX, maximum=MAX_N_PX)
    px = _real("pixel_size_nm", pixel_size_nm, low=0.0, low_open=True)
    a = _real("height_px", height_px, low=0.0, low_open=True) * px
    rng = np.random.default_rng(_seed(seed))
    cx, cy = n / 2 + rng.uniform(-0.5, 0.5), n / 2 + rng.uniform(-0.5, 0.5)
    jj, ii = np.meshgrid(np.arange(n) + 0.5, np.arange(n) + 0.5)
    h = a * feature_profile(kind, jj - cx, ii - cy)
    meta = {"source": f"synthetic:{kind}", "params": {"kind": kind, "n_px": n, "pixel_size_nm": px,
            "height_px": float(height_px), "seed": int(seed), "centre_px": [cx, cy]}}  # fmt: skip
    return Topography(height_nm=h, pixel_size_nm=px, metadata=meta)
