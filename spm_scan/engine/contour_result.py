"""A traced contour measured: the polyline, its length, area and level error
(:class:`ContourResult`), and the level of a feature from a climb's heights
(:func:`feature_level`).  Arrays in, numbers out; the planners are in
:mod:`spm_scan.engine.contour`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.base.geometry import polygon_area_nm2, polyline_length_nm
from spm_scan.base.rows import COL_X_NM, COL_X_SET_NM, COL_Y_NM, COL_Y_SET_NM, COL_Z_NM

__all__ = [
    "ContourResult",
    "chunk_means",
    "contour_result",
    "feature_level",
]


def chunk_means(values: np.ndarray, stride: int) -> np.ndarray:
    """Means of consecutive chunks of ``stride`` values (the last chunk may be shorter).

    A polyline vertex is the mean of the measured positions of ``stride`` consecutive
    samples: sensor noise (sigma per sample) then lengthens a segment ``s`` by only about
    ``sigma^2 / (stride s)`` relative, instead of ``sigma^2 / s^2`` for single samples.
    """
    v = np.asarray(values, float)
    starts = np.arange(0, v.size, max(1, stride))
    counts = np.diff(np.append(starts, v.size))
    return np.add.reduceat(v, starts) / counts


@dataclass(frozen=True, kw_only=True)
class ContourResult:
    """A traced contour (measured positions; nm, nm^2).

    Attributes
    ----------
    closed : bool
        The loop closed: its last point is within the close radius of its first (else: an
        open contour, the sample left, the budget spent, or a turn and more of the heading
        without coming back; ``closure_gap_nm`` says how far).
    reached : bool
        The tip reached the level at all.
    x_nm, y_nm : ndarray
        The polyline: means of the measured positions over each ``polyline_step_nm`` of the loop.
    length_nm : float
        Polyline length (closing segment included when closed).
    area_nm2 : float
        Enclosed area (NaN when open).
    level_nm : float
        The contour's height c.
    level_error_mean_nm, level_error_rms_nm, level_error_max_nm : float
        Statistics of ``z - c`` (measured heights) over the loop's samples (max: of ``|z - c|``).
    loop_rows : (int, int)
        First and one-past-last row of the loop in ``/entry/samples``.
    follow_row : int
        First row of the following phase (approach and probe loop before it).
    slope : float
        Slope sigma the gains were placed for.
    gains : (float, float, float)
        ``(kp, kd, ki)`` used.
    closure_gap_nm : float
        Distance between the loop's last and first set-points, nm: what the close radius is
        compared with.
    """

    closed: bool
    reached: bool
    x_nm: np.ndarray
    y_nm: np.ndarray
    length_nm: float
    area_nm2: float
    level_nm: float
    level_error_mean_nm: float
    level_error_rms_nm: float
    level_error_max_nm: float
    loop_rows: tuple[int, int]
    follow_row: int
    slope: float
    gains: tuple[float, float, float]
    closure_gap_nm: float

    @property
    def equivalent_diameter_nm(self) -> float:
        """Diameter of the disc of the same area, ``2 sqrt(A / pi)``, nm (NaN when open)."""
        return 2.0 * math.sqrt(self.area_nm2 / math.pi) if self.closed else math.nan

    def to_record(self) -> dict[str, Any]:
        """Items for ``/entry/contour`` (arrays and scalars; names carry the units, except
        the gains ``gain_kp`` (rad/s/nm), ``gain_kd`` (rad/nm), ``gain_ki`` (rad/s^2/nm))."""
        return {
            "x_nm": self.x_nm,
            "y_nm": self.y_nm,
            "length_nm": self.length_nm,
            "area_nm2": self.area_nm2,
            "closed": int(self.closed),
            "reached": int(self.reached),
            "level_nm": self.level_nm,
            "level_error_mean_nm": self.level_error_mean_nm,
            "level_error_rms_nm": self.level_error_rms_nm,
            "level_error_max_nm": self.level_error_max_nm,
            "equivalent_diameter_nm": self.equivalent_diameter_nm,
            "loop_first_row": self.loop_rows[0],
            "loop_end_row": self.loop_rows[1],
            "follow_first_row": self.follow_row,
            "slope_designed": self.slope,
            # units (rad/s/nm, rad/nm, rad/s^2/nm) in the docstring: the record's suffix rule
            # would read "_s_nm" as s/nm
            "gain_kp": self.gains[0],
            "gain_kd": self.gains[1],
            "gain_ki": self.gains[2],
            "closure_gap_nm": self.closure_gap_nm,
        }

    def summary(self) -> dict[str, Any]:
        """JSON-friendly scalars (no polyline)."""
        d = self.to_record()
        for k in ("x_nm", "y_nm"):
            d.pop(k)
        d["closed"] = self.closed
        d["reached"] = self.reached
        d["vertices"] = int(self.x_nm.size)
        return d


def contour_result(
    rows: np.ndarray,
    *,
    level_nm: float,
    loop: tuple[int, int] | None,
    closed: bool,
    follow_row: int,
    polyline_step_nm: float,
    close_radius_nm: float = math.inf,
    slope: float = math.nan,
    gains: tuple[float, float, float] = (math.nan, math.nan, math.nan),
) -> ContourResult:
    """The contour from recorded rows (``engine.ROW``) and the loop's row range.

    The polyline's vertices are the means of the measured positions over each
    ``polyline_step_nm`` of commanded path (:func:`chunk_means`: the sensor noise of every
    tick would otherwise lengthen it); the level error uses every sample of the loop.  The
    loop counts as closed (``closed`` asks for it) only when its last set-point is within
    ``close_radius_nm`` of its first: the one rule, whoever asks.
    """
    check_positive("polyline_step_nm", polyline_step_nm)
    if loop is None or loop[1] - loop[0] < 2:
        nan = math.nan
        return ContourResult(
            closed=False,
            reached=follow_row < rows.shape[0],
            x_nm=np.empty(0),
            y_nm=np.empty(0),
            length_nm=0.0,
            area_nm2=nan,
            level_nm=level_nm,
            level_error_mean_nm=nan,
            level_error_rms_nm=nan,
            level_error_max_nm=nan,
            loop_rows=loop or (follow_row, follow_row),
            follow_row=follow_row,
            slope=slope,
            gains=gains,
            closure_gap_nm=nan,
        )
    seg = rows[loop[0] : loop[1]]
    step = (
        float(np.median(np.hypot(np.diff(seg[:, COL_X_SET_NM]), np.diff(seg[:, COL_Y_SET_NM]))))
        or polyline_step_nm
    )
    stride = max(1, round(polyline_step_nm / step))
    x, y = chunk_means(seg[:, COL_X_NM], stride), chunk_means(seg[:, COL_Y_NM], stride)
    e = seg[:, COL_Z_NM] - level_nm
    gap = float(
        math.hypot(
            seg[-1, COL_X_SET_NM] - seg[0, COL_X_SET_NM],
            seg[-1, COL_Y_SET_NM] - seg[0, COL_Y_SET_NM],
        )
    )
    closed = closed and gap <= close_radius_nm
    return ContourResult(
        closed=closed,
        reached=True,
        x_nm=x,
        y_nm=y,
        length_nm=polyline_length_nm(x, y, closed=closed),
        area_nm2=polygon_area_nm2(x, y) if closed else math.nan,
        level_nm=level_nm,
        level_error_mean_nm=float(e.mean()),
        level_error_rms_nm=float(np.sqrt(np.mean(e**2))),
        level_error_max_nm=float(np.abs(e).max()),
        loop_rows=loop,
        follow_row=follow_row,
        slope=slope,
        gains=gains,
        closure_gap_nm=gap,
    )


def feature_level(
    z_nm: np.ndarray, fraction: float, *, window: int = 11
) -> tuple[float, float, float]:
    """``(base, peak, level)`` from the heights measured on a climb, nm.

    ``base`` and ``peak`` are the lowest and highest values of the ``window``-sample running
    mean of the measured heights (the mean keeps single noisy samples from setting them);
    ``level = base + fraction (peak - base)``.  The climb should start on the substrate
    next to the feature, so that the base is the substrate's height.
    """
    if not (math.isfinite(fraction) and 0.0 < fraction < 1.0):
        raise ConfigError(f"fraction: expected a number in (0, 1), got {fraction!r}")
    z = np.asarray(z_nm, float)
    if z.size < window:
        raise ConfigError(f"fraction: the climb measured {z.size} heights, fewer than {window}")
    m = np.convolve(z, np.ones(window) / window, mode="valid")
    base, peak = float(m.min()), float(m.max())
    return base, peak, base + fraction * (peak - base)
