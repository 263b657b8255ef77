"""SocketCAN for real: the driver and ``spm-scan stage-sim`` on a kernel ``vcan0``.

Where the host has a ``vcan0`` these run natively (README, "On a real Linux host with
SocketCAN").  Where its kernel has no CAN, ``tests/vm/plugin.py`` runs them once per session
inside a qemu guest that has one, and reports each result here; without qemu they skip, in
one line (docs/socketcan.md).

The tests share one ``spm-scan stage-sim`` process (module scope): a fresh Python process
costs ~4 s natively but 1.5-3.5 minutes under qemu's software emulation.  They run in file
order: the contract needs the node fresh (first), the kill test kills it (last user).

What vcan cannot do (no controller: no bitrate, error counters, error-passive or real bus-off
state, no arbitration or ACK): error frames here are injected by a process, as the kernel
carries them to sockets that asked for them (CAN_RAW_ERR_FILTER); what the kernel itself
reports on vcan is a link going down (ENETDOWN), tested last.
"""

from __future__ import annotations

import collections
import functools
import itertools
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import can
import cantools
import numpy as np
import pytest

from instruments.bus import open_bus
from instruments.can import CanStage
from instruments.direct import DirectStage
from instruments.factory import fit_travel
from instruments.faults import CAN_ERR_BUSOFF, CAN_ERR_PROT
from instruments.node import SimulatedStageNode
from instruments.protocol import BASE_IDS, Command, quantise_nm
from instruments.sim import scanner_for
from instruments.stage import Stage
from spm_scan.base.errors import InstrumentError
from spm_scan.records.scan import read_scan
from spm_scan.sample.spec import SampleSpec, load_sample
from tests.children import first_line
from tests.instruments.test_stage_contract import _close, _setpoints

pytestmark = pytest.mark.socketcan

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "spm_scan.cli"]
DBC = ROOT / "instruments" / "spm_stage.dbc"
CHANNEL = "vcan0"
#: inside the qemu guest of tests/vm (software emulation: Python runs ~25x slower)
IN_VM = os.environ.get("SPM_SCAN_IN_VM") == "1"
#: the environment of the CLI processes: this tree's code first, as for stage-sim (run in ROOT),
#: whatever an installed or editable copy elsewhere holds (the scans run in a temporary folder)
CLI_ENV = {
    **os.environ,
    "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])),
}
#: deadline for a fresh spm-scan process to be ready, s (measured: ~4 s natively, <= 4 min in TCG)
PROCESS_S = 600.0 if IN_VM else 60.0

# The README's commands ("On a real Linux host with SocketCAN"), word for word.
SAMPLE = "pto-particles"  # the registry name, as the README gives it
README_STAGE_SIM = ["stage-sim", SAMPLE, "--can-interface", "socketcan", "--can-channel", "vcan0"]
README_CANDUMP = ["candump", "-l", "vcan0,0:0,#FFFFFFFF"]
README_SCAN = [
    "scan",
    "--stage",
    "can",
    "--can-interface",
    "socketcan",
    "--can-channel",
    "vcan0",
    "--start",
    "9600",
    "4132",
    "--k1",
    "30",
    "--k2",
    "0.05",
    "--can-log",
    "traffic.asc",
    "--out",
    "climb.h5",
]
START = (9600.0, 4132.0)  # 1.1 px from the tallest particle: a short climb (~2,000 ticks)
DT_S = 1e-3  # stage-sim's default control period


@functools.cache
def stage_sim_sample():
    """(topography, surface) exactly as ``stage-sim SAMPLE`` builds them (its default: no
    preparation, the file is the sample)."""
    return load_sample(SampleSpec(path=SAMPLE))


class Node:
    """``spm-scan stage-sim`` started with the README's arguments, in its own process."""

    def __init__(self) -> None:
        self.stderr = tempfile.TemporaryFile("w+")  # a file: a pipe nobody reads could fill
        self.proc = subprocess.Popen(
            [*CLI, *README_STAGE_SIM],
            cwd=ROOT,
            env=CLI_ENV,
            stdout=subprocess.PIPE,
            stderr=self.stderr,
            text=True,
        )
        self.ready_line: str | None = None
        self.t0 = time.monotonic()

    def wait_ready(self) -> str:
        """Its first stdout line (``node 1 ready on ...``), within PROCESS_S."""
        if self.ready_line is None:
            self.ready_line = first_line(self.proc, PROCESS_S - (time.monotonic() - self.t0))
            print(f"stage-sim ready after {time.monotonic() - self.t0:.1f} s")
        if self.proc.poll() is not None:
            pytest.fail(f"stage-sim is not running (exit {self.proc.returncode})")
        return self.ready_line

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.stderr.seek(0)
        err = self.stderr.read()
        self.stderr.close()
        if err.strip():
            print(f"stage-sim (exit {self.proc.returncode}) said on stderr:\n{err}")


