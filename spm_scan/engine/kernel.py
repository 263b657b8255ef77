"""The seam every compiled controller is built on: one tick signature, one state prefix, the
primitives every controller shares, and :class:`CompiledPlanner`, the Python side of them.

The tick
--------
A controller's per-tick math is one compiled function of the one signature

``tick(cstate, cparams, feed, p, t_s, x_nm, y_nm, z_nm, row) -> event``

called after the stage executed the set-point ``cstate[S_X], cstate[S_Y]`` and read
``(x_nm, y_nm, z_nm)`` at ``t_s`` (the fields of a :class:`~instruments.stage.StageReading`).
It writes the tick's row (:data:`spm_scan.base.rows.ROW`) into ``row``, leaves the next
set-point in ``cstate[S_X], cstate[S_Y]`` and returns 0 to go on, or :data:`EVENT_BLOCK_END`
to end probe ``p``'s run at this tick.  ``feed`` is the engine's (a :func:`feed` tuple: the
run's counters, the lock histories, the open-loop paths), ``p`` the probe's index in it (0 for
one stage).  The stage treats ``feed`` and ``p`` as opaque (:mod:`instruments.stage`).

Every tick is built from the same primitives, in this order: :func:`sense` (the dS/dt
estimate from the new height), the controller's own math with :func:`write_row` (the row) and
:func:`probe_phase` (the dwell and the test loop at the seed), a move (:func:`move`: turn and
step; :func:`place`: go to a point; both send the DAC's value of the set-point), and
:func:`end_tick` (the row into the lock history, the run's counters, and whether the block
ends here).

The state prefix
----------------
Every controller's state vector begins with ``S_X .. S_PENDING`` and its parameter vector with
``P_SPEED .. P_SIGN`` (below, defined once); each controller numbers its own entries from
:data:`N_STATE` and :data:`N_PARAMS` on.  ``S_PENDING`` tells the planner what to do at the
end of the block (``PENDING_*``, one vocabulary).

A block
-------
:func:`run_block` runs up to ``n`` ticks of a planner on any stage: compiled by the stage
itself where it can (:class:`~instruments.stage.RunsCompiled`), one stage call per tick
otherwise (:func:`drive_stage`), the same compiled tick either way, so both give the same
rows to the bit (tested).  The batch engine (:mod:`spm_scan.engine.swarm`) runs many planners
with the same ticks and the same feed layout.

The compiled functions here run without reference counting (:mod:`spm_scan.base.compiled`).
"""

from __future__ import annotations

import functools
import math
from typing import Any, ClassVar, cast

import numpy as np
from numba import njit

from instruments.stage import EVENT_LEFT_SAMPLE, RunsCompiled, Stage
from spm_scan.base.compiled import NO_REFCOUNTS
from spm_scan.base.rows import (
    COL_DSDT_NM_S,
    COL_HEADING_RAD,
    COL_T_S,
    COL_X_NM,
    COL_X_SET_NM,
    COL_Y_NM,
    COL_Y_SET_NM,
    COL_Z_NM,
    empty_rows,
)
from spm_scan.control.laws import ControllerConfig, estimate_dsdt, estimator_alpha
from spm_scan.control.probe import ProbeConfig, ProbeMeasurement, measure_probe
from spm_scan.engine.events import Emitter
from spm_scan.engine.lock import (
    H_HEADING,
    H_T,
    H_X,
    H_Y,
    H_Z,
    HISTORY_COLUMNS,
    ExtremumTest,
    History,
    LockResult,
)

__all__ = [
    "B_BLOCK",
    "B_BUDGET",
    "B_EVERY",
    "B_IN_BLOCK",
    "B_PATH_LEN",
    "B_PATH_OFF",
    "B_RING_CAP",
    "B_RING_OFF",
    "B_TICKS",
    "EVENT_BLOCK_END",
    "NO_PATH",
    "NO_RING",
    "N_COUNTERS",
    "N_PARAMS",
    "N_STATE",
    "PENDING_CANDIDATE",
    "PENDING_DESIGN",
    "PENDING_ESTIMATED",
    "PENDING_NONE",
    "PENDING_TESTED",
    "PH_DWELL",
    "PH_PROBE",
    "P_A",
    "P_ALPHA",
    "P_B",
    "P_DAC_LSB",
    "P_DAC_ZERO",
    "P_DT",
    "P_DWELL",
    "P_PROBE_END",
    "P_PROBE_OUT",
    "P_PROBE_W",
    "P_SIGN",
    "P_SPEED",
    "S_DSDT",
    "S_HASPREV",
    "S_HEADING",
    "S_PENDING",
    "S_PHASE",
    "S_TICKS",
    "S_UX",
    "S_UY",
    "S_X",
    "S_Y",
    "S_ZPREV",
    "CompiledPlanner",
    "controller_params",
    "controller_state",
    "dac_value",
    "drive_stage",
    "end_tick",
    "feed",
    "move",
    "place",
    "prefix_params",
    "probe_phase",
    "run_block",
    "sense",
    "write_row",
]

