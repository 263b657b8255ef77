"""Soak: a long lock-step scan at a 1 % frame drop rate (slow; ``pytest -m slow``).

200,000 control periods over the CAN driver and a node that loses 1 % of the frames it
sends: the scan completes, the lost cycles are counted in the record's
``/entry/instrument_end``, and every recorded row is identical to the fault-free scan with
the same seed (no wrong sample written).
"""

from __future__ import annotations

import os
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from instruments.can import CanStage
from instruments.faults import BusFaults
from instruments.node import SimulatedStageNode
from spm_scan.engine.climb_config import ClimbConfig
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import StopRules, run_scan
from spm_scan.records.scan import ScanWriter, read_scan
from tests.instruments.conftest import (
    FAULT_CONTROLLER,
    FAULT_DT_S,
    FAULT_PLANT,
    FAULT_START_NM,
    FAULT_SURFACE,
)

SOAK_TICKS = int(os.environ.get("SPM_SCAN_SOAK_TICKS", "200000"))
DROP_P = 0.01


def _scan(path: Path, faults: BusFaults | None) -> tuple[dict[str, int], float]:
    """Record a climb of SOAK_TICKS periods to ``path``; the node's stats and the wall time."""
    channel = f"soak-{uuid.uuid4().hex}"
    node_bus = can.Bus(interface="virtual", channel=channel)
    ctrl_bus = can.Bus(interface="virtual", channel=channel)
    node = SimulatedStageNode(
        node_bus,
        FAULT_SURFACE,
        dt_s=FAULT_DT_S,
        plant=FAULT_PLANT,
        seed=7,
        start_nm=FAULT_START_NM,
        faults=faults,
    ).start()
    # a lost frame costs one retry_s: 10 ms keeps 4,000 losses at ~40 s, far above the
    # virtual bus's reply time (~0.1 ms)
    stage = CanStage(ctrl_bus, dt_s=FAULT_DT_S, timeout_s=2.0, retries=20, retry_s=0.01)
    try:
        stage.enable("lockstep")
        writer = ScanWriter(
            path,
            config={"faults": faults.to_dict() if faults else None},
            instrument={"stage": "can"},
            sample={},
            controller={},
        )
        planner = ReactivePlanner(
            ClimbConfig(start_nm=FAULT_START_NM, heading_rad=0.3, controller=FAULT_CONTROLLER)
        )
        t0 = time.perf_counter()
        run_scan(
            planner,
            stage,
            StopRules(max_time_s=SOAK_TICKS * FAULT_DT_S, stop_on_lock=False),
            step_nm=FAULT_CONTROLLER.speed_nm_s * FAULT_DT_S,
            sinks=(writer,),
        )
        wall_s = time.perf_counter() - t0
    finally:
        stage.close()
        node.stop()
        node_bus.shutdown()
        ctrl_bus.shutdown()
    return dict(node.stats), wall_s


@pytest.mark.slow
def test_soak_one_percent_drop(tmp_path: Path) -> None:
    faulty_stats, faulty_s = _scan(tmp_path / "faulty.h5", BusFaults(drop_p=DROP_P, seed=2026))
    _, clean_s = _scan(tmp_path / "clean.h5", None)
    faulty, clean = read_scan(tmp_path / "faulty.h5"), read_scan(tmp_path / "clean.h5")
    assert faulty.exit_status == clean.exit_status == "success"
    assert faulty.n_rows == clean.n_rows == SOAK_TICKS
    for name, column in clean.columns.items():  # no wrong sample written
        assert np.array_equal(faulty.columns[name], column, equal_nan=True), name
    end = faulty.extras["instrument_end"]
    lost_cycles = end["recovered"]
    print(
        f"soak: {SOAK_TICKS} cycles at drop {DROP_P:.0%}: {lost_cycles} lost cycles recovered "
        f"({end['retries']} resends, {end['duplicate']} duplicates discarded), "
        f"{faulty_s:.1f} s vs {clean_s:.1f} s fault-free"
    )
    assert end["lost"] == 0 and end["readings"] == SOAK_TICKS
    # every resend was answered from the node's memory: no period executed twice
    assert faulty_stats["replies_repeated"] == end["retries"]
    # every cycle the bus spoilt is counted; beyond those, a few resends where the node
    # thread was merely late (> retry_s on a loaded machine): counted too, at most 1 %
    spoilt = faulty_stats["readbacks_spoilt"]
    print(f"soak: {spoilt} cycles spoilt by the bus, {lost_cycles - spoilt} late (timing)")
    assert spoilt <= lost_cycles <= spoilt + SOAK_TICKS // 100
    # two read-backs per cycle, each lost with 1 %: ~2 % of the cycles (5 sigma band)
    p = 1 - (1 - DROP_P) ** 2
    sd = (SOAK_TICKS * p * (1 - p)) ** 0.5
    assert abs(lost_cycles - SOAK_TICKS * p) < 5 * sd
    late_clean = clean.extras["instrument_end"]["recovered"]  # no faults: late answers only
    print(f"soak: fault-free run: {late_clean} late answers resent")
    assert late_clean <= SOAK_TICKS // 100
