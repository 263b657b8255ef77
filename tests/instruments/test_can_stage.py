"""``CanStage`` against ``SimulatedStageNode`` over real python-can ``virtual`` buses.

Every test uses its own virtual channel; frames are injected by a third bus client on that
channel (never a mock of the bus); every wait is bounded.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import socket
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
import pytest

from instruments import protocol as proto
from instruments.bus import open_bus
from instruments.can import CanStage
from instruments.direct import DirectStage
from instruments.node import SimulatedStageNode, serve
from instruments.protocol import (
    Fault,
    FaultCode,
    FaultSource,
    HeightReadback,
    Mode,
    PositionReadback,
    Protocol,
    SetPoint,
    State,
)
from instruments.sim import PlantConfig
from instruments.stage import Stage
from spm_scan.base.errors import (
    ConfigError,
    InstrumentError,
    InstrumentFault,
    InstrumentTimeout,
    ProtocolError,
)
from spm_scan.sample.surface import RadialSurface

DT_S = 1e-4
TOL_NM = 0.001 + 1e-9  # one LSB of the protocol
SURFACE = RadialSurface("gaussian", amplitude_nm=8.0, width_nm=40.0, half_width_nm=300.0)
NOISY = PlantConfig(sensor_noise_nm=0.05, height_noise_nm=0.02)
REALISTIC = PlantConfig.realistic(hysteresis=True, creep=True)


def _path(n: int, *, grid: bool = True, r_nm: float = 120.0) -> list[tuple[float, float]]:
    """A wandering path over the sample; on the 1 pm grid unless ``grid`` is False."""
    pts = []
    for k in range(n):
        x = r_nm * math.cos(0.031 * k) + 7.3 * math.sin(0.17 * k)
        y = r_nm * math.sin(0.023 * k) + 3.1 * math.cos(0.11 * k)
        pts.append((proto.quantise_nm(x), proto.quantise_nm(y)) if grid else (x, y))
    return pts


def _assert_same(a, b, tol: float = TOL_NM) -> None:
    assert a.on_sample == b.on_sample, (a, b)
    assert abs(a.t_s - b.t_s) <= 1e-12 * max(1.0, abs(b.t_s)), (a, b)
    assert abs(a.x_nm - b.x_nm) <= tol, (a, b)
    assert abs(a.y_nm - b.y_nm) <= tol, (a, b)
    if b.on_sample:
        assert abs(a.z_nm - b.z_nm) <= tol, (a, b)
    else:
        assert math.isnan(a.z_nm) and math.isnan(b.z_nm)


@dataclass
class Rig:
    """A node thread, a CanStage and a third client ("injector") on one virtual channel."""

    channel: str
    node_bus: can.BusABC
    ctrl_bus: can.BusABC
    injector: can.BusABC
    node: SimulatedStageNode
    stage: CanStage
    protocol: Protocol = field(default_factory=lambda: Protocol(1))

    def inject(self, frame: Any) -> None:
        msg = frame if isinstance(frame, can.Message) else self.protocol.message(frame)
        self.injector.send(msg)


@pytest.fixture
def make_rig(request: pytest.FixtureRequest) -> Iterator[Callable[..., Rig]]:
    rigs: list[Rig] = []

    def factory(
        *,
        enable: bool = True,
        mode: str = "lockstep",
        plant: PlantConfig = NOISY,
        seed: int = 5,
        dt_s: float = DT_S,
        timeout_s: float = 0.5,
        heartbeat_s: float = 0.1,
        node_id: int = 1,
        can_log: Any = None,
        channel: str | None = None,
    ) -> Rig:
        channel = channel or f"{request.node.name}-{uuid.uuid4().hex}"
        node_bus = can.Bus(interface="virtual", channel=channel)
        ctrl_bus = can.Bus(interface="virtual", channel=channel)
        injector = can.Bus(interface="virtual", channel=channel)
        node = SimulatedStageNode(
            node_bus,
            SURFACE,
            node_id=node_id,
            dt_s=dt_s,
            plant=plant,
            seed=seed,
            mode=mode,
            heartbeat_s=heartbeat_s,
        ).start()
        stage = CanStage(ctrl_bus, node_id=node_id, dt_s=dt_s, timeout_s=timeout_s, can_log=can_log)
        rig = Rig(channel, node_bus, ctrl_bus, injector, node, stage, Protocol(node_id))
        rigs.append(rig)
        if enable:
            stage.enable(mode)
        return rig

    yield factory
    for rig in rigs:
        rig.stage.park()
        rig.node.stop()
        for bus in (rig.node_bus, rig.ctrl_bus, rig.injector):
            bus.shutdown()


# --------------------------------------------------------------------------------------
# readings
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("plant", [NOISY, REALISTIC], ids=["noisy", "realistic"])
def test_readings_match_direct_stage(make_rig, plant: PlantConfig) -> None:
    rig = make_rig(plant=plant, seed=11)
    direct = DirectStage(SURFACE, dt_s=DT_S, config=plant, seed=11)
    path = _path(600)  # > 256 steps: the counter wraps twice
    path[300:305] = [(1000.0, 0.0)] * 5  # off the sample and back
    for x, y in path:
        _assert_same(rig.stage.step(x, y), direct.step(x, y))
    stats = rig.stage.describe()["stats"]
    assert stats["readings"] == stats["setpoints"] == 600
    assert stats["lost"] == 0
    # a reading later than retry_s (timeout / (retries + 1): a loaded machine, the CI's qemu
    # guest beside it) makes the driver resend, and the node answers the same counter again:
    # every duplicate or stale read-back must come from a resend (a pair per resend)
    assert stats["stale"] + stats["duplicate"] <= 2 * stats["retries"]
    assert rig.node.tick == 600


def test_off_grid_setpoints_match_within_one_lsb(make_rig) -> None:
    rig = make_rig(plant=NOISY, seed=2)
    direct = DirectStage(SURFACE, dt_s=DT_S, config=NOISY, seed=2)
    for x, y in _path(200, grid=False):
        _assert_same(rig.stage.step(x, y), direct.step(x, y))


def test_off_sample_reading(make_rig) -> None:
    rig = make_rig()
    r = rig.stage.step(5000.0, 0.0)
    assert r.on_sample is False
    assert math.isnan(r.z_nm)
    assert math.isfinite(r.x_nm) and math.isfinite(r.y_nm)
    assert rig.stage.step(0.0, 0.0).on_sample is True


def test_stage_is_a_stage(make_rig) -> None:
    rig = make_rig()
    assert isinstance(rig.stage, Stage)
    assert rig.stage.dt_s == DT_S


# --------------------------------------------------------------------------------------
# stale, duplicate, foreign frames
# --------------------------------------------------------------------------------------
def test_stale_frames_are_discarded_and_counted(make_rig) -> None:
    rig = make_rig(seed=3)
    direct = DirectStage(SURFACE, dt_s=DT_S, config=NOISY, seed=3)
    path = _path(40)
    for x, y in path[:20]:
        _assert_same(rig.stage.step(x, y), direct.step(x, y))
    # frames echoing an old set-point (counter 15, five behind) with wrong values
    rig.inject(PositionReadback(99.0, 99.0, 15))
    rig.inject(HeightReadback(99.0, 15, 1, 7))
    rig.inject(PositionReadback(98.0, 98.0, 200))
    for x, y in path[20:]:
        _assert_same(rig.stage.step(x, y), direct.step(x, y))
    stats = rig.stage.describe()["stats"]
    assert stats["stale"] == 3
    assert stats["duplicate"] == stats["lost"] == 0


def test_duplicate_frames_are_discarded_and_counted(make_rig) -> None:
    rig = make_rig(seed=4)
    direct = DirectStage(SURFACE, dt_s=DT_S, config=NOISY, seed=4)
    path = _path(30)
    for x, y in path[:10]:
        _assert_same(rig.stage.step(x, y), direct.step(x, y))
    # a retransmission of the last read-backs (counter 10, already consumed)
    rig.inject(PositionReadback(55.0, 55.0, 10))
    rig.inject(HeightReadback(55.0, 10, 1, 10))
    for x, y in path[10:]:
        _assert_same(rig.stage.step(x, y), direct.step(x, y))
    stats = rig.stage.describe()["stats"]
    assert stats["duplicate"] == 2
    assert stats["stale"] == stats["lost"] == 0


def test_duplicates_within_one_step_keep_the_first(request: pytest.FixtureRequest) -> None:
    """A scripted responder answers each set-point with P, P (dup), P (stale), H."""
    channel = f"{request.node.name}-{uuid.uuid4().hex}"
    ctrl = can.Bus(interface="virtual", channel=channel)
    resp = can.Bus(interface="virtual", channel=channel)
    p = Protocol(1)
    stop = threading.Event()

    def responder() -> None:
        while not stop.is_set():
            msg = resp.recv(0.05)
            f = p.decode(msg) if msg is not None else None
            if isinstance(f, SetPoint):
                c = f.counter
                resp.send(p.message(PositionReadback(f.x_set_nm, f.y_set_nm, c)))
                resp.send(p.message(PositionReadback(-1.0, -1.0, c)))
                resp.send(p.message(PositionReadback(-2.0, -2.0, (c - 3) % 256)))
                resp.send(p.message(HeightReadback(f.x_set_nm / 10, c, 1, c)))

    th = threading.Thread(target=responder, daemon=True)
    th.start()
    stage = CanStage(ctrl, dt_s=DT_S, timeout_s=0.5)
    try:
        for k in range(5):
            r = stage.step(10.0 * k, 1.0)
            assert (r.x_nm, r.y_nm, r.z_nm) == (10.0 * k, 1.0, k * 1.0)
        stats = stage.describe()["stats"]
        assert stats["duplicate"] == 5
        assert stats["stale"] == 5
    finally:
        stop.set()
        th.join(2.0)
        ctrl.shutdown()
        resp.shutdown()


def test_frames_of_other_nodes_are_ignored(make_rig) -> None:
    rig = make_rig(seed=6)
    direct = DirectStage(SURFACE, dt_s=DT_S, config=NOISY, seed=6)
    other = Protocol(2)
    for k, (x, y) in enumerate(_path(20)):
        rig.injector.send(other.message(PositionReadback(1.0, 1.0, (k + 1) % 256)))
        rig.injector.send(other.message(Fault(FaultCode.INJECTED, 0, 2, 1, 2, 0)))
        _assert_same(rig.stage.step(x, y), direct.step(x, y))
    assert rig.stage.describe()["stats"]["foreign"] >= 20


# --------------------------------------------------------------------------------------
# timeouts, faults, error frames
# --------------------------------------------------------------------------------------
def test_node_stopped_mid_scan_times_out_within_the_budget(make_rig) -> None:
    rig = make_rig(timeout_s=0.2)
    for x, y in _path(50):
        rig.stage.step(x, y)
    rig.node.stop()
    t = time.monotonic()
    with pytest.raises(InstrumentTimeout) as info:
        rig.stage.step(1.0, 1.0)
    elapsed = time.monotonic() - t
    assert 0.2 <= elapsed < 0.2 + 0.15
    text = str(info.value)
    assert "node 1" in text and "counter 51" in text and "0.2 s" in text
    assert isinstance(info.value, TimeoutError)
    assert rig.stage.describe()["stats"]["lost"] == 1
    t = time.monotonic()
    rig.stage.park()  # the node is silent: park logs and returns
    assert time.monotonic() - t < 0.2 + 0.15


def test_timeout_then_late_frames_are_stale(make_rig) -> None:
    rig = make_rig(timeout_s=0.2)
    rig.stage.step(0.0, 0.0)
    rig.node.stop()
    with pytest.raises(InstrumentTimeout):
        rig.stage.step(1.0, 1.0)  # counter 2 lost
    # late answers for counter 2: two injected, then the node's own when it comes back (its
    # receive queue still holds set-point 2, sent once and resent 3 times: executed once,
    # answered 4 times), then the answer to counter 3
    rig.inject(PositionReadback(1.0, 1.0, 2))
    rig.inject(HeightReadback(1.0, 2, 1, 2))
    rig.node.start()
    r = rig.stage.step(2.0, 2.0)
    assert abs(r.x_nm - 2.0) < 0.5
    stats = rig.stage.describe()["stats"]
    assert stats["retries"] == 3 and rig.node.stats["replies_repeated"] == 3
    assert rig.node.tick == 3  # counters 1, 2, 3: the repeats did not advance the plant
    assert stats["stale"] == 2 + 2 * 4 and stats["lost"] == 1 and stats["duplicate"] == 0


def test_fault_frame_raises_instrument_fault(make_rig) -> None:
    rig = make_rig()
    rig.stage.step(0.0, 0.0)
    rig.inject(Fault(FaultCode.PLANT, 0, int(State.FAULT), 1, int(FaultSource.NODE), -42))
    with pytest.raises(InstrumentFault) as info:
        rig.stage.step(1.0, 1.0)
    text = str(info.value)
    assert "plant" in text and "code 8" in text and "detail -42" in text
    assert info.value.code == FaultCode.PLANT
    assert info.value.detail == -42
    # the injected frame was only a frame: the node still answers (its late answer is stale)
    r = rig.stage.step(2.0, 2.0)
    assert r.on_sample
    assert rig.stage.describe()["stats"]["stale"] == 2


def test_latched_node_fault_needs_reset(make_rig) -> None:
    rig = make_rig()
    rig.stage.step(0.0, 0.0)
    rig.node.inject_fault(FaultCode.INJECTED, 7)
    deadline = time.monotonic() + 2.0
    while rig.node.state is not State.FAULT and time.monotonic() < deadline:
        time.sleep(0.005)
    assert rig.node.state is State.FAULT
    with pytest.raises(InstrumentFault, match="injected"):
        rig.stage.step(1.0, 1.0)
    with pytest.raises(InstrumentFault, match="fault_active"):
        rig.stage.step(1.0, 1.0)
    with pytest.raises(InstrumentFault, match="fault_active"):
        rig.stage.enable()
    st = rig.stage.reset()
    assert st.state == State.DISABLED and st.fault_code == 0
    rig.stage.enable()
    assert rig.stage.step(1.0, 1.0).on_sample


def test_error_frames_beyond_the_budget_raise_instrument_error(make_rig) -> None:
    rig = make_rig()
    rig.stage.step(0.0, 0.0)
    rig.injector.send(can.Message(is_error_frame=True, arbitration_id=0, dlc=0))
    rig.stage.step(1.0, 1.0)  # one error frame: counted, within the budget (8)
    assert rig.stage.describe()["stats"]["error_frames"] == 1
    for _ in range(9):
        rig.injector.send(can.Message(is_error_frame=True, arbitration_id=0, dlc=0))
    with pytest.raises(InstrumentError, match=r"9 CAN error frames .*budget 8") as info:
        rig.stage.step(1.0, 1.0)
    assert type(info.value) is InstrumentError
    assert rig.stage.describe()["stats"]["error_frames"] == 10


def test_malformed_readback_is_counted_and_treated_as_lost(make_rig) -> None:
    rig = make_rig(timeout_s=0.2)
    rig.stage.step(0.0, 0.0)
    fid = rig.protocol.ids[PositionReadback]
    rig.injector.send(can.Message(arbitration_id=fid, data=b"\x01\x02", is_extended_id=False))
    rig.stage.step(1.0, 1.0)  # the node's own answer follows: the step completes
    assert rig.stage.describe()["stats"]["malformed"] == 1
    rig.node.stop()  # now the malformed frame is the only answer: ProtocolError, not a timeout
    rig.injector.send(can.Message(arbitration_id=fid, data=b"\x01\x02", is_extended_id=False))
    with pytest.raises(ProtocolError, match="PositionReadback: expected 8 data bytes"):
        rig.stage.step(2.0, 2.0)


def test_setpoints_while_disabled_raise_instrument_fault(make_rig) -> None:
    rig = make_rig(enable=False)
    with pytest.raises(InstrumentFault, match="not_enabled") as info:
        rig.stage.step(0.0, 0.0)
    assert info.value.code == FaultCode.NOT_ENABLED
    assert rig.node.stats["readbacks"] == 0
    rig.stage.enable()
    rig.stage.step(0.0, 0.0)
    rig.stage.park()
    with pytest.raises(InstrumentFault, match="not_enabled"):
        rig.stage.step(0.0, 0.0)
    assert rig.node.stats["readbacks"] == 1


def test_out_of_range_setpoint_is_a_protocol_error_and_sends_nothing(make_rig) -> None:
    rig = make_rig()
    with pytest.raises(ProtocolError, match=r"SetPoint\.x_set_nm: value 200000\.0"):
        rig.stage.step(200_000.0, 0.0)
    with pytest.raises(ProtocolError, match=r"SetPoint\.y_set_nm: value nan"):
        rig.stage.step(0.0, math.nan)
    r = rig.stage.step(0.0, 0.0)
    assert r.t_s == pytest.approx(DT_S)
    assert rig.node.stats["setpoints"] == 1


# --------------------------------------------------------------------------------------
# park, describe, logs
# --------------------------------------------------------------------------------------
def test_park_is_idempotent_and_parks_the_node(make_rig) -> None:
    rig = make_rig()
    rig.stage.step(0.0, 0.0)
    rig.stage.park()
    rig.stage.park()
    assert rig.node.parked and rig.node.state is State.DISABLED
    st = rig.stage.describe()["last_status"]
    assert st["parked"] is True and st["state"] == "disabled"


def test_park_on_a_dead_bus_does_not_raise(make_rig, caplog: pytest.LogCaptureFixture) -> None:
    rig = make_rig()
    rig.stage.step(0.0, 0.0)
    rig.ctrl_bus.shutdown()
    with caplog.at_level(logging.WARNING, logger="instruments.can"):
        t = time.monotonic()
        rig.stage.park()
        rig.stage.park()
        assert time.monotonic() - t < 0.5
    assert any("park incomplete" in r.getMessage() for r in caplog.records)
    with pytest.raises(InstrumentError, match="cannot send"):
        rig.stage.step(0.0, 0.0)


def test_describe_is_json(make_rig) -> None:
    rig = make_rig()
    rig.stage.step(0.0, 0.0)
    d = json.loads(json.dumps(rig.stage.describe()))
    assert d["stage"] == "can"
    assert d["transport"]["interface"] == "virtual"
    assert rig.channel in d["transport"]["channel_info"]
    assert d["node_id"] == 1 and d["dt_s"] == DT_S
    assert {"stale", "duplicate", "lost"} <= set(d["stats"])
    assert d["last_status"]["state"] == "enabled"
    assert d["protocol"]["frame_ids"]["SetPoint"] == 0x301
    assert json.dumps(rig.node.describe())


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
def test_can_log_records_every_frame(make_rig, tmp_path, suffix: str) -> None:
    path = tmp_path / f"traffic{suffix}"
    rig = make_rig(can_log=path)
    n = 25
    for x, y in _path(n):
        rig.stage.step(x, y)
    rig.stage.park()  # closes the log
    msgs = list(can.LogReader(path))
    ids = [m.arbitration_id for m in msgs if not m.is_error_frame]
    ids_of = rig.protocol.ids
    assert ids.count(ids_of[SetPoint]) == n
    assert ids.count(ids_of[PositionReadback]) == n
    assert ids.count(ids_of[HeightReadback]) == n
    assert ids.count(ids_of[proto.Command]) == 4  # set_mode, enable, park, disable
    assert ids.count(ids_of[proto.Status]) >= 4  # the answers, plus heartbeats
    if suffix != ".log":  # the canutils format has no direction
        sent = {m.arbitration_id for m in msgs if not m.is_rx}
        assert sent == {ids_of[SetPoint], ids_of[proto.Command]}
    p = Protocol(1)
    setpoints = [p.decode(m) for m in msgs if m.arbitration_id == ids_of[SetPoint]]
    assert [s.x_set_nm for s in setpoints] == [x for x, _ in _path(n)]


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
def test_can_log_on_a_bus_named_with_a_large_number(make_rig, tmp_path, suffix: str) -> None:
    """python-can's writers take a channel number from the digits a channel's name ends with
    (BLF: 16 bits); a virtual bus whose random name ended in "87278" failed the step in
    struct.pack (seen in test_can_log_records_every_frame[.blf], 1 run in ~20)."""
    path = tmp_path / f"traffic{suffix}"
    rig = make_rig(can_log=path, channel=f"spm-scan-{uuid.uuid4().hex[:6]}87278")
    for x, y in _path(5):
        rig.stage.step(x, y)
    rig.stage.park()
    ids = [m.arbitration_id for m in can.LogReader(path)]
    assert ids.count(rig.protocol.ids[SetPoint]) == 5


def test_bad_can_log_suffix_is_a_config_error(request, tmp_path) -> None:
    bus = can.Bus(interface="virtual", channel=f"{request.node.name}-{uuid.uuid4().hex}")
    try:
        with pytest.raises(ConfigError, match="can_log"):
            CanStage(bus, dt_s=DT_S, can_log=tmp_path / "x.unknown")
    finally:
        bus.shutdown()


# --------------------------------------------------------------------------------------
# modes, handshake
# --------------------------------------------------------------------------------------
def test_realtime_mode_follows_the_latest_setpoint(make_rig) -> None:
    rig = make_rig(mode="realtime", plant=PlantConfig(), dt_s=1e-3, heartbeat_s=0.05)
    assert rig.node.mode is Mode.REALTIME
    last_t = 0.0
    for x, y in _path(40):
        r = rig.stage.step(x, y)
        # the ideal plant executes the set-point in the first period after it arrives
        assert (r.x_nm, r.y_nm) == (x, y)
        assert r.t_s > last_t
        last_t = r.t_s
    # the node's own clock drives the ticks: roughly wall time, not one per set-point
    time.sleep(0.05)
    r = rig.stage.step(0.0, 0.0)
    assert r.t_s - last_t >= 0.03
    assert rig.stage.describe()["stats"]["lost"] == 0


def test_enable_switches_mode(make_rig) -> None:
    rig = make_rig(mode="lockstep")
    rig.stage.step(0.0, 0.0)
    st = rig.stage.enable("realtime")
    assert st.mode == Mode.REALTIME and st.state == State.ENABLED
    assert rig.node.mode is Mode.REALTIME
    rig.stage.step(1.0, 1.0)
    rig.stage.enable("lockstep")
    assert rig.node.mode is Mode.LOCKSTEP


def test_enable_without_a_node_times_out(request) -> None:
    bus = can.Bus(interface="virtual", channel=f"{request.node.name}-{uuid.uuid4().hex}")
    try:
        stage = CanStage(bus, dt_s=DT_S, timeout_s=0.1)
        t = time.monotonic()
        with pytest.raises(InstrumentTimeout, match="enable"):
            stage.enable()
        assert time.monotonic() - t < 0.3
    finally:
        bus.shutdown()


def test_heartbeats_are_tracked(make_rig) -> None:
    rig = make_rig(heartbeat_s=0.02)
    time.sleep(0.1)
    rig.stage.step(0.0, 0.0)
    stats = rig.stage.describe()["stats"]
    assert stats["heartbeats"] >= 4
    assert stats["heartbeats_missed"] == 0
    assert rig.stage.heartbeat_age_s is not None and rig.stage.heartbeat_age_s < 0.1


def test_two_nodes_share_a_bus(request) -> None:
    channel = f"{request.node.name}-{uuid.uuid4().hex}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(4)]
    nodes = [
        SimulatedStageNode(buses[i], SURFACE, node_id=i + 1, dt_s=DT_S, plant=NOISY, seed=i)
        for i in range(2)
    ]
    stages = [CanStage(buses[2 + i], node_id=i + 1, dt_s=DT_S) for i in range(2)]
    directs = [DirectStage(SURFACE, dt_s=DT_S, config=NOISY, seed=i) for i in range(2)]
    try:
        for n in nodes:
            n.start()
        for s in stages:
            s.enable()
        for x, y in _path(50):
            for s, d in zip(stages, directs, strict=True):
                _assert_same(s.step(x, y), d.step(x, y))
        for s in stages:
            assert s.describe()["stats"]["foreign"] > 0
    finally:
        for s in stages:
            s.park()
        for n in nodes:
            n.stop()
        for b in buses:
            b.shutdown()


# --------------------------------------------------------------------------------------
# opening buses, serve
# --------------------------------------------------------------------------------------
def test_open_bus_virtual_and_owned_stage(request) -> None:
    channel = f"{request.node.name}-{uuid.uuid4().hex}"
    node_bus = open_bus("virtual", channel, {"receive_own_messages": False})
    node = SimulatedStageNode(node_bus, SURFACE, dt_s=DT_S).start()
    try:
        with CanStage.open("virtual", channel, None, dt_s=DT_S) as stage:
            stage.enable()
            assert stage.step(0.0, 0.0).on_sample
        assert node.parked
        with pytest.raises(InstrumentError):
            stage.step(0.0, 0.0)  # the owned bus is shut down
    finally:
        node.stop()
        node_bus.shutdown()


def test_open_bus_errors_are_instrument_errors() -> None:
    with pytest.raises(InstrumentError, match="not available"):
        open_bus("no-such-interface", "x", None)
    with pytest.raises(ConfigError, match="interface"):
        open_bus("", None, None)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again below: nothing listens there
    t = time.monotonic()
    with pytest.raises(InstrumentError, match="unreachable"):
        open_bus("socketcand", "can0", {"host": "127.0.0.1", "port": port})
    assert time.monotonic() - t < 3.0
    with pytest.raises(ConfigError, match="host"):
        open_bus("socketcand", "can0", {})


def test_open_bus_socketcan_without_kernel_support() -> None:
    try:
        bus = open_bus("socketcan", "vcan-spm-missing", None)
    except InstrumentError as exc:
        assert "socketcan:vcan-spm-missing" in str(exc)
    else:  # pragma: no cover - a host with that interface
        bus.shutdown()
        pytest.skip("this host has an interface named vcan-spm-missing")


def test_bad_construction_arguments(request) -> None:
    bus = can.Bus(interface="virtual", channel=f"{request.node.name}-{uuid.uuid4().hex}")
    try:
        with pytest.raises(ConfigError, match="dt_s"):
            CanStage(bus, dt_s=0.0)
        with pytest.raises(ConfigError, match="timeout_s"):
            CanStage(bus, dt_s=DT_S, timeout_s=-1)
        with pytest.raises(ConfigError, match="node_id"):
            CanStage(bus, dt_s=DT_S, node_id=0)
        with pytest.raises(ConfigError, match="bus"):
            CanStage("vcan0", dt_s=DT_S)  # type: ignore[arg-type]
        with pytest.raises(ConfigError, match="mode"):
            SimulatedStageNode(bus, SURFACE, dt_s=DT_S, mode="turbo")
        with pytest.raises(ConfigError, match="heartbeat_s"):
            SimulatedStageNode(bus, SURFACE, dt_s=DT_S, heartbeat_s=0)
        node = SimulatedStageNode(bus, SURFACE, dt_s=DT_S)
        with pytest.raises(ConfigError, match="code"):
            node.inject_fault(256)
        with pytest.raises(ConfigError, match="detail"):
            node.inject_fault(9, 2**31)
    finally:
        bus.shutdown()


@pytest.mark.skipif(not hasattr(signal, "SIGTERM"), reason="needs SIGTERM")
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_serve_answers_and_returns_on_sigterm(request, sig: str) -> None:
    """SIGTERM and Ctrl-C alike: a clean stop, which serve reports (``stopped_by``)."""
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("serve installs its SIGTERM handler only in the main thread")
    channel = f"{request.node.name}-{uuid.uuid4().hex}"
    node_bus = can.Bus(interface="virtual", channel=channel)
    ctrl_bus = can.Bus(interface="virtual", channel=channel)
    result: dict[str, Any] = {}
    ready = threading.Event()

    def controller() -> None:
        stage = CanStage(ctrl_bus, dt_s=DT_S, timeout_s=2.0)
        try:
            # building the node compiles its plant: 20+ s cold on a loaded machine
            assert ready.wait(180.0), "the node was not built within 180 s"
            stage.enable()
            result["readings"] = [stage.step(float(k), 0.0) for k in range(10)]
            stage.park()
        except BaseException as exc:  # reported by the main thread
            result["error"] = exc
        finally:
            os.kill(os.getpid(), getattr(signal, sig))

    before = (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT))
    th = threading.Thread(target=controller, daemon=True)
    th.start()
    try:
        out = serve(node_bus, SURFACE, dt_s=DT_S, seed=1, on_ready=lambda node: ready.set())
    finally:
        th.join(5.0)
        node_bus.shutdown()
        ctrl_bus.shutdown()
    assert "error" not in result, result.get("error")
    assert len(result["readings"]) == 10
    assert out["stats"]["setpoints"] == 10
    assert out["stopped_by"] == sig
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_serve_ends_with_one_error_when_the_hub_goes_away(
    request, caplog: pytest.LogCaptureFixture
) -> None:
    """The hub stops under a serving node: one InstrumentError, "lost the bus", bounded."""
    from instruments.hub import CanHub

    caplog.set_level(logging.WARNING)
    hub = CanHub()
    port = hub.start_in_thread()
    node_bus = open_bus("socketcand", "vcan0", {"host": "127.0.0.1", "port": port})
    nodes: list[SimulatedStageNode] = []
    outcome: list[BaseException | dict[str, Any]] = []
    stopped: list[float] = []

    def kill_hub_soon(node: SimulatedStageNode) -> None:
        nodes.append(node)

        def later() -> None:
            time.sleep(0.3)
            stopped.append(time.monotonic())
            hub.stop()

        threading.Thread(target=later, daemon=True).start()

    def run() -> None:  # in a thread, so that a node that never notices cannot hang the run
        try:
            outcome.append(
                serve(node_bus, SURFACE, dt_s=DT_S, on_ready=kill_hub_soon, heartbeat_s=0.05)
            )
        except BaseException as exc:
            outcome.append(exc)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        th.join(180.0)  # building the node compiles its plant: 20+ s cold
        if th.is_alive():
            for n in nodes:
                n.stop()
            th.join(10.0)
            pytest.fail(f"serve still running after the hub stopped: {outcome}")
        elapsed = time.monotonic() - stopped[0]
    finally:
        hub.stop()
        node_bus.shutdown()
    assert len(outcome) == 1 and isinstance(outcome[0], InstrumentError), outcome
    msg = str(outcome[0])
    print(f"serve ended {elapsed:.3f} s after the hub stopped: {msg}")
    assert msg.startswith("lost the bus (") and "node 1 stopped after" in msg, msg
    assert "\n" not in msg and "Traceback" not in msg, msg
    assert elapsed < 10.0  # a few heartbeats, never an endless loop on a dead socket
    # nothing above INFO from the node or python-can: the error says it once
    loud = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert loud == [], [r.getMessage()[:200] for r in loud]


def test_seeded_nodes_are_reproducible(make_rig) -> None:
    a = make_rig(seed=9)
    b = make_rig(seed=9)
    ra = [a.stage.step(x, y) for x, y in _path(50)]
    rb = [b.stage.step(x, y) for x, y in _path(50)]
    assert ra == rb
    assert np.isfinite([r.z_nm for r in ra]).all()
