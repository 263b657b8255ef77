"""The sparse survey ``explore`` draws over a region before it climbs: its path (vertices, nm).

Three patterns, all of about ``area / spacing`` of path (docs/explore.md compares them):

* ``serpentine`` -- parallel lines along x, ``spacing`` apart at most (``ceil(height /
  spacing)`` lines, the first and last half a spacing in from the edges), joined at alternate
  ends.  Every point of the region is within ``spacing / 2`` of a line, the least distance any
  path of that length can promise (a curve of length ``L`` covers at most ``2 d L`` of area
  within ``d`` of it), so it is the reference;
* ``spiral`` -- an Archimedean spiral of pitch ``spacing`` from the region's centre out to its
  corners, clamped to the region (where the spiral leaves it, the tip runs along the edge);
* ``mupath`` -- short straight segments (µ-path sampling, Andersson et al.) of length
  ``4 spacing`` at random orientations, one per cell of a jittered grid, visited in a short
  order (the joins sample too).

A second, **in-fill** pass (:func:`infill_path`, when the first measured features smaller than
it was designed for: :mod:`spm_scan.control.survey`) puts ``k - 1`` lines between two of a
serpentine's, so that the two passes together are a serpentine ``spacing / k`` apart; the
other patterns are run again whole at ``spacing / k``.
"""

from __future__ import annotations

import math

import numpy as np

from spm_scan.base.errors import ConfigError
from spm_scan.engine.paths import serpentine_path, spiral_path
from spm_scan.engine.route import plan_route

__all__ = ["SURVEY_PATTERNS", "check_region", "infill_path", "local_infill_path", "survey_path"]

SURVEY_PATTERNS: tuple[str, ...] = ("serpentine", "spiral", "mupath")
"""Names accepted by :func:`survey_path`."""


