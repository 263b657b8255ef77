"""Open-loop baseline paths: raster (trace lines with fly-back), serpentine and Archimedean
spiral vertices, and resampling a polyline at one set-point per tick.
"""

from __future__ import annotations

import math

import numpy as np

from spm_scan.base.errors import ConfigError

__all__ = [
    "drift_compensated",
    "raster_path",
    "resample_polyline",
    "serpentine_path",
    "spiral_path",
]


# --------------------------------------------------------------------------------------
# open-loop baselines
# --------------------------------------------------------------------------------------
MAX_PATH_POINTS = 5 * 10**7


def drift_compensated(
    vertices_nm: np.ndarray, speed_nm_s: float, velocity_nm_s: tuple[float, float]
) -> np.ndarray:
    """A polyline drawn on a sample that drifts at ``velocity_nm_s`` (``(vx, vy)``, nm/s),
    as the stage must run it: each vertex moved by the drift over the time the tip takes to
    reach it at ``speed_nm_s`` along the polyline as drawn (the first vertex, where the tip
    is, unmoved), shape ``(n, 2)``, nm (ours: the feed-forward a drift-compensation module
    of an SPM controller applies as a ramp).

    The arrival times are those of the drawn polyline; the stage runs the moved one at the
    same speed, so it is late or early by the drift's share of the speed along each line
    (``v / speed``): a serpentine's lines alternate and it does not add up.  Unchanged
    without a drift."""
    p = np.asarray(vertices_nm, float)
    vx, vy = velocity_nm_s
    if p.shape[0] < 2 or (vx == 0.0 and vy == 0.0):
        return p
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
    t = s / float(speed_nm_s)
    return p + np.column_stack([vx * t, vy * t])


def resample_polyline(points_nm: np.ndarray, step_nm: float) -> np.ndarray:
    """Points every ``step_nm`` of arc length along a polyline, shape ``(n, 2)``, nm."""
    p = np.asarray(points_nm, float)
    seg = np.hypot(*np.diff(p, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 0])
    p, s = p[keep], s[keep]
    n = s[-1] / step_nm if step_nm > 0 else math.inf
    if not n <= MAX_PATH_POINTS:  # refuse before allocating (also catches NaN)
        raise ConfigError(
            f"step_nm: a path of {s[-1]:.6g} nm at {step_nm:.3g} nm per tick needs {n:.3g} points "
            f"(limit {MAX_PATH_POINTS:.0e}); raise the speed or dt_s"
        )
    t = np.arange(0.0, s[-1] + 1e-9 * step_nm, step_nm)
    return np.column_stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])])


def _check_region(
    region_nm: tuple[float, float, float, float], lines: int
) -> tuple[float, float, float, float]:
    x0, y0, x1, y1 = (float(v) for v in region_nm)
    if not (x1 > x0 and y1 > y0 and all(map(math.isfinite, (x0, y0, x1, y1)))):
        raise ConfigError(f"region: expected finite X0 < X1 and Y0 < Y1, got {region_nm}")
    if not isinstance(lines, int | np.integer) or lines < 2:
        raise ConfigError(f"lines: expected an integer >= 2, got {lines!r}")
    return x0, y0, x1, y1


def raster_path(region_nm: tuple[float, float, float, float], lines: int) -> np.ndarray:
    """Raster vertices: ``lines`` trace lines (+x) at pixel-centre heights, each followed by
    a fly-back along the same line and a step to the next (the fly-back costs path and time,
    as on an instrument).  Returns ``(m, 2)`` polyline vertices, nm."""
    x0, y0, x1, y1 = _check_region(region_nm, lines)
    h = (y1 - y0) / lines
    ys = y0 + (np.arange(lines) + 0.5) * h
    pts = []
    for k, y in enumerate(ys):
        pts += [(x0, y), (x1, y)]
        if k < lines - 1:
            pts += [(x0, y)]
    return np.asarray(pts)


def serpentine_path(region_nm: tuple[float, float, float, float], lines: int) -> np.ndarray:
    """Serpentine (boustrophedon) vertices: lines alternately +x and -x, no fly-back."""
    x0, y0, x1, y1 = _check_region(region_nm, lines)
    h = (y1 - y0) / lines
    pts = []
    for k in range(lines):
        y = y0 + (k + 0.5) * h
        pts += [(x0, y), (x1, y)] if k % 2 == 0 else [(x1, y), (x0, y)]
    return np.asarray(pts)


def spiral_path(
    centre_nm: tuple[float, float], radius_nm: float, pitch_nm: float, step_nm: float
) -> np.ndarray:
    """Archimedean spiral ``r = pitch * theta / (2 pi)`` from the centre out to ``radius_nm``,
    as dense vertices (spacing well below ``step_nm``)."""
    check = [("radius_nm", radius_nm), ("pitch_nm", pitch_nm), ("step_nm", step_nm)]
    for name, v in check:
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{name}: expected a finite number > 0, got {v!r}")
    b = pitch_nm / (2 * math.pi)
    theta_max = radius_nm / b
    # arc length s(theta) = b/2 (theta sqrt(1+theta^2) + asinh theta): sample theta densely in s
    theta = np.linspace(
        0.0, theta_max, max(1000, int(20 * theta_max * radius_nm / step_nm / max(theta_max, 1)))
    )
    s = 0.5 * b * (theta * np.sqrt(1 + theta**2) + np.arcsinh(theta))
    ts = np.interp(np.arange(0.0, s[-1], 0.25 * step_nm), s, theta)
    r = b * ts
    return np.column_stack([centre_nm[0] + r * np.cos(ts), centre_nm[1] + r * np.sin(ts)])