# --------------------------------------------------------------------------------------
# the shared state prefix (cstate[S_X], cstate[S_Y]: the contract of instruments.stage)
# --------------------------------------------------------------------------------------
(
    S_X,  # set-point sent (the DAC's value of S_UX), nm
    S_Y,
    S_UX,  # the controller's own (unquantised) set-point, nm
    S_UY,
    S_HEADING,  # heading, rad (unwrapped)
    S_ZPREV,  # previous height, nm
    S_DSDT,  # dS/dt estimate, nm/s (the row's column)
    S_HASPREV,  # 1 once a height has been seen
    S_PHASE,  # the controller's phase (PH_DWELL, PH_PROBE, then its own)
    S_TICKS,  # rows since the planner started
    S_PENDING,  # PENDING_*: what the planner must do at the end of this block
    N_STATE,
) = range(12)

# the shared parameter prefix
(
    P_SPEED,  # tip speed V, nm/s
    P_DT,  # control period, s
    P_ALPHA,  # dS/dt low-pass coefficient in (0, 1]; < 0: the raw difference
    P_DAC_LSB,  # the stage's DAC step, nm (0: set-points sent unquantised)
    P_DAC_ZERO,  # the DAC's zero, nm
    P_DWELL,  # rows of the probe's dwell
    P_PROBE_END,  # rows of dwell + test loop (0: no probe)
    P_PROBE_W,  # the test loop's turn rate, rad/s
    P_PROBE_OUT,  # rows of the straight move out to a centred test loop's radius (0: none)
    P_A,  # law (11): omega = A (1 - B sign dS/dt)
    P_B,
    P_SIGN,
    N_PARAMS,
) = range(13)

# phases every probing controller shares (its own phases follow)
PH_DWELL = 0
PH_PROBE = 1

# what the planner must do at the end of the block (S_PENDING), one vocabulary
PENDING_NONE = 0
PENDING_DESIGN = 1  # the probe is complete: design the gains (climb), the gain (atom tracking)
PENDING_CANDIDATE = 2  # the orbit stopped moving: shrink it and test for an extremum
PENDING_TESTED = 3  # the test loops (or pattern) are complete: fit and decide
PENDING_ESTIMATED = 4  # the estimate is complete

#: a tick's event: the probe's run ends at this tick (its block ended with work for the
#: planner, its budget is spent, or the controller asked); 0 goes on.  Distinct from the
#: stage's own events (instruments.stage: EVENT_NOISE_USED, EVENT_LEFT_SAMPLE)
EVENT_BLOCK_END = 2

# the run's counters of each probe (int64 columns of the feed)
(
    B_TICKS,  # ticks recorded in this run
    B_BUDGET,  # the run's tick budget
    B_BLOCK,  # ticks per block (the planner's block_ticks)
    B_IN_BLOCK,  # ticks into the current block
    B_EVERY,  # 1: end the run at every block end (the planner reads every block)
    B_RING_OFF,  # the probe's lock history: first row in the feed's ring pool, rows
    B_RING_CAP,
    B_PATH_OFF,  # the probe's open-loop path: first point in the feed's path pool, points
    B_PATH_LEN,
    N_COUNTERS,
) = range(10)

#: a feed's empty ring pool and path pool
NO_RING = np.empty((0, len(HISTORY_COLUMNS)))
NO_PATH = np.empty((0, 2))


