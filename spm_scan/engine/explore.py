"""``explore``: find and pin down every feature of a region with the instrument alone.

:class:`ExplorePlanner` is one planner (the runner drives it like any other) that runs a
sequence of segments, each an ordinary planner of this package driven through its
``advance``:

1. **probe** -- the climb's own probe (a dwell and a test loop: a
   :class:`~spm_scan.engine.planners.ReactivePlanner` run for its probe only) at the region's
   corner: the height noise and the slope, as the instrument measures them;
2. **survey** -- a :class:`~spm_scan.engine.planners.PathPlanner` along the sparse pattern
   designed from the probe and the smallest feature asked for
   (:func:`spm_scan.control.survey.design_survey`);
3. **candidates** -- the survey's samples gridded (kriging, :mod:`reconstruction.grid`), the
   map's peaks and their prominence (:func:`reconstruction.features.map_peaks`); a peak is a
   candidate when its prominence clears the asked fraction of ``H`` and the margin the map's
   noise could fake;
4. **route** -- the candidates in a short open tour from where the survey ended
   (:func:`spm_scan.engine.route.plan_route`); each **travel** is a straight
   :class:`PathPlanner` (path like any other);
5. **climb** -- at each candidate a ReactivePlanner built by the job (``make_climb``: ``scan``'s
   settings, probe, design, statistical lock and estimate).  A lock is a feature when its
   prominence -- the climb's own top height (a local quadratic over the climb's samples at the
   estimate) above the key saddle the survey map gives that peak -- is at least ``H``; a lock
   within ``max(merge_sigmas * uncertainty, r0)`` of a feature already found is the same
   extremum (merged); a climb that does not lock, leaves the region or the sample, or finds
   less than ``H``, is dropped with that reason;
6. **drift** -- the first feature is the reference: it is re-locked at intervals and at the
   end; the drift velocity (with its standard errors) is the line through the reference's
   positions over time (:func:`spm_scan.engine.tracking.fit_drift`), used on the way to predict
   where the next candidate and the reference are now, and at the end to bring every
   feature's position back to the run's start (``t = 0``).

What it finds and decides leaves as events the moment it happens (:mod:`spm_scan.engine.
events`): rows of the tables it declares (:data:`TABLES`: a feature, a climb, a segment, a lock
of the reference...), which the record commits at once, so that a record keeps every feature
found so far whatever ends the run; at the end (:meth:`ExplorePlanner.final_events`) the
features' positions rewritten drift-corrected, the drift, the survey's map and a summary.  The
controller sees only the stage's readings; the image and its truth never reach it.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from instruments.stage import Stage
from reconstruction.features import MapPeaks, map_peaks, refine_peak
from reconstruction.grid import GridSpec, reconstruct, reconstruct_kriging
from reconstruction.localisation import fit_quadratic_extremum
from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.base.rows import (
    COL_T_S,
    COL_X_NM,
    COL_X_SET_NM,
    COL_Y_NM,
    COL_Y_SET_NM,
    COL_Z_NM,
)
from spm_scan.base.units import pixel_to_xy
from spm_scan.control.probe import ProbeMeasurement
from spm_scan.control.survey import (
    SPACING_PER_SIZE,
    SurveyDesign,
    candidate_floor_nm,
    default_prominence_nm,
    design_survey,
)
from spm_scan.engine.events import ROWS_KEY, Emitter, TableSpec
from spm_scan.engine.lock import LockResult
from spm_scan.engine.planners import PathPlanner, ReactivePlanner
from spm_scan.engine.route import plan_route, route_length_nm
from spm_scan.engine.survey import SURVEY_PATTERNS, check_region, survey_path
from spm_scan.engine.tracking import fit_drift

__all__ = [
    "CLIMB_BUDGET_PX",
    "FEATURE_COLUMNS",
    "TABLES",
    "ExploreConfig",
    "ExplorePlanner",
    "merge_radius_nm",
]

log = logging.getLogger(__name__)

FEATURE_COLUMNS: TableSpec = (
    ("x_nm", "f"),
    ("y_nm", "f"),
    ("uncertainty_nm", "f"),
    ("height_nm", "f"),
    ("prominence_nm", "f"),
    ("saddle_nm", "f"),
    ("curvature_per_nm", "f"),
    ("lock_z", "f"),
    ("t_s", "f"),
    ("row_start", "i"),
    ("row_end", "i"),
    ("candidate", "i"),
    ("climbs", "i"),
    ("x_measured_nm", "f"),
    ("y_measured_nm", "f"),
    ("uncertainty_measured_nm", "f"),
    ("drift_corrected", "i"),
)
"""``/entry/features``: one row per feature, written the moment it is accepted.  ``x_nm,
y_nm`` are the position at the run's start once the run ends (``drift_corrected`` 1; before
that, and without a measured drift, the lock's own, also in ``x_measured_nm``, measured at
``t_s``); ``uncertainty_nm`` the lock's (plus the drift correction's); ``height_nm`` the top's
height from the climb's samples, ``prominence_nm`` its height above the key saddle the survey
map gives it (``saddle_nm``); ``curvature_per_nm`` and ``lock_z`` the lock test's;
``row_start``/``row_end`` the climb's rows in ``/entry/samples``; ``candidate`` the survey
candidate it was climbed from; ``climbs`` how many climbs (merged ones and re-locks included)
ended on it."""

TABLES: Mapping[str, TableSpec] = {
    "features": FEATURE_COLUMNS,
    "explore/design": (
        ("pattern", "s16"),
        ("x0_nm", "f"),
        ("y0_nm", "f"),
        ("x1_nm", "f"),
        ("y1_nm", "f"),
        ("feature_size_nm", "f"),
        ("feature_size_given", "i"),
        ("spacing_nm", "f"),
        ("speed_nm_s", "f"),
        ("speed_limited_by", "s16"),
        ("grid_pixel_nm", "f"),
        ("min_prominence_nm", "f"),
        ("prominence_given", "i"),
        ("candidate_fraction", "f"),
        ("noise_sigmas", "f"),
        ("noise_nm", "f"),
        ("slope", "f"),
        ("dt_s", "f"),
        ("survey_path_nm", "f"),
        ("notes", "s1024"),
    ),
    "explore/candidates": (
        ("x_nm", "f"),
        ("y_nm", "f"),
        ("height_nm", "f"),
        ("prominence_nm", "f"),
        ("saddle_nm", "f"),
        ("floor_nm", "f"),
        ("t_seen_s", "f"),
        ("route_order", "i"),
    ),
    "explore/climbs": (
        ("kind", "s8"),
        ("candidate", "i"),
        ("feature", "i"),
        ("outcome", "s16"),
        ("reason", "s200"),
        ("row_start", "i"),
        ("row_end", "i"),
        ("t_s", "f"),
        ("x_nm", "f"),
        ("y_nm", "f"),
        ("uncertainty_nm", "f"),
        ("height_nm", "f"),
        ("prominence_nm", "f"),
        ("lock_z", "f"),
        ("path_nm", "f"),
    ),
    "explore/segments": (
        ("kind", "s8"),
        ("index", "i"),
        ("row_start", "i"),
        ("row_end", "i"),
        ("t_start_s", "f"),
        ("t_end_s", "f"),
        ("path_nm", "f"),
    ),
    "explore/reference": (
        ("t_s", "f"),
        ("x_nm", "f"),
        ("y_nm", "f"),
        ("uncertainty_nm", "f"),
        ("climb", "i"),
    ),
}
"""The tables an explore run fills as it goes (:mod:`spm_scan.engine.events`, "Tables"): the
design after the probe, the candidates (with their place on the route) after the survey, one
row per segment, per climb (dropped ones with the reason), per feature, per lock of the
reference."""

_DESIGN_KEYS = (
    "pattern",
    "feature_size_nm",
    "spacing_nm",
    "speed_nm_s",
    "speed_limited_by",
    "grid_pixel_nm",
    "min_prominence_nm",
    "candidate_fraction",
    "noise_sigmas",
    "noise_nm",
    "slope",
    "dt_s",
)

#: a climb from a candidate may spend this many scan pixels of path (the robustness
#: benchmark's budget: every right lock there took less, the lattices' up to 286 px)
CLIMB_BUDGET_PX = 400.0
#: most candidates climbed (the most prominent first); the rest are recorded, not climbed
MAX_CANDIDATES = 2000
#: a segment that gets no reading this many blocks running (off the sample) ends the run
MAX_OFF_SAMPLE_BLOCKS = 1000


def merge_radius_nm(u1_nm: float, u2_nm: float, r0_nm: float, k: float) -> float:
    """Two locks closer than this are one extremum: ``max(k * max(u1, u2), r0)``.

    ``k`` standard errors of the larger estimate (the difference of two estimates of one point
    has a standard error of at most ``sqrt(2)`` times the larger one), and never less than the
    climbing orbit ``r0``: two maxima closer than the orbit that tests them are one to the
    climb (its lock test asks for the extremum within ``r0`` of the orbit's centre), and the
    lock's uncertainty counts the noise only, not the top's asymmetry (issue 22)."""
    return max(k * max(u1_nm, u2_nm), r0_nm)


@dataclass(frozen=True, kw_only=True)
class ExploreConfig:
    """What ``explore`` is asked to do and the instrument it does it with.

    Attributes
    ----------
    region_nm : (float, float, float, float)
        ``(x0, y0, x1, y1)`` to explore, nm (inside the sample).
    extremum : str
        ``max`` (ascend) or ``min`` (descend).
    pixel_size_nm : float
        The scan's resolution (the climbing orbit is one pixel by default), nm.
    dt_s : float
        Control period, s.
    climb_speed_nm_s, climb_orbit_nm : float
        The climbs' tip speed and climbing orbit ``r0`` (the job's climb settings).
    min_prominence_nm : float or None
        ``H``: the least prominence of a feature (None: from the survey's height range).
    feature_size_nm : float or None
        ``D``: the smallest feature diameter (at half its prominence) looked for (None: from
        the region, :func:`spm_scan.control.survey.default_feature_size_nm`).
    pattern : str
        Survey pattern (:data:`spm_scan.engine.survey.SURVEY_PATTERNS`).
    spacing_per_size : float
        Survey line spacing over ``D``.
    grid_method : str
        How the survey is gridded for candidates (:data:`reconstruction.grid.METHODS`).
    climb_budget_nm : float or None
        Path one climb may spend (None: ``CLIMB_BUDGET_PX`` pixels).
    relocks : int
        Re-locks of the reference spread over the climbing (one more at the end).
    merge_sigmas : float
        Two locks within ``merge_sigmas`` times the larger uncertainty (or ``r0``) are one
        extremum.
    max_path_nm : float or None
        Path budget of the whole run (None: none beyond the runner's).
    stage_f0_hz, z_bandwidth_hz : float
        The stage's resonance and z bandwidth, where known (the survey's speed respects them).
    seed : int
        Seed of what is random in the design (the µ-path layout, the kriging fit's subsample).
    """

    region_nm: tuple[float, float, float, float]
    extremum: str = "max"
    pixel_size_nm: float
    dt_s: float
    climb_speed_nm_s: float
    climb_orbit_nm: float
    min_prominence_nm: float | None = None
    feature_size_nm: float | None = None
    pattern: str = "serpentine"
    spacing_per_size: float = SPACING_PER_SIZE
    grid_method: str = "kriging"
    climb_budget_nm: float | None = None
    relocks: int = 2
    merge_sigmas: float = 5.0
    max_path_nm: float | None = None
    stage_f0_hz: float = math.inf
    z_bandwidth_hz: float = math.inf
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "region_nm", check_region(self.region_nm))
        if self.extremum not in ("max", "min"):
            raise ConfigError(f"extremum: expected 'max' or 'min', got {self.extremum!r}")
        for name in ("pixel_size_nm", "dt_s", "climb_speed_nm_s", "climb_orbit_nm"):
            check_positive(name, getattr(self, name))
        for name in ("min_prominence_nm", "feature_size_nm", "climb_budget_nm", "max_path_nm"):
            if getattr(self, name) is not None:
                check_positive(name, getattr(self, name))
        if self.pattern not in SURVEY_PATTERNS:
            raise ConfigError(
                f"pattern: expected one of {', '.join(SURVEY_PATTERNS)}, got {self.pattern!r}"
            )
        check_positive("spacing_per_size", self.spacing_per_size)
        check_positive("merge_sigmas", self.merge_sigmas)
        if isinstance(self.relocks, bool) or not isinstance(self.relocks, int):
            raise ConfigError(f"relocks: expected an integer >= 0, got {self.relocks!r}")
        if not 0 <= self.relocks <= 1000:
            raise ConfigError(f"relocks: expected an integer in [0, 1000], got {self.relocks}")

    @property
    def start_nm(self) -> tuple[float, float]:
        """Where the probe measures: inside the region's lower-left corner by two orbit radii
        (the test loop turns left of +x, into the region)."""
        x0, y0, x1, y1 = self.region_nm
        m = 2.0 * self.climb_orbit_nm
        return (min(x0 + m, 0.5 * (x0 + x1)), min(y0 + 0.5 * m, 0.5 * (y0 + y1)))

    @property
    def budget_nm(self) -> float:
        return (
            self.climb_budget_nm
            if self.climb_budget_nm is not None
            else CLIMB_BUDGET_PX * self.pixel_size_nm
        )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["region_nm"] = list(self.region_nm)
        return d


@dataclass(frozen=True, kw_only=True)
class Candidates:
    """What the survey's samples say: the map, all its peaks, and the candidates among them.

    Attributes
    ----------
    image_nm, valid : ndarray, shape (ny, nx)
        The survey gridded (``grid``) and the pixels it supports.
    grid : GridSpec
        The map's grid (``design.grid_pixel_nm``).
    peaks : MapPeaks
        Every local extremum of the map with its prominence.
    peak_xy : ndarray, shape (n, 2)
        The peaks' pixel centres, nm.
    peak_t : ndarray, shape (n,)
        When the survey passed nearest to each peak, s.
    floor_nm : ndarray, shape (n,)
        The prominence the map's noise could fake at each peak.
    selected : ndarray of int
        Indices into ``peaks`` of the candidates, most prominent first.
    x_nm, y_nm, height_nm : ndarray
        The candidates, placed to sub-pixel on the map.
    min_prominence_nm : float
        ``H`` (given, or from the survey's height range).
    """

    image_nm: np.ndarray
    valid: np.ndarray
    grid: GridSpec
    peaks: MapPeaks
    peak_xy: np.ndarray
    peak_t: np.ndarray
    floor_nm: np.ndarray
    selected: np.ndarray
    x_nm: np.ndarray
    y_nm: np.ndarray
    height_nm: np.ndarray
    min_prominence_nm: float


def find_candidates(
    samples: np.ndarray,
    design: SurveyDesign,
    *,
    min_prominence_nm: float | None,
    extremum: str = "max",
    method: str = "kriging",
    seed: int = 0,
) -> Candidates:
    """The survey's candidates (module docstring, step 3).

    Parameters
    ----------
    samples : ndarray, shape (n, 4)
        ``(x_nm, y_nm, z_nm, t_s)`` of the survey's readings (measured positions).
    design : SurveyDesign
        Its region, grid pixel, spacing, noise and candidate threshold.
    min_prominence_nm : float or None
        ``H`` (None: :func:`~spm_scan.control.survey.default_prominence_nm` of the heights).
    extremum, method, seed
        ``max`` or ``min``; the gridding (:data:`reconstruction.grid.METHODS`; kriging gives
        the map's own standard error for the noise margin, the others the probe's noise);
        the kriging fit's subsample.
    """
    x, y, z, t = (np.asarray(samples[:, k], float) for k in range(4))
    h = float(min_prominence_nm) if min_prominence_nm is not None else default_prominence_nm(z)
    x0, y0, x1, y1 = design.region_nm
    g = design.grid_pixel_nm
    grid = GridSpec(
        x0_nm=x0,
        y0_nm=y0,
        pixel_size_nm=g,
        nx=max(3, math.ceil((x1 - x0) / g)),
        ny=max(3, math.ceil((y1 - y0) / g)),
    )
    if method == "kriging":
        img, valid, std = reconstruct_kriging(  # type: ignore[misc]
            x, y, z, grid, max_gap_nm=design.spacing_nm, return_std=True, rng=seed
        )
    else:
        img, valid = reconstruct(x, y, z, grid, method, max_gap_nm=design.spacing_nm)
        std = np.full(img.shape, design.noise_nm)
    std = np.where(np.isfinite(std), std, design.noise_nm)
    pk = map_peaks(img, valid, kind=extremum)
    floor = candidate_floor_nm(std[pk.row, pk.col], std[pk.saddle_row, pk.saddle_col])
    px_, py_ = pixel_to_xy(pk.row.astype(float), pk.col.astype(float), g, grid.origin_nm)
    peak_xy = np.column_stack([np.asarray(px_, float), np.asarray(py_, float)])
    peak_t = t[cKDTree(np.column_stack([x, y])).query(peak_xy)[1]] if len(pk) else np.zeros(0)
    sel = np.flatnonzero(
        pk.interior
        & (pk.prominence_nm >= design.candidate_fraction * h)
        & (pk.prominence_nm >= floor)
    )
    if sel.size > MAX_CANDIDATES:
        log.warning(
            "explore: %d candidates; climbing the %d most prominent", sel.size, MAX_CANDIDATES
        )
        sel = sel[:MAX_CANDIDATES]
    refined = [refine_peak(img, int(pk.row[k]), int(pk.col[k]), kind=extremum) for k in sel]
    cx, cy = pixel_to_xy(
        np.array([r[0] for r in refined], float), np.array([r[1] for r in refined], float),
        g, grid.origin_nm,
    )  # fmt: skip
    return Candidates(
        image_nm=img,
        valid=valid,
        grid=grid,
        peaks=pk,
        peak_xy=peak_xy,
        peak_t=peak_t,
        floor_nm=floor,
        selected=sel,
        x_nm=np.asarray(cx, float).reshape(-1),
        y_nm=np.asarray(cy, float).reshape(-1),
        height_nm=np.array([r[2] for r in refined], float),
        min_prominence_nm=h,
    )


@dataclass
class _Segment:
    kind: str  # probe | survey | travel | climb | relock
    planner: Any
    step_nm: float
    budget_ticks: int
    row_start: int
    t_start_s: float
    index: int = -1  # candidate (climb), reference lock (relock), -1 otherwise
    ticks: int = 0
    off_blocks: int = 0
    keep: bool = False
    kept: list[np.ndarray] = field(default_factory=list)
    then: Callable[[], None] | None = None  # what follows a travel
    stop: str = ""  # why a climb ended (lock, budget, left-region, left-sample)

    @property
    def remaining(self) -> int:
        return self.budget_ticks - self.ticks


@dataclass
class _Feature:
    x_nm: float
    y_nm: float
    uncertainty_nm: float
    height_nm: float
    prominence_nm: float
    saddle_nm: float
    curvature_per_nm: float
    lock_z: float
    t_s: float
    row_start: int
    row_end: int
    candidate: int
    climbs: int = 1


class ExplorePlanner(Emitter):
    """The whole ``explore`` run as one planner (module docstring).

    Its events (:mod:`spm_scan.engine.events`): the rows of :data:`TABLES` as they happen, the
    start's ``probe``; at the end (:meth:`final_events`) the features' positions rewritten
    drift-corrected and the groups ``explore/drift``, ``explore/map``, ``explore/summary``.
    The climbs' own events (their probes, designs, tests, locks) stay with them: each climb is
    one row of ``explore/climbs``.

    Parameters
    ----------
    config : ExploreConfig
        The region, the asked minimum, the instrument's speeds and limits.
    make_climb : callable
        ``make_climb(start_nm, heading_rad) -> ReactivePlanner``: a climb with ``scan``'s
        settings from that seed (the job builds it: :func:`spm_scan.jobs.climb.climb_config`).
    """

    #: the tables its events fill (:class:`spm_scan.engine.events.HasTables`)
    tables: Mapping[str, TableSpec] = TABLES
    #: explore never refuses its own end (the runner's stop rule for a refused lock)
    refusal: str | None = None

    def __init__(
        self,
        config: ExploreConfig,
        *,
        make_climb: Callable[[tuple[float, float], float], ReactivePlanner],
    ) -> None:
        super().__init__()
        self.config = config
        self.make_climb = make_climb
        c = config
        self._row = 0  # index of the next row
        self._t = 0.0
        self._path = 0.0
        self._set = c.start_nm  # the last set-point
        self._done = False
        self._end_reason = ""
        self.probe: ProbeMeasurement | None = None
        self.design: SurveyDesign | None = None
        self.min_prominence_nm = c.min_prominence_nm
        self.map_image: np.ndarray | None = None
        self.map_valid: np.ndarray | None = None
        self.map_grid: GridSpec | None = None
        self.peaks: MapPeaks | None = None
        self.candidates: dict[str, np.ndarray] = {}
        self._queue: list[int] = []
        self.route_nm = 0.0
        self.features: list[_Feature] = []
        self.climbs: list[dict[str, Any]] = []
        self.segments: list[dict[str, Any]] = []
        self.reference: list[tuple[float, float, float, float]] = []  # t, x, y, u
        self._ref_feature = -1
        self._relock_after: list[float] = []
        self._climbs_done = 0
        self._last_ref_t = math.nan
        self._drift: tuple[float, float, float, float] = (math.nan,) * 4  # vx, vy, se x, y
        self._seg = _Segment(
            kind="probe",
            planner=make_climb(c.start_nm, 0.0),
            step_nm=c.climb_speed_nm_s * c.dt_s,
            budget_ticks=10**9,
            row_start=0,
            t_start_s=0.0,
        )

    # -- the Planner protocol ----------------------------------------------------------------
    @property
    def block_ticks(self) -> int:
        return max(1, min(int(self._seg.planner.block_ticks), self._seg.remaining))

    @property
    def lock(self) -> LockResult | None:
        return None

    @property
    def locked(self) -> bool:
        return False

    @property
    def finished(self) -> bool:
        return self._done

    @property
    def path_nm(self) -> float:
        """Path so far (every segment at its own speed), nm."""
        return self._path

    @property
    def samples(self) -> int:
        return self._row

    @property
    def end_reason(self) -> str:
        return self._end_reason

    def describe(self) -> dict[str, Any]:
        return {"planner": "explore", **self.config.to_dict()}

    def advance(self, stage: Stage, n: int) -> tuple[np.ndarray, bool, BaseException | None]:
        seg = self._seg
        n = max(1, min(n, seg.remaining))
        rows, on_sample, error = seg.planner.advance(stage, n)
        for name, doc in seg.planner.events():  # the start's probe is the run's
            if seg.kind == "probe" and name == "probe":
                self.emit("probe", doc)
        k = int(rows.shape[0])
        if k:
            seg.ticks += k
            self._row += k
            self._t = float(rows[-1, COL_T_S])
            self._set = (float(rows[-1, COL_X_SET_NM]), float(rows[-1, COL_Y_SET_NM]))
            self._path += k * seg.step_nm
            seg.off_blocks = 0
            if seg.keep:
                seg.kept.append(np.array(rows, copy=True))
        if error is not None:
            return rows, True, error
        if not on_sample and k < n:
            seg.off_blocks += 1
            if seg.kind in ("climb", "relock"):
                seg.stop = "left-sample"
                self._end_segment()
                return rows, True, None
            if seg.off_blocks >= MAX_OFF_SAMPLE_BLOCKS:
                self._end_reason = f"the tip stayed off the sample during the {seg.kind}"
                return rows, False, None
            # an open-loop path goes on past the set-point off the sample (that tick was
            # executed, with no reading): the stretch of the path off the sample is skipped
            seg.planner.skip()
            seg.ticks += 1
            self._path += seg.step_nm
            if seg.planner.finished:
                self._after_block(seg, rows)
            return rows, True, None
        self._after_block(seg, rows)
        return rows, True, None

    # -- segments ------------------------------------------------------------------------------
    def _after_block(self, seg: _Segment, rows: np.ndarray) -> None:
        c = self.config
        if c.max_path_nm is not None and self._path >= c.max_path_nm and seg.kind not in ("probe",):
            seg.stop = "budget"
            self._end_segment()
            self._finish(f"path budget spent ({self._path:.6g} nm)")
            return
        if seg.kind == "probe":
            if not seg.planner.probing:
                self._end_segment()
                self._after_probe(seg.planner)
            return
        if seg.kind in ("survey", "travel"):
            if seg.planner.finished:
                self._end_segment()
                if seg.kind == "survey":
                    self._after_survey()
                elif seg.then is not None:
                    seg.then()
            return
        # a climb
        if seg.planner.locked:
            seg.stop = "lock"
        elif seg.remaining <= 0:
            seg.stop = "budget"
        elif rows.shape[0] and self._outside(rows):
            seg.stop = "left-region"
        if seg.stop:
            self._end_segment()

    def _outside(self, rows: np.ndarray) -> bool:
        x0, y0, x1, y1 = self.config.region_nm
        m = 2.0 * self.config.climb_orbit_nm
        x, y = rows[:, COL_X_SET_NM], rows[:, COL_Y_SET_NM]
        return bool(((x < x0 - m) | (x > x1 + m) | (y < y0 - m) | (y > y1 + m)).any())

    def _start(self, seg: _Segment) -> None:
        self._seg = seg

    def _end_segment(self) -> None:
        seg = self._seg
        row = {
            "kind": seg.kind,
            "index": seg.index,
            "row_start": seg.row_start,
            "row_end": self._row,
            "t_start_s": seg.t_start_s,
            "t_end_s": self._t,
            "path_nm": seg.ticks * seg.step_nm,
        }
        self.segments.append(row)
        self.emit("explore/segments", row)
        if seg.kind == "climb":
            self._after_climb(seg)
        elif seg.kind == "relock":
            self._after_relock(seg)

    def _travel(self, target: tuple[float, float], then: Callable[[], None]) -> None:
        """Go to ``target`` in a straight line, then ``then()``."""
        d = self.design
        assert d is not None
        step = d.speed_nm_s * self.config.dt_s
        here = self._set
        if math.hypot(target[0] - here[0], target[1] - here[1]) < 2.0 * step:
            then()
            return
        planner = PathPlanner(
            np.array([here, target]), speed_nm_s=d.speed_nm_s, dt_s=self.config.dt_s, kind="travel"
        )
        self._start(
            _Segment(
                kind="travel",
                planner=planner,
                step_nm=step,
                budget_ticks=planner.n_ticks + 1,
                row_start=self._row,
                t_start_s=self._t,
                then=then,
            )
        )

    def _climb(self, kind: str, at: tuple[float, float], index: int) -> None:
        c = self.config
        here = self._set
        heading = math.atan2(at[1] - here[1], at[0] - here[0]) if here != at else 0.0
        planner = self.make_climb(at, heading)
        v = planner.config.controller.speed_nm_s
        step = v * c.dt_s
        self._start(
            _Segment(
                kind=kind,
                planner=planner,
                step_nm=step,
                budget_ticks=max(1, int(c.budget_nm / step)),
                row_start=self._row,
                t_start_s=self._t,
                index=index,
                keep=True,
            )
        )

    # -- the probe and the survey -----------------------------------------------------------
    def _after_probe(self, planner: ReactivePlanner) -> None:
        c = self.config
        probe = planner.probe_result
        if probe is None:
            raise ConfigError("explore: the probe at the start did not complete")
        self.probe = probe
        self.design = design_survey(
            probe,
            region_nm=c.region_nm,
            pixel_size_nm=c.pixel_size_nm,
            dt_s=c.dt_s,
            feature_size_nm=c.feature_size_nm,
            min_prominence_nm=c.min_prominence_nm,
            pattern=c.pattern,
            spacing_per_size=c.spacing_per_size,
            stage_f0_hz=c.stage_f0_hz,
            z_bandwidth_hz=c.z_bandwidth_hz,
        )
        d = self.design
        for note in d.notes:
            log.info("explore: %s", note)
        verts = survey_path(
            d.pattern, d.region_nm, d.spacing_nm, step_nm=d.speed_nm_s * c.dt_s, seed=c.seed
        )
        verts = np.vstack([np.asarray(self._set, float)[None, :], verts])
        planner_s = PathPlanner(verts, speed_nm_s=d.speed_nm_s, dt_s=c.dt_s, kind="survey")
        x0, y0, x1, y1 = d.region_nm
        self.emit(
            "explore/design",
            {
                **{k: getattr(d, k) for k in _DESIGN_KEYS},
                "x0_nm": x0,
                "y0_nm": y0,
                "x1_nm": x1,
                "y1_nm": y1,
                "feature_size_given": int(d.feature_size_given),
                "prominence_given": int(c.min_prominence_nm is not None),
                "survey_path_nm": planner_s.path_nm,
                "notes": "; ".join(d.notes),
            },
        )
        log.info(
            "explore: survey %s, spacing %.4g nm, %.4g nm/s, %.6g nm of path",
            d.pattern,
            d.spacing_nm,
            d.speed_nm_s,
            planner_s.path_nm,
        )
        self._start(
            _Segment(
                kind="survey",
                planner=planner_s,
                step_nm=d.speed_nm_s * c.dt_s,
                budget_ticks=planner_s.n_ticks + 1,
                row_start=self._row,
                t_start_s=self._t,
                keep=True,
            )
        )

    def _after_survey(self) -> None:
        c = self.config
        d = self.design
        assert d is not None
        rows = np.concatenate(self._seg.kept) if self._seg.kept else np.zeros((0, 8))
        self._seg.kept = []
        ok = np.isfinite(rows[:, COL_Z_NM])
        if int(ok.sum()) < 16:
            self._finish("the survey gave too few readings to map")
            return
        found = find_candidates(
            rows[ok][:, [COL_X_NM, COL_Y_NM, COL_Z_NM, COL_T_S]],
            d,
            min_prominence_nm=self.min_prominence_nm,
            extremum=c.extremum,
            method=c.grid_method,
            seed=c.seed,
        )
        self.min_prominence_nm = found.min_prominence_nm
        h = found.min_prominence_nm
        self.map_image, self.map_valid, self.map_grid = found.image_nm, found.valid, found.grid
        self.peaks = found.peaks
        pts = np.column_stack([found.x_nm, found.y_nm])
        order = plan_route(self._set, pts)
        self.route_nm = route_length_nm(self._set, pts, order)
        route_pos = np.full(pts.shape[0], -1, dtype=np.int64)
        route_pos[order] = np.arange(order.size)
        sel = found.selected
        pk = found.peaks
        self.candidates = {
            "x_nm": found.x_nm,
            "y_nm": found.y_nm,
            "height_nm": found.height_nm,
            "prominence_nm": pk.prominence_nm[sel],
            "saddle_nm": pk.saddle_nm[sel],
            "floor_nm": found.floor_nm[sel],
            "t_seen_s": found.peak_t[sel],
            "peak": sel.astype(np.int64),
            "route_order": route_pos,
        }
        self.emit(
            "explore/candidates",
            {k: v for k, v in self.candidates.items() if k != "peak"},
        )
        self.emit("explore/design", {ROWS_KEY: 0, "min_prominence_nm": h})
        log.info(
            "explore: %d map peaks, %d candidates (prominence >= %.4g nm and the noise's margin); "
            "route %.6g nm",
            len(pk),
            sel.size,
            d.candidate_fraction * h,
            self.route_nm,
        )
        self._queue = [int(k) for k in order]
        # re-locks spread evenly over the candidates' climbs: after the k-th of them once
        # k * n / (relocks + 1) climbs are done (k = 1 .. relocks), and one at the end
        n = sel.size
        self._relock_after = [k * n / (c.relocks + 1) for k in range(1, c.relocks + 1)]
        self._next()

    # -- the climbs -----------------------------------------------------------------------------
    def _predict(self, x: float, y: float, t_from: float, t_to: float) -> tuple[float, float]:
        vx, vy = self._drift[0], self._drift[1]
        if not (math.isfinite(vx) and math.isfinite(vy)):
            return x, y
        return x + vx * (t_to - t_from), y + vy * (t_to - t_from)

    def _next(self) -> None:
        """The next stop: a re-lock when one is due, else the next candidate, else the end."""
        if self._done:
            return
        if self._ref_feature >= 0:
            due = bool(self._queue) and bool(self._relock_after)
            due = due and self._climbs_done >= self._relock_after[0]
            while self._relock_after and self._climbs_done >= self._relock_after[0]:
                self._relock_after.pop(0)  # one re-lock however many thresholds passed
            if due or (not self._queue and self._needs_final_relock()):
                t, x, y, _ = self.reference[-1]
                target = self._predict(x, y, t, self._t)
                n = len(self.reference)
                self._travel(target, lambda: self._climb("relock", target, n))
                return
        if not self._queue:
            self._finish("explored")
            return
        k = self._queue.pop(0)
        cand = self.candidates
        target = self._predict(
            float(cand["x_nm"][k]), float(cand["y_nm"][k]), float(cand["t_seen_s"][k]), self._t
        )
        self._travel(target, lambda: self._climb("climb", target, k))

    def _needs_final_relock(self) -> bool:
        """The end's re-lock is still to do (the last reference lock came before the last
        climb)."""
        last_climb = max((s["t_end_s"] for s in self.segments if s["kind"] == "climb"), default=0.0)
        return self._last_ref_t < last_climb

    def _climb_rows(self, seg: _Segment) -> np.ndarray:
        return np.concatenate(seg.kept) if seg.kept else np.zeros((0, 8))

    def _top(self, rows: np.ndarray, x: float, y: float, r: float) -> float:
        """The top's height from the climb's own samples near the estimate: a local quadratic's
        value at its stationary point (the nearest extreme reading when the fit fails)."""
        xs, ys, zs = rows[:, COL_X_SET_NM], rows[:, COL_Y_SET_NM], rows[:, COL_Z_NM]
        near = (np.hypot(xs - x, ys - y) <= r) & np.isfinite(zs)
        if near.sum() < 7:
            return math.nan
        fit = fit_quadratic_extremum(xs[near], ys[near], zs[near])
        want = self.config.extremum
        if fit.ok and fit.kind == want and math.hypot(fit.x_nm - x, fit.y_nm - y) <= r:
            return float(fit.z_nm)
        return float(np.max(zs[near]) if want == "max" else np.min(zs[near]))

    def _saddle_for(self, x: float, y: float, t: float) -> tuple[float, int]:
        """The key saddle of the candidate nearest to ``(x, y)`` at time ``t`` (candidates
        moved by the drift from when the survey saw them): ``(saddle_nm, candidate)``.  Only
        candidates: a map's wrinkle next to a top (a local maximum with no prominence) must
        not lend the top its saddle."""
        cand = self.candidates
        if not cand or cand["x_nm"].size == 0:
            return math.nan, -1
        cx, cy, ts = cand["x_nm"], cand["y_nm"], cand["t_seen_s"]
        vx, vy = self._drift[0], self._drift[1]
        if math.isfinite(vx) and math.isfinite(vy):
            cx, cy = cx + vx * (t - ts), cy + vy * (t - ts)
        k = int(np.argmin(np.hypot(cx - x, cy - y)))
        return float(cand["saddle_nm"][k]), k

    def _lock_summary(self, seg: _Segment) -> dict[str, Any]:
        pl: ReactivePlanner = seg.planner
        lk = pl.final_lock if pl.locked else None
        base = {
            "kind": seg.kind,
            "candidate": seg.index if seg.kind == "climb" else -1,
            "row_start": seg.row_start,
            "row_end": self._row,
            "t_s": math.nan,
            "x_nm": math.nan,
            "y_nm": math.nan,
            "uncertainty_nm": math.nan,
            "height_nm": math.nan,
            "prominence_nm": math.nan,
            "lock_z": math.nan,
            "path_nm": seg.ticks * seg.step_nm,
            "feature": -1,
        }
        if lk is None:
            return base
        u = lk.uncertainty_nm if math.isfinite(lk.uncertainty_nm) else 0.0
        t = 0.5 * (lk.t_lock_s + self._t)
        rows = self._climb_rows(seg)
        r0 = pl.r0_nm
        top = self._top(rows, lk.x_nm, lk.y_nm, 1.5 * r0)
        saddle, _ = self._saddle_for(lk.x_nm, lk.y_nm, t)
        sign = 1.0 if self.config.extremum == "max" else -1.0
        base.update(
            t_s=t,
            x_nm=lk.x_nm,
            y_nm=lk.y_nm,
            uncertainty_nm=u,
            height_nm=top,
            saddle_nm=saddle,
            prominence_nm=sign * (top - saddle),
            lock_z=lk.curvature_z,
            curvature_per_nm=lk.curvature_per_nm,
            r0_nm=r0,
        )
        return base

    def _same_as(self, s: dict[str, Any]) -> int:
        """The feature already found that this lock is (or -1)."""
        for k, f in enumerate(self.features):
            x, y = self._predict(f.x_nm, f.y_nm, f.t_s, s["t_s"])
            r = merge_radius_nm(
                s["uncertainty_nm"], f.uncertainty_nm, s["r0_nm"], self.config.merge_sigmas
            )
            if math.hypot(s["x_nm"] - x, s["y_nm"] - y) <= r:
                return k
        return -1

    def _after_climb(self, seg: _Segment) -> None:
        self._climbs_done += 1
        s = self._lock_summary(seg)
        h = float(self.min_prominence_nm or math.nan)
        reasons = {
            "budget": f"no lock within the climb's budget ({self.config.budget_nm:.6g} nm of path)",
            "left-region": "the climb left the region",
            "left-sample": "the tip left the sample",
        }
        if seg.stop != "lock" or not math.isfinite(s["x_nm"]):
            outcome, reason = "dropped", reasons.get(seg.stop, f"ended: {seg.stop}")
        elif not math.isfinite(s["prominence_nm"]):
            outcome, reason = "dropped", "its prominence could not be measured"
        elif s["prominence_nm"] < h:
            outcome = "dropped"
            reason = f"prominence {s['prominence_nm']:.4g} nm below the asked {h:.4g} nm"
        else:
            k = self._same_as(s)
            if k >= 0:
                outcome, reason = "merged", f"the same extremum as feature {k}"
                self.features[k].climbs += 1
                s["feature"] = k
            else:
                outcome, reason = "feature", ""
                k = len(self.features)
                s["feature"] = k
                f = _Feature(
                    x_nm=s["x_nm"],
                    y_nm=s["y_nm"],
                    uncertainty_nm=s["uncertainty_nm"],
                    height_nm=s["height_nm"],
                    prominence_nm=s["prominence_nm"],
                    saddle_nm=s["saddle_nm"],
                    curvature_per_nm=s["curvature_per_nm"],
                    lock_z=s["lock_z"],
                    t_s=s["t_s"],
                    row_start=seg.row_start,
                    row_end=self._row,
                    candidate=seg.index,
                )
                self.features.append(f)
                self.emit(
                    "features",
                    {
                        **asdict(f),
                        "x_measured_nm": f.x_nm,
                        "y_measured_nm": f.y_nm,
                        "uncertainty_measured_nm": f.uncertainty_nm,
                        "drift_corrected": 0,
                    },
                )
                log.info(
                    "explore: feature %d at (%.6g, %.6g) nm +- %.3g nm, prominence %.4g nm",
                    k,
                    f.x_nm,
                    f.y_nm,
                    f.uncertainty_nm,
                    f.prominence_nm,
                )
                if self._ref_feature < 0:
                    self._ref_feature = k
                    self._add_reference(s["t_s"], s["x_nm"], s["y_nm"], s["uncertainty_nm"], k)
        self._record_climb(s, outcome, reason)
        self._next()

    def _record_climb(self, s: dict[str, Any], outcome: str, reason: str) -> None:
        row = {
            key: s[key]
            for key in (
                "kind",
                "candidate",
                "feature",
                "row_start",
                "row_end",
                "t_s",
                "x_nm",
                "y_nm",
                "uncertainty_nm",
                "height_nm",
                "prominence_nm",
                "lock_z",
                "path_nm",
            )
        }
        row.update(outcome=outcome, reason=reason)
        self.climbs.append(row)
        self.emit("explore/climbs", row)
        k = int(s["feature"])
        if outcome in ("merged", "reference") and 0 <= k < len(self.features):
            self.emit("features", {ROWS_KEY: k, "climbs": self.features[k].climbs})
        if outcome == "dropped":
            log.info("explore: candidate %d dropped: %s", s["candidate"], reason)

    def _add_reference(self, t: float, x: float, y: float, u: float, climb: int) -> None:
        self.reference.append((t, x, y, u))
        self._last_ref_t = t
        self.emit(
            "explore/reference",
            {"t_s": t, "x_nm": x, "y_nm": y, "uncertainty_nm": u, "climb": climb},
        )
        self._drift = self._fit_drift()

    def _fit_drift(self) -> tuple[float, float, float, float]:
        ref = np.array(self.reference)
        if ref.shape[0] < 2:
            return (math.nan,) * 4
        est = fit_drift(ref[:, 0], ref[:, 1], ref[:, 2])
        sx, sy = est.vx_se_nm_s, est.vy_se_nm_s
        if not (math.isfinite(sx) and math.isfinite(sy)):  # two locks: from their uncertainties
            span = float(ref[-1, 0] - ref[0, 0])
            se = math.hypot(ref[0, 3], ref[-1, 3]) / span if span > 0 else math.nan
            sx = sy = se
        return (est.vx_nm_s, est.vy_nm_s, sx, sy)

    def _after_relock(self, seg: _Segment) -> None:
        s = self._lock_summary(seg)
        t0, x0, y0, _ = self.reference[-1]
        outcome, reason = "reference-lost", ""
        if seg.stop == "lock" and math.isfinite(s["x_nm"]):
            px, py = self._predict(x0, y0, t0, s["t_s"])
            miss = math.hypot(s["x_nm"] - px, s["y_nm"] - py)
            # the same feature: nearer to where the reference should be than to any other
            others = [
                math.hypot(s["x_nm"] - qx, s["y_nm"] - qy)
                for k, f in enumerate(self.features)
                if k != self._ref_feature
                for qx, qy in [self._predict(f.x_nm, f.y_nm, f.t_s, s["t_s"])]
            ]
            if miss <= min(others, default=math.inf):
                outcome = "reference"
                s["feature"] = self._ref_feature
                self.features[self._ref_feature].climbs += 1
                self._add_reference(
                    s["t_s"], s["x_nm"], s["y_nm"], s["uncertainty_nm"], len(self.climbs)
                )
            else:
                reason = f"locked {miss:.4g} nm from the reference, nearer another feature"
        else:
            reason = f"no lock on the reference ({seg.stop})"
            self._last_ref_t = self._t  # do not try again at once
        self._record_climb(s, outcome, reason)
        self._next()

    # -- the end --------------------------------------------------------------------------------
    def _finish(self, reason: str) -> None:
        if self._done:
            return
        self._done = True
        self._end_reason = reason

    def corrected(self) -> dict[str, np.ndarray]:
        """Every feature's position brought back to ``t = 0`` with the drift measured so far
        (unchanged where no drift was measured), and its uncertainty with the correction's."""
        vx, vy, sx, sy = self._drift
        f = self.features
        t = np.array([q.t_s for q in f])
        x = np.array([q.x_nm for q in f])
        y = np.array([q.y_nm for q in f])
        u = np.array([q.uncertainty_nm for q in f])
        if not (math.isfinite(vx) and math.isfinite(vy)) or not f:
            return {"x_nm": x, "y_nm": y, "uncertainty_nm": u, "corrected": np.zeros(len(f), bool)}
        se = math.sqrt(0.5 * (sx * sx + sy * sy)) if math.isfinite(sx + sy) else 0.0
        return {
            "x_nm": x - vx * t,
            "y_nm": y - vy * t,
            "uncertainty_nm": np.sqrt(u * u + (se * t) ** 2),
            "corrected": np.ones(len(f), bool),
        }

    def drift(self) -> dict[str, Any]:
        """The drift measured on the reference (``/entry/explore/drift``)."""
        vx, vy, sx, sy = self._drift
        ref = np.array(self.reference) if self.reference else np.zeros((0, 4))
        return {
            "vx_nm_s": vx,
            "vy_nm_s": vy,
            "vx_se_nm_s": sx,
            "vy_se_nm_s": sy,
            "reference_feature": self._ref_feature,
            "reference_locks": int(ref.shape[0]),
            "span_s": float(ref[-1, 0] - ref[0, 0]) if ref.shape[0] > 1 else 0.0,
            "corrected": int(math.isfinite(vx) and math.isfinite(vy)),
            "model": "linear: p(t) = p(0) + v t on the reference's locks; positions at t = 0",
        }

    def final_events(self) -> list[tuple[str, dict[str, Any]]]:
        """The run's end, however it came (the runner takes them once): every feature's
        position rewritten at ``t = 0`` where the drift was measured (``features``, their
        rows), and the groups ``explore/drift``, ``explore/map`` (the survey gridded) and
        ``explore/summary``."""
        out: list[tuple[str, dict[str, Any]]] = []
        fc = self.corrected()
        n = len(self.features)
        if n and bool(np.all(fc["corrected"])):
            out.append(
                (
                    "features",
                    {
                        ROWS_KEY: np.arange(n),
                        "x_nm": fc["x_nm"],
                        "y_nm": fc["y_nm"],
                        "uncertainty_nm": fc["uncertainty_nm"],
                        "drift_corrected": np.ones(n, np.int64),
                    },
                )
            )
        out.append(("explore/drift", self.drift()))
        if self.map_image is not None and self.map_grid is not None and self.map_valid is not None:
            g = self.map_grid
            out.append(
                (
                    "explore/map",
                    {
                        "image_nm": np.where(self.map_valid, self.map_image, np.nan),
                        "valid": np.asarray(self.map_valid, np.uint8),
                        "x0_nm": g.x0_nm,
                        "y0_nm": g.y0_nm,
                        "pixel_size_nm": g.pixel_size_nm,
                    },
                )
            )
        out.append(
            (
                "explore/summary",
                {
                    "features": n,
                    "candidates": int(self.candidates["x_nm"].size) if self.candidates else 0,
                    "climbs": len(self.climbs),
                    "path_nm": self._path,
                    "route_nm": self.route_nm,
                    "min_prominence_nm": float(self.min_prominence_nm or math.nan),
                    "end": self._end_reason,
                },
            )
        )
        return out
