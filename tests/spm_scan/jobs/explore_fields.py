"""Small synthetic fields for the explore tests, written as real sample files (GSF), and
their truth (evaluation only: the explore job never sees it)."""

from __future__ import annotations

from pathlib import Path
from types import MappingProxyType

import numpy as np

from instruments.factory import StageConfig
from instruments.sim import PlantConfig, scanner_for
from spm_scan.sample.readers.gsf import write_gsf
from spm_scan.sample.surface import image_surface
from spm_scan.sample.topography import Topography
from spm_scan.sample.truth import Extremum, prominent_extrema

#: four Gaussian bumps (column, row, height in pixels, sigma px) on a slight tilt
BUMPS = (
    (37.5, 50.7, 4.4, 2.4),
    (49.0, 40.8, 6.9, 2.2),
    (26.3, 33.9, 4.8, 2.6),
    (26.4, 19.7, 5.0, 2.5),
)


def field(
    bumps: tuple[tuple[float, float, float, float], ...] = BUMPS,
    *,
    n_px: int = 64,
    pixel_nm: float = 1.0,
    tilt: tuple[float, float] = (0.02, -0.01),
    kind: str = "bumps",
) -> Topography:
    """Gaussian bumps (col, row, height px, sigma px) on a tilt (height px per px), or a field
    without an extremum: ``flat``, ``tilt`` (the tilt alone), ``ridge`` (a level ridge along x)."""
    ii, jj = np.mgrid[0:n_px, 0:n_px].astype(float) + 0.5
    h = tilt[0] * (jj - n_px / 2) + tilt[1] * (ii - n_px / 2) if kind != "flat" else 0 * ii
    if kind == "ridge":
        h = 3.0 * np.exp(-((ii - n_px / 2 - 0.3) ** 2) / (2 * 2.5**2))
    if kind == "bumps":
        for c, r, a, s in bumps:
            h = h + a * np.exp(-((jj - c) ** 2 + (ii - r) ** 2) / (2 * s * s))
    return Topography(
        height_nm=h * pixel_nm,
        pixel_size_nm=pixel_nm,
        metadata=MappingProxyType({"source": f"synthetic:{kind}"}),
    )


def write_field(path: Path, topo: Topography) -> str:
    write_gsf(path, topo)
    return str(path)


def plant_for(topo: Topography, noise_fraction: float = 0.005, **kw: object) -> PlantConfig:
    """The matched scanner with the height noise at ``noise_fraction`` of the height range (of
    a pixel's height where the field is flat)."""
    from dataclasses import replace

    lo, hi = np.percentile(topo.height_nm, [0.5, 99.9])
    span = float(hi - lo) if hi > lo + 1e-9 else float(topo.pixel_size_nm)
    return replace(scanner_for(topo), height_noise_nm=noise_fraction * span, **kw)  # type: ignore[arg-type]


def direct(topo: Topography, **kw: object) -> StageConfig:
    return StageConfig(kind="direct", plant=plant_for(topo, **kw))


def truth(topo: Topography, prominence_nm: float) -> list[Extremum]:
    return prominent_extrema(topo, image_surface(topo), prominence_nm=prominence_nm, border_px=3)


def match_px(features: dict, maxima: list[Extremum], px: float) -> list[float]:
    """For each true maximum, the distance (px) to the nearest feature (inf when none)."""
    fx, fy = np.asarray(features["x_nm"]), np.asarray(features["y_nm"])
    out = []
    for e in maxima:
        d = np.hypot(fx - e.x_nm, fy - e.y_nm) / px if fx.size else np.array([np.inf])
        out.append(float(d.min()))
    return out