@pytest.fixture(scope="module")
def vcan0() -> str:
    """vcan0 is there and up (the VM's /init made it; natively: the README's ip commands)."""
    try:
        open_bus("socketcan", CHANNEL, {}).shutdown()
    except InstrumentError as exc:
        if IN_VM:
            raise
        pytest.skip(f"no SocketCAN {CHANNEL} here ({exc}); README: sudo ip link add ...")
    return CHANNEL


@pytest.fixture(scope="module")
def stage_sim(vcan0: str) -> Iterator[Node]:
    """The README's stage-sim on vcan0, started now, awaited by each test when it needs it."""
    node = Node()
    yield node
    node.stop()


# ---------------------------------------------------------------------------------------------
# 1. the Stage contract, over the kernel, against a node in another process
# ---------------------------------------------------------------------------------------------
def test_stage_contract_over_vcan0(stage_sim: Node) -> None:
    """tests/instruments/test_stage_contract.py's checks for CanStage on socketcan vcan0 with
    the README's stage-sim: equal readings to DirectStage built from the same sample, plant,
    seed and start (stage-sim's defaults), within the protocol's 1 pm."""
    topo, surface = stage_sim_sample()
    x0, x1, y0, y1 = topo.extent_nm
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)  # stage-sim's default start
    path = [(quantise_nm(cx + dx), quantise_nm(cy + dy)) for dx, dy in _setpoints(300)]
    path[150:165] = [(quantise_nm(x1 + 500.0), quantise_nm(cy))] * 15  # off the sample, back
    plant = fit_travel(scanner_for(topo), surface.bounds_nm)  # as stage-sim does (--plant auto)
    reference = DirectStage(surface, dt_s=DT_S, config=plant, seed=0, start_nm=(cx, cy))
    want = [reference.step(x, y) for x, y in path]  # while the node starts up

    assert stage_sim.wait_ready().startswith("node 1 ready on socketcan:vcan0"), (
        stage_sim.ready_line
    )
    bus = open_bus("socketcan", CHANNEL, {})
    stage = CanStage(bus, dt_s=DT_S, timeout_s=2.0)
    try:
        stage.enable("lockstep")
        assert isinstance(stage, Stage) and stage.dt_s == DT_S
        got = [stage.step(x, y) for x, y in path]
        described = json.loads(json.dumps(stage.describe()))
        stage.park()
        stage.park()  # idempotent
    finally:
        stage.close()
        bus.shutdown()
    for k, (g, w) in enumerate(zip(got, want, strict=True)):
        assert _close(g, w), (k, g, w)
    assert all(b.t_s > a.t_s for a, b in itertools.pairwise(got))
    on = [r for r in got if r.on_sample]
    assert len(on) > 250
    assert all(math.isfinite(v) for r in on for v in (r.t_s, r.x_nm, r.y_nm, r.z_nm))
    off = [r for r in got[150:190] if not r.on_sample]
    assert off and all(math.isnan(r.z_nm) and math.isfinite(r.x_nm) for r in off)
    assert described["dt_s"] == DT_S and described["stage"] == "can"
    assert described["transport"]["interface"] == "socketcan"
    assert described["stats"]["lost"] == 0


# ---------------------------------------------------------------------------------------------
# 2. the README's scan, logged by candump, decoded with the DBC
# ---------------------------------------------------------------------------------------------
def read_candump(path: Path) -> list[tuple[float, int, bytes, bool]]:
    """``candump -l`` lines ``(t) vcan0 ID#DATA`` -> (t, id, data, is_error_frame).

    python-can's reader of this format only recognises bus-error error frames, so parsed here.
    """
    out = []
    for line in path.read_text().splitlines():
        stamp, _iface, frame = line.split()
        ident, _, data = frame.partition("#")
        can_id = int(ident, 16)
        is_error = len(ident) == 8 and bool(can_id & 0x20000000)
        out.append((float(stamp.strip("()")), can_id & 0x1FFFFFFF, bytes.fromhex(data), is_error))
    return out


