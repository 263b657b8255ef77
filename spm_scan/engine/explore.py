"""``explore``: find and pin down every feature of a region with the instrument alone.

:class:`ExplorePlanner` is one planner (the runner drives it like any other) that runs a
sequence of segments, each an ordinary planner of this package driven through its
``advance`` (the sequencing: :mod:`spm_scan.engine.explore_segments`); this module holds its
decisions at each segment's end:

1. **probe** -- the climb's own probe (a dwell and a test loop: a
   :class:`~spm_scan.engine.planners.ReactivePlanner` run for its probe only) at the region's
   corner: the height noise and the slope, as the instrument measures them;
2. **survey** -- a :class:`~spm_scan.engine.planners.PathPlanner` along the sparse pattern
   designed from the probe and the smallest feature asked for
   (:func:`spm_scan.control.survey.design_survey`); with an anchor (``anchor_locks``) the
   first pass runs in bands until one shows a candidate, whose top, the anchor, is locked
   ``anchor_locks`` times: the drift measured on it is fed forward to every path from then on
   (:meth:`SegmentedRun._compensated`), the reference is re-locked whenever its predicted
   position grows uncertain (:meth:`ExplorePlanner._relock_due_s`), and the survey is mapped on
   the sample as it was at ``t = 0``;
3. **candidates** -- the survey's samples gridded (kriging, :mod:`reconstruction.grid`), the
   map's peaks and their prominence (:func:`reconstruction.features.map_peaks`); a peak is a
   candidate when its prominence clears the asked fraction of ``H`` and the margin the map's
   noise could fake (:mod:`spm_scan.engine.explore_candidates`);
4. **route** -- the candidates in a short open tour from where the survey ended
   (:func:`spm_scan.engine.route.plan_route`); each **travel** is a straight
   :class:`PathPlanner` (path like any other);
5. **climb** -- at each candidate a ReactivePlanner built by the job (``make_climb``: ``scan``'s
   settings, probe, design, statistical lock and estimate).  A lock is a feature when its
   prominence -- the climb's own top height (a local quadratic over the climb's samples at the
   estimate) above the key saddle the survey map gives that peak -- is at least ``H``, and a
   new top is checked for higher ground beside it (a circle: :meth:`ExplorePlanner._summit_loop`)
   and, where the map gives it less than ``WAY_PROMINENCE_PER_H`` H, on the map's way to higher
   ground (walked, its lowest reading bounding the prominence: :meth:`ExplorePlanner._walk_way`);
   a lock within ``max(merge_sigmas * uncertainty, r0)`` of a feature already found is the same
   extremum (merged); a climb that does not lock, leaves the region or the sample, or finds
   less than ``H``, is dropped with that reason (:mod:`spm_scan.engine.explore_features`);
6. **drift** -- the anchor (without one, the first feature) is the reference: it is
   re-locked at intervals and at the end; the drift velocity (with its standard errors) is
   the line through the reference's positions over time
   (:func:`spm_scan.engine.tracking.fit_drift`), used on the way to predict where the next
   candidate and the reference are now, and at the end to bring every
   feature's position back to the run's start (``t = 0``; :mod:`spm_scan.engine.explore_drift`).

What it finds and decides leaves as events the moment it happens (:mod:`spm_scan.engine.
events`): rows of the tables it declares (:data:`~spm_scan.engine.explore_tables.TABLES`: a
feature, a climb, a segment, a lock of the reference...), which the record commits at once, so
that a record keeps every feature found so far whatever ends the run; at the end
(:meth:`ExplorePlanner.final_events`) the features' positions rewritten drift-corrected, the
drift, the survey's map and a summary.  The controller sees only the stage's readings; the
image and its truth never reach it.  What it is asked:
:class:`~spm_scan.engine.explore_config.ExploreConfig`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, replace
from typing import Any

import numpy as np

from reconstruction.features import MapPeaks, way_to_higher_ground
from reconstruction.grid import GridSpec
from spm_scan.base.errors import ConfigError
from spm_scan.base.geometry import polyline_length_nm
from spm_scan.base.rows import COL_T_S, COL_X_NM, COL_X_SET_NM, COL_Y_NM, COL_Y_SET_NM, COL_Z_NM
from spm_scan.base.units import pixel_to_xy
from spm_scan.control.probe import ProbeMeasurement
from spm_scan.control.survey import (
    WINDOW_PER_SIZE,
    SurveyDesign,
    default_prominence_nm,
    design_survey,
    infill_design,
    infill_is_local,
    measure_feature_size,
    refined_feature_size_nm,
)
from spm_scan.engine.events import ROWS_KEY, TableSpec
from spm_scan.engine.explore_candidates import find_candidates, key_saddle
from spm_scan.engine.explore_config import ExploreConfig
from spm_scan.engine.explore_drift import (
    LOCK_KEYS,
    DriftConfirmation,
    ReferenceDrift,
    anchor_refusal,
    drift_line_consistent,
    drift_moved,
    reference_lock,
)
from spm_scan.engine.explore_features import (
    Feature,
    climb_top_nm,
    higher_ground,
    lowest_on_way_nm,
    merge_radius_nm,
    same_feature,
    way_bound_nm,
)
from spm_scan.engine.explore_segments import Segment, SegmentedRun
from spm_scan.engine.explore_tables import CLIMB_KEYS, TABLES, design_row
from spm_scan.engine.planners import PathPlanner, ReactivePlanner
from spm_scan.engine.route import plan_route, route_length_nm
from spm_scan.engine.survey import infill_path, local_infill_path, survey_path

__all__ = ["ExplorePlanner"]

log = logging.getLogger(__name__)

#: ground higher than the top by this many noise sigmas on the circle is higher ground
SUMMIT_NOISE_SIGMAS = 5.0
#: an in-fill pass longer than this many control periods is not run (it says so)
MAX_INFILL_TICKS = 5 * 10**7
#: a new top's saddle is measured on the map's way to higher ground only when the map gives it
#: less than this many H: a map overstates a prominence by blurring its col, and a top that
#: stands this far above the asked size does not hang on it (a lattice's pillars, a field's
#: particles: their ways would cost path and settle nothing)
WAY_PROMINENCE_PER_H = 2.0
#: a candidate whose climb ends on a shoulder is climbed again from the higher ground so often
MAX_RECLIMBS = 2
#: with an anchor, the first pass runs in bands this many D tall until one shows a candidate,
#: the anchor (its most prominent), which is locked ``anchor_locks`` times before the rest
ANCHOR_BAND_PER_SIZE = 3.0
#: bands whose anchor failed (no lock, or its locks not on one line) before the pass runs whole
MAX_ANCHOR_TRIES = 2
#: the reference is re-locked during a survey when its predicted position is uncertain by this
#: many D (one standard error): the paths drawn by the drift fed forward are off by no more
#: than that, and the re-lock starts well inside the top's basin
RELOCK_PER_SIZE = 0.1
#: a lock of the reference is taken as uncertain by at least this many pixels where its drift
#: is extrapolated or corrected for (:class:`~spm_scan.engine.explore_drift.ReferenceDrift`'s
#: ``floor_nm``): on the JPK streaks from outside the repository three locks 0.04 nm
#: uncertain lay 0.1 nm apart from the next (0.08 px), a velocity over seconds
LOCK_SCATTER_FLOOR_PX = 0.05
#: the anchor is locked again and again until its confirming re-lock when that is due within
#: this share of the first pass's time (a dwell: the survey waits, drawn on the sample at
#: t = 0 once confirmed); a later one waits during the survey, whose paths since the drift was
#: told run again once it is confirmed
DWELL_PER_PASS = 1.0


def _length_nm(vertices: np.ndarray) -> float:
    """A polyline's length, shape ``(m, 2)`` vertices, nm."""
    v = np.asarray(vertices, float)
    return polyline_length_nm(v[:, 0], v[:, 1], closed=False)


