"""Controller, stage node and hub in separate processes, over python-can's socketcand client.

The hub (``spm-scan can-hub``) and the node (``spm-scan stage-sim``) run as their own
processes, exactly as a user starts them on a machine without kernel CAN.  Such a node is
wherever its last user left it: every scan first settles it at its start
(:meth:`instruments.can.CanStage.settle`), and its rows count time from their own start.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from instruments.can import SETTLE_DWELL_S
from instruments.factory import StageConfig
from instruments.sim import PlantConfig
from spm_scan.jobs.climb import ClimbSettings
from spm_scan.jobs.scan import ScanJob, run_scan_job
from spm_scan.records.scan import read_scan
from spm_scan.sample.registry import dataset_path
from tests.children import first_line, stop

SAMPLE = str(dataset_path("pto_110_virgin.gsf"))
START = (9674.0, 4132.0)  # 3 px from the bundled image's tallest particle
CLI = [sys.executable, "-m", "spm_scan.cli"]
#: a process's first line: stage-sim loads the image and compiles its plant (20+ s cold)
READY_S = 180.0
DT_S = 1e-3
#: the settle tolerance of a scan at 1000 nm/s on the 100 um flexure: 5 sigma of its sensor
TOLERANCE_NM = 5.0 * PlantConfig.realistic().sensor_noise_nm


def _spawn(args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


@pytest.fixture
def hub() -> Iterator[dict[str, object]]:
    proc = _spawn(["can-hub", "--port", "0"])
    line = first_line(proc, READY_S)
    assert line.startswith("listening on 127.0.0.1:"), line
    port = int(line.rsplit(":", 1)[1])
    yield {"host": "127.0.0.1", "port": port}
    stop(proc)
    assert proc.returncode == 143  # SIGTERM: a clean stop, the README's code


def _stage_sim(
    hub_cfg: dict[str, object], start: tuple[float, float] | None = START
) -> subprocess.Popen[str]:
    """A stage-sim process at ``start`` (None: its default, the image centre)."""
    where = ["--start", str(start[0]), str(start[1])] if start is not None else []
    proc = _spawn(
        [
            "stage-sim",
            SAMPLE,
            "--can-interface",
            "socketcand",
            "--can-config",
            json.dumps(hub_cfg),
            *where,
            "--seed",
            "3",
        ]
    )
    line = first_line(proc, READY_S)
    assert line.startswith("node 1 ready on socketcand:vcan0"), line
    return proc


def _job(
    stage: StageConfig, out: Path, start: tuple[float, float] = START, **kw: object
) -> ScanJob:
    return ScanJob(
        sample=None if stage.kind == "can" else _sample(),
        start_nm=start,
        climb=ClimbSettings(k1_rad_s=30.0, k2_s_nm=0.05, speed_nm_s=1000.0, dt_s=DT_S),
        seed=3,
        out=str(out),
        stage=stage,
        **kw,
    )


def _can(hub_cfg: dict[str, object]) -> StageConfig:
    return StageConfig(
        kind="can",
        interface="socketcand",
        bus_config=dict(hub_cfg),
        timeout_s=2.0,
        plant=PlantConfig.realistic(),
    )


def _position_error_nm(rec) -> np.ndarray:
    c = rec.columns
    return np.hypot(c["x_nm"] - c["x_set_nm"], c["y_nm"] - c["y_set_nm"])


def _sample():
    from spm_scan.studies.demo import demo_sample

    return demo_sample()


def test_climb_over_the_hub_matches_the_direct_stage(hub, tmp_path):
    node = _stage_sim(hub)  # at the scan's start, at rest
    try:
        r_can, m_can = run_scan_job(_job(_can(hub), tmp_path / "can.h5"), keep_rows=True)
    finally:
        stop(node)
    # the node was started with the demo preprocessing defaults of stage-sim: same as demo_sample()
    direct = StageConfig(kind="direct", plant=PlantConfig.realistic())
    r_dir, m_dir = run_scan_job(_job(direct, tmp_path / "direct.h5"), keep_rows=True)
    assert r_can.stop == r_dir.stop == "lock"
    rec = read_scan(tmp_path / "can.h5")
    # the settle of a node already there is its dwell: dwell / dt periods after the first
    assert rec.instrument["settle"]["periods"] == round(SETTLE_DWELL_S / DT_S) + 1
    # so the node's noise runs 11 draws ahead of the direct stage's: the same climb, another
    # noise realisation (the reading-for-reading agreement across processes is the stage
    # contract's, tests/instruments/test_stage_contract.py)
    a, b = m_dir.rows, m_can.rows
    assert b[0, 0] == pytest.approx(DT_S) == a[0, 0]  # both clocks from the run's start
    # the first positions: the same within the two sensors' noise (0.3 nm each, 5 sigma)
    np.testing.assert_allclose(b[:20, 3:5], a[:20, 3:5], atol=5 * 0.3 * math.sqrt(2))
    du = math.hypot(r_can.lock.x_nm - r_dir.lock.x_nm, r_can.lock.y_nm - r_dir.lock.y_nm)
    print(
        f"lock positions {du:.3f} nm apart (uncertainties {r_can.lock.uncertainty_nm:.3f}, "
        f"{r_dir.lock.uncertainty_nm:.3f} nm)"
    )
    # the same particle top within a tenth of a pixel (39 nm): the external job does not know
    # the node's plant, so its climb may pick another estimator than the direct job's
    assert du < 0.1 * 39.0
    assert rec.instrument["transport"] == "socketcand" and rec.exit_status == "success"
    # the driver's counters at the end of the scan: every set-point answered, nothing lost
    end = rec.extras["instrument_end"]
    assert (
        end["setpoints"] == end["readings"] == rec.n_committed + end["settle_setpoints"]
        and end["lost"] == 0
        and end["stale"] == 0
    )


def test_scans_on_one_node_process_each_start_settled_at_time_zero(hub, tmp_path):
    """The node starts at the image centre, 3.5 um from the first scan's start; the second
    scan starts 3.5 um from where the first one ended.  Every first row is at its set-point
    and at one period of its own clock."""
    node = _stage_sim(hub, start=None)
    starts = [START, (START[0] - 3500.0, START[1])]
    try:
        for k, start in enumerate(starts):
            out = tmp_path / f"scan{k}.h5"
            run_scan_job(_job(_can(hub), out, start, max_time_s=0.5, stop_on_lock=False))
            rec = read_scan(out)
            err = _position_error_nm(rec)
            print(
                f"scan {k}: first rows {np.round(err[:3], 2)} nm from their set-points; "
                f"settle {rec.instrument['settle']}"
            )
            # the climb moves 1 nm a tick; the flexure lags by a fraction of that
            assert err[:50].max() < 2.0 * TOLERANCE_NM, err[:25]
            assert rec.columns["t_s"][0] == pytest.approx(DT_S)
            assert rec.columns["t_s"][-1] == pytest.approx(0.5)
            assert rec.instrument["settle"]["periods"] > round(SETTLE_DWELL_S / DT_S) + 1
            assert rec.instrument["clock_origin_s"] > 0.0
    finally:
        stop(node)
    assert node.returncode == 143


def test_stage_sim_exits_with_one_line_when_the_hub_dies(tmp_path):
    hub_proc = _spawn(["can-hub", "--port", "0"])
    try:
        line = first_line(hub_proc, READY_S)
        port = int(line.rsplit(":", 1)[1])
        node = _stage_sim({"host": "127.0.0.1", "port": port})
        os.kill(hub_proc.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        try:
            node.wait(timeout=30)
        except subprocess.TimeoutExpired:
            node.kill()
            node.wait()
            raise AssertionError("stage-sim still running 30 s after its hub was killed") from None
        elapsed = time.monotonic() - t_kill
    finally:
        if hub_proc.poll() is None:
            hub_proc.kill()
        hub_proc.wait(timeout=10)
    err = node.stderr.read() if node.stderr else ""
    print(
        f"stage-sim ended {elapsed:.3f} s after its hub was killed: rc {node.returncode}, {err!r}"
    )
    assert node.returncode == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("spm-scan stage-sim: error: lost the bus ("), err
    assert elapsed < 10.0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_stage_sim_stops_cleanly_on_a_signal(hub, sig):
    """SIGTERM as Ctrl-C: a clean stop, one line saying so, exit 143 or 130 (the README's
    codes; it was 0)."""
    node = _stage_sim(hub)
    node.send_signal(sig)
    try:
        _, err = node.communicate(timeout=30)
    finally:
        if node.poll() is None:
            node.kill()
            node.communicate(timeout=10)
    assert node.returncode == 128 + sig, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"spm-scan stage-sim: stopped by {sig.name} (node 1, "), err


def test_killing_the_stage_process_ends_the_scan_within_a_second(hub, tmp_path):
    node = _stage_sim(hub)
    out = tmp_path / "killed.h5"
    scan = _spawn(
        [
            "scan",
            "--stage",
            "can",
            "--can-interface",
            "socketcand",
            "--can-config",
            json.dumps(hub),
            "--start",
            str(START[0]),
            str(START[1]),
            "--k1",
            "30",
            "--k2",
            "0.05",
            "--no-stop-on-lock",
            "--max-time-s",
            "10000",
            "--out",
            str(out),
        ]
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait until the scan is streaming rows to disk
            if out.exists():
                try:
                    if read_scan(out).n_committed > 500:
                        break
                except Exception:  # the file is being created
                    pass
            time.sleep(0.1)
        else:
            raise AssertionError("the scan never started writing")
        os.kill(node.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        scan.wait(timeout=30)
        elapsed = time.monotonic() - t_kill
    finally:
        if scan.poll() is None:
            scan.kill()
        node.wait(timeout=10)
    stderr = scan.stderr.read() if scan.stderr else ""
    print(f"scan ended {elapsed:.3f} s after the node was killed; exit {scan.returncode}")
    assert scan.returncode != 0
    # the 0.5 s step deadline plus process teardown; slack for a loaded CI machine (the
    # measured figure is printed above). A driver without a deadline would hit the 30 s wait.
    assert elapsed < 3.0, elapsed
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("spm-scan scan: error: node 1"), stderr
    rec = read_scan(out)
    assert rec.exit_status == "fail" and "InstrumentTimeout" in rec.reason
    n = rec.n_committed
    assert n > 500 and all(len(c) == n for c in rec.columns.values())
    assert np.all(np.isfinite(rec.columns["z_nm"]))
