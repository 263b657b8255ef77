"""The one ``Stage`` protocol every stage implementation follows.

A stage executes one position set-point per control period and answers with what a real
instrument measures: the stage position from its sensors and the probe's height reading.
It never reports ground truth.  Implementations: :class:`instruments.direct.DirectStage`
(the plant in-process) and :class:`instruments.can.CanStage` (a node over a CAN bus).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

__all__ = ["Stage", "StageReading"]


@dataclass(frozen=True, slots=True)
class StageReading:
    """What the instrument answers to one set-point.

    Attributes
    ----------
    t_s : float
        Instrument time of the reading, s.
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