def prefix_params(
    size: int,
    *,
    speed_nm_s: float,
    dt_s: float,
    alpha: float,
    dac: tuple[float, float] = (0.0, 0.0),
    probe: ProbeConfig | None = None,
    law: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """A parameter vector of ``size`` entries with the shared prefix set: speed, period, the
    dS/dt coefficient (``alpha < 0``: the raw difference), the stage's DAC ``(lsb, zero)``,
    the probe at the seed (its dwell, test loop and turn rate), law (11)'s ``(A, B, sign)``."""
    p = np.zeros(size)
    p[P_SPEED] = speed_nm_s
    p[P_DT] = dt_s
    p[P_ALPHA] = alpha
    p[P_DAC_LSB], p[P_DAC_ZERO] = dac
    if probe is not None:
        p[P_DWELL], p[P_PROBE_END] = probe.ticks(speed_nm_s, dt_s)
        p[P_PROBE_OUT] = probe.out_ticks(speed_nm_s, dt_s)
        p[P_PROBE_W] = probe.turn_rate_rad_s(speed_nm_s)
    p[P_A], p[P_B], p[P_SIGN] = law
    return p


def controller_params(config: ControllerConfig, size: int = N_PARAMS, **prefix: Any) -> np.ndarray:
    """:func:`prefix_params` for a controller configuration (law (11)'s coefficients, speed,
    period, estimator); ``prefix``: the DAC and the probe."""
    return prefix_params(
        size,
        speed_nm_s=config.speed_nm_s,
        dt_s=config.dt_s,
        alpha=estimator_alpha(config.estimator_tau_s, config.dt_s),
        law=config.coefficients(),
        **prefix,
    )


def controller_state(
    x0_nm: float,
    y0_nm: float,
    heading_rad: float,
    size: int = N_STATE,
    *,
    dac_lsb_nm: float = 0.0,
    dac_zero_nm: float = 0.0,
) -> np.ndarray:
    """A state vector of ``size`` entries: the set-point at the start (sent as the DAC's value
    of it), the heading, no height seen yet, in the first phase."""
    s = np.zeros(size)
    s[S_UX], s[S_UY] = x0_nm, y0_nm
    s[S_X] = dac_value(x0_nm, dac_lsb_nm, dac_zero_nm)
    s[S_Y] = dac_value(y0_nm, dac_lsb_nm, dac_zero_nm)
    s[S_HEADING] = heading_rad
    return s


def feed(
    counters: np.ndarray, rings: np.ndarray, ring_meta: np.ndarray, paths: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The engine's ``feed`` of a run, as every tick takes it.

    ``counters`` (m, N_COUNTERS) int64: each probe's run; ``rings`` (R, 5): the probes' lock
    histories one after another (``HISTORY_COLUMNS``), ``ring_meta`` (m, 2) int64: each
    history's next slot and rows held (:class:`~spm_scan.engine.lock.History`); ``paths``
    (L, 2): the open-loop paths' set-points one after another, nm.
    """
    return counters, rings, ring_meta, paths


# --------------------------------------------------------------------------------------
# the primitives (compiled; each tick calls them in this order)
# --------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def dac_value(u_nm: float, lsb_nm: float, zero_nm: float) -> float:
    """The DAC's output for a set-point (the stage's own formula; lsb 0: unquantised)."""
    if lsb_nm > 0.0:
        return zero_nm + math.floor((u_nm - zero_nm) / lsb_nm + 0.5) * lsb_nm
    return u_nm


@njit(cache=True, **NO_REFCOUNTS)
def sense(cs: np.ndarray, cp: np.ndarray, z_nm: float) -> None:
    """The dS/dt estimate from the new height: the causal low-pass
    (:func:`~spm_scan.control.laws.estimate_dsdt`) or, with ``P_ALPHA < 0``, the raw difference."""
    if cs[S_HASPREV] > 0.0:
        a = cp[P_ALPHA]
        if a < 0.0:
            cs[S_DSDT] = (z_nm - cs[S_ZPREV]) / cp[P_DT]
        else:
            cs[S_DSDT] = estimate_dsdt(z_nm, cs[S_ZPREV], cs[S_DSDT], a, cp[P_DT])
    cs[S_ZPREV] = z_nm
    cs[S_HASPREV] = 1.0


@njit(cache=True, **NO_REFCOUNTS)
def write_row(
    cs: np.ndarray, t_s: float, x_nm: float, y_nm: float, z_nm: float, row: np.ndarray
) -> float:
    """The tick's row (the set-point executed, the readings, heading and dS/dt now); returns
    the rows recorded since the planner started, this one included."""
    row[COL_T_S] = t_s
    row[COL_X_SET_NM] = cs[S_X]
    row[COL_Y_SET_NM] = cs[S_Y]
    row[COL_X_NM] = x_nm
    row[COL_Y_NM] = y_nm
    row[COL_Z_NM] = z_nm
    row[COL_HEADING_RAD] = cs[S_HEADING]
    row[COL_DSDT_NM_S] = cs[S_DSDT]
    rows = cs[S_TICKS] + 1.0
    cs[S_TICKS] = rows
    return rows


@njit(cache=True, **NO_REFCOUNTS)
def place(cs: np.ndarray, cp: np.ndarray, ux_nm: float, uy_nm: float) -> None:
    """The next set-point: the controller's own ``(ux, uy)``, sent as the DAC's value of it."""
    cs[S_UX] = ux_nm
    cs[S_UY] = uy_nm
    cs[S_X] = dac_value(ux_nm, cp[P_DAC_LSB], cp[P_DAC_ZERO])
    cs[S_Y] = dac_value(uy_nm, cp[P_DAC_LSB], cp[P_DAC_ZERO])


@njit(cache=True, **NO_REFCOUNTS)
def move(cs: np.ndarray, cp: np.ndarray, w_rad_s: float, step_nm: float) -> float:
    """The unicycle (paper eqs. 8, 9): turn at ``w`` for one period, then step ``step_nm``
    along the new heading (:func:`place`); returns the new heading, rad."""
    h = cs[S_HEADING] + w_rad_s * cp[P_DT]
    cs[S_HEADING] = h
    place(cs, cp, cs[S_UX] + step_nm * math.cos(h), cs[S_UY] + step_nm * math.sin(h))
    return h


@njit(cache=True, **NO_REFCOUNTS)
def probe_phase(cs: np.ndarray, cp: np.ndarray, rows: float) -> None:
    """The probe at the seed (:mod:`spm_scan.control.probe`): the dwell holds the set-point for
    ``P_DWELL`` rows; then, for a centred test loop, ``P_PROBE_OUT`` straight steps out to its
    radius and a quarter turn, after which the loop turns at ``P_PROBE_W`` around the seed;
    ``PENDING_DESIGN`` once ``P_PROBE_END`` rows are recorded."""
    if cs[S_PHASE] == PH_DWELL:
        if rows >= cp[P_DWELL]:
            if rows >= cp[P_PROBE_END]:
                cs[S_PENDING] = PENDING_DESIGN
            else:
                cs[S_PHASE] = PH_PROBE
        return
    if rows >= cp[P_PROBE_END]:
        cs[S_PENDING] = PENDING_DESIGN
    k = rows - cp[P_DWELL]  # this tick's move is the probe's k-th
    w = cp[P_PROBE_W]
    if k <= cp[P_PROBE_OUT]:
        w = 0.0  # straight out along the first heading
    elif k == cp[P_PROBE_OUT] + 1.0 and cp[P_PROBE_OUT] > 0.0:
        w += 0.5 * math.pi / cp[P_DT]  # a quarter turn left: the loop circles the seed
    move(cs, cp, w, cp[P_SPEED] * cp[P_DT])


@njit(cache=True, **NO_REFCOUNTS)
def end_tick(cs: np.ndarray, fd: Any, p: int, row: np.ndarray, now: bool) -> int:
    """The tick's book-keeping: the row into probe ``p``'s lock history, the run's counters;
    :data:`EVENT_BLOCK_END` when the run ends here (``now``, the budget spent, or a block
    ended with work for the planner), else 0."""
    c, ring, meta, _ = fd
    cap = c[p, B_RING_CAP]
    if cap > 0:
        i = c[p, B_RING_OFF] + meta[p, 0]
        ring[i, H_T] = row[COL_T_S]
        ring[i, H_X] = row[COL_X_SET_NM]
        ring[i, H_Y] = row[COL_Y_SET_NM]
        ring[i, H_Z] = row[COL_Z_NM]
        ring[i, H_HEADING] = row[COL_HEADING_RAD]
        nxt = meta[p, 0] + 1
        meta[p, 0] = nxt if nxt < cap else 0
        if meta[p, 1] < cap:
            meta[p, 1] += 1
    c[p, B_TICKS] += 1
    c[p, B_IN_BLOCK] += 1
    spent = c[p, B_TICKS] >= c[p, B_BUDGET]
    if now:
        c[p, B_IN_BLOCK] = 0
        return EVENT_BLOCK_END
    if c[p, B_IN_BLOCK] >= c[p, B_BLOCK] or spent:
        c[p, B_IN_BLOCK] = 0
        if spent or cs[S_PENDING] != 0.0 or c[p, B_EVERY] != 0:
            return EVENT_BLOCK_END
    return 0


# --------------------------------------------------------------------------------------
# a block of ticks on any stage
# --------------------------------------------------------------------------------------
def drive_stage(
    stage: Stage, tick: Any, cs: np.ndarray, cp: np.ndarray, fd: Any, out: np.ndarray
) -> tuple[int, int, BaseException | None]:
    """Up to ``out.shape[0]`` ticks against any :class:`Stage`, one call per tick.

    Returns ``(ticks done, event, error)``: an error raised by the stage (or Ctrl-C) ends the
    block and is handed back, not raised, so that the rows answered before it can still be
    recorded.
    """
    n = out.shape[0]
    for k in range(n):
        try:
            r = stage.step(float(cs[S_X]), float(cs[S_Y]))
        except BaseException as exc:  # re-raised by the runner after recording
            return k, 0, exc
        if not r.on_sample:
            return k, EVENT_LEFT_SAMPLE, None
        ev = tick(cs, cp, fd, 0, r.t_s, r.x_nm, r.y_nm, r.z_nm, out[k])
        if ev != 0:
            return k + 1, int(ev), None
    return n, 0, None


@functools.cache
def _runs_compiled(kind: type) -> bool:
    """Whether stages of this class are :class:`~instruments.stage.RunsCompiled` (a protocol
    check costs microseconds: once per class)."""
    return issubclass(kind, RunsCompiled)


def run_block(
    stage: Stage, planner: CompiledPlanner, n: int
) -> tuple[np.ndarray, int, BaseException | None]:
    """Up to ``n`` ticks of ``planner`` on ``stage``: compiled by the stage itself where it can
    (:class:`~instruments.stage.RunsCompiled`), one stage call per tick otherwise.

    Returns the recorded rows, the event that ended the block (0: ``n`` ticks done;
    ``EVENT_LEFT_SAMPLE``: the tip left the sample; ``EVENT_BLOCK_END``: the controller ended
    it) and the stage's error, if any.
    """
    out = empty_rows(n)
    fd = planner.feed(n)
    tick, cs, cp = planner.tick, planner.cstate, planner.cparams
    if _runs_compiled(type(stage)):
        done, event = cast(RunsCompiled, stage).run_compiled(tick, cs, cp, fd, out)
        error = None
    else:
        done, event, error = drive_stage(stage, tick, cs, cp, fd, out)
    return out[:done], event, error


# --------------------------------------------------------------------------------------
# the planner's side
# --------------------------------------------------------------------------------------
class CompiledPlanner(Emitter):
    """A planner whose per-tick math is a compiled tick (the boilerplate every one shares).

    A subclass sets :attr:`tick` (its compiled tick), builds ``cstate`` and ``cparams`` (the
    shared prefix first), and fills in the template methods: :attr:`block_ticks`,
    :meth:`on_pending` (what to do when the tick asked, ``S_PENDING``), and where it reads
    every row, :meth:`observe` with ``reads_rows = True``.  It keeps the rows it must look
    back on in :attr:`history` (written by the compiled tick) and its open-loop set-points in
    :attr:`path`.  What it measures and decides leaves as named events (:meth:`emit`:
    ``probe``, ``design``, ``test``, ``lock``, ...), which the runners hand to their sinks.
    """

    #: the compiled tick (the module docstring's signature)
    tick: ClassVar[Any]
    #: the planner reads every row (:meth:`observe`) at every block end
    reads_rows: ClassVar[bool] = False

    def __init__(self, cstate: np.ndarray, cparams: np.ndarray) -> None:
        super().__init__()
        self.cstate = cstate
        self.cparams = cparams
        self.history: History | None = None
        self.path: np.ndarray = NO_PATH
        self.final_lock: LockResult | None = None
        self.tests: list[tuple[float, ExtremumTest]] = []  # (t_s, test), see record_test
        #: why the run ends without the lock it found (e.g. too little prominence), or None
        self.refusal: str | None = None
        self._final = False
        self._feed: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._feed_key: tuple[Any, ...] = ()

    # the Planner protocol ------------------------------------------------------------
    @property
    def block_ticks(self) -> int:
        raise NotImplementedError

    @property
    def lock(self) -> LockResult | None:
        """The final lock (subclasses may give a running estimate before it)."""
        return self.final_lock

    @property
    def locked(self) -> bool:
        """The final lock is reached (the runner may stop)."""
        return self._final

    @property
    def finished(self) -> bool:
        """An open-loop path has been executed to its end."""
        return False

    def advance(self, stage: Stage, n: int) -> tuple[np.ndarray, bool, BaseException | None]:
        """Up to ``n`` ticks on ``stage``: ``(rows, on_sample, error)``."""
        rows, event, error = run_block(stage, self, n)
        self.after_block(rows)
        return rows, event != EVENT_LEFT_SAMPLE, error

    def describe(self) -> dict[str, Any]:
        raise NotImplementedError

    # the template ----------------------------------------------------------------------
    def after_block(self, rows: np.ndarray) -> None:
        """The end of a block: :meth:`observe` the rows, then act where the tick asked.

        The batch engine calls it only at the block ends where the tick asked (or every block
        end with ``reads_rows``), with the block's rows where the planner reads them."""
        self.observe(rows)
        code = int(self.cstate[S_PENDING])
        if code != PENDING_NONE:
            self.cstate[S_PENDING] = PENDING_NONE
            self.on_pending(code)

    def observe(self, rows: np.ndarray) -> None:
        """Read a block's rows (only with ``reads_rows``)."""

    def on_pending(self, code: int) -> None:
        """Act on the tick's request ``code`` (``PENDING_*``)."""
        raise NotImplementedError(f"{type(self).__name__}: no action for PENDING {code}")

    # what the probing controllers share ------------------------------------------------
    @property
    def probing(self) -> bool:
        """Still in the probe (dwell, test loop): the next block is the probe's."""
        return bool(self.cstate[S_PHASE] <= PH_PROBE) and self.cparams[P_PROBE_END] > 0

    def probe_block(self) -> int:
        """Ticks left of the probe: its rest is one block (the planner acts at its end)."""
        return max(1, int(self.cparams[P_PROBE_END] - self.cstate[S_TICKS]))

    def measure_probe(self) -> ProbeMeasurement:
        """The probe measured from the history (the dwell's heights, the test loop's
        set-points and heights; :func:`~spm_scan.control.probe.measure_probe`), emitted as the
        ``probe`` event; the history must hold the whole probe, and only it."""
        dwell, end = int(self.cparams[P_DWELL]), int(self.cparams[P_PROBE_END])
        h = self.history.last(end) if self.history is not None else NO_RING
        if h.shape[0] != end or int(self.cstate[S_TICKS]) != end:
            raise RuntimeError("the lock history must hold the whole probe, and only it")
        lo = dwell + int(self.cparams[P_PROBE_OUT])  # the loop, without the move out to it
        pm = measure_probe(
            h[:dwell, H_T], h[:dwell, H_Z], h[lo:end, H_X], h[lo:end, H_Y], h[lo:end, H_Z]
        )
        self.emit("probe", pm.to_dict())
        return pm

    def record_test(self, t_s: float, test: ExtremumTest) -> None:
        """An extremum test at ``t_s``: kept in :attr:`tests`, emitted as the ``test`` event."""
        self.tests.append((t_s, test))
        self.emit("test", test.document(t_s))

    def feed(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """This planner's feed for one block of ``n`` ticks (probe 0): its history and path,
        budget and block ``n`` (the arrays are kept from block to block)."""
        h = self.history
        key = (h.ring, h.meta, self.path) if h is not None else (NO_RING, None, self.path)
        if self._feed is None or any(a is not b for a, b in zip(key, self._feed_key, strict=True)):
            c = np.zeros((1, N_COUNTERS), dtype=np.int64)
            if h is not None:
                rings, meta = h.ring, h.meta.reshape(1, 2)
                c[0, B_RING_CAP] = h.capacity
            else:
                rings, meta = NO_RING, np.zeros((1, 2), dtype=np.int64)
            c[0, B_PATH_LEN] = self.path.shape[0]
            self._feed, self._feed_key = feed(c, rings, meta, self.path), key
        c = self._feed[0]
        c[0, B_TICKS] = c[0, B_IN_BLOCK] = 0
        c[0, B_BUDGET] = c[0, B_BLOCK] = n
        return self._feed