def test_readme_scan_over_vcan0_decodes_with_the_dbc(stage_sim: Node, tmp_path: Path) -> None:
    """The README's stage-sim + candump + scan: the scan locks, and every frame the kernel
    carried decodes with the DBC into exactly the readings the record holds."""
    if shutil.which("candump") is None:
        pytest.fail("candump (can-utils) is missing; apt-get install can-utils")
    stage_sim.wait_ready()
    dump = subprocess.Popen(README_CANDUMP, cwd=tmp_path, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not list(tmp_path.glob("candump-*.log")) and time.monotonic() < deadline:
            time.sleep(0.05)  # candump opens its log once its socket is bound
        t0 = time.monotonic()
        scan = subprocess.run(
            [*CLI, *README_SCAN],
            cwd=tmp_path,
            env=CLI_ENV,
            capture_output=True,
            text=True,
            timeout=PROCESS_S + 300,
        )
        print(f"scan took {time.monotonic() - t0:.1f} s: {scan.stdout.strip()}")
        time.sleep(0.5)  # candump receives the last heartbeats
    finally:
        dump.send_signal(signal.SIGINT)  # candump closes its log on SIGINT
        dump.wait(timeout=10)
    (log,) = tmp_path.glob("candump-*.log")
    frames = read_candump(log)
    assert scan.returncode == 0, scan.stderr + _first_frames(frames)
    assert scan.stdout.startswith("success: locked on"), scan.stdout
    rec = read_scan(tmp_path / "climb.h5")
    assert rec.exit_status == "success" and rec.lock is not None
    assert rec.instrument["transport"] == "socketcan"
    end = rec.extras["instrument_end"]
    n = rec.n_committed
    print(f"{n} steps; driver statistics {end}")
    # the driver first settles the external node at the start (instruments.stage), unrecorded
    settle = end["settle_setpoints"]
    assert end["setpoints"] == end["readings"] == n + settle and end["lost"] == 0, end

    assert not any(err for *_, err in frames)  # a healthy vcan carries no error frames
    db = cantools.database.load_file(DBC)
    assert isinstance(db, cantools.database.can.Database)
    decoded: dict[str, list[dict[str, Any]]] = collections.defaultdict(list)
    for _t, can_id, data, _err in frames:
        msg = db.get_message_by_frame_id(can_id & 0x780)  # base id; node id in the low 7 bits
        assert can_id & 0x7F == 1 and len(data) == msg.length, (hex(can_id), data)
        # CANopen's reading of the id (a PDO of node 1, its direction the DBC sender's)
        assert msg.dbc.attributes["CANopenPDO"].value[0] == (
            "T" if msg.senders == ["StageNode"] else "R"
        )
        decoded[msg.name].append(cast("dict[str, Any]", msg.decode(data, decode_choices=False)))
    # every set-point was answered by one position and one height read-back, in order
    sp, pos, hgt = decoded["SetPoint"], decoded["PositionReadback"], decoded["HeightReadback"]
    resent = end.get("retries", 0)
    assert len(sp) == n + settle + resent, (len(sp), n, settle, resent)
    assert len(pos) == len(hgt) >= n + settle
    pos = _dedupe(pos)
    hgt = _dedupe(hgt)
    assert len(pos) == len(hgt) == n + settle
    pos, hgt = pos[settle:], hgt[settle:]  # the recorded run starts after the settle
    assert [p["counter"] for p in pos] == [h["counter"] for h in hgt]
    assert decoded["Command"] and decoded["Status"]
    # the read-backs the kernel carried are the record's rows, to the protocol's 1 pm
    cols = rec.columns
    np.testing.assert_allclose([p["x_nm"] for p in pos], cols["x_nm"], atol=1e-6)
    np.testing.assert_allclose([p["y_nm"] for p in pos], cols["y_nm"], atol=1e-6)
    on = np.array([h["on_sample"] == 1 for h in hgt])
    z = np.where(on, [h["z_nm"] for h in hgt], np.nan)  # the record holds NaN off the sample
    np.testing.assert_allclose(z, cols["z_nm"], atol=1e-6, equal_nan=True)
    # the driver's own log (--can-log) saw the same frames as candump, a third socket
    mine = collections.Counter(
        (m.arbitration_id, bytes(m.data)) for m in can.LogReader(tmp_path / "traffic.asc")
    )
    seen = collections.Counter((i, d) for _t, i, d, _e in frames)
    assert mine and not (mine - seen), mine - seen


def _first_frames(frames: list[tuple[float, int, bytes, bool]], n: int = 40) -> str:
    """The scan's first frames as candump saw them (from its first Command), for a failure."""
    first = next((k for k, f in enumerate(frames) if f[1] & 0x780 == BASE_IDS[Command]), 0)
    t0 = frames[first][0] if frames else 0.0
    lines = [f"{t - t0:9.4f} {i:03X}#{d.hex()}" for t, i, d, _e in frames[first : first + n]]
    return "\ncandump, from the scan's first command:\n" + "\n".join(lines)


def _dedupe(readbacks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Drop a read-back repeating the previous one's counter (the answer to a resend)."""
    out: list[dict[str, Any]] = []
    for r in readbacks:
        if out and out[-1]["counter"] == r["counter"]:
            continue
        out.append(r)
    return out


# ---------------------------------------------------------------------------------------------
# 3. error frames and bus-off, as the kernel delivers them
# ---------------------------------------------------------------------------------------------
#: a data frame no node uses (an 11-bit id outside the DBC's bases + node ids 1..127 ranges)
MARKER = can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"marker")


def error_frame(error_class: int) -> can.Message:
    """An error frame as a CAN controller driver raises it: CAN_ERR_FLAG | class, 8 bytes."""
    return can.Message(arbitration_id=error_class, is_error_frame=True, is_extended_id=False, dlc=8)


def test_error_frames_and_bus_off_reach_the_driver_through_the_kernel(stage_sim: Node) -> None:
    """Error frames on vcan0 (vcan has no controller to raise them: another socket sends them,
    as the kernel would forward a controller's): the driver counts them, rides out a bus-off
    report, gives up after its budget naming the error class; a socket that did not ask for
    error frames (no CAN_RAW_ERR_FILTER) never sees them."""
    stage_sim.wait_ready()
    ctrl = open_bus("socketcan", CHANNEL, {})
    injector = open_bus("socketcan", CHANNEL, {})
    deaf = open_bus("socketcan", CHANNEL, {"ignore_rx_error_frames": True})
    raw: socket.socket = getattr(deaf, "socket")  # noqa: B009 (python-can SocketcanBus)
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)  # room for everything
    stage = CanStage(ctrl, dt_s=DT_S, timeout_s=2.0, error_frame_budget=8)
    try:
        stage.enable("lockstep")
        stage.step(*START)
        for _ in range(3):
            injector.send(error_frame(CAN_ERR_PROT))
        stage.step(*START)
        assert stage.stats["error_frames"] == 3 and stage.stats["bus_off"] == 0
        injector.send(error_frame(CAN_ERR_BUSOFF))
        stage.step(*START)  # a bus-off report extends the deadline; the node still answers
        assert stage.stats["error_frames"] == 4 and stage.stats["bus_off"] == 1
        assert stage.stats["lost"] == 0
        for _ in range(9):
            injector.send(error_frame(CAN_ERR_PROT))
        injector.send(MARKER)  # after the error frames: the deaf socket must have queued it
        with pytest.raises(InstrumentError, match=r"9 CAN error frames .*0x00000008"):
            stage.step(*START)
        kinds: collections.Counter[str] = collections.Counter()
        while (msg := deaf.recv(0.0)) is not None:  # what it queued so far
            if msg.arbitration_id == MARKER.arbitration_id and not msg.is_error_frame:
                kinds["marker"] += 1
            kinds["error" if msg.is_error_frame else "data"] += 1
        assert kinds["marker"] == 1 and kinds["data"] >= 6 and kinds["error"] == 0, kinds
    finally:
        stage.close()
        for bus in (ctrl, injector, deaf):
            bus.shutdown()


