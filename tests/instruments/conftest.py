"""Fixtures for the instrument tests: a CAN driver and a (faulty) simulated node.

``fault_rig`` yields a factory: ``fault_rig(faults=BusFaults(drop_p=0.02), ...)`` starts a
:class:`~instruments.node.SimulatedStageNode` with those faults on its transmit side and a
:class:`~instruments.can.CanStage` on the same fresh python-can ``virtual`` channel (real
buses, never a mock), enabled in lock-step mode.  :meth:`FaultRig.scan` runs a closed-loop
climb through :func:`spm_scan.engine.runner.run_scan` into a :class:`~spm_scan.engine.runner.MemorySink`.
Everything is stopped and shut down after the test.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import can
import numpy as np
import pytest

from instruments.can import CanStage
from instruments.faults import BusFaults
from instruments.node import SimulatedStageNode
from instruments.sim import PlantConfig
from spm_scan.control.laws import ControllerConfig, Gains
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import MemorySink, ScanResult, StopRules, run_scan
from spm_scan.sample.surface import RadialSurface

FAULT_DT_S = 1e-3
FAULT_SURFACE = RadialSurface("gaussian", amplitude_nm=50.0, width_nm=30.0, half_width_nm=200.0)
FAULT_PLANT = PlantConfig(sensor_noise_nm=0.05, height_noise_nm=0.02)
FAULT_CONTROLLER = ControllerConfig(
    gains=Gains(k1_rad_s=20.0, k2_s_nm=0.05), speed_nm_s=200.0, dt_s=FAULT_DT_S
)
FAULT_START_NM = (60.0, -40.0)


@dataclass
class FaultRig:
    """A faulty node and the driver on one virtual channel."""

    channel: str
    node: SimulatedStageNode
    stage: CanStage
    buses: tuple[can.BusABC, ...]

    def scan(self, ticks: int) -> tuple[MemorySink, ScanResult | BaseException]:
        """Climb for ``ticks`` control periods (no lock stop); (sink, result or the error)."""
        return run_climb(self.stage, ticks)


def run_climb(stage: Any, ticks: int) -> tuple[MemorySink, ScanResult | BaseException]:
    """A closed-loop climb of ``ticks`` periods on ``stage``; (sink, result or raised error)."""
    planner = ReactivePlanner(
        ClimbConfig(start_nm=FAULT_START_NM, heading_rad=0.3, controller=FAULT_CONTROLLER)
    )
    sink = MemorySink()
    rules = StopRules(max_time_s=ticks * FAULT_DT_S, stop_on_lock=False)
    step_nm = FAULT_CONTROLLER.speed_nm_s * FAULT_DT_S
    try:
        res: ScanResult | BaseException = run_scan(
            planner, stage, rules, step_nm=step_nm, sinks=(sink,)
        )
    except Exception as exc:  # the test inspects it
        res = exc
    return sink, res


def same_rows(a: np.ndarray, b: np.ndarray) -> bool:
    """Bit-for-bit equal rows (NaN equal to NaN)."""
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


@pytest.fixture
def fault_rig(request: pytest.FixtureRequest) -> Iterator[Callable[..., FaultRig]]:
    rigs: list[FaultRig] = []

    def factory(
        *,
        faults: BusFaults | None = None,
        seed: int = 7,
        timeout_s: float = 1.0,
        retries: int = 5,
        retry_s: float | None = 0.05,
        heartbeat_s: float = 10.0,
        enable: bool = True,
        **stage_kwargs: Any,
    ) -> FaultRig:
        channel = f"{request.node.name}-{uuid.uuid4().hex}"
        node_bus = can.Bus(interface="virtual", channel=channel)
        ctrl_bus = can.Bus(interface="virtual", channel=channel)
        node = SimulatedStageNode(
            node_bus,
            FAULT_SURFACE,
            dt_s=FAULT_DT_S,
            plant=FAULT_PLANT,
            seed=seed,
            start_nm=FAULT_START_NM,
            heartbeat_s=heartbeat_s,
            faults=faults,
        ).start()
        stage = CanStage(
            ctrl_bus,
            dt_s=FAULT_DT_S,
            timeout_s=timeout_s,
            retries=retries,
            retry_s=retry_s,
            **stage_kwargs,
        )
        rig = FaultRig(channel, node, stage, (node_bus, ctrl_bus))
        rigs.append(rig)
        if enable:
            stage.enable("lockstep")
        return rig

    yield factory
    for rig in rigs:
        rig.stage.park()
        rig.node.stop()
        for bus in rig.buses:
            bus.shutdown()


@pytest.fixture(scope="module")
def clean_rows() -> Callable[[int], np.ndarray]:
    """Rows of a fault-free climb of n ticks over the CAN driver (cached per n)."""
    cache: dict[int, np.ndarray] = {}

    def get(n: int) -> np.ndarray:
        if n not in cache:
            channel = f"clean-{uuid.uuid4().hex}"
            node_bus = can.Bus(interface="virtual", channel=channel)
            ctrl_bus = can.Bus(interface="virtual", channel=channel)
            node = SimulatedStageNode(
                node_bus,
                FAULT_SURFACE,
                dt_s=FAULT_DT_S,
                plant=FAULT_PLANT,
                seed=7,
                start_nm=FAULT_START_NM,
                heartbeat_s=10.0,
            ).start()
            stage = CanStage(ctrl_bus, dt_s=FAULT_DT_S, timeout_s=1.0)
            try:
                stage.enable("lockstep")
                sink, res = run_climb(stage, n)
                assert not isinstance(res, BaseException), res
                cache[n] = sink.rows
            finally:
                stage.close()
                node.stop()
                node_bus.shutdown()
                ctrl_bus.shutdown()
        return cache[n]

    return get
