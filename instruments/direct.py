"""``DirectStage``: the simulated plant in-process, no bus (the fast path for batch jobs).

Besides the :class:`~instruments.stage.Stage` protocol, a direct stage runs a compiled
controller's ticks itself (:class:`~instruments.stage.RunsCompiled`:
:meth:`DirectStage.run_compiled`, the contract in :mod:`instruments.stage`), and many direct
stages on one surface run many controllers in one compiled call
(:class:`~instruments.stage.ProbeBatching`: :class:`ProbeBatch`, the batch engine's plant).
Both are the one plant loop (:func:`_probes`, compiled serial and over numba threads from
one source; the serial loop cached once per controller tick, :func:`_serial`).  One noise
protocol: every path takes the stage's :class:`NoiseStream` rows in order, one per tick
(:func:`plant_period` a row at a time, a compiled run a page at a time), so every path sees
the same noise.  Either way the controller is handed only the measured readings: the
plant's state stays in this module.
"""

from __future__ import annotations

import functools
import sys
import types
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import get_num_threads, njit, prange, set_num_threads

from instruments.sim import N_NOISE, PlantConfig, plant_arrays, plant_step, plant_step_into
from instruments.stage import EVENT_LEFT_SAMPLE, EVENT_NOISE_USED, StageReading
from spm_scan.base import kernel_cache
from spm_scan.base.compiled import NO_REFCOUNTS
from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.sample.surface import Surface

__all__ = [
    "DirectStage",
    "NoiseStream",
    "ProbeBatch",
    "plant_period",
]


class NoiseStream:
    """Standard normal draws for the plant, handed out in order.

    numpy's generator fills an array in order, so ``n`` draws followed by ``m`` are the
    ``n + m`` draws of one call: whatever the calls, the sequence is the generator's (tested
    for any page size), so the per-tick path and the compiled block path see identical noise.
    A take of at least ``page`` rows is drawn exactly; smaller takes are served from a page
    (rows drawn ahead: at most ``page - 1`` rows, ``24 * page`` bytes, drawn but unused).

    Parameters
    ----------
    seed : int or None
        Seed of :func:`numpy.random.default_rng`.
    width : int
        Draws per row.
    page : int
        Rows drawn at once for small takes (the per-tick ``take(1)`` callers).
    """

    def __init__(self, seed: int | None, width: int = N_NOISE, page: int = 1024) -> None:
        if isinstance(page, bool) or not isinstance(page, int) or page < 1:
            raise ConfigError(f"noise stream: page: expected an integer >= 1, got {page!r}")
        self._rng = np.random.default_rng(seed)
        self.width = width
        self._page = page
        self._buf = np.empty((0, width))
        self._pos = 0
        self.drawn = 0  # rows drawn from the generator so far (handed out or held)

    def take(self, n: int) -> np.ndarray:
        """The next ``n`` rows, shape ``(n, width)`` (may be a view of the held page)."""
        avail = self._buf.shape[0] - self._pos
        if n <= avail:
            out = self._buf[self._pos : self._pos + n]
            self._pos += n
            return out
        head = self._buf[self._pos :]
        need = n - avail
        if need >= self._page:  # drawn exactly: nothing held back
            tail = self._rng.standard_normal((need, self.width))
            self._buf, self._pos = self._buf[:0], 0
            self.drawn += need
        else:
            self._buf = self._rng.standard_normal((self._page, self.width))
            tail = self._buf[:need]
            self._pos = need
            self.drawn += self._page
        return tail if avail == 0 else np.concatenate([head, tail])


def plant_period(
    step: Any,
    state: np.ndarray,
    params: np.ndarray,
    surface: Surface,
    x_set_nm: float,
    y_set_nm: float,
    noise: NoiseStream,
    out: np.ndarray,
) -> bool:
    """One control period of the plant, one stage call at a time (:meth:`DirectStage.step`,
    the simulated CAN node): ``step`` (:func:`instruments.sim.plant_step` or its compiled
    entry) with the next row of ``noise``, the reading into ``out``; False off the sample.
    The compiled runs (:class:`ProbeBatch`) take the same rows in the same order, a page at
    a time."""
    s = surface
    return bool(
        step(state, params, x_set_nm, y_set_nm, noise.take(1)[0], s.kind, s.data, s.params, out)
    )