# ---------------------------------------------------------------------------------------------
# 4. the node killed mid-scan: the same safe stop as over the hub (test_cross_process.py)
# ---------------------------------------------------------------------------------------------
def test_killing_stage_sim_mid_scan_stops_the_scan_safely(stage_sim: Node, tmp_path: Path) -> None:
    stage_sim.wait_ready()
    out = tmp_path / "killed.h5"
    scan = subprocess.Popen(
        [*CLI, *README_SCAN[:-4], "--no-stop-on-lock", "--max-time-s", "10000", "--out", str(out)],
        cwd=tmp_path,
        env=CLI_ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    poll_s = 1.0 if IN_VM else 0.1  # read_scan costs ~25x more under emulation
    try:
        deadline = time.monotonic() + PROCESS_S
        while time.monotonic() < deadline:  # wait until the scan is streaming rows to disk
            if scan.poll() is not None:
                raise AssertionError(f"the scan ended early: {scan.communicate()}")
            if out.exists():
                try:
                    if read_scan(out).n_committed > 500:
                        break
                except Exception:  # the file is being created
                    pass
            time.sleep(poll_s)
        else:
            raise AssertionError("the scan never started writing")
        os.kill(stage_sim.proc.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        _, stderr = scan.communicate(timeout=120)
        elapsed = time.monotonic() - t_kill
    finally:
        if scan.poll() is None:
            scan.kill()
            scan.wait()
        stage_sim.proc.wait(timeout=10)
    print(f"scan ended {elapsed:.3f} s after the node was killed; exit {scan.returncode}")
    assert scan.returncode == 2
    # the 0.5 s step deadline plus writing the record and exiting (~25x slower in the VM)
    assert elapsed < (30.0 if IN_VM else 3.0), elapsed
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("spm-scan scan: error: node 1"), stderr
    rec = read_scan(out)
    assert rec.exit_status == "fail" and "InstrumentTimeout" in rec.reason
    n = rec.n_committed
    assert n > 500 and all(len(c) == n for c in rec.columns.values())
    assert np.all(np.isfinite(rec.columns["z_nm"]))


# ---------------------------------------------------------------------------------------------
# 5. what the kernel itself reports on vcan: the link going down mid-scan
# ---------------------------------------------------------------------------------------------
LINK = "spmtest0"


@pytest.fixture
def private_vcan() -> Iterator[str]:
    """A vcan interface of this test's own (root: the VM's guest, or sudo natively)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("creating a vcan interface needs root and iproute2 (ip link add ...)")
    subprocess.run(["ip", "link", "del", LINK], capture_output=True)
    subprocess.run(["ip", "link", "add", "dev", LINK, "type", "vcan"], check=True)
    subprocess.run(["ip", "link", "set", "up", LINK], check=True)
    yield LINK
    subprocess.run(["ip", "link", "del", LINK], capture_output=True)


def test_link_down_mid_scan_is_an_instrument_error_and_the_socket_survives(
    private_vcan: str,
) -> None:
    """``ip link set down`` under a running climb: the kernel fails the driver's blocked
    receive with ENETDOWN, so the step raises InstrumentError at once (not after its 5 s
    deadline); sends fail the same way while the link is down.  After ``ip link set up`` the
    very same sockets (bound to the interface index) carry a climb again."""
    _topo, surface = stage_sim_sample()
    node_bus = open_bus("socketcan", private_vcan, {})
    ctrl_bus = open_bus("socketcan", private_vcan, {})
    failure: list[tuple[float, BaseException]] = []
    going = threading.Event()

    def climb(stage: CanStage, n: int | None) -> None:
        k = 0
        try:
            while n is None or k < n:
                stage.step(START[0] + 0.01 * k, START[1])
                k += 1
                if k == 50:
                    going.set()
        except BaseException as exc:  # the test inspects it
            failure.append((time.monotonic(), exc))
            going.set()

    node = SimulatedStageNode(node_bus, surface, dt_s=DT_S, start_nm=START, heartbeat_s=0.1)
    stage = CanStage(ctrl_bus, dt_s=DT_S, timeout_s=5.0)
    try:
        node.start()
        stage.enable("lockstep")
        worker = threading.Thread(target=climb, args=(stage, None), daemon=True)
        worker.start()
        assert going.wait(PROCESS_S) and not failure, failure
        t_down = time.monotonic()
        subprocess.run(["ip", "link", "set", "down", private_vcan], check=True)
        worker.join(30)
        assert not worker.is_alive()
        t_fail, exc = failure[0]
        print(f"step failed {t_fail - t_down:.3f} s after the link went down: {exc}")
        assert isinstance(exc, InstrumentError) and "Network is down" in str(exc), exc
        assert t_fail - t_down < 2.0  # well inside the 5 s step deadline
        with pytest.raises(can.CanOperationError, match="Network is down"):
            ctrl_bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))
        stage.close()  # parks as far as it can (logs that the send failed)
        node.stop()  # it may have seen ENETDOWN on a send or on its receive: a fresh one
    finally:
        stage.close()
        node.stop()
    subprocess.run(["ip", "link", "set", "up", private_vcan], check=True)
    # the kernel reports a socket's pending error (ENETDOWN) once, on its next receive: a
    # socket whose owner stopped at a failed send still holds it; read it off both
    for bus in (node_bus, ctrl_bus):
        for _ in range(3):
            try:
                bus.recv(0.0)
            except can.CanOperationError:
                continue
    node = SimulatedStageNode(node_bus, surface, dt_s=DT_S, start_nm=START, heartbeat_s=0.1)
    stage = CanStage(ctrl_bus, dt_s=DT_S, timeout_s=5.0)
    try:
        node.start()
        stage.enable("lockstep")
        failure.clear()
        climb(stage, 20)
        assert not failure, failure
        assert stage.stats["readings"] == 20 and stage.stats["lost"] == 0
    finally:
        stage.close()
        node.stop()
        ctrl_bus.shutdown()
        node_bus.shutdown()
