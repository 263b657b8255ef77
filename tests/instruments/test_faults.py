"""Bus faults: the fault model, and the driver's defined behaviour for every kind.

Lock-step scans with faults the driver can ride out (drops, duplicates, reordering, delays,
truncated and out-of-range payloads, error frames, a short bus-off) must record rows
*identical* to a fault-free scan with the same seed: no wrong sample written.  Faults it
cannot ride out (a long bus-off, a silent node, a restarted node, error frames beyond the
budget) must stop the scan safely: exit status ``fail``, a one-line reason, every answered
row recorded (a prefix of the fault-free rows).  All buses are real python-can buses.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from instruments import protocol as proto
from instruments.can import CanStage
from instruments.faults import CAN_ERR_BUSOFF, CAN_ERR_PROT, BusFaults, FaultInjector
from instruments.hub import CanHub
from instruments.protocol import HeightReadback, PositionReadback, SetPoint
from spm_scan.base.errors import (
    ConfigError,
    InstrumentError,
    InstrumentFault,
    InstrumentTimeout,
    ProtocolError,
)
from spm_scan.engine.runner import ScanResult
from tests.instruments.conftest import FaultRig, same_rows

N_TICKS = 1000
READBACK_IDS = (proto.frame_id(PositionReadback, 1), proto.frame_id(HeightReadback, 1))
#: node 1's PositionReadback id (the injector finds the frame type from the id's base)
POS_ID = proto.frame_id(PositionReadback, 1)


def _readback_count(inj: FaultInjector | None, kind: str) -> int:
    assert inj is not None
    return sum(inj.by_id[kind, i] for i in READBACK_IDS)


# --------------------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"drop_p": 1.5}, "drop_p"),
        ({"duplicate_p": -0.1}, "duplicate_p"),
        ({"reorder_p": float("nan")}, "reorder_p"),
        ({"corrupt_dlc_p": "x"}, "corrupt_dlc_p"),
        ({"error_frame_p": 2}, "error_frame_p"),
        ({"delay_s": -1.0}, "delay_s"),
        ({"jitter_s": float("inf")}, "jitter_s"),
        ({"reorder_hold_s": 0.0}, "reorder_hold_s"),
        ({"bus_off_s": 0.0}, "bus_off_s"),
        ({"bus_off_after_frames": -1}, "bus_off_after_frames"),
        ({"silence_after_frames": 2.5}, "silence_after_frames"),
        ({"restart_after_frames": True}, "restart_after_frames"),
        ({"seed": 1.5}, "seed"),
    ],
)
def test_bus_faults_are_validated(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=f"BusFaults.{field}: expected"):
        BusFaults(**kwargs)  # type: ignore[arg-type]


def test_no_fault_is_inactive_and_any_fault_is_active() -> None:
    assert not BusFaults().active
    assert BusFaults(jitter_s=1e-4).active and BusFaults(silence_after_frames=0).active
    assert json.loads(json.dumps(BusFaults(drop_p=0.1).to_dict()))["drop_p"] == 0.1


def _run(faults: BusFaults, n: int = 20_000) -> list[list[tuple[float, int, bytes, bool]]]:
    inj = FaultInjector(faults)
    data = proto.encode_payload(PositionReadback(1.0, 2.0, 3))
    return [
        [(e.due_s, e.arbitration_id, e.data, e.error) for e in inj.process(POS_ID, data, float(k))]
        for k in range(n)
    ]


def test_injector_is_seeded_and_rates_match() -> None:
    f = BusFaults(drop_p=0.1, duplicate_p=0.05, error_frame_p=0.02, seed=11)
    a, b = _run(f), _run(f)
    assert a == b  # same seed, same faults
    assert a != _run(BusFaults(drop_p=0.1, duplicate_p=0.05, error_frame_p=0.02, seed=12))
    inj = FaultInjector(f)
    for k in range(20_000):
        inj.process(POS_ID, b"\x00" * 8, float(k))
    n = 20_000
    for kind, p, m in (("dropped", 0.1, n), ("error_frames", 0.02, n)):
        sd = (m * p * (1 - p)) ** 0.5
        assert abs(inj.stats[kind] - m * p) < 5 * sd, (kind, inj.stats)
    kept = n - inj.stats["dropped"]
    sd = (kept * 0.05 * 0.95) ** 0.5
    assert abs(inj.stats["duplicated"] - kept * 0.05) < 5 * sd
    assert inj.by_id["dropped", POS_ID] == inj.stats["dropped"]


def test_injector_each_kind() -> None:
    data = proto.encode_payload(PositionReadback(1.0, 2.0, 3))
    # silence: nothing after N frames
    inj = FaultInjector(BusFaults(silence_after_frames=3))
    out = [inj.process(POS_ID, data, 0.0) for _ in range(6)]
    assert [len(o) for o in out] == [1, 1, 1, 0, 0, 0] and inj.stats["silenced"] == 3
    # bus-off: one bus-off error frame, nothing for bus_off_s, then traffic again
    inj = FaultInjector(BusFaults(bus_off_after_frames=2, bus_off_s=1.0))
    assert len(inj.process(POS_ID, data, 0.0)) == len(inj.process(POS_ID, data, 0.0)) == 1
    (e,) = inj.process(POS_ID, data, 0.0)
    assert e.error and e.arbitration_id == CAN_ERR_BUSOFF
    assert inj.process(POS_ID, data, 0.5) == [] and inj.stats["bus_off_dropped"] == 1
    assert len(inj.process(POS_ID, data, 1.5)) == 1
    # restart: flagged once
    inj = FaultInjector(BusFaults(restart_after_frames=2))
    inj.process(POS_ID, data, 0.0)
    assert not inj.restart_pending
    inj.process(POS_ID, data, 0.0)
    assert inj.take_restart() and not inj.take_restart()
    # wrong DLC, out of range, error frame, duplicate, reorder
    (e,) = FaultInjector(BusFaults(corrupt_dlc_p=1.0)).process(POS_ID, data, 0.0)
    assert len(e.data) < 8
    with pytest.raises(ProtocolError, match="expected 8 data bytes"):
        proto.decode_payload(PositionReadback, e.data)
    (e,) = FaultInjector(BusFaults(corrupt_range_p=1.0)).process(POS_ID, data, 0.0)
    assert "reserved invalid code" in str(
        proto.invalid_value(proto.decode_payload(PositionReadback, e.data))
    )
    err, frame = FaultInjector(BusFaults(error_frame_p=1.0)).process(POS_ID, data, 0.0)
    assert err.error and err.arbitration_id == CAN_ERR_PROT and frame.data == data
    assert len(FaultInjector(BusFaults(duplicate_p=1.0)).process(POS_ID, data, 0.0)) == 2
    inj = FaultInjector(BusFaults(reorder_p=0.5, seed=1))
    dues = [inj.process(POS_ID, data, 0.0)[0].due_s for _ in range(40)]
    assert 0.0 in dues and 0.002 in dues  # held frames are overtaken by the next ones
    inj = FaultInjector(BusFaults(delay_s=0.01, jitter_s=0.01, seed=1))
    dues = [inj.process(POS_ID, data, k * 1e-4)[0].due_s for k in range(100)]
    assert dues == sorted(dues) and min(dues) >= 0.01  # delays keep the order


def test_reserved_codes_are_invalid_values() -> None:
    assert proto.invalid_value(PositionReadback(1.0, 2.0, 3)) is None
    assert proto.invalid_value(PositionReadback(1.0, proto.POSITION_INVALID_NM, 3))
    assert proto.invalid_value(HeightReadback(proto.HEIGHT_INVALID_NM, 3, 1, 0))
    assert proto.invalid_value(HeightReadback(4.0, 3, 0, 0))  # off the sample, z must be 0
    assert proto.invalid_value(HeightReadback(0.0, 3, 0, 0)) is None
    assert proto.invalid_value(proto.Status(3, 0, 0, 0, 0, 0, 0, 0))


def test_driver_refuses_a_reserved_setpoint(fault_rig: Callable[..., FaultRig]) -> None:
    rig = fault_rig()
    with pytest.raises(ProtocolError, match=r"set-point not sent: SetPoint\.x_set_nm: reserved"):
        rig.stage.step(proto.POSITION_INVALID_NM, 0.0)
    assert rig.stage.stats["setpoints"] == 0


def test_node_refuses_a_reserved_setpoint_without_moving(fault_rig) -> None:
    rig = fault_rig()
    rig.stage.step(1.0, 1.0)
    other = can.Bus(interface="virtual", channel=rig.channel)
    try:
        other.send(proto.Protocol(1).message(SetPoint(proto.POSITION_INVALID_NM, 0.0, 9)))
        deadline = time.monotonic() + 2.0
        while rig.node.stats["faults_sent"] == 0 and time.monotonic() < deadline:
            time.sleep(0.005)
    finally:
        other.shutdown()
    assert rig.node.stats["faults_sent"] == 1 and rig.node.tick == 1
    rig.stage.step(2.0, 2.0)  # the Fault names counter 9: stale for the driver
    assert rig.stage.stats["stale"] == 1 and rig.node.tick == 2


# --------------------------------------------------------------------------------------
# faults the driver rides out: rows identical to the fault-free scan
# --------------------------------------------------------------------------------------
RIDE_OUT = {
    "drop": BusFaults(drop_p=0.01, seed=1),
    "duplicate": BusFaults(duplicate_p=0.05, seed=2),
    "reorder": BusFaults(reorder_p=0.05, seed=3),
    "delay_jitter": BusFaults(delay_s=0.0005, jitter_s=0.0005, seed=4),
    "corrupt_dlc": BusFaults(corrupt_dlc_p=0.01, seed=5),
    "corrupt_range": BusFaults(corrupt_range_p=0.01, seed=6),
    "error_frames": BusFaults(error_frame_p=0.01, seed=7),
    "everything": BusFaults(
        drop_p=0.005,
        duplicate_p=0.005,
        reorder_p=0.005,
        delay_s=0.0002,
        jitter_s=0.0002,
        corrupt_dlc_p=0.005,
        corrupt_range_p=0.005,
        error_frame_p=0.005,
        seed=8,
    ),
}


@pytest.mark.parametrize("kind", list(RIDE_OUT))
def test_lockstep_scan_rides_out_the_fault_with_identical_rows(
    kind: str, fault_rig: Callable[..., FaultRig], clean_rows: Callable[[int], np.ndarray]
) -> None:
    rig = fault_rig(faults=RIDE_OUT[kind])
    sink, res = rig.scan(N_TICKS)
    assert isinstance(res, ScanResult), res
    assert res.exit_status == "success" and sink.exit_status == "success"
    assert same_rows(sink.rows, clean_rows(N_TICKS))  # no wrong sample written
    st, node, inj = rig.stage.stats, rig.node.stats, rig.node.injector
    assert inj is not None
    assert st["readings"] == N_TICKS and st["lost"] == 0 and node["readbacks"] == N_TICKS
    # every resend was answered from the node's memory: the plant never advanced twice
    assert node["replies_repeated"] == st["retries"]
    # a lost cycle for every first answer the bus spoilt (and, on a loaded machine, for the
    # rare answer merely later than retry_s = 50 ms: at most 3 here)
    assert node["readbacks_spoilt"] <= st["recovered"] <= node["readbacks_spoilt"] + 3
    if kind == "drop":
        assert inj.stats["dropped"] > 0 and st["recovered"] > 0
    elif kind == "duplicate":
        assert st["duplicate"] == _readback_count(inj, "duplicated") > 0
        assert st["retries"] == 0
    elif kind == "reorder":
        assert inj.stats["reordered"] > 0 and st["retries"] == 0
    elif kind == "delay_jitter":
        assert inj.stats["delayed"] == inj.stats["frames"] and st["retries"] == 0
    elif kind == "corrupt_dlc":
        assert st["malformed"] == inj.stats["corrupt_dlc"] > 0
    elif kind == "corrupt_range":
        assert st["out_of_range"] == inj.stats["corrupt_range"] > 0
    elif kind == "error_frames":
        assert st["error_frames"] == inj.stats["error_frames"] > 0 and st["retries"] == 0


def test_short_bus_off_is_ridden_out(fault_rig, clean_rows) -> None:
    rig = fault_rig(
        faults=BusFaults(bus_off_after_frames=600, bus_off_s=0.15),
        retries=2,
        bus_off_recovery_s=1.0,
    )
    sink, res = rig.scan(N_TICKS)
    assert isinstance(res, ScanResult), res
    assert same_rows(sink.rows, clean_rows(N_TICKS))
    st = rig.stage.stats
    assert st["bus_off"] == 1 and st["recovered"] == 1 and st["lost"] == 0
    assert st["retries"] > 2  # resends during the bus-off do not spend the retry budget


# --------------------------------------------------------------------------------------
# faults that stop the scan safely: fail, one-line reason, every answered row recorded
# --------------------------------------------------------------------------------------
def _stopped_safely(sink, res, clean: np.ndarray, error: type, match: str) -> int:
    assert isinstance(res, error), res
    assert match in str(res)
    assert sink.exit_status == "fail" and "\n" not in sink.reason and match in sink.reason
    n = sink.rows.shape[0]
    assert 0 < n < clean.shape[0]
    assert same_rows(sink.rows, clean[:n])  # every answered row, and only those
    return n


def test_long_bus_off_faults_the_stage(fault_rig, clean_rows) -> None:
    rig = fault_rig(
        faults=BusFaults(bus_off_after_frames=600, bus_off_s=30.0),
        timeout_s=0.2,
        bus_off_recovery_s=0.3,
    )
    t0 = time.monotonic()
    sink, res = rig.scan(N_TICKS)
    assert time.monotonic() - t0 < 5.0
    _stopped_safely(sink, res, clean_rows(N_TICKS), InstrumentFault, "bus-off")
    assert "no recovery within 0.3 s" in str(res) and rig.stage.stats["bus_off"] == 1


def test_silent_node_times_out_and_the_stage_parks(fault_rig, clean_rows) -> None:
    rig = fault_rig(faults=BusFaults(silence_after_frames=600), timeout_s=0.3, retries=3)
    t0 = time.monotonic()
    sink, res = rig.scan(N_TICKS)
    assert time.monotonic() - t0 < 5.0  # one deadline, and a park that does not wait
    n = _stopped_safely(sink, res, clean_rows(N_TICKS), InstrumentTimeout, "3 resends")
    assert rig.stage.stats["lost"] == 1 and rig.stage.stats["retries"] == 3
    assert n == rig.stage.stats["readings"]
    deadline = time.monotonic() + 2.0  # the park command still reaches the (mute) node
    while not rig.node.parked and time.monotonic() < deadline:
        time.sleep(0.005)
    assert rig.node.parked


def test_restarted_node_faults_the_stage(fault_rig, clean_rows) -> None:
    rig = fault_rig(faults=BusFaults(restart_after_frames=600))
    sink, res = rig.scan(N_TICKS)
    _stopped_safely(sink, res, clean_rows(N_TICKS), InstrumentFault, "restarted")
    assert rig.node.stats["restarts"] == 1 and rig.stage.stats["node_restarts"] == 1
    assert rig.node.tick == 0  # the restarted node refused every later set-point
    # the operator's way back: a fresh enable on the fresh node
    rig.stage.enable("lockstep")
    rig.stage.step(60.0, -40.0)
    assert rig.node.tick == 1


def test_error_frames_beyond_the_budget_stop_the_scan(fault_rig, clean_rows) -> None:
    rig = fault_rig(faults=BusFaults(error_frame_p=1.0, seed=1), error_frame_budget=1, enable=False)
    deadline = time.monotonic() + 2.0  # the boot heartbeat (and its error frame) first
    while rig.node.stats["heartbeats"] == 0 and time.monotonic() < deadline:
        time.sleep(0.005)
    rig.stage.enable("lockstep")  # one error frame before each answer: within the budget
    sink, res = rig.scan(N_TICKS)  # two per step (one per read-back): beyond it
    assert isinstance(res, InstrumentError) and "CAN error frames" in str(res)
    assert sink.exit_status == "fail" and sink.rows.shape[0] == 0


def test_without_retries_a_lost_reply_is_a_timeout(fault_rig, clean_rows) -> None:
    rig = fault_rig(faults=BusFaults(drop_p=0.05, seed=3), retries=0, timeout_s=0.2)
    sink, res = rig.scan(N_TICKS)
    _stopped_safely(sink, res, clean_rows(N_TICKS), InstrumentTimeout, "0 resends")


def test_driver_options_are_validated(fault_rig) -> None:
    rig = fault_rig(enable=False)
    bus = rig.buses[1]
    for kwargs, field in (
        ({"retries": -1}, "retries"),
        ({"retries": 1.5}, "retries"),
        ({"retry_s": 0.0}, "retry_s"),
        ({"error_frame_budget": -2}, "error_frame_budget"),
        ({"bus_off_recovery_s": float("nan")}, "bus_off_recovery_s"),
    ):
        with pytest.raises(ConfigError, match=field):
            CanStage(bus, dt_s=1e-3, **kwargs)


# --------------------------------------------------------------------------------------
# the record: counters under /entry/instrument_end
# --------------------------------------------------------------------------------------
def test_lost_cycles_are_counted_in_the_record(tmp_path: Path, fault_rig, clean_rows) -> None:
    from spm_scan.engine.climb_config import ClimbConfig
    from spm_scan.engine.planners import ReactivePlanner
    from spm_scan.engine.runner import StopRules, run_scan
    from spm_scan.records.scan import ScanWriter, read_scan
    from tests.instruments.conftest import FAULT_CONTROLLER, FAULT_DT_S, FAULT_START_NM

    rig = fault_rig(faults=BusFaults(drop_p=0.01, duplicate_p=0.01, seed=21))
    path = tmp_path / "faulty.h5"
    writer = ScanWriter(
        path, config={}, instrument=rig.stage.describe()["transport"], sample={}, controller={}
    )
    planner = ReactivePlanner(
        ClimbConfig(start_nm=FAULT_START_NM, heading_rad=0.3, controller=FAULT_CONTROLLER)
    )
    run_scan(
        planner,
        rig.stage,
        StopRules(max_time_s=N_TICKS * FAULT_DT_S, stop_on_lock=False),
        step_nm=FAULT_CONTROLLER.speed_nm_s * FAULT_DT_S,
        sinks=(writer,),
    )
    rec = read_scan(path)
    clean = clean_rows(N_TICKS)
    assert rec.exit_status == "success" and rec.n_rows == N_TICKS
    np.testing.assert_array_equal(rec.columns["z_nm"], clean[:, 5])
    end = rec.extras["instrument_end"]
    assert end["recovered"] >= rig.node.stats["readbacks_spoilt"] > 0
    assert end["retries"] == rig.stage.stats["retries"] and end["lost"] == 0
    assert end["duplicate"] == rig.stage.stats["duplicate"] > 0


# --------------------------------------------------------------------------------------
# end to end: node in its own process, faults in the node and in the hub
# --------------------------------------------------------------------------------------
def test_faults_in_node_process_and_hub_rows_identical(tmp_path: Path) -> None:
    """The same climb over the hub with stage-sim in its own process, with and without faults
    (in the hub and in the node): the rows are identical, every fault recovered.  (Both
    runs settle the external node at the start the same way, so both draw the same noise;
    an in-process stage does not settle, tests/instruments/test_cross_process.py.)"""
    from instruments.factory import StageConfig
    from instruments.sim import PlantConfig
    from spm_scan.jobs.climb import ClimbSettings
    from spm_scan.jobs.scan import ScanJob, run_scan_job
    from spm_scan.records.scan import read_scan
    from spm_scan.sample.registry import dataset_path
    from tests.children import first_line, stop
    from tests.instruments.test_cross_process import READY_S, START

    hub_faults = BusFaults(
        drop_p=0.005,
        duplicate_p=0.005,
        reorder_p=0.005,
        delay_s=0.0001,
        corrupt_dlc_p=0.003,
        corrupt_range_p=0.003,
        error_frame_p=0.003,
        seed=5,
    )
    node_faults = ["--drop-p", "0.005", "--duplicate-p", "0.005", "--fault-seed", "9"]
    ticks = 800

    def run(faults: BusFaults | None, node_args: list[str], out: Path) -> tuple[Any, Any, Any]:
        with CanHub(faults=faults) as hub:
            cfg = {"host": "127.0.0.1", "port": hub.address[1]}
            node = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "spm_scan.cli",
                    "stage-sim",
                    str(dataset_path("pto_110_virgin.gsf")),
                    "--can-interface",
                    "socketcand",
                    "--can-config",
                    json.dumps(cfg),
                    "--start",
                    str(START[0]),
                    str(START[1]),
                    "--seed",
                    "3",
                    *node_args,
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            try:
                assert first_line(node, READY_S).startswith("node 1 ready on socketcand:vcan0")
                stage = StageConfig(
                    kind="can",
                    interface="socketcand",
                    bus_config=cfg,
                    timeout_s=5.0,
                    retries=20,
                    retry_s=0.05,
                    plant=PlantConfig.realistic(),
                )
                job = ScanJob(
                    sample=None,
                    start_nm=START,
                    climb=ClimbSettings(k1_rad_s=30.0, k2_s_nm=0.05, speed_nm_s=1000.0),
                    seed=3,
                    max_time_s=ticks * 1e-3,
                    stop_on_lock=False,
                    stage=stage,
                    out=str(out),
                )
                result, memory = run_scan_job(job, keep_rows=True)
            finally:
                stop(node)
            return result, memory, hub.stats

    r_f, m_f, hub_stats = run(hub_faults, node_faults, tmp_path / "f.h5")
    r_c, m_c, _ = run(None, [], tmp_path / "c.h5")
    assert r_f.exit_status == r_c.exit_status == "success" and r_f.samples == ticks
    assert m_f is not None and m_c is not None
    assert same_rows(m_f.rows, m_c.rows)  # identical to the fault-free run
    injected = hub_stats.faults_injected
    assert injected["dropped"] + injected["corrupt_dlc"] + injected["corrupt_range"] > 0
    end = read_scan(tmp_path / "f.h5").extras["instrument_end"]
    assert end["recovered"] > 0 and end["lost"] == 0
    assert end["readings"] == ticks + end["settle_setpoints"]
    assert 0 < end["error_frames"] <= injected["error_frames"]