def check_region(region_nm: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """``(x0, y0, x1, y1)`` as floats, finite with ``x0 < x1`` and ``y0 < y1`` (ConfigError else)."""
    try:
        x0, y0, x1, y1 = (float(v) for v in region_nm)
    except (TypeError, ValueError):
        raise ConfigError(f"region: expected X0 Y0 X1 Y1 in nm, got {region_nm!r}") from None
    if not (all(map(math.isfinite, (x0, y0, x1, y1))) and x1 > x0 and y1 > y0):
        raise ConfigError(
            f"region: expected finite X0 < X1 and Y0 < Y1, got ({x0:g}, {y0:g}, {x1:g}, {y1:g})"
        )
    return x0, y0, x1, y1


def _serpentine_lines(height_nm: float, spacing_nm: float) -> int:
    """Lines of a serpentine at most ``spacing_nm`` apart over ``height_nm`` (at least two)."""
    return max(2, math.ceil(height_nm / spacing_nm))


def _line_pitch_nm(height_nm: float, spacing_nm: float) -> float:
    """The pitch of those lines, nm: they lie at ``y0 + (i + 0.5) pitch``
    (:func:`~spm_scan.engine.paths.serpentine_path`)."""
    return height_nm / _serpentine_lines(height_nm, spacing_nm)


def survey_path(
    pattern: str,
    region_nm: tuple[float, float, float, float],
    spacing_nm: float,
    *,
    step_nm: float,
    seed: int = 0,
) -> np.ndarray:
    """Vertices of the survey over ``region_nm`` (``(x0, y0, x1, y1)``), shape ``(m, 2)``, nm.

    Parameters
    ----------
    pattern : str
        One of :data:`SURVEY_PATTERNS`.
    region_nm : (float, float, float, float)
        The region the survey covers, nm.
    spacing_nm : float
        Line spacing (spiral: pitch; µ-path: the path density of a serpentine of this spacing).
    step_nm : float
        Path per control period (the spiral is drawn with vertices well below it).
    seed : int
        Random layout of the µ-path.
    """
    x0, y0, x1, y1 = check_region(region_nm)
    if not (math.isfinite(spacing_nm) and spacing_nm > 0):
        raise ConfigError(f"spacing_nm: expected a finite number > 0, got {spacing_nm!r}")
    w, h = x1 - x0, y1 - y0
    if pattern == "serpentine":
        return serpentine_path((x0, y0, x1, y1), _serpentine_lines(h, spacing_nm))
    if pattern == "spiral":
        centre = (0.5 * (x0 + x1), 0.5 * (y0 + y1))
        radius = 0.5 * math.hypot(w, h)
        v = spiral_path(centre, radius, spacing_nm, step_nm)
        return np.column_stack([np.clip(v[:, 0], x0, x1), np.clip(v[:, 1], y0, y1)])
    if pattern == "mupath":
        length = 4.0 * spacing_nm
        n_target = max(1, round(w * h / spacing_nm / length))
        cell = math.sqrt(w * h / n_target)
        nx, ny = max(1, round(w / cell)), max(1, round(h / cell))
        rng = np.random.default_rng(seed)
        cx = x0 + (np.arange(nx)[None, :] + rng.uniform(0.2, 0.8, (ny, nx))) * (w / nx)
        cy = y0 + (np.arange(ny)[:, None] + rng.uniform(0.2, 0.8, (ny, nx))) * (h / ny)
        a = rng.uniform(0.0, math.pi, (ny, nx))
        half = 0.5 * min(length, w, h)
        ends = np.stack(
            [
                np.column_stack([(cx - half * np.cos(a)).ravel(), (cy - half * np.sin(a)).ravel()]),
                np.column_stack([(cx + half * np.cos(a)).ravel(), (cy + half * np.sin(a)).ravel()]),
            ],
            axis=1,
        )
        ends[..., 0] = np.clip(ends[..., 0], x0, x1)
        ends[..., 1] = np.clip(ends[..., 1], y0, y1)
        order = plan_route((x0, y0), ends.mean(axis=1))
        pts = [(x0, y0)]
        for k in order:
            a_end, b_end = ends[k]
            here = np.asarray(pts[-1])
            if np.hypot(*(b_end - here)) < np.hypot(*(a_end - here)):
                a_end, b_end = b_end, a_end
            pts += [tuple(a_end), tuple(b_end)]
        return np.asarray(pts[1:])
    raise ConfigError(
        f"survey pattern: expected one of {', '.join(SURVEY_PATTERNS)}, got {pattern!r}"
    )


def infill_path(
    pattern: str,
    region_nm: tuple[float, float, float, float],
    spacing_nm: float,
    factor: int,
    *,
    step_nm: float,
    start_nm: tuple[float, float],
    seed: int = 0,
) -> np.ndarray:
    """Vertices of the in-fill pass over a first pass of ``spacing_nm`` (module docstring),
    shape ``(m, 2)``, nm.

    Parameters
    ----------
    pattern, region_nm, spacing_nm, step_nm, seed
        The first pass's (:func:`survey_path`).
    factor : int
        ``k >= 2``: the two passes together are ``spacing_nm / k`` apart.
    start_nm : (float, float)
        Where the tip is (the first pass's end): a serpentine's in-fill starts at the line
        nearest to it, at its nearer end.
    """
    x0, _, x1, _ = check_region(region_nm)
    k = int(factor)
    if k < 2:
        raise ConfigError(f"in-fill factor: expected an integer >= 2, got {factor!r}")
    if pattern != "serpentine":
        return survey_path(pattern, region_nm, spacing_nm / k, step_nm=step_nm, seed=seed)
    ys = _infill_lines(region_nm, spacing_nm, k)
    if abs(ys[-1] - start_nm[1]) < abs(ys[0] - start_nm[1]):
        ys = ys[::-1]
    left = abs(start_nm[0] - x0) <= abs(start_nm[0] - x1)
    pts = []
    for y in ys:
        pts += [(x0, y), (x1, y)] if left else [(x1, y), (x0, y)]
        left = not left
    return np.asarray(pts, float)


def _infill_lines(
    region_nm: tuple[float, float, float, float], spacing_nm: float, k: int
) -> np.ndarray:
    """The in-fill's line heights over a serpentine of ``spacing_nm``: ``k - 1`` between two of
    its lines (and in the margins), sorted, nm."""
    _, y0, _, y1 = region_nm
    a = _line_pitch_nm(y1 - y0, spacing_nm)
    c0 = y0 + 0.5 * a
    m = np.arange(math.floor((y0 - c0) * k / a), math.ceil((y1 - c0) * k / a) + 1)
    m = m[m % k != 0]
    ys = c0 + m * a / k
    return ys[(ys >= y0 - 1e-9 * a) & (ys <= y1 + 1e-9 * a)]


def local_infill_path(
    region_nm: tuple[float, float, float, float],
    spacing_nm: float,
    factor: int,
    seen_nm: np.ndarray,
    half_length_nm: float,
    *,
    start_nm: tuple[float, float],
) -> np.ndarray:
    """Vertices of an in-fill over a serpentine's lines only where its line profiles saw a
    peak: on each in-fill line within one first-pass spacing of a peak seen at ``(x, y)``, the
    stretch ``x +- half_length_nm`` (overlapping stretches of a line merged), the stretches in
    a short order from ``start_nm`` (:func:`spm_scan.engine.route.plan_route`), each from its
    nearer end; the straight joins between them are path too.  Shape ``(m, 2)``, nm (empty
    without a peak)."""
    x0, y0, x1, y1 = check_region(region_nm)
    ys = _infill_lines((x0, y0, x1, y1), spacing_nm, int(factor))
    pts = np.asarray(seen_nm, float).reshape(-1, 2)
    a = _line_pitch_nm(y1 - y0, spacing_nm)  # the first pass's line pitch
    stretches: list[tuple[float, float, float]] = []  # (y, xa, xb)
    for y in ys:
        near = pts[np.abs(pts[:, 1] - y) <= a * (1.0 + 1e-9)]
        if near.shape[0] == 0:
            continue
        iv = sorted(
            (max(x0, px - half_length_nm), min(x1, px + half_length_nm)) for px in near[:, 0]
        )
        lo, hi = iv[0]
        for a_, b_ in iv[1:]:
            if a_ <= hi:
                hi = max(hi, b_)
            else:
                stretches.append((y, lo, hi))
                lo, hi = a_, b_
        stretches.append((y, lo, hi))
    if not stretches:
        return np.zeros((0, 2))
    mid = np.array([[0.5 * (xa + xb), y] for y, xa, xb in stretches])
    order = plan_route(start_nm, mid)
    here = np.asarray(start_nm, float)
    out = []
    for i in order:
        y, xa, xb = stretches[int(i)]
        ends = [(xa, y), (xb, y)]
        if math.hypot(xb - here[0], y - here[1]) < math.hypot(xa - here[0], y - here[1]):
            ends.reverse()
        out += ends
        here = np.asarray(ends[-1], float)
    return np.asarray(out, float)
