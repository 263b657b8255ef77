"""Bus faults survived per kind: lock-step closed-loop climbs over CAN with injected faults.

Every scenario runs the same reactive climb (``run_scan``, lock-step node, seed 7) for
``--cycles`` control periods with one fault kind at a stated rate, injected either by the
simulated node on its transmit side over a python-can ``virtual`` bus, or by the socketcand
hub between two real TCP clients (node and driver; the node healthy).  For each it prints:

- injected: the fault model's count (node or hub :class:`~instruments.faults.FaultInjector`);
- detected: the driver's matching counter(s) (``/entry/instrument_end`` of a record);
- lost cycles: steps that needed a resend (the driver's ``recovered``);
- outcome: ``completed`` with ``rows identical`` (bit for bit to the fault-free run on the
  same transport) or ``stopped safely`` (the error class; rows recorded are then a prefix of
  the fault-free rows, checked too);
- cost: wall time relative to the fault-free run on the same transport.

    python benchmarks/bench_faults.py [--cycles 5000] [--only virtual|hub]
"""

from __future__ import annotations

import argparse
import logging
import os
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from instruments.can import CanStage, open_bus
from instruments.faults import BusFaults
from instruments.hub import CanHub
from instruments.node import SimulatedStageNode
from instruments.sim import PlantConfig
from spm_scan.control.laws import ControllerConfig, Gains
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import MemorySink, StopRules, run_scan
from spm_scan.sample.surface import RadialSurface

DT_S = 1e-3
SURFACE = RadialSurface("gaussian", amplitude_nm=50.0, width_nm=30.0, half_width_nm=200.0)
PLANT = PlantConfig(sensor_noise_nm=0.05, height_noise_nm=0.02)
CONTROLLER = ControllerConfig(gains=Gains(k1_rad_s=20.0, k2_s_nm=0.05), speed_nm_s=200.0, dt_s=DT_S)
START_NM = (60.0, -40.0)
DRIVER = {"timeout_s": 2.0, "retries": 20, "retry_s": 0.01, "bus_off_recovery_s": 1.0}


@dataclass(frozen=True)
class Scenario:
    kind: str
    rate: str
    faults: BusFaults
    injected: tuple[str, ...]  # fault-model counters
    detected: tuple[str, ...]  # driver counters


def scenarios(cycles: int, hub: bool) -> list[Scenario]:
    frames_mid = cycles  # about half-way: two read-backs per cycle (and commands) at the node
    s = [
        Scenario("drop", "1 %", BusFaults(drop_p=0.01, seed=1), ("dropped",), ("recovered",)),
        Scenario(
            "duplicate", "1 %", BusFaults(duplicate_p=0.01, seed=2), ("duplicated",),
            ("duplicate", "stale_status"),
        ),
        Scenario("reorder", "1 %", BusFaults(reorder_p=0.01, seed=3), ("reordered",), ()),
        Scenario(
            "delay+jitter", "0.2+0.2 ms", BusFaults(delay_s=2e-4, jitter_s=2e-4, seed=4),
            ("delayed",), (),
        ),
        Scenario(
            "wrong DLC", "1 %", BusFaults(corrupt_dlc_p=0.01, seed=5), ("corrupt_dlc",),
            ("malformed", "refused"),
        ),
        Scenario(
            "out of range", "1 %", BusFaults(corrupt_range_p=0.01, seed=6), ("corrupt_range",),
            ("out_of_range", "refused"),
        ),
        Scenario(
            "error frames", "1 %", BusFaults(error_frame_p=0.01, seed=7), ("error_frames",),
            ("error_frames",),
        ),
        Scenario(
            "all of the above", "0.5 % each",
            BusFaults(
                drop_p=0.005, duplicate_p=0.005, reorder_p=0.005, delay_s=1e-4, jitter_s=1e-4,
                corrupt_dlc_p=0.005, corrupt_range_p=0.005, error_frame_p=0.005, seed=8,
            ),
            ("corrupt_dlc", "corrupt_range", "error_frames"),  # drops, duplicates: see lost cycles
            ("malformed", "out_of_range", "refused", "error_frames"),
        ),
        Scenario(
            "bus-off 0.2 s", "once",
            BusFaults(bus_off_after_frames=frames_mid, bus_off_s=0.2), ("bus_off",), ("bus_off",),
        ),
        Scenario(
            "bus-off 5 s", "once",
            BusFaults(bus_off_after_frames=frames_mid, bus_off_s=5.0), ("bus_off",), ("bus_off",),
        ),
        Scenario(
            "silent node" if not hub else "cut bus", "once",
            BusFaults(silence_after_frames=frames_mid), ("silenced",), ("lost",),
        ),
    ]  # fmt: skip
    if not hub:
        s.append(
            Scenario(
                "node restart", "once", BusFaults(restart_after_frames=frames_mid), ("restarts",),
                ("node_restarts",),
            )
        )  # fmt: skip
    return s


