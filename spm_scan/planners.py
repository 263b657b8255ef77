"""Planners: what set-point to send next.

* :class:`ReactivePlanner` -- the closed-loop climb of the paper (law, estimator, unicycle),
  with lock detection on the way.

Every planner has ``advance(stage, n) -> (rows, on_sample, error)``: it runs up to ``n``
ticks against the stage and returns the recorded rows (``engine.ROW`` layout); ``on_sample``
is False when the tip left the sample; ``error`` is what the stage raised, if anything,
after the rows it did answer (the runner records those, then re-raises).  A direct
in-process stage is driven by the compiled tick loop; any other stage one tick at a time,
with the same controller math.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from instruments.direct import DirectStage
from instruments.stage import Stage
from spm_scan.control import ControllerConfig
from spm_scan.engine import climb_direct, climb_stage, controller_params, controller_state
from spm_scan.errors import ConfigError, check_finite
from spm_scan.lock import LockConfig, LockDetector, LockResult

__all__ = ["ClimbConfig", "Planner", "ReactivePlanner"]


class Planner(Protocol):
    """What the runner drives."""

    def advance(self, stage: Stage, n: int) -> tuple[np.ndarray, bool, BaseException | None]: ...

    @property
    def block_ticks(self) -> int: ...

    @property
    def lock(self) -> LockResult | None: ...

    def describe(self) -> dict[str, Any]: ...


@dataclass(frozen=True, kw_only=True)
class ClimbConfig:
    """A reactive climb: where it starts and how it steers.

    Attributes
    ----------
    start_nm : (float, float)
        Initial tip position, nm.
    heading_rad : float
        Initial heading, rad (0 = +x).
    controller : ControllerConfig
        Law, gains, speed, control period, estimator.
    lock : LockConfig
        Lock detector tolerances.
    """

    start_nm: tuple[float, float]
    heading_rad: float = 0.0
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    lock: LockConfig = field(default_factory=LockConfig)

    def __post_init__(self) -> None:
        if len(self.start_nm) != 2:
            raise ConfigError(f"start_nm: expected (x, y), got {self.start_nm!r}")
        check_finite("start x_nm", self.start_nm[0])
        check_finite("start y_nm", self.start_nm[1])
        check_finite("heading_rad", self.heading_rad)


class ReactivePlanner:
    """The closed-loop climb of eq. (11) (or (25), (28)) with lock detection."""

    def __init__(self, config: ClimbConfig) -> None:
        self.config = config
        c = config.controller
        self.cparams = controller_params(c)
        self.cstate = controller_state(config.start_nm[0], config.start_nm[1], config.heading_rad)
        self.loop_ticks = max(1, round(c.loop_period_s / c.dt_s))
        self.detector = LockDetector(
            orbit_radius_nm=c.orbit_radius_nm,
            step_nm=c.speed_nm_s * c.dt_s,
            extremum="min" if c.law == "descend" else "max",
            config=config.lock,
            loop_ticks=self.loop_ticks,
        )

    @property
    def block_ticks(self) -> int:
        """Ticks per block: a quarter loop, so a lock is seen within a quarter loop."""
        return int(min(8192, max(64, self.loop_ticks // 4)))

    @property
    def lock(self) -> LockResult | None:
        return self.detector.result

    def advance(self, stage: Stage, n: int) -> tuple[np.ndarray, bool, BaseException | None]:
        out = np.empty((n, 8))
        error = None
        if isinstance(stage, DirectStage):
            s = stage.surface
            done = climb_direct(
                self.cstate,
                self.cparams,
                stage.state,
                stage.params,
                s.kernel,
                s.data,
                s.params,
                stage.noise.take(n),
                stage.tick,
                out,
            )
            stage.tick += min(done + 1, n)
        else:
            done, error = climb_stage(stage, self.cstate, self.cparams, out)
        rows = out[:done]
        self.detector.observe(rows)
        return rows, done == n or error is not None, error

    def describe(self) -> dict[str, Any]:
        c = self.config.controller
        return {
            "planner": "reactive",
            "start_nm": list(self.config.start_nm),
            "heading_rad": self.config.heading_rad,
            "controller": c.to_dict(),
            "loop_period_s": c.loop_period_s,
            "lock": self.config.lock.__dict__.copy(),
        }


def heading_grid(n: int) -> np.ndarray:
    """``n`` initial headings evenly spread over [0, 2 pi), rad."""
    return np.arange(n) * (2.0 * math.pi / n)