class ExplorePlanner(SegmentedRun):
    """The whole ``explore`` run as one planner (module docstring).

    Its events (:mod:`spm_scan.engine.events`): the rows of :attr:`tables` as they happen, the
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
        super().__init__(config, make_climb=make_climb)
        c = config
        self.probe: ProbeMeasurement | None = None
        self.design: SurveyDesign | None = None  # the last survey pass's
        self._survey_rows: list[np.ndarray] = []  # the first pass's, when an in-fill followed
        self._h_uniform_nm: float | None = None  # H from the first pass, before a local in-fill
        self._travel_speed_nm_s = math.nan  # the first pass's speed
        self.min_prominence_nm = c.min_prominence_nm
        self.map_image: np.ndarray | None = None
        self.map_valid: np.ndarray | None = None
        self.map_grid: GridSpec | None = None
        self.peaks: MapPeaks | None = None
        self.candidates: dict[str, np.ndarray] = {}
        self._queue: list[int] = []
        self.route_nm = 0.0
        self.features: list[Feature] = []
        self.climbs: list[dict[str, Any]] = []
        self.reference = ReferenceDrift(LOCK_SCATTER_FLOOR_PX * c.pixel_size_nm)
        self._ref_feature = -1
        self._relock_after: list[float] = []
        self._climbs_done = 0
        self._reclimbs: dict[int, int] = {}  # candidate -> climbs again from higher ground
        self._last_ref_t = math.nan
        # the anchor (docs/explore.md, step 3): a pass run in pieces (bands while the anchor
        # is sought, then up to each re-lock), what is left of it, its rows so far
        self._survey_rest: np.ndarray | None = None  # the pass's vertices still to run
        self._survey_pass = 0
        self._band_rows: list[np.ndarray] = []  # the pass's rows so far
        self._anchor_tries = 0
        self._anchor: list[tuple[dict[str, Any], int]] = []  # its locks' summaries, climb rows
        self._feed_from_s = math.nan  # when the drift was first fed forward
        # a drift told from zero, to be confirmed, and the pass's vertices from where its survey
        # went on without it (run again once it is fed forward: the paths since were not drawn
        # on the sample at t = 0)
        self._confirm = DriftConfirmation()
        self._pass_time_s = math.nan  # the first pass's, whole
        self._unfed_rest: tuple[int, np.ndarray] | None = None
        self._then_after_relock: Callable[[], None] | None = None

    def describe(self) -> dict[str, Any]:
        return {"planner": "explore", **self.config.to_dict()}

    # -- the probe and the survey -----------------------------------------------------------
    def _after_probe(self, planner: ReactivePlanner) -> None:
        c = self.config
        probe = planner.probe_result
        if probe is None:
            raise ConfigError("explore: the probe at the start did not complete")
        self.probe = probe
        self.design = self._design_for(c.feature_size_nm)
        d = self.design
        self._travel_speed_nm_s = d.speed_nm_s
        verts = survey_path(
            d.pattern, d.region_nm, d.spacing_nm, step_nm=d.speed_nm_s * c.dt_s, seed=c.seed
        )
        if c.anchor_locks:  # the first pass in bands until one shows the anchor
            self._start_pass(d, verts, 0)
            return
        self._start_survey(d, verts, 0)

    # -- the anchor: the drift measured on the first band's top -------------------------------
    def _start_pass(self, d: SurveyDesign, verts: np.ndarray, survey_pass: int) -> None:
        """Run survey pass ``survey_pass`` in pieces (:meth:`_next_piece`): bands while the
        anchor is sought, then up to each re-lock of the reference the drift's extrapolation
        asks for."""
        self.design = d
        self._survey_rest, self._survey_pass, self._band_rows = verts, survey_pass, []
        self._next_piece(first=True)

    def _next_piece(self, *, first: bool = False) -> None:
        """The next piece of the pass (its end after the rest: :meth:`_pass_end`): a band of
        ``ANCHOR_BAND_PER_SIZE`` D while the anchor is sought (its path that long times the
        region's width over the line spacing), else up to the next re-lock
        (:meth:`_relock_due_s`), else the rest."""
        d = self.design
        rest = self._survey_rest
        assert d is not None and rest is not None
        if rest.shape[0] <= 1:  # (a piece's last vertex is the next one's first)
            rows = np.concatenate(self._band_rows) if self._band_rows else np.zeros((0, 8))
            self._band_rows, self._survey_rest = [], None
            self._pass_end(rows, self._survey_pass)
            return
        here = np.asarray(self._here_at_0(), float)[None, :]
        along = np.cumsum(np.hypot(*np.diff(np.vstack([here, rest]), axis=0).T))
        x0, _, x1, _ = d.region_nm
        band_nm = (ANCHOR_BAND_PER_SIZE * d.feature_size_nm / d.spacing_nm + 1.0) * (x1 - x0)
        due = self._survey_relock_s()
        if self._seeking_anchor():
            piece_nm = band_nm
        elif math.isfinite(due):
            piece_nm = max((due - self._t) * d.speed_nm_s, band_nm)
        else:
            piece_nm = math.inf
        k = int(np.searchsorted(along, piece_nm)) + 1
        # the next piece starts where this one ends: from wherever the tip is by then (the
        # anchor, a re-lock) back to it, so that no line between two pieces is left out
        self._survey_rest = rest[k - 1 :] if k < rest.shape[0] else rest[:0]
        whole = float(along[-1]) if first and along.size else None
        if first and self._survey_pass == 0:
            self._pass_time_s = float(along[-1]) / d.speed_nm_s
        self._start_survey(d, rest[:k], self._survey_pass, new_pass=first, pass_path_nm=whole)

    def _seeking_anchor(self) -> bool:
        return (
            self.config.anchor_locks > 0
            and self._survey_pass == 0
            and not self.reference.locks
            and self._anchor_tries < MAX_ANCHOR_TRIES
        )

    def _relock_due_s(self) -> float:
        """When the reference's predicted position will be uncertain by
        ``RELOCK_PER_SIZE`` D: its last lock's time plus that over the drift's extrapolation
        standard error (:func:`~spm_scan.engine.explore_drift.extrapolation_se`), s."""
        assert self.design is not None
        se = self.reference.extrapolation_se
        t_last = self.reference.locks[-1][0]
        if not (math.isfinite(se) and se > 0):
            return math.inf
        return t_last + RELOCK_PER_SIZE * self.design.feature_size_nm / se

    def _survey_relock_s(self) -> float:
        """When the survey stops for a re-lock of the reference: as its drift fed forward asks
        (:meth:`_relock_due_s`), or to confirm the drift told
        (:class:`~spm_scan.engine.explore_drift.DriftConfirmation`); inf."""
        if self._feeding:
            return self._relock_due_s()
        return self._confirm.due_s if self._confirm.waiting else math.inf

    def _predict(self, x: float, y: float, t_from: float, t_to: float) -> tuple[float, float]:
        """Where the point ``(x, y)`` seen at ``t_from`` is at ``t_to``, nm: moved by the
        reference's drift (:meth:`~spm_scan.engine.explore_drift.ReferenceDrift.predict`); with
        an anchor, by the drift fed forward, or the one told while it waits for its
        confirmation, else none.  On a grating from outside the repository with no drift the
        anchor's locks over 6 s read 0.6 nm/s from their biases, too uncertain to be fed
        forward, and predicted by it sent the re-locks to other tops and the climbs off their
        candidates: 107 of 687 climbs left the sample and recall fell 0.98 -> 0.75."""
        if not self._anchored:
            return self.reference.predict(x, y, t_from, t_to)
        told = self._confirm.base
        vx, vy = self._feed_forward if told is None else (told[3], told[4])
        return drift_moved(x, y, vx, vy, t_to - t_from)

    def _relock_then(self, then: Callable[[], None]) -> None:
        """Re-lock the reference where it should be now, then ``then()``."""
        t, x, y, *_ = self.reference.locks[-1]
        target = self._predict(x, y, t, self._t)
        n = len(self.reference.locks)
        self._then_after_relock = then
        self._travel(target, self._travel_speed_nm_s, lambda: self._climb("relock", target, n))

    def _seek_anchor(self) -> bool:
        """The most prominent candidate of the first pass's rows so far, climbed as the anchor;
        False when there is none (or the anchor is found, or tried ``MAX_ANCHOR_TRIES`` times)."""
        if not self._seeking_anchor():
            return False
        rows = np.concatenate(self._band_rows)
        rows = rows[np.isfinite(rows[:, COL_Z_NM])]
        d = self.design
        assert d is not None
        if rows.shape[0] < 16:
            return False
        xyzt = rows[:, [COL_X_NM, COL_Y_NM, COL_Z_NM, COL_T_S]]
        found = find_candidates(
            xyzt,
            d,
            min_prominence_nm=self.min_prominence_nm,
            extremum=self.config.extremum,
            method=self.config.grid_method,
            seed=self.config.seed,
        )
        if found.x_nm.size == 0:
            return False
        j = int(np.argmax(found.peaks.prominence_nm[found.selected]))
        self._anchor_tries += 1
        target = (float(found.x_nm[j]), float(found.y_nm[j]))
        log.info("explore: the anchor's first lock from (%.6g, %.6g) nm", *target)
        self._travel(target, self._travel_speed_nm_s, lambda: self._climb("anchor", target, 0))
        return True

    def _after_anchor(self, seg: Segment) -> None:
        """A lock of the anchor ended: the next one from where it ended, or, with
        ``config.anchor_locks`` of them, the anchor accepted as the reference when they lie on
        one line (:meth:`_accept_anchor`), and the survey resumed (its paths fed the drift
        forward where it is significant).  A climb that does not lock, or locks that are not of
        one top, leave no anchor (the next band may show one; else the first feature is the
        reference)."""
        s = self._lock_summary(seg)
        climb = len(self.climbs) + len(self._anchor)
        lk = seg.planner.final_lock if seg.stop == "lock" else None
        refusal = (
            anchor_refusal(lk.level_nm, lk.flatness_nm, float(seg.planner.r0_nm))
            if lk is not None
            else ""
        )
        if refusal:
            self._reject_anchor(s, f"no anchor: {refusal}")
        elif seg.stop == "lock" and math.isfinite(s["x_nm"]):
            self._anchor.append((s, climb))
            n = len(self._anchor)
            if n < self.config.anchor_locks:
                # the next lock from where the last one ended (the top may have moved since)
                self._climb("anchor", (float(s["x_nm"]), float(s["y_nm"])), n)
                return
            self._accept_anchor()
        else:
            why = {"budget": "no lock within the climb's budget", "left-sample": "off the sample"}
            self._reject_anchor(s, f"no anchor: {why.get(seg.stop, seg.stop)}")
        self._dwell_then_survey()

    def _dwell_then_survey(self) -> None:
        """The survey's next piece, or, while the anchor dwells for its drift's confirming
        re-lock (``DWELL_PER_PASS``), the anchor locked again first."""
        if self._confirm.dwell:
            self._relock_then(self._dwell_then_survey)
            return
        self._next_piece()

    def _accept_anchor(self) -> None:
        """The anchor's locks are the reference's first when they lie on one line within their
        repeatability (:func:`~spm_scan.engine.explore_drift.drift_line_consistent`: a lock
        that ended on a neighbour does not), else there is no anchor."""
        if not drift_line_consistent([reference_lock(a) for a, _ in self._anchor]):
            self._reject_anchor(
                self._anchor[-1][0], "no anchor: its locks do not lie on one line (not one top)"
            )
            return
        self._anchored = True
        for a, climb in self._anchor:  # (no drift fed forward or told before the last of them)
            self._add_reference(a, climb)
            self._record_climb(a, "reference", "the anchor")
        self._anchor = []
        self._feed_drift()

    def _reject_anchor(self, s: dict[str, Any], reason: str) -> None:
        for a, _ in self._anchor:
            self._record_climb(a, "dropped", reason)
        if not self._anchor or s is not self._anchor[-1][0]:
            self._record_climb(s, "dropped", reason)
        self._anchor = []
        log.info("explore: %s", reason)

    @property
    def _feeding(self) -> bool:
        """The drift is fed forward (since ``_feed_from_s``)."""
        return math.isfinite(self._feed_from_s)

    def _feed_drift(self, *, confirmed: bool = False) -> None:
        """With an anchor, feed the reference's drift forward once its locks tell it from zero
        (:attr:`~spm_scan.engine.explore_drift.ReferenceDrift.significant`: on one line, its
        chi-square at least ``DRIFT_CHI2``) and a later lock has ``confirmed`` it
        (:class:`~spm_scan.engine.explore_drift.DriftConfirmation`: its re-lock is due when it
        predicts a quarter of D of motion; until then the anchor is locked again and again, or
        the survey goes on without it and its paths since in this pass run again once it is
        confirmed, and the run predicts by the drift told), and from then on as measured,
        significant or not: the run's paths are drawn on the sample as it was at t = 0, and the
        re-locks the extrapolation asks for (:meth:`_relock_due_s`) keep their error near
        ``RELOCK_PER_SIZE`` D.  A drift the locks cannot tell from zero, or any once two were
        not confirmed, is neither fed forward nor predicted by (three locks over seconds read a
        velocity from their biases), and the run goes on as without one."""
        ref = self.reference
        if not self._anchored or self._anchor or len(ref.locks) < 2:
            return
        vx, vy = ref.velocity[0], ref.velocity[1]
        if not (math.isfinite(vx) and math.isfinite(vy)):
            return
        if not self._feeding:
            cf = self._confirm
            if not ref.significant or cf.exhausted:
                cf.end()
                return
            if not confirmed:
                if not cf.waiting:
                    assert self.design is not None
                    first = self._survey_pass == 0 and math.isfinite(self._pass_time_s)
                    cf.tell(
                        ref.locks[-1],
                        vx,
                        vy,
                        size_nm=self.design.feature_size_nm,
                        dwell_within_s=DWELL_PER_PASS * self._pass_time_s if first else 0.0,
                    )
                    if self._unfed_rest is None and self._survey_rest is not None:
                        self._unfed_rest = (self._survey_pass, self._survey_rest)
                    log.info(
                        "explore: drift (%.4g, %.4g) nm/s told from zero at t = %.4g s; fed "
                        "forward once a re-lock at t = %.4g s confirms it%s",
                        vx,
                        vy,
                        self._t,
                        cf.due_s,
                        " (the anchor locked until then)" if cf.dwell else "",
                    )
                return
            cf.end()
            self._feed_from_s = self._t
            unfed = self._unfed_rest
            if (
                unfed is not None
                and unfed[0] == self._survey_pass
                and self._survey_rest is not None
            ):
                # run again now, drawn on the sample at t = 0 (the pass run: before it is mapped,
                # :meth:`_survey_done`)
                self._survey_rest, self._unfed_rest = unfed[1], None
            log.info(
                "explore: drift (%.4g, %.4g) nm/s fed forward from t = %.4g s", vx, vy, self._t
            )
        self._feed_forward = (vx, vy)

    def _design_for(self, feature_size_nm: float | None) -> SurveyDesign:
        """The survey designed from the probe for features of ``feature_size_nm`` (None: the
        default size) with the config's region, instrument and asked prominence."""
        c = self.config
        assert self.probe is not None
        return design_survey(
            self.probe,
            region_nm=c.region_nm,
            pixel_size_nm=c.pixel_size_nm,
            dt_s=c.dt_s,
            feature_size_nm=feature_size_nm,
            min_prominence_nm=c.min_prominence_nm,
            pattern=c.pattern,
            spacing_per_size=c.spacing_per_size,
            stage_f0_hz=c.stage_f0_hz,
            z_bandwidth_hz=c.z_bandwidth_hz,
        )

    def _start_survey(
        self,
        d: SurveyDesign,
        verts: np.ndarray,
        survey_pass: int,
        *,
        new_pass: bool = True,
        pass_path_nm: float | None = None,
    ) -> None:
        """Start survey pass ``survey_pass`` (0 the first, 1 the in-fill) along ``verts`` (on
        the sample at t = 0) from where the tip is, and write its design row (``new_pass``;
        not for the first pass's later bands) with ``pass_path_nm`` (None: this segment's)."""
        c = self.config
        for note in d.notes:
            log.info("explore: %s", note)
        # drawn on the sample at t = 0: where it is now, then where it will be (the drift fed
        # forward; unchanged without one)
        vx, vy = self._feed_forward
        shift = np.array([vx * self._t, vy * self._t])
        verts = np.vstack([np.asarray(self._set, float)[None, :], verts + shift])
        verts = self._compensated(verts, d.speed_nm_s)
        planner_s = PathPlanner(verts, speed_nm_s=d.speed_nm_s, dt_s=c.dt_s, kind="survey")
        if new_pass:
            self.emit(
                "explore/design",
                design_row(
                    d,
                    prominence_given=c.min_prominence_nm is not None,
                    survey_path_nm=planner_s.path_nm if pass_path_nm is None else pass_path_nm,
                    survey_pass=survey_pass,
                ),
            )
        log.info(
            "explore: survey pass %d, %s, spacing %.4g nm, %.4g nm/s, %.6g nm of path",
            survey_pass,
            d.pattern,
            d.spacing_nm,
            d.speed_nm_s,
            planner_s.path_nm,
        )
        self._start(
            Segment(
                kind="survey",
                planner=planner_s,
                step_nm=d.speed_nm_s * c.dt_s,
                budget_ticks=planner_s.n_ticks + 1,
                row_start=self._row,
                t_start_s=self._t,
                index=survey_pass,
                keep=True,
            )
        )

    def _infill(self, rows: np.ndarray) -> bool:
        """After the first pass, without a given ``D``: measure the feature size in its line
        profiles and, when it is below what the pass was designed for, start the in-fill pass
        (:func:`spm_scan.control.survey.measure_feature_size`); True when it started."""
        c, d, probe = self.config, self.design, self.probe
        assert d is not None and probe is not None
        if c.feature_size_nm is not None or rows.shape[0] < 3:
            return False
        z = rows[:, COL_Z_NM]
        h = c.min_prominence_nm if c.min_prominence_nm is not None else default_prominence_nm(z)
        step = float(np.median(np.hypot(np.diff(rows[:, COL_X_NM]), np.diff(rows[:, COL_Y_NM]))))
        m = measure_feature_size(
            z,
            step,
            min_prominence_nm=d.candidate_fraction * h,
            noise_nm=d.noise_nm,
            window_nm=WINDOW_PER_SIZE * d.feature_size_nm,
        )
        self.emit(
            "explore/design",
            {ROWS_KEY: 0, "width_measured_nm": m.width_nm, "profile_peaks": m.peaks},
        )
        log.info(
            "explore: the first pass's line profiles: %d peaks of prominence >= %.4g nm, median "
            "width %.4g nm",
            m.peaks,
            m.threshold_nm,
            m.width_nm,
        )
        size = refined_feature_size_nm(d.feature_size_nm, m, c.pixel_size_nm)
        if size is None:
            return False
        fill = infill_design(d, self._design_for(size), m)
        k = round(d.spacing_nm / fill.spacing_nm)
        local = d.pattern == "serpentine" and infill_is_local(d.feature_size_nm, m)
        if local:
            seen = self._to_sample(rows[m.at][:, [COL_X_NM, COL_Y_NM]], rows[m.at][:, COL_T_S])
            verts = local_infill_path(
                d.region_nm, d.spacing_nm, k, seen, d.feature_size_nm, start_nm=self._here_at_0()
            )
            fill = replace(
                fill,
                notes=(
                    *fill.notes,
                    f"local: only within {d.feature_size_nm:.4g} nm of the {m.peaks} line peaks the "
                    f"first pass saw (features {m.width_nm:.4g} nm wide cannot hide between its "
                    "lines)",
                ),
            )
            if verts.shape[0] == 0:
                return False
        else:
            verts = infill_path(
                d.pattern,
                d.region_nm,
                d.spacing_nm,
                k,
                step_nm=fill.speed_nm_s * c.dt_s,
                start_nm=self._here_at_0(),
                seed=c.seed,
            )
        path = _length_nm(np.vstack([self._here_at_0(), verts]))
        ticks = path / (fill.speed_nm_s * c.dt_s)
        if ticks > MAX_INFILL_TICKS or not self._budget_allows(path):
            why = (
                f"the in-fill for features of {size:.4g} nm ({path:.4g} nm of path, {ticks:.3g} "
                "control periods) "
                + (
                    "is above the limit"
                    if ticks > MAX_INFILL_TICKS
                    else "would spend the path budget"
                )
                + "; not run: give --feature-size-nm and a smaller --region"
            )
            log.warning("explore: %s", why)
            self.emit("explore/design", {ROWS_KEY: 0, "notes": "; ".join([*d.notes, why])})
            return False
        if local:  # the height range from uniformly placed samples: this pass's (the
            # in-fill samples the tops more densely than the ground)
            self._h_uniform_nm = h
        self._survey_rows.append(rows)
        self.design = fill
        if self._anchored:  # in pieces, the reference re-locked as its drift asks
            self._start_pass(fill, verts, 1)
        else:
            self._start_survey(fill, verts, 1)
        return True

    def _here_at_0(self) -> tuple[float, float]:
        """Where the tip is, on the sample as it was at t = 0 (the drift fed forward)."""
        q = self._to_sample(np.array([self._set], float), np.array([self._t]))
        return (float(q[0, 0]), float(q[0, 1]))

    def _after_survey(self) -> None:
        rows = self._take_rows()
        survey_pass = self._seg.index
        if self._survey_rest is not None:  # a piece of a pass run in pieces
            self._band_rows.append(rows)
            if self._seek_anchor():
                return
            if self._survey_rest.shape[0] > 1 and self._t >= self._survey_relock_s():
                self._relock_then(self._next_piece)
                return
            self._next_piece()
            return
        self._pass_end(rows, survey_pass)

    def _pass_end(self, rows: np.ndarray, survey_pass: int) -> None:
        """A survey pass is run (``rows``): with the drift fed forward, the reference re-locked
        first; then :meth:`_survey_done`."""
        if self._feeding or self._confirm.waiting:
            # the drift measured again before the pass is mapped: the reference re-locked
            self._relock_then(lambda: self._survey_done(rows, survey_pass))
            return
        self._survey_done(rows, survey_pass)

    def _survey_done(self, rows: np.ndarray, survey_pass: int) -> None:
        """A survey pass's rows: the in-fill after the first pass where it is due, else the
        map (on the sample as it was at t = 0 where the drift is fed forward), the candidates
        and the route."""
        c = self.config
        d = self.design
        assert d is not None
        unfed = self._unfed_rest
        if self._feeding and unfed is not None and unfed[0] == survey_pass:
            # the drift was confirmed at the pass's end: its paths since the drift was told run
            # again, drawn on the sample at t = 0, then mapped
            self._survey_rest, self._band_rows, self._unfed_rest = unfed[1], [rows], None
            self._next_piece()
            return
        if survey_pass == 0 and self._infill(rows[np.isfinite(rows[:, COL_Z_NM])]):
            return
        rows = np.concatenate([*self._survey_rows, rows])
        ok = np.isfinite(rows[:, COL_Z_NM])
        if int(ok.sum()) < 16:
            self._finish("the survey gave too few readings to map")
            return
        h_asked = self.min_prominence_nm if self._h_uniform_nm is None else self._h_uniform_nm
        xyzt = rows[ok][:, [COL_X_NM, COL_Y_NM, COL_Z_NM, COL_T_S]]
        if self._feeding:  # the map of the sample at t = 0, seen then
            xyzt[:, :2] = self._to_sample(xyzt[:, :2], xyzt[:, 3])
            xyzt[:, 3] = 0.0
        found = find_candidates(
            xyzt,
            d,
            min_prominence_nm=h_asked,
            extremum=c.extremum,
            method=c.grid_method,
            seed=c.seed,
        )
        self.min_prominence_nm = found.min_prominence_nm
        h = found.min_prominence_nm
        span = float(np.ptp(rows[ok][:, COL_Z_NM]))
        if h > span:
            log.warning(
                "explore: the asked prominence %.4g nm is more than the span of the surveyed "
                "heights (%.4g nm): no feature of this region can have it",
                h,
                span,
            )
        self.map_image, self.map_valid, self.map_grid = found.image_nm, found.valid, found.grid
        self.peaks = found.peaks
        pts = np.column_stack([found.x_nm, found.y_nm])
        here = self._here_at_0()
        order = plan_route(here, pts)
        self.route_nm = route_length_nm(here, pts, order)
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
        passes = 1 + len(self._survey_rows)
        self.emit(
            "explore/design", {ROWS_KEY: np.arange(passes), "min_prominence_nm": [h] * passes}
        )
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
    def _next(self) -> None:
        """The next stop: a re-lock when one is due, else the next candidate, else the end."""
        if self._done:
            return
        speed = self._travel_speed_nm_s  # the first pass's: travels need not sample finely
        if self.reference.locks:
            due = bool(self._queue) and bool(self._relock_after)
            due = due and self._climbs_done >= self._relock_after[0]
            while self._relock_after and self._climbs_done >= self._relock_after[0]:
                self._relock_after.pop(0)  # one re-lock however many thresholds passed
            if due or (not self._queue and self._needs_final_relock()):
                self._relock_then(self._next)
                return
        if not self._queue:
            self._finish("explored")
            return
        k = self._queue.pop(0)
        cand = self.candidates
        target = self._predict(
            float(cand["x_nm"][k]), float(cand["y_nm"][k]), float(cand["t_seen_s"][k]), self._t
        )
        self._travel(target, speed, lambda: self._climb("climb", target, k))

    def _needs_final_relock(self) -> bool:
        """The end's re-lock is still to do (the last reference lock came before the last
        climb)."""
        last_climb = max((s["t_end_s"] for s in self.segments if s["kind"] == "climb"), default=0.0)
        return self._last_ref_t < last_climb

    def _lock_summary(self, seg: Segment) -> dict[str, Any]:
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
            "repeat_nm": math.nan,
            "height_nm": math.nan,
            "prominence_nm": math.nan,
            "lock_z": math.nan,
            "path_nm": seg.ticks * seg.step_nm,
            "feature": -1,
        }
        if lk is None:
            return base
        u = lk.uncertainty_nm if math.isfinite(lk.uncertainty_nm) else 0.0
        repeat = lk.repeat_uncertainty_nm if math.isfinite(lk.repeat_uncertainty_nm) else u
        t = 0.5 * (lk.t_lock_s + self._t)
        rows = self._climb_rows(seg)
        r0 = pl.r0_nm
        top = climb_top_nm(rows, lk.x_nm, lk.y_nm, 1.5 * r0, self.config.extremum)
        velocity = (self.reference.velocity[0], self.reference.velocity[1])
        saddle, near = key_saddle(self.candidates, lk.x_nm, lk.y_nm, t, velocity)
        sign = 1.0 if self.config.extremum == "max" else -1.0
        base.update(
            t_s=t,
            x_nm=lk.x_nm,
            y_nm=lk.y_nm,
            uncertainty_nm=u,
            repeat_nm=repeat,
            height_nm=top,
            saddle_nm=saddle,
            prominence_nm=sign * (top - saddle),
            lock_z=lk.curvature_z,
            curvature_per_nm=lk.curvature_per_nm,
            r0_nm=r0,
            map_candidate=near,
        )
        return base

    def _after_climb(self, seg: Segment) -> None:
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
            k = same_feature(s, self.features, self._predict, self.config.merge_sigmas)
            if k >= 0:
                outcome, reason = "merged", f"the same extremum as feature {k}"
                self.features[k].climbs += 1
                s["feature"] = k
            elif self.config.summit_per_size > 0:  # a new top: a summit, or a shoulder?
                self._summit_loop(s, seg.index)
                return
            else:
                self._accept(s)
                return
        self._record_climb(s, outcome, reason)
        self._next()

    def _summit_loop(self, s: dict[str, Any], candidate: int) -> None:
        """Circle a new top at ``config.summit_per_size`` D (at least two climbing orbits)
        before it is a feature: the climb ends on the local extremum of the basin it
        starts in, which on a crowded or blurred map can be a shoulder a few pixels from a
        taller top that the map showed as one peak (:meth:`_after_summit`)."""
        assert self.design is not None
        d = self.design
        rho = max(self.config.summit_per_size * d.feature_size_nm, 2.0 * float(s["r0_nm"]))
        x, y = float(s["x_nm"]), float(s["y_nm"])
        a0 = math.atan2(self._set[1] - y, self._set[0] - x)  # start on the side the tip is
        a = a0 + np.linspace(0.0, 2.0 * math.pi, 97)
        ring = np.column_stack([x + rho * np.cos(a), y + rho * np.sin(a)])
        verts = np.vstack([np.asarray(self._set, float)[None, :], ring])
        self._summit_path(s, verts, lambda: self._after_summit(s, candidate, rho))

    def _summit_path(self, s: dict[str, Any], verts: np.ndarray, then: Callable[[], None]) -> None:
        """Run a part of a top's summit check (the circle, the way to higher ground) along
        ``verts``, its rows kept, then ``then()``; when the path budget has no room for it the
        top is a feature without it (a feature is not lost to its check)."""
        assert self.design is not None
        if not self._budget_allows(_length_nm(verts)):
            self._accept(s)
            return
        self._run_path(verts, self.design.speed_nm_s, then, kind="summit", keep=True)

    def _budget_allows(self, path_nm: float) -> bool:
        """The path budget (``--max-path-nm``) has room for ``path_nm`` more."""
        budget = self.config.max_path_nm
        return budget is None or self._path + path_nm < budget

    def _after_summit(self, s: dict[str, Any], candidate: int, rho: float) -> None:
        """A top whose circle found no ground higher by ``SUMMIT_NOISE_SIGMAS`` sigma is a
        feature.  Where it did, the tip goes back to the top and straight to that higher
        point, and the top is a feature only if its height above the lowest reading on that
        way (a col at or below the key saddle) is at least ``H`` (its prominence is then at
        most that: :meth:`_after_col`)."""
        rows = self._take_rows()
        x, y = float(s["x_nm"]), float(s["y_nm"])
        top = float(s["height_nm"])
        iq = higher_ground(rows, x, y, rho, top, self._higher_margin_nm(), self.config.extremum)
        if iq < 0:
            self._walk_way(s)
            return
        q = (float(rows[iq, COL_X_SET_NM]), float(rows[iq, COL_Y_SET_NM]))
        p = (x, y)
        higher = abs(float(rows[iq, COL_Z_NM]) - top)
        self._summit_path(
            s, np.array([self._set, p, q]), lambda: self._after_col(s, candidate, p, q, higher)
        )

    def _after_col(
        self,
        s: dict[str, Any],
        candidate: int,
        p: tuple[float, float],
        q: tuple[float, float],
        higher_nm: float,
    ) -> None:
        """The straight way from the top ``p`` to the higher ground ``q`` is measured: the top
        is a feature when it stands at least ``H`` above the lowest reading on it, else it is
        dropped as a shoulder and a climb starts again at ``q`` (where the tip is; at most
        ``MAX_RECLIMBS`` times per candidate)."""
        rows = self._take_rows()
        sign = 1.0 if self.config.extremum == "max" else -1.0
        low = lowest_on_way_nm(rows, p, self.config.extremum)
        bound = sign * (float(s["height_nm"]) - low) if math.isfinite(low) else math.nan
        if self._accept_within(s, bound):
            return
        reason = (
            f"a shoulder: ground {higher_nm:.4g} nm higher "
            f"{math.hypot(q[0] - p[0], q[1] - p[1]):.4g} nm away, prominence at most {bound:.4g} nm"
        )
        self._reclimbs[candidate] = self._reclimbs.get(candidate, 0) + 1
        again = self._reclimbs[candidate] <= MAX_RECLIMBS
        self._record_climb(s, "dropped", reason + ("; climbing again from there" if again else ""))
        if again:
            self._climb("climb", q, candidate)
        else:
            self._next()

    def _map_way_nm(self, s: dict[str, Any]) -> np.ndarray:
        """The survey map's way from a new top over its key saddle to higher ground
        (:func:`reconstruction.features.way_to_higher_ground`), moved by the drift since the
        survey saw it, as ``(m, 2)`` vertices in nm from the top's lock on; empty when there is
        none or it is longer than ``config.way_per_size`` D."""
        c, d, pk = self.config, self.design, self.peaks
        k = int(s.get("map_candidate", -1))
        none = np.zeros((0, 2))
        if c.way_per_size <= 0 or d is None or pk is None or self.map_image is None or k < 0:
            return none
        if not float(s["prominence_nm"]) < WAY_PROMINENCE_PER_H * float(
            self.min_prominence_nm or 0
        ):
            return none
        assert self.map_grid is not None
        m = int(self.candidates["peak"][k])
        way = way_to_higher_ground(
            self.map_image,
            self.map_valid,
            int(pk.row[m]),
            int(pk.col[m]),
            float(pk.saddle_nm[m]),
            kind=c.extremum,
            above_nm=self._higher_than_nm(s),
        )
        if way.shape[0] < 2:
            return none
        g = self.map_grid
        wx, wy = pixel_to_xy(way[:, 0], way[:, 1], g.pixel_size_nm, g.origin_nm)
        vx, vy = self.reference.velocity[0], self.reference.velocity[1]
        dt = float(s["t_s"]) - float(self.candidates["t_seen_s"][k])
        if math.isfinite(vx) and math.isfinite(vy):
            wx, wy = wx + vx * dt, wy + vy * dt
        verts = np.column_stack([np.asarray(wx, float), np.asarray(wy, float)])
        verts[0] = (float(s["x_nm"]), float(s["y_nm"]))  # the top as locked, not as mapped
        length = _length_nm(verts)
        if length > c.way_per_size * d.feature_size_nm:
            log.debug("explore: the map's way to higher ground is %.4g nm long: not walked", length)
            return none
        return verts

    def _higher_margin_nm(self) -> float:
        """How much higher than a top a reading must be to be higher ground:
        ``SUMMIT_NOISE_SIGMAS`` measured noise sigmas, nm."""
        assert self.probe is not None
        return SUMMIT_NOISE_SIGMAS * self.probe.noise_nm

    def _higher_than_nm(self, s: dict[str, Any]) -> float:
        """Readings beyond this are higher ground than the top ``s``: its height and
        :meth:`_higher_margin_nm`, nm."""
        sign = 1.0 if self.config.extremum == "max" else -1.0
        return float(s["height_nm"]) + sign * self._higher_margin_nm()

    def _walk_way(self, s: dict[str, Any]) -> None:
        """A new top whose circle found no higher ground: walk the map's way from it to higher
        ground (:meth:`_map_way_nm`) and measure its saddle there (:meth:`_after_way`); a top
        without such a way is a feature."""
        way = self._map_way_nm(s)
        if way.shape[0] == 0:
            self._accept(s)
            return
        p = (float(way[0, 0]), float(way[0, 1]))
        self._summit_path(
            s, np.vstack([np.asarray(self._set, float)[None, :], way]),
            lambda: self._after_way(s, p, _length_nm(way)),
        )  # fmt: skip

    def _after_way(self, s: dict[str, Any], p: tuple[float, float], way_nm: float) -> None:
        """The map's way from the top ``p`` to higher ground is measured: when it reached
        ground higher than the top by ``SUMMIT_NOISE_SIGMAS`` sigma (higher than the top's own
        readings within D/2 too: a flat crown reads above its fitted top), the lowest reading
        before that bounds the top's prominence from above (the measured saddle, not the map's); a
        top below ``H`` by that bound is dropped, else it is a feature with the smaller of the
        two prominences.  A way that never reached higher ground proves nothing: a feature."""
        rows = self._take_rows()
        assert self.design is not None
        bound = way_bound_nm(
            rows,
            p,
            float(s["height_nm"]),
            0.5 * self.design.feature_size_nm,
            self._higher_margin_nm(),
            self.config.extremum,
        )
        log.debug(
            "explore: the way to higher ground (%.4g nm): prominence at most %.4g nm (the map's "
            "%.4g nm)",
            way_nm,
            bound,
            float(s["prominence_nm"]),
        )
        if self._accept_within(s, bound):
            return
        reason = (
            f"prominence at most {bound:.4g} nm, below the asked "
            f"{float(self.min_prominence_nm or math.nan):.4g} nm: its saddle measured on the map's "
            f"way to higher ground ({way_nm:.4g} nm long; {float(s['prominence_nm']):.4g} nm above "
            "the map's saddle)"
        )
        self._record_climb(s, "dropped", reason)
        self._next()

    def _accept_within(self, s: dict[str, Any], bound_nm: float) -> bool:
        """Accept the top ``s`` as a feature unless a walked way bounds its prominence below
        ``H`` (``bound_nm``; NaN: the way bounded nothing); its prominence is then at most the
        bound.  True when accepted."""
        if math.isfinite(bound_nm) and bound_nm < float(self.min_prominence_nm or math.nan):
            return False
        if math.isfinite(bound_nm):
            s["prominence_nm"] = min(float(s["prominence_nm"]), bound_nm)
        self._accept(s)
        return True

    def _accept(self, s: dict[str, Any]) -> None:
        """A lock that is a new feature: its row, the reference if it is the first."""
        k = len(self.features)
        s["feature"] = k
        f = Feature(
            x_nm=s["x_nm"],
            y_nm=s["y_nm"],
            uncertainty_nm=s["uncertainty_nm"],
            height_nm=s["height_nm"],
            prominence_nm=s["prominence_nm"],
            saddle_nm=s["saddle_nm"],
            curvature_per_nm=s["curvature_per_nm"],
            lock_z=s["lock_z"],
            t_s=s["t_s"],
            row_start=int(s["row_start"]),
            row_end=int(s["row_end"]),
            candidate=int(s["candidate"]),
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
        if self._ref_feature < 0 and not self.reference.locks:  # no anchor: the first feature
            self._ref_feature = k
            self._add_reference(s, len(self.climbs))
        elif self._ref_feature < 0 and self._is_reference(s):  # the anchor, in the region
            self._ref_feature = k
            f.climbs += len(self.reference.locks)  # its locks so far were climbs of this top
            self.emit("features", {ROWS_KEY: k, "climbs": f.climbs})
            self._add_reference(s, len(self.climbs))
        self._record_climb(s, "feature", "")
        self._next()

    def _record_climb(self, s: dict[str, Any], outcome: str, reason: str) -> None:
        row = {key: s[key] for key in CLIMB_KEYS}
        row.update(outcome=outcome, reason=reason)
        self.climbs.append(row)
        self.emit("explore/climbs", row)
        k = int(s["feature"])
        if outcome in ("merged", "reference") and 0 <= k < len(self.features):
            self.emit("features", {ROWS_KEY: k, "climbs": self.features[k].climbs})
        if outcome == "dropped":
            log.info("explore: candidate %d dropped: %s", s["candidate"], reason)

    def _add_reference(self, s: dict[str, Any], climb: int, *, confirmed: bool = False) -> None:
        """A lock of the reference (its :meth:`_lock_summary`), from climb ``climb``; one that
        ``confirmed`` the drift told from zero (:class:`~spm_scan.engine.explore_drift.
        DriftConfirmation`)."""
        row = dict(zip(LOCK_KEYS, reference_lock(s), strict=True))
        self._last_ref_t = row["t_s"]
        self.emit("explore/reference", {**row, "climb": climb})
        self.reference.add(**row)
        self._feed_drift(confirmed=confirmed)

    def _reference_miss(self, s: dict[str, Any]) -> tuple[float, float]:
        """How far the lock ``s`` ended from where the reference's last lock has drifted to,
        and the merge radius of the two (:func:`~spm_scan.engine.explore_features.
        merge_radius_nm`), nm."""
        t, x, y, u, _ = self.reference.locks[-1]
        px, py = self._predict(x, y, t, float(s["t_s"]))
        r = merge_radius_nm(
            float(s["uncertainty_nm"]), u, float(s["r0_nm"]), self.config.merge_sigmas
        )
        return math.hypot(float(s["x_nm"]) - px, float(s["y_nm"]) - py), r

    def _is_reference(self, s: dict[str, Any]) -> bool:
        """Whether the lock ``s`` is of the reference: within the merge radius of where its
        last lock has drifted to."""
        miss, r = self._reference_miss(s)
        return miss <= r

    def _after_relock(self, seg: Segment) -> None:
        s = self._lock_summary(seg)
        t0 = self.reference.locks[-1][0]
        outcome, reason = "reference-lost", ""
        if seg.stop == "lock" and math.isfinite(s["x_nm"]):
            miss, merge_r = self._reference_miss(s)
            # the same feature: nearer to where the reference should be than to any other
            others = [
                math.hypot(s["x_nm"] - qx, s["y_nm"] - qy)
                for k, f in enumerate(self.features)
                if k != self._ref_feature
                for qx, qy in [self._predict(f.x_nm, f.y_nm, f.t_s, s["t_s"])]
            ]
            # and, with an anchor, within what its drift's extrapolation leaves uncertain (no
            # feature is known yet during the survey: a lock on a neighbour would be a drift)
            reach = math.inf
            if self._anchored:
                se_nm = self.reference.extrapolation_se * (float(s["t_s"]) - t0)
                reach = max(merge_r, 3.0 * math.sqrt(2.0) * se_nm)
            if miss <= min(others, default=math.inf) and miss <= reach:
                outcome = "reference"
                s["feature"] = self._ref_feature
                if self._ref_feature >= 0:
                    self.features[self._ref_feature].climbs += 1
                assert self.design is not None
                confirmed, reason = self._confirm.verdict(
                    float(s["t_s"]), float(s["x_nm"]), float(s["y_nm"]),
                    size_nm=self.design.feature_size_nm,
                )  # fmt: skip
                self._add_reference(s, len(self.climbs), confirmed=bool(confirmed))
            elif miss > reach:
                reason = (
                    f"locked {miss:.4g} nm from where the reference should be (at most {reach:.4g})"
                )
            else:
                reason = f"locked {miss:.4g} nm from the reference, nearer another feature"
        else:
            reason = f"no lock on the reference ({seg.stop})"
        if outcome != "reference":
            self._last_ref_t = self._t  # do not try again at once (nor at the end, for ever)
            if self._confirm.waiting:  # nor is the drift told confirmed
                self._confirm.end(refused=True)
        self._record_climb(s, outcome, reason)
        then, self._then_after_relock = self._then_after_relock or self._next, None
        then()

    def corrected(self) -> dict[str, np.ndarray]:
        """Every feature's position brought back to ``t = 0`` with the drift measured so far
        (:meth:`~spm_scan.engine.explore_drift.ReferenceDrift.corrected`)."""
        return self.reference.corrected(self.features)

    def drift(self) -> dict[str, Any]:
        """The drift measured on the reference (``/entry/explore/drift``), and what of it was
        fed forward (``feed_forward_*``: the last velocity the paths were drawn with, and from
        when; 0 and NaN when none was)."""
        vx, vy = self._feed_forward
        return {
            **self.reference.summary(self._ref_feature),
            "feed_forward_vx_nm_s": vx,
            "feed_forward_vy_nm_s": vy,
            "feed_forward_from_s": self._feed_from_s,
            "feed_forward_refused": self._confirm.refused,
        }

    def final_events(self) -> list[tuple[str, dict[str, Any]]]:
        """The run's end, however it came (the runner takes them once): every feature's
        position rewritten at ``t = 0`` where the drift was measured (``features``, their
        rows), and the groups ``explore/drift``, ``explore/map`` (the survey gridded) and
        ``explore/summary``."""
        out: list[tuple[str, dict[str, Any]]] = []
        fc = self.corrected()
        n = len(self.features)
        if n and math.isfinite(self.reference.velocity[0]):  # a drift measured: positions at t = 0
            out.append(
                (
                    "features",
                    {
                        ROWS_KEY: np.arange(n),
                        "x_nm": fc["x_nm"],
                        "y_nm": fc["y_nm"],
                        "uncertainty_nm": fc["uncertainty_nm"],
                        "drift_corrected": np.asarray(fc["corrected"], np.int64),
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
