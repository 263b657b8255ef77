"""The segments an ``explore`` run is made of, and the planner protocol over them.

:class:`SegmentedRun` is the sequencing half of :class:`~spm_scan.engine.explore.ExplorePlanner`:
one planner (the runner drives it like any other) whose blocks go to the current segment -- an
ordinary planner of this package driven through its ``advance`` (the probe, the survey, a
travel, a climb, a re-lock of the reference) -- with the run's rows, time, path and last
set-point counted across them.  It ends a segment (the probe done, the path run, a climb
locked, out of budget, off the region or the sample), writes its ``explore/segments`` row and
hands over to the subclass's decision (:meth:`SegmentedRun._after_probe`, ``_after_survey``,
``_after_climb``, ``_after_relock``), which starts the next one.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from instruments.stage import Stage
from spm_scan.base.rows import COL_T_S, COL_X_SET_NM, COL_Y_SET_NM
from spm_scan.engine.events import Emitter
from spm_scan.engine.explore_config import ExploreConfig
from spm_scan.engine.lock import LockResult
from spm_scan.engine.paths import drift_compensated
from spm_scan.engine.planners import PathPlanner, ReactivePlanner

__all__ = ["MAX_OFF_SAMPLE_BLOCKS", "Segment", "SegmentedRun"]

#: a segment that gets no reading this many blocks running (off the sample) ends the run
MAX_OFF_SAMPLE_BLOCKS = 1000


@dataclass
class Segment:
    kind: str  # probe | anchor | survey | travel | climb | summit | relock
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


class SegmentedRun(Emitter, ABC):
    """A run of segments driven as one planner (module docstring).

    Parameters
    ----------
    config : ExploreConfig
        The region (a climb that leaves it ends), the path budget, the climbs' speed, orbit
        and budget, the control period.
    make_climb : callable
        ``make_climb(start_nm, heading_rad) -> ReactivePlanner``: a climb from that seed; the
        first segment is one run for its probe only, at ``config.start_nm``.
    """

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
        # the drift fed forward (nm/s): a path segment planned in the sample's frame at its
        # start is run where the sample will be while it runs, and the region is the sample's
        # at t = 0 (:meth:`_compensated`); (0, 0) until the drift is measured and significant
        self._feed_forward = (0.0, 0.0)
        # the anchor is the reference (its drift fed forward once told; its re-locks go where
        # it is, not bound to the region: :meth:`_region_bound`); the subclass accepts it
        self._anchored = False
        self._done = False
        self._end_reason = ""
        self.segments: list[dict[str, Any]] = []
        self._seg = Segment(
            kind="probe",
            planner=make_climb(c.start_nm, 0.0),
            step_nm=c.climb_speed_nm_s * c.dt_s,
            budget_ticks=10**9,
            row_start=0,
            t_start_s=0.0,
        )

    # -- what follows a segment (the subclass decides) -----------------------------------------
    @abstractmethod
    def _after_probe(self, planner: ReactivePlanner) -> None:
        """The probe is done: start the survey."""

    @abstractmethod
    def _after_survey(self) -> None:
        """The survey's path is run (its rows in ``self._seg.kept``)."""

    @abstractmethod
    def _after_climb(self, seg: Segment) -> None:
        """A climb from a candidate ended (``seg.stop`` says why)."""

    @abstractmethod
    def _after_relock(self, seg: Segment) -> None:
        """A re-lock of the reference ended (``seg.stop`` says why)."""

    @abstractmethod
    def _after_anchor(self, seg: Segment) -> None:
        """A lock of the anchor (the drift's reference before the survey) ended."""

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

    def advance(self, stage: Stage, n: int) -> tuple[np.ndarray, bool, BaseException | None]:
        seg = self._seg
        n = max(1, min(n, seg.remaining))
        budget = self.config.max_path_nm
        if budget is not None and seg.kind != "probe" and seg.step_nm > 0.0:
            # a block ends at the path budget, not after it (a survey's block is many lines long:
            # --max-path-nm 10 spent 20 um before it was looked at)
            n = max(1, min(n, math.ceil((budget - self._path) / seg.step_nm)))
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
            if seg.kind in ("climb", "relock", "anchor"):
                seg.stop = "left-sample"
                self._end_segment()
                return rows, True, None
            if seg.off_blocks >= MAX_OFF_SAMPLE_BLOCKS or seg.kind == "probe":
                # the probe's dwell and test loop, a climb's planner, have no path to go on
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
    def _after_block(self, seg: Segment, rows: np.ndarray) -> None:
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
        if seg.kind in ("survey", "travel", "summit"):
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
        elif self._region_bound(seg) and rows.shape[0] and self._outside(rows):
            seg.stop = "left-region"
        if seg.stop:
            self._end_segment()

    def _region_bound(self, seg: Segment) -> bool:
        """Whether the climb ``seg`` ends when it leaves the region: a candidate's and a re-lock
        of a feature do (the first feature's, where no anchor was accepted); the anchor's locks
        and re-locks go where it is (beside the region, may be)."""
        return seg.kind == "climb" or (seg.kind == "relock" and not self._anchored)

    def _outside(self, rows: np.ndarray) -> bool:
        """Whether a set-point of ``rows`` lies beyond the region (the sample's at t = 0, where
        the drift is fed forward) by more than two climbing orbits."""
        x0, y0, x1, y1 = self.config.region_nm
        m = 2.0 * self.config.climb_orbit_nm
        q = self._to_sample(rows[:, [COL_X_SET_NM, COL_Y_SET_NM]], rows[:, COL_T_S])
        x, y = q[:, 0], q[:, 1]
        return bool(((x < x0 - m) | (x > x1 + m) | (y < y0 - m) | (y > y1 + m)).any())

    def _to_sample(self, xy: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Stage positions ``xy`` (n, 2) at times ``t`` where the sample was at t = 0 (by the
        drift fed forward; unchanged without one)."""
        vx, vy = self._feed_forward
        return np.column_stack([xy[:, 0] - vx * t, xy[:, 1] - vy * t])

    def _compensated(self, vertices: np.ndarray, speed_nm_s: float) -> np.ndarray:
        """``vertices`` (from where the tip is, in the sample's frame as it is now) where the
        sample will be when the tip reaches each at ``speed_nm_s``: each moved by the drift fed
        forward over its arrival time (:func:`spm_scan.engine.paths.drift_compensated`)."""
        return drift_compensated(vertices, speed_nm_s, self._feed_forward)

    def _start(self, seg: Segment) -> None:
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
        elif seg.kind == "anchor":
            self._after_anchor(seg)

    def _travel(
        self, target: tuple[float, float], speed_nm_s: float, then: Callable[[], None]
    ) -> None:
        """Go to ``target`` in a straight line at ``speed_nm_s``, then ``then()``."""
        step = speed_nm_s * self.config.dt_s
        here = self._set
        if math.hypot(target[0] - here[0], target[1] - here[1]) < 2.0 * step:
            then()
            return
        self._run_path(np.array([here, target]), speed_nm_s, then, kind="travel")

    def _run_path(
        self,
        vertices: np.ndarray,
        speed_nm_s: float,
        then: Callable[[], None],
        *,
        kind: str,
        keep: bool = False,
    ) -> None:
        """Run the polyline ``vertices`` (from where the tip is, in the sample's frame now;
        :meth:`_compensated`) at ``speed_nm_s`` as a segment of ``kind`` (``travel``, or
        ``summit`` with its rows kept), then ``then()``."""
        planner = PathPlanner(
            self._compensated(vertices, speed_nm_s),
            speed_nm_s=speed_nm_s,
            dt_s=self.config.dt_s,
            kind=kind,
        )
        self._start(
            Segment(
                kind=kind,
                planner=planner,
                step_nm=speed_nm_s * self.config.dt_s,
                budget_ticks=planner.n_ticks + 1,
                row_start=self._row,
                t_start_s=self._t,
                then=then,
                keep=keep,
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
            Segment(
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

    def _climb_rows(self, seg: Segment) -> np.ndarray:
        return np.concatenate(seg.kept) if seg.kept else np.zeros((0, 8))

    def _take_rows(self) -> np.ndarray:
        """The rows the current segment kept, as one array; the segment lets them go."""
        rows = self._climb_rows(self._seg)
        self._seg.kept = []
        return rows

    # -- the end --------------------------------------------------------------------------------
    def _finish(self, reason: str) -> None:
        if self._done:
            return
        self._done = True
        self._end_reason = reason