@contextmanager
def rig(transport: str, faults: BusFaults | None) -> Iterator[tuple[CanStage, Any]]:
    """(stage, injector owner) with faults at the node (virtual) or at the hub."""
    hub = None
    if transport == "virtual":
        channel = f"bench-{uuid.uuid4().hex}"
        node_bus = can.Bus(interface="virtual", channel=channel)
        ctrl_bus = can.Bus(interface="virtual", channel=channel)
        node_faults = faults
    else:
        hub = CanHub(faults=faults)
        hub.start_in_thread()
        cfg = {"host": "127.0.0.1", "port": hub.address[1]}
        node_bus = open_bus("socketcand", "vcan0", cfg)
        ctrl_bus = open_bus("socketcand", "vcan0", cfg)
        node_faults = None
    node = SimulatedStageNode(
        node_bus, SURFACE, dt_s=DT_S, plant=PLANT, seed=7, start_nm=START_NM, faults=node_faults
    ).start()
    stage = CanStage(ctrl_bus, dt_s=DT_S, **DRIVER)  # type: ignore[arg-type]
    try:
        stage.enable("lockstep")
        yield stage, (node if hub is None else hub)
    finally:
        stage.close()
        node.stop()
        node_bus.shutdown()
        ctrl_bus.shutdown()
        if hub is not None:
            hub.stop()


def climb(stage: CanStage, cycles: int) -> tuple[np.ndarray, BaseException | None, float]:
    planner = ReactivePlanner(
        ClimbConfig(start_nm=START_NM, heading_rad=0.3, controller=CONTROLLER)
    )
    sink = MemorySink()
    t0 = time.perf_counter()
    error: BaseException | None = None
    try:
        run_scan(
            planner,
            stage,
            StopRules(max_time_s=cycles * DT_S, stop_on_lock=False),
            step_nm=CONTROLLER.speed_nm_s * DT_S,
            sinks=(sink,),
        )
    except Exception as exc:
        error = exc
    return sink.rows, error, time.perf_counter() - t0


def injected_counts(owner: Any) -> dict[str, int]:
    if isinstance(owner, CanHub):
        return dict(owner.stats.faults_injected)
    return dict(owner.injector.stats) if owner.injector is not None else {}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--only", choices=["virtual", "hub"])
    a = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)  # the driver's recovery warnings are expected here
    print(
        f"load average {os.getloadavg()[0]:.2f}; {a.cycles} lock-step cycles per run; driver {DRIVER}"
    )
    header = (
        f"{'transport':<9} {'fault':<17} {'rate':<11} {'cycles':>7} {'injected':>9} "
        f"{'detected':>9} {'lost cyc':>8}  {'outcome':<44} {'cost':>6}"
    )
    for transport in ("virtual", "hub"):
        if a.only and a.only != transport:
            continue
        with rig(transport, None) as (stage, _):
            clean, err, clean_s = climb(stage, a.cycles)
        assert err is None, err
        print(f"\n{transport}: fault-free {a.cycles / clean_s:,.0f} cycles/s")
        print(header)
        for sc in scenarios(a.cycles, transport == "hub"):
            with rig(transport, sc.faults) as (stage, owner):
                rows, err, wall_s = climb(stage, a.cycles)
                stats = dict(stage.stats)
            inj = injected_counts(owner)
            n = rows.shape[0]
            same = np.array_equal(rows, clean[:n], equal_nan=True)
            if err is None:
                outcome = f"completed, rows {'identical' if same and n == len(clean) else 'DIFFER'}"
            else:
                outcome = f"stopped safely: {type(err).__name__}" if same else "WRONG ROWS"
                outcome += f" ({n} rows)"
            print(
                f"{transport:<9} {sc.kind:<17} {sc.rate:<11} {n:>7} "
                f"{sum(inj.get(k, 0) for k in sc.injected):>9} "
                f"{(sum(stats[k] for k in sc.detected) if sc.detected else '-'):>9} "
                f"{stats['recovered']:>8}  {outcome:<44} {wall_s / clean_s * a.cycles / max(n, 1):>5.2f}x"
            )


if __name__ == "__main__":
    main()