class DirectStage:
    """The plant of :mod:`instruments.sim` driven in-process.

    Parameters
    ----------
    surface : Surface
        The sample surface the probe touches.
    dt_s : float
        Control period, s.
    config : PlantConfig
        Stage and probe physics.
    seed : int or None
        Seed of the noise generator.
    start_nm : (float, float)
        Initial stage position, nm.
    """

    def __init__(
        self,
        surface: Surface,
        *,
        dt_s: float,
        config: PlantConfig | None = None,
        seed: int | None = 0,
        start_nm: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self._dt_s = check_positive("dt_s", dt_s)
        self.surface = surface
        self.config = config if config is not None else PlantConfig()
        self.seed = seed
        self.params, self.state = plant_arrays(self.config, dt_s, *start_nm)
        self.noise = NoiseStream(seed)
        self.tick = 0
        self._out = np.empty(3)
        self._meas = np.empty((1, 3))
        self._scratch = np.empty((1, 6))
        self._counters = np.zeros((1, 3), dtype=np.int64)
        self._events = np.zeros(1, dtype=np.int64)
        self.parked = False

    @property
    def dt_s(self) -> float:
        return self._dt_s

    def step(self, x_set_nm: float, y_set_nm: float) -> StageReading:
        on = plant_period(
            plant_step, self.state, self.params, self.surface, x_set_nm, y_set_nm, self.noise,
            self._out,
        )  # fmt: skip
        self.tick += 1
        return StageReading(
            self.tick * self._dt_s,
            float(self._out[0]),
            float(self._out[1]),
            float(self._out[2]),
            bool(on),
        )

    def run_compiled(
        self, tick: Any, cstate: np.ndarray, cparams: np.ndarray, feed: Any, out: np.ndarray
    ) -> tuple[int, int]:
        """Run up to ``out.shape[0]`` ticks of a compiled controller (:mod:`instruments.stage`):
        the batch's loop (:class:`ProbeBatch`) on this one stage, its noise drawn exactly.

        Returns ``(ticks done, event)``: ``EVENT_LEFT_SAMPLE`` means the tip left the sample
        on the next tick, which was executed (the stage's clock counts it) and has no row; a
        positive event is the controller's, which ended the run at that tick; 0: all done.
        """
        n = out.shape[0]
        if n == 0:
            return 0, 0
        s = self.surface
        noise = np.ascontiguousarray(self.noise.take(n)).reshape(1, n, self.noise.width)
        counters, events = self._counters, self._events
        counters[0] = 0, n, self.tick
        events[0] = 0
        args = (
            cstate.reshape(1, -1), cparams.reshape(1, -1), feed,
            self.state.reshape(1, -1), self.params.reshape(1, -1), s.kind, s.data, s.params,
            noise, counters, self._dt_s, out.reshape(1, n, out.shape[1]), events, self._meas,
            self._scratch,
        )  # fmt: skip
        _serial(tick)(*args)
        self.tick = int(counters[0, _TICK])
        event = int(events[0])
        if event == EVENT_NOISE_USED:  # the noise rows were the block's: every tick done
            event = 0
        done = int(counters[0, _NOISE_POS]) - (event == EVENT_LEFT_SAMPLE)
        return done, event

    def probe_batch(self, stages: Sequence[DirectStage], noise_page: int) -> ProbeBatch:
        """:class:`ProbeBatch` of ``stages`` (this one among them), all on this stage's surface."""
        return ProbeBatch(stages, noise_page=noise_page)

    def park(self) -> None:
        self.parked = True

    def describe(self) -> dict[str, Any]:
        return {
            "stage": "direct",
            "dt_s": self._dt_s,
            "plant": self.config.to_dict(),
            "seed": self.seed,
            "surface": self.surface.description,
        }


# per-probe counters of the plant loop (int64 columns)
_NOISE_POS = 0  # next noise row (and the row of the tick that uses it)
_NOISE_LEN = 1  # noise rows held
_TICK = 2  # the stage's tick counter (a tick off the sample counts)


# not cached: numba cannot cache a loop that receives a compiled function (the controller's
# tick) as an argument (the serial loop is, once per tick: _serial); the plant step and the
# surface it calls are cached
def _probes(
    tick: Any,
    cs: np.ndarray,
    cp: np.ndarray,
    feed: Any,
    ps: np.ndarray,
    pp: np.ndarray,
    kind: int,
    sdata: np.ndarray,
    sparams: np.ndarray,
    noise: np.ndarray,
    pc: np.ndarray,
    dt_s: float,
    out: np.ndarray,
    ev: np.ndarray,
    meas: np.ndarray,
    scratch: np.ndarray,
) -> None:
    """The one plant loop: every probe ``p`` whose ``ev[p]`` is 0 runs until its next event
    (written there): its noise rows used up, the sample left, or a non-zero event of its
    ``tick``.  Tick ``j`` of the noise rows writes its row into ``out[p, j]`` (into the last
    row of ``out[p]`` from there on: a one-row ``out`` keeps the latest row).  Compiled serial
    without reference counting (:func:`_run_serial`: the caller owns every array for the whole
    call) and over numba threads (:func:`_run_parallel`)."""
    last = out.shape[1] - 1
    for q in prange(cs.shape[0]):
        p: Any = np.int64(q)  # prange counts in uint64
        if ev[p] != 0:
            continue
        c, k, x, y, n, o, m, w = cs[p], cp[p], ps[p], pp[p], noise[p], out[p], meas[p], scratch[p]
        pcp = pc[p]
        e = 0
        while e == 0:
            j = pcp[_NOISE_POS]
            if j >= pcp[_NOISE_LEN]:
                e = EVENT_NOISE_USED
                break
            on = plant_step_into(x, y, c[0], c[1], n[j], kind, sdata, sparams, m, w)
            pcp[_NOISE_POS] = j + 1
            pcp[_TICK] += 1
            if not on:
                e = EVENT_LEFT_SAMPLE
                break
            e = tick(c, k, feed, p, pcp[_TICK] * dt_s, m[0], m[1], m[2], o[min(j, last)])
        ev[p] = e


_run_serial = njit(cache=False, **NO_REFCOUNTS)(_probes)
_run_parallel = njit(cache=False, parallel=True)(_probes)
# inlined into each copy of _serial_of_tick (numba IR), so that its tick is a callee only:
# passed on as a value, the tick would be the dispatcher's address, which makes the copy uncacheable
_inlined = njit(cache=False, inline="always", **NO_REFCOUNTS)(_probes)

#: the tick a copy of :func:`_serial_of_tick` calls (each copy's globals bind it: :func:`_serial`)
_BOUND_TICK: Any = None


def _serial_of_tick(
    cs: np.ndarray,
    cp: np.ndarray,
    feed: Any,
    ps: np.ndarray,
    pp: np.ndarray,
    kind: int,
    sdata: np.ndarray,
    sparams: np.ndarray,
    noise: np.ndarray,
    pc: np.ndarray,
    dt_s: float,
    out: np.ndarray,
    ev: np.ndarray,
    meas: np.ndarray,
    scratch: np.ndarray,
) -> None:
    """:func:`_run_serial` for the tick bound as ``_BOUND_TICK``: the serial loop compiled
    once per tick and cached on disk (:func:`_serial`)."""
    _inlined(_BOUND_TICK, cs, cp, feed, ps, pp, kind, sdata, sparams, noise, pc, dt_s, out,
             ev, meas, scratch)  # fmt: skip


_SERIAL: dict[Any, Any] = {}


def _serial(tick: Any) -> Any:
    """The serial plant loop for ``tick``: ``_serial(tick)(*args)`` runs ``_run_serial(tick,
    *args)``, the same compiled loop.

    numba keys a loop compiled with the tick as an argument by the tick's dispatcher, a new
    object in every process, so :func:`_run_serial` compiles again in each (LLVM optimising
    the loop with the tick and the plant step inlined: ~1 s and ~13 MB of peak memory).  A
    copy of :func:`_serial_of_tick` whose globals bind the tick takes only arrays and numbers,
    so it is cached like the other kernels: one cache file per tick, named by the tick's module
    and name.  Only for a module-level tick of the packages whose sources key the cache folder
    (:data:`spm_scan.base.kernel_cache.PACKAGES`: an edit of the tick's file starts a fresh
    folder); any other tick (a test's, a lambda) runs :func:`_run_serial` as before.
    """
    loop = _SERIAL.get(tick)
    if loop is not None:
        return loop
    py = getattr(tick, "py_func", None)
    module = getattr(py, "__module__", None) or ""
    name = getattr(py, "__qualname__", "")
    if (
        module.split(".")[0] in kernel_cache.PACKAGES
        and getattr(sys.modules.get(module), name, None) is tick  # module-level, this object
    ):
        bound = dict(_serial_of_tick.__globals__, _BOUND_TICK=tick)
        fn = types.FunctionType(_serial_of_tick.__code__, bound, _serial_of_tick.__name__)
        fn.__qualname__ = f"_serial_of_tick__{module.replace('.', '_')}__{name}"
        loop = njit(cache=True, **NO_REFCOUNTS)(fn)
    else:
        loop = functools.partial(_run_serial, tick)
    _SERIAL[tick] = loop
    return loop


class ProbeBatch:
    """Many :class:`DirectStage` plants on one surface, advanced in one compiled call.

    The batch engine (:func:`spm_scan.engine.swarm.run_climbs`) hands it one compiled
    controller per probe; each probe runs until its next event (:data:`EVENT_NOISE_USED`,
    :data:`EVENT_LEFT_SAMPLE`, or a non-zero event of the controller's tick).  The noise
    protocol is the single stage's: each probe's noise rows are a page taken from its stage's
    :class:`NoiseStream` (:meth:`refill`), used in order, one per tick.  The stages
    keep views of the batch's plant states from here on, so they stay consistent; call
    :meth:`finish` after the last :meth:`run` to hand their tick counters back.

    Parameters
    ----------
    stages : sequence of DirectStage
        All on one Surface object, with one control period.
    noise_page : int
        Noise rows drawn ahead per probe (``24 * noise_page`` bytes each).
    """

    def __init__(self, stages: Sequence[DirectStage], *, noise_page: int) -> None:
        if not stages:
            raise ValueError("ProbeBatch: at least one DirectStage")
        if isinstance(noise_page, bool) or not isinstance(noise_page, int) or noise_page < 1:
            raise ValueError(
                f"ProbeBatch: noise_page: expected an integer >= 1, got {noise_page!r}"
            )
        surface = stages[0].surface
        if any(s.surface is not surface for s in stages):
            raise ValueError("ProbeBatch: every stage must share one Surface object")
        dt = stages[0].dt_s
        if any(s.dt_s != dt for s in stages):
            raise ValueError("ProbeBatch: every stage must have the same control period")
        self.stages = list(stages)
        self.surface = surface
        self.dt_s = dt
        self.noise_page = noise_page
        self.ps = np.stack([s.state for s in stages])
        self.pp = np.stack([s.params for s in stages])
        for i, st in enumerate(self.stages):
            st.state = self.ps[i]
        self.noise = np.zeros((len(stages), noise_page, stages[0].noise.width))
        self.counters = np.zeros((len(stages), 3), dtype=np.int64)
        self.counters[:, _TICK] = [s.tick for s in stages]
        self._meas = np.empty((len(stages), 3))
        self._scratch = np.empty((len(stages), 6))

    def __len__(self) -> int:
        return len(self.stages)

    def refill(self, i: int, rows: int) -> None:
        """Draw probe ``i``'s next ``rows`` (<= ``noise_page``) noise rows from its stream."""
        self.noise[i, :rows] = self.stages[i].noise.take(rows)
        self.counters[i, _NOISE_POS], self.counters[i, _NOISE_LEN] = 0, rows

    def rows_done(self, i: int) -> int:
        """Noise rows probe ``i`` has used since its last refill (its ticks, the last one off
        the sample included)."""
        return int(self.counters[i, _NOISE_POS])

    def run(
        self,
        tick: Any,
        cstates: np.ndarray,
        cparams: np.ndarray,
        feed: Any,
        out: np.ndarray,
        events: np.ndarray,
        *,
        threads: int | None = None,
    ) -> None:
        """Advance every probe whose ``events[p]`` is 0 until its next event (written there).

        Probe ``p``'s controller is ``cstates[p]``, ``cparams[p]`` (set-point in
        ``cstates[p, 0:2]``) and its ``tick(cstate, cparams, feed, p, t_s, x_nm, y_nm, z_nm,
        row) -> event`` (:mod:`instruments.stage`); tick ``j`` since the refill writes its row
        into ``out[p, j]`` (``out[p, -1]`` once past the end: ``out`` of shape ``(m, 1, 8)``
        keeps each probe's latest row).  ``threads`` spreads the probes over numba threads
        (results do not depend on it).
        """
        s = self.surface
        args = (
            cstates, cparams, feed, self.ps, self.pp, s.kind, s.data, s.params,
            self.noise, self.counters, self.dt_s, out, events, self._meas, self._scratch,
        )  # fmt: skip
        if threads is None:
            _serial(tick)(*args)
            return
        saved = get_num_threads()
        set_num_threads(threads)
        try:
            _run_parallel(tick, *args)
        finally:
            set_num_threads(saved)

    def finish(self) -> None:
        """Hand each stage its tick counter (the ticks it executed, off-sample ones included)."""
        for i, st in enumerate(self.stages):
            st.tick = int(self.counters[i, _TICK])
