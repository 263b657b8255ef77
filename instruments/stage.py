"""The one ``Stage`` protocol every stage implementation follows.

A stage executes one position set-point per control period and answers with what a real
instrument measures: the stage position from its sensors and the probe's height reading.
It never reports ground truth.  Implementations: :class:`instruments.direct.DirectStage`
(the plant in-process) and :class:`instruments.can.CanStage` (a node over a CAN bus).

A compiled controller
---------------------
The controller's tick loops are compiled (numba).  A stage may offer to run such a loop
itself, without a Python call per tick: that is the capability :class:`RunsCompiled`
(``run_compiled(tick, cstate, cparams, feed, out) -> (ticks done, event)``;
:class:`instruments.direct.DirectStage` has it).  The loop's contract, the same whoever drives
it (:mod:`spm_scan.engine.kernel`):

* the controller's state ``cstate`` (float64) holds its next set-point in ``cstate[0]``
  (x, nm) and ``cstate[1]`` (y, nm);
* ``tick(cstate, cparams, feed, p, t_s, x_nm, y_nm, z_nm, row) -> event`` is a compiled
  function called after the stage has executed that set-point and read ``(x_nm, y_nm,
  z_nm)`` at time ``t_s`` -- exactly the fields of a :class:`StageReading`; it writes the
  tick's row (``spm_scan.base.rows.ROW``) into ``row`` and leaves the next set-point in
  ``cstate[0:2]``; ``feed`` and ``p`` (the probe's index in it: 0 for one stage) are the
  controller's own (opaque to the stage); a non-zero event ends the run at that tick;
* a run ends early when the probe leaves the sample: that tick is executed (it counts on
  the stage's clock) but has no reading and no row (:data:`EVENT_LEFT_SAMPLE`).

Settling before a run
---------------------
A stage whose position is unknown when a run begins (an external CAN node, where the last
run left it) may offer :class:`Settles`: ``settle(x_nm, y_nm, *, tolerance_nm, dwell_s,
timeout_s)`` moves to the run's first set-point, waits until every reading for ``dwell_s``
lies within ``tolerance_nm`` of it (:class:`~spm_scan.base.errors.InstrumentTimeout`
otherwise), and restarts the run's clock there (:meth:`instruments.can.CanStage.settle`).  A
stage built at the run's start at rest (:class:`instruments.direct.DirectStage`, an embedded
node) needs none.

A batch of in-process stages on one surface may run many such controllers in one compiled
call (:class:`ProbeBatching`: ``probe_batch(stages, noise_page)``,
:class:`instruments.direct.ProbeBatch`), each probe until an event, with the same tick.

The stage never hands its own state to the controller, and the controller gets nothing but
the readings.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

__all__ = [
    "EVENT_LEFT_SAMPLE",
    "EVENT_NOISE_USED",
    "EVENT_SKIP",
    "ProbeBatching",
    "RunsCompiled",
    "Settles",
    "Stage",
    "StageReading",
]

# events of a compiled run (:class:`RunsCompiled`, :class:`ProbeBatching`): a probe's compiled
# tick returns 0 to go on or its own positive event code, other than these
EVENT_SKIP = -1
"""(input) the probe is finished: skip it."""
EVENT_NOISE_USED = 1
"""The probe's noise rows are used up: refill them and call again."""
EVENT_LEFT_SAMPLE = 3
"""The tip left the sample (that tick executed, no reading)."""


@dataclass(frozen=True, slots=True)
class StageReading:
    """What the instrument answers to one set-point.

    Attributes
    ----------
    t_s : float
        Time of the reading since the run started, s: the first control period of a run
        reads ``dt_s`` on every stage (the direct stage counts from its construction, the CAN
        driver from its enable or its settle, never from the node's own clock).
    x_nm, y_nm : float
        Measured stage position (position sensors), nm.
    z_nm : float
        Measured height under the tip, nm; NaN when ``on_sample`` is False.
    on_sample : bool
        False when the probe has left the sample (the surface's domain): a scan must stop.
    """

    t_s: float
    x_nm: float
    y_nm: float
    z_nm: float
    on_sample: bool = True


@runtime_checkable
class Stage(Protocol):
    """A stage driven one control period at a time."""

    @property
    def dt_s(self) -> float:
        """Control period, s."""
        ...

    def step(self, x_set_nm: float, y_set_nm: float) -> StageReading:
        """Apply a set-point for one control period and return the reading."""
        ...

    def park(self) -> None:
        """Bring the stage to a safe state (hold position, outputs quiet). Idempotent."""
        ...

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable description recorded under ``/entry/instrument``."""
        ...


# --------------------------------------------------------------------------------------
# capabilities beyond Stage: small protocols, checked with isinstance
# --------------------------------------------------------------------------------------
@runtime_checkable
class RunsCompiled(Protocol):
    """Runs a compiled controller's ticks itself (the contract in the module docstring)."""

    def run_compiled(
        self, tick: Any, cstate: Any, cparams: Any, feed: Any, out: Any
    ) -> tuple[int, int]:
        """Up to ``out.shape[0]`` ticks: ``(ticks done, the event that ended the run; 0: all)``."""
        ...


@runtime_checkable
class ProbeBatching(Protocol):
    """Many stages of this kind run many compiled controllers in one call."""

    def probe_batch(self, stages: Any, noise_page: int) -> Any:
        """The batch of ``stages`` (this one among them)."""
        ...


@runtime_checkable
class Settles(Protocol):
    """Brought to rest at a run's first set-point before the run (an external node)."""

    def settle(
        self,
        x_nm: float,
        y_nm: float,
        *,
        tolerance_nm: float,
        dwell_s: float = ...,
        timeout_s: float = ...,
    ) -> Any:
        """Move there, wait until at rest within ``tolerance_nm``, restart the run's clock."""
        ...
