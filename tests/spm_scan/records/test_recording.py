"""Tests of the HDF5 scan record (:mod:`spm_scan.records.scan`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from spm_scan.base.errors import ConfigError, RecordingError, SpmScanError
from spm_scan.base.rows import ROW, UNITS
from spm_scan.records import nexus, recovery
from spm_scan.records import scan as recording
from spm_scan.records.scan import LOCK_FIELDS, ScanRecord, ScanWriter, read_scan

ROOT = Path(__file__).resolve().parents[3]

CONFIG: dict[str, Any] = {
    "planner": "climb",
    "speed_nm_s": 200.0,
    "seed": 7,
    "stop": {"max_path_nm": 5.0e4, "lock": True},
    "region_nm": [0.0, 0.0, 1000.0, 1000.0],
}
INSTRUMENT: dict[str, Any] = {"name": "sim", "f0_hz": 1500.0, "transport": "direct"}
SAMPLE: dict[str, Any] = {
    "source_file": Path("datasets/grating.gsf"),
    "sha256": "ab" * 32,
    "pixel_size_nm": np.float64(1.95),
    "shape": (256, 512),
    "processing": {"level": "plane", "scars": False},
}
CONTROLLER: dict[str, Any] = {
    "law": "ascend",
    "k1_rad_s": 12.5,
    "k2_s_nm": 0.02,
    "estimator": "ema",
    "tau_s": 0.005,
}
LOCK: dict[str, float] = {
    "x_nm": 101.5,
    "y_nm": -3.25,
    "orbit_radius_nm": 4.0,
    "uncertainty_nm": 0.5,
    "t_lock_s": 1.75,
    "path_to_lock_nm": 812.0,
}


def rows(start: int, n: int) -> np.ndarray:
    """Deterministic rows ``start .. start+n-1``, shape (n, 8): value = 8*row + col + 0.25."""
    i = np.arange(start, start + n, dtype=np.float64)[:, None]
    return i * 8.0 + np.arange(8.0)[None, :] + 0.25


def make_writer(path: Path, **kwargs: Any) -> ScanWriter:
    return ScanWriter(
        path,
        config=CONFIG,
        instrument=INSTRUMENT,
        sample=SAMPLE,
        controller=CONTROLLER,
        **kwargs,
    )


def run_python(code: str, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    """Run ``code`` in a fresh interpreter that can import the project."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=ROOT,
    )


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> FakeClock:
    fake = FakeClock()
    monkeypatch.setattr(recording, "_clock", fake)
    return fake


# -- round trip and layout ------------------------------------------------------------------


def test_round_trip_columns_and_metadata(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    data = rows(0, 1234)
    with make_writer(path, page_rows=500) as w:
        w.append(data[:1000])
        w.append(data[1000])  # one row as a 1-D array
        w.append(data[1001:])
        uid = w.run_uid
    rec = read_scan(path)
    assert isinstance(rec, ScanRecord)
    assert rec.complete and rec.exit_status == "success" and rec.reason == ""
    assert rec.n_committed == rec.n_rows_on_disk == 1234
    assert list(rec.columns) == list(ROW)
    for k, name in enumerate(ROW):
        assert rec.columns[name].dtype == np.float64
        np.testing.assert_array_equal(rec.columns[name], data[:, k])
    assert rec.config == CONFIG
    assert rec.instrument == INSTRUMENT
    assert rec.controller == CONTROLLER
    assert rec.sample["source_file"] == "datasets/grating.gsf"
    assert rec.sample["sha256"] == SAMPLE["sha256"]
    assert rec.sample["pixel_size_nm"] == pytest.approx(1.95)
    np.testing.assert_array_equal(rec.sample["shape"], [256, 512])
    assert rec.sample["processing"] == {"level": "plane", "scars": False}
    assert rec.run_uid == uid and len(uid) == 32 and int(uid, 16) >= 0
    assert rec.start_time.endswith("+00:00")
    assert rec.end_time is not None and rec.end_time >= rec.start_time
    assert rec.lock is None
    assert rec.extras == {}


def test_layout_is_the_documented_contract(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    with make_writer(path) as w:
        w.append(rows(0, 10))
    with h5py.File(path, "r") as f:
        entry = f["entry"]
        assert entry.attrs["NX_class"] == "NXentry"
        assert entry["program_name"].asstr()[()] == "spm-scan"
        assert "version" in entry["program_name"].attrs
        assert json.loads(entry["config_json"].asstr()[()]) == CONFIG
        assert entry["exit_status"].asstr()[0] == "success"
        samples = entry["samples"]
        assert samples.attrs["NX_class"] == "NXdata"
        assert samples.attrs["signal"] == "z_nm"
        assert list(samples.attrs["axes"]) == ["x_nm", "y_nm"]
        for name in ROW:
            ds = samples[name]
            assert ds.shape == (10,) and ds.dtype == np.float64
            assert ds.maxshape == (None,)
            assert ds.chunks == (nexus.CHUNK_ROWS,)
            assert ds.compression == "gzip" and ds.compression_opts == 4 and ds.shuffle
            assert ds.attrs["units"] == UNITS[name]
            assert ds.attrs["long_name"]
        assert samples["n_committed"].shape == ()
        assert samples["n_committed"].dtype == np.int64
        assert samples["n_committed"][()] == 10
        assert entry["instrument"].attrs["NX_class"] == "NXinstrument"
        assert entry["sample"].attrs["NX_class"] == "NXsample"
        assert entry["controller"].attrs["NX_class"] == "NXcollection"
        assert entry["controller/k1_rad_s"].attrs["units"] == "rad/s"
        assert entry["controller/k2_s_nm"].attrs["units"] == "s/nm"
        assert entry["sample/pixel_size_nm"].attrs["units"] == "nm"
        # No lock was set: the group exists (pre-created for SWMR) but says so.
        assert entry["lock/present"][()] == 0
        assert all(entry["lock"][name].shape == (0,) for name in LOCK_FIELDS)
    assert UNITS == {
        "t_s": "s",
        "x_set_nm": "nm",
        "y_set_nm": "nm",
        "x_nm": "nm",
        "y_nm": "nm",
        "z_nm": "nm",
        "heading_rad": "rad",
        "dsdt_nm_s": "nm/s",
    }


# -- creation ---------------------------------------------------------------------------------


def test_exclusive_create_refuses_an_existing_file(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    with make_writer(path) as w:
        w.append(rows(0, 3))
        uid = w.run_uid
    with pytest.raises(RecordingError, match="exists; pass --overwrite") as info:
        make_writer(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, OSError) and isinstance(info.value, SpmScanError)
    assert read_scan(path).run_uid == uid  # untouched


def test_overwrite_replaces_the_file(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    with make_writer(path) as w:
        w.append(rows(0, 3))
        old = w.run_uid
    with make_writer(path, overwrite=True) as w:
        w.append(rows(0, 5))
        new = w.run_uid
    rec = read_scan(path)
    assert rec.run_uid == new != old
    assert rec.n_committed == 5


def test_missing_folder_is_a_recording_error(tmp_path: Path) -> None:
    path = tmp_path / "nope" / "scan.h5"
    with pytest.raises(RecordingError, match="does not exist") as info:
        make_writer(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"page_rows": 0}, "page_rows"),
        ({"page_rows": 2.5}, "page_rows"),
        ({"flush_interval_s": -1.0}, "flush_interval_s"),
        ({"flush_interval_s": float("nan")}, "flush_interval_s"),
    ],
)
def test_bad_arguments_name_the_field(tmp_path: Path, kwargs: dict[str, Any], field: str) -> None:
    path = tmp_path / "scan.h5"
    with pytest.raises(ConfigError, match=field):
        make_writer(path, **kwargs)
    assert not path.exists()


def test_unserialisable_config_is_refused_and_leaves_no_file(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    with pytest.raises(ConfigError, match="config"):
        ScanWriter(path, config={"x": object()}, instrument={}, sample={}, controller={})
    with pytest.raises(ConfigError, match=r"controller\.bad"):
        ScanWriter(path, config={}, instrument={}, sample={}, controller={"bad": object()})
    assert not path.exists()


# -- commit accounting and buffering ------------------------------------------------------------


def test_n_committed_equals_column_length_after_flush(tmp_path: Path, clock: FakeClock) -> None:
    path = tmp_path / "scan.h5"
    w = make_writer(path, page_rows=10_000)
    w.append(rows(0, 123))
    assert w.rows_committed == 0 and w.rows_buffered == 123
    w.flush()
    assert w.rows_committed == 123 and w.rows_buffered == 0
    with h5py.File(path, "r", swmr=True) as f:
        samples = f["entry/samples"]
        assert samples["n_committed"][()] == 123
        assert all(samples[c].shape == (123,) for c in ROW)
    rec = read_scan(path)
    assert rec.n_committed == 123 and rec.exit_status is None
    np.testing.assert_array_equal(rec.columns["z_nm"], rows(0, 123)[:, 5])
    w.close("success")
    assert read_scan(path).n_committed == 123


def test_flush_interval_is_checked_on_every_append(tmp_path: Path, clock: FakeClock) -> None:
    path = tmp_path / "scan.h5"
    w = make_writer(path, page_rows=10_000, flush_interval_s=1.0)
    w.append(rows(0, 5))
    clock.t = 0.5
    w.append(rows(5, 5))
    assert w.rows_committed == 0
    clock.t = 1.0
    w.append(rows(10, 5))
    assert w.rows_committed == 15 and w.rows_buffered == 0
    clock.t = 1.5
    w.append(rows(15, 5))
    assert w.rows_committed == 15
    clock.t = 2.0
    w.append(rows(20, 1))
    assert w.rows_committed == 21
    w.close("success")
    np.testing.assert_array_equal(read_scan(path).columns["t_s"], rows(0, 21)[:, 0])


def test_page_buffer_is_bounded(tmp_path: Path, clock: FakeClock) -> None:
    path = tmp_path / "scan.h5"
    page = 1000
    rng = np.random.default_rng(3)
    w = make_writer(path, page_rows=page, flush_interval_s=3600.0)
    buffer_nbytes = w._buffer.nbytes
    total = 0
    while total < 100_000:
        n = int(rng.integers(1, 2500))  # also blocks longer than a page
        n = min(n, 100_000 - total)
        w.append(rows(total, n))
        total += n
        assert w.rows_buffered <= page
        assert w.rows_committed % page == 0  # only whole pages without a time-based flush
        assert w.rows_committed + w.rows_buffered == total
        assert w._buffer.nbytes == buffer_nbytes == page * len(ROW) * 8
    w.close("success")
    rec = read_scan(path)
    assert rec.n_committed == 100_000
    expected = rows(0, 100_000)
    for k, name in enumerate(ROW):
        np.testing.assert_array_equal(rec.columns[name], expected[:, k])


def test_bad_block_shape(tmp_path: Path) -> None:
    with make_writer(tmp_path / "scan.h5") as w:
        with pytest.raises(ConfigError, match="block"):
            w.append(np.zeros((4, 7)))
        with pytest.raises(ConfigError, match="block"):
            w.append(np.zeros((2, 2, 8)))
        w.append(np.zeros((0, 8)))  # empty is fine
        assert w.rows_buffered == 0


# -- exit status, lock, extras ----------------------------------------------------------------


READER = """
import json, sys
from spm_scan.records.scan import read_scan
r = read_scan(sys.argv[1])
print(json.dumps({"exit_status": r.exit_status, "n": r.n_committed, "uid": r.run_uid,
                  "lock": r.lock, "end_time": r.end_time,
                  "z": r.columns["z_nm"].tolist()}))
"""


def test_exit_status_absent_while_open_then_present(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    w = make_writer(path)
    w.append(rows(0, 40))
    w.flush()
    # Another process, while the writer is open.
    proc = run_python(READER, str(path))
    assert proc.returncode == 0, proc.stderr
    live = json.loads(proc.stdout)
    assert live["exit_status"] is None and live["end_time"] is None and live["lock"] is None
    assert live["n"] == 40 and live["uid"] == w.run_uid
    assert live["z"] == rows(0, 40)[:, 5].tolist()
    # The same process, too.
    rec = read_scan(path)
    assert rec.exit_status is None and not rec.complete and rec.n_committed == 40
    w.append(rows(40, 2))
    w.close("abort", "stopped by operator")
    proc = run_python(READER, str(path))
    assert proc.returncode == 0, proc.stderr
    done = json.loads(proc.stdout)
    assert done["exit_status"] == "abort" and done["n"] == 42 and done["end_time"]
    rec = read_scan(path)
    assert rec.complete and rec.reason == "stopped by operator"


def test_close_validates_and_is_idempotent(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    w = make_writer(path)
    w.append(rows(0, 2))
    with pytest.raises(ConfigError, match="exit_status"):
        w.close("done")
    assert not w.closed  # still open: the caller may close properly
    w.close("fail", "first")
    w.close("success", "second")  # ignored
    assert w.closed
    rec = read_scan(path)
    assert (rec.exit_status, rec.reason, rec.n_committed) == ("fail", "first", 2)
    for call in (lambda: w.append(rows(0, 1)), w.flush, lambda: w.set_lock(LOCK)):
        with pytest.raises(RecordingError, match="closed"):
            call()


def test_reason_is_one_line_and_bounded(tmp_path: Path) -> None:
    path = tmp_path / "a.h5"
    with make_writer(path) as w:
        w.close("fail", "stage fault\n  at node 3\tnow")
    assert read_scan(path).reason == "stage fault at node 3 now"
    path = tmp_path / "b.h5"
    with make_writer(path) as w:
        w.close("fail", "é" * 10_000)
    reason = read_scan(path).reason
    assert len(reason.encode("utf-8")) <= 4096 and reason.endswith("…")
    assert set(reason[:-1]) == {"é"}


def test_lock_round_trip_in_place(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    w = make_writer(path)
    w.append(rows(0, 5))
    inode = path.stat().st_ino
    w.set_lock({"x_nm": 1.0})  # replaced by the next call
    w.set_lock(LOCK)
    assert read_scan(path).lock is None  # written at close, not before
    w.close("success")
    rec = read_scan(path)
    assert rec.lock == LOCK
    assert path.stat().st_ino == inode  # standard fields are written under SWMR, in place
    assert list(tmp_path.iterdir()) == [path]


def test_lock_with_extra_fields_and_extras(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    drift = np.linspace(0.0, 1.0, 5000)
    with make_writer(path) as w:
        w.append(rows(0, 5))
        w.set_lock({**LOCK, "drift_x_nm_s": 0.125})
        w.set_extra("track", {"drift_x_nm_s": drift, "method": "orbit-centre"})
        w.set_extra("track", {"n_orbits": 12})
        w.set_extra("contour", {"level_nm": 3.5}, nx_class="NXdata")
        with pytest.raises(ConfigError, match="group"):
            w.set_extra("samples", {"x": 1})
        with pytest.raises(ConfigError, match="group"):
            w.set_extra("a/b", {"x": 1})
    rec = read_scan(path)
    assert rec.exit_status == "success"
    assert rec.lock == {**LOCK, "drift_x_nm_s": 0.125}
    assert set(rec.extras) == {"track", "contour"}
    np.testing.assert_array_equal(rec.extras["track"]["drift_x_nm_s"], drift)
    assert rec.extras["track"]["method"] == "orbit-centre"
    assert rec.extras["track"]["n_orbits"] == 12
    assert rec.extras["contour"] == {"level_nm": 3.5}
    assert rec.n_committed == 5
    with h5py.File(path, "r") as f:
        assert f["entry/contour"].attrs["NX_class"] == "NXdata"
        assert f["entry/track"].attrs["NX_class"] == "NXcollection"
    assert list(tmp_path.iterdir()) == [path]  # no .partial left behind


def test_the_writer_is_a_sink_of_named_events(tmp_path: Path) -> None:
    """A run's events land in the record's groups: ``lock`` is /entry/lock, each ``test`` a row
    of /entry/lock_tests (its dtypes kept), any other name its own group."""
    path = tmp_path / "scan.h5"
    test = {
        "t_s": 0.5, "passed": np.uint8(0), "curvature_per_nm": -0.1, "curvature_se_per_nm": 0.01,
        "z_score": 3.0, "cross_z_score": 1.0, "stationary_offset_nm": 2.0, "samples": 400,
        "residual_nm": 0.1,
    }  # fmt: skip
    with make_writer(path) as w:
        w.start({"planner": {"planner": "reactive"}})
        w.append(rows(0, 5))
        w.event("probe", {"noise_nm": 0.25, "dwell_samples": 64})
        w.event("test", test)
        w.event("test", {**test, "t_s": 0.75, "passed": np.uint8(1)})
        w.event("lock", LOCK)
    rec = read_scan(path)
    assert rec.lock == LOCK
    assert rec.extras["probe"] == {"noise_nm": 0.25, "dwell_samples": 64}
    tests = rec.extras["lock_tests"]
    np.testing.assert_array_equal(tests["t_s"], [0.5, 0.75])
    assert tests["passed"].dtype == np.uint8 and tests["passed"].tolist() == [0, 1]
    assert tests["samples"].dtype == np.int64


# -- context manager --------------------------------------------------------------------------


def test_context_manager_exception_closes_with_fail(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    with pytest.raises(RuntimeError, match="stage"):
        with make_writer(path, page_rows=10_000) as w:
            w.append(rows(0, 7))
            raise RuntimeError("stage\nfault")
    rec = read_scan(path)
    assert rec.exit_status == "fail"
    assert rec.reason == "RuntimeError: stage fault"
    assert rec.n_committed == 7  # the buffered rows were flushed by the close


def test_context_manager_keyboard_interrupt_closes_with_abort(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    with pytest.raises(KeyboardInterrupt):
        with make_writer(path) as w:
            w.append(rows(0, 3))
            raise KeyboardInterrupt
    rec = read_scan(path)
    assert rec.exit_status == "abort" and rec.reason == "KeyboardInterrupt"
    assert rec.n_committed == 3


def test_context_manager_keeps_an_explicit_close(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    with pytest.raises(ValueError, match="after"):
        with make_writer(path) as w:
            w.close("success", "budget spent")
            raise ValueError("after close")
    rec = read_scan(path)
    assert (rec.exit_status, rec.reason) == ("success", "budget spent")


# -- crash safety ----------------------------------------------------------------------------


CRASHER = """
import os, signal, sys, time
import numpy as np
from spm_scan.records.scan import ScanWriter

def rows(start, n):
    i = np.arange(start, start + n, dtype=np.float64)[:, None]
    return i * 8.0 + np.arange(8.0)[None, :] + 0.25

path, mode = sys.argv[1], sys.argv[2]
interval, page = (0.001, 100_000) if mode == "interval" else (3600.0, 500)
w = ScanWriter(path, config={"mode": mode}, instrument={}, sample={}, controller={},
               flush_interval_s=interval, page_rows=page)
total = 0
while True:
    if mode == "interval":
        time.sleep(0.003)  # > flush_interval_s: every append commits
    w.append(rows(total, 37))
    total += 37
    if total >= 1850:
        print(total, w.rows_committed, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.parametrize("mode", ["page", "interval"])
def test_killed_writer_leaves_a_readable_record(tmp_path: Path, mode: str) -> None:
    path = tmp_path / "crash.h5"
    proc = run_python(CRASHER, str(path), mode)
    assert proc.returncode == -9, proc.stderr
    appended, committed = map(int, proc.stdout.split())
    assert appended == 1850
    rec = read_scan(path)
    assert rec.exit_status is None and not rec.complete
    assert rec.end_time is None and rec.reason == "" and rec.lock is None
    assert rec.config == {"mode": mode}
    assert rec.n_committed == committed > 0
    # page mode: 3 whole pages of 500 are on disk, the 350 buffered rows are lost
    assert rec.n_committed == (1500 if mode == "page" else 1850)
    expected = rows(0, rec.n_committed)
    for k, name in enumerate(ROW):
        assert rec.columns[name].shape == (rec.n_committed,)
        np.testing.assert_array_equal(rec.columns[name], expected[:, k])
    assert rec.n_rows_on_disk >= rec.n_committed


CLOSE_CRASHER = """
import os, signal, sys
import numpy as np
from spm_scan.records import scan as recording

real = recording._write_items

def dying(group, items, where):
    if where == "track":  # inside the non-SWMR finishing step
        os.kill(os.getpid(), signal.SIGKILL)
    return real(group, items, where)

recording._write_items = dying
w = recording.ScanWriter(sys.argv[1], config={}, instrument={}, sample={}, controller={})
w.append(np.ones((64, 8)))
w.set_lock({"x_nm": 1.0})
w.set_extra("track", {"a": 1.0})
w.close("success")
"""


def test_crash_while_adding_final_groups_keeps_the_record(tmp_path: Path) -> None:
    path = tmp_path / "crash.h5"
    proc = run_python(CLOSE_CRASHER, str(path))
    assert proc.returncode == -9, proc.stderr
    rec = read_scan(path)
    assert rec.exit_status is None  # never claims a completeness it does not have
    assert rec.n_committed == 64
    np.testing.assert_array_equal(rec.columns["x_nm"], np.ones(64))
    assert rec.end_time is not None
    assert rec.lock == {"x_nm": 1.0}
    assert rec.extras == {}


# -- reading errors ---------------------------------------------------------------------------


def test_reading_a_non_hdf5_file_names_it(tmp_path: Path) -> None:
    path = tmp_path / "notes.h5"
    path.write_text("not hdf5\n")
    with pytest.raises(RecordingError, match="not an HDF5 file") as info:
        read_scan(path)
    assert str(path) in str(info.value)


def test_reading_a_missing_file_names_it(tmp_path: Path) -> None:
    path = tmp_path / "missing.h5"
    with pytest.raises(RecordingError) as info:
        read_scan(path)
    assert str(path) in str(info.value)


def test_reading_an_hdf5_file_that_is_not_a_scan(tmp_path: Path) -> None:
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f.create_dataset("entry/data", data=np.arange(3))
    with pytest.raises(RecordingError, match="not an spm-scan record") as info:
        read_scan(path)
    assert str(path) in str(info.value)


def test_reading_a_record_whose_column_is_not_1d_names_it(tmp_path: Path) -> None:
    """A column replaced by a 3-D dataset was read as it came (``ds[:n]``: 3 "rows" of 2x2):
    reconstruct then said "internal error" (broadcast ValueError)."""
    path = tmp_path / "scan.h5"
    with make_writer(path) as w:
        w.append(rows(0, 10))
    with h5py.File(path, "r+") as f:
        del f["entry/samples/x_nm"]
        f["entry/samples/x_nm"] = np.zeros((3, 2, 2))
    with pytest.raises(RecordingError, match=r"columns \['x_nm'\] are not 1-D") as info:
        read_scan(path)
    assert str(path) in str(info.value)


def test_set_extra_validates_early(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    with make_writer(path) as w:
        with pytest.raises(ConfigError, match=r"track\.bad"):
            w.set_extra("track", {"bad": object()})
        with pytest.raises(ConfigError, match=r"lock\.x_nm"):
            w.set_lock({"x_nm": "left"})  # type: ignore[dict-item]
    rec = read_scan(path)
    assert rec.complete and rec.extras == {} and rec.lock is None


# -- publication and recovery ------------------------------------------------------------------


def test_layout_failure_leaves_neither_the_record_nor_the_sibling(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("layout failed")

    monkeypatch.setattr(ScanWriter, "_layout", broken)
    with pytest.raises(RuntimeError, match="layout failed"):
        make_writer(tmp_path / "scan.h5")
    assert list(tmp_path.iterdir()) == []


def test_the_record_appears_only_with_swmr_on(tmp_path: Path) -> None:
    path = tmp_path / "scan.h5"
    w = make_writer(path)
    try:
        assert sorted(p.name for p in tmp_path.iterdir()) == ["scan.h5"]  # sibling gone
        with h5py.File(path, "r", swmr=True) as f:  # a reader sees the whole layout at once
            assert "n_committed" in f["entry/samples"] and "lock" in f["entry"]
    finally:
        w.close("success")


def test_lookup3_matches_the_reference_vectors() -> None:
    # Bob Jenkins' lookup3.c driver: hashlittle("", 0) and the "Four score" string
    assert recovery._lookup3(b"") == 0xDEADBEEF
    assert recovery._lookup3(b"Four score and seven years ago") == 0x17770551


def test_recover_clears_the_flags_of_a_killed_writer_and_keeps_every_row(tmp_path: Path) -> None:
    path = tmp_path / "crash.h5"
    proc = run_python(CRASHER, str(path), "page")
    assert proc.returncode == -9, proc.stderr
    before = read_scan(path)
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")
    size = path.stat().st_size
    result = recovery.recover_scan(path)
    assert result.cleared and result.flags_before & 0x01
    assert path.stat().st_size == size  # nothing truncated
    with h5py.File(path, "r") as f:  # a plain reader now opens it
        assert int(f["entry/samples/n_committed"][()]) == before.n_committed
        assert f["entry/samples/t_s"].shape[0] == before.n_rows_on_disk
    after = result.record
    assert after.n_committed == before.n_committed and not after.complete
    for c in ROW:
        np.testing.assert_array_equal(after.columns[c], before.columns[c])
    again = recovery.recover_scan(path)
    assert not again.cleared and again.flags_before == 0


def test_recover_names_what_is_wrong(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such scan file"):
        recovery.recover_scan(tmp_path / "missing.h5")
    text = tmp_path / "text.h5"
    text.write_bytes(b"x" * 100)
    with pytest.raises(RecordingError, match="not an HDF5 file"):
        recovery.recover_scan(text)


def test_space_hint_names_the_errno() -> None:
    assert "ENOSPC" in nexus._space_hint(OSError(28, "No space left on device"))
    assert "EFBIG" in nexus._space_hint(RuntimeError("... errno = 27, error message = ..."))
    assert nexus._space_hint(OSError(13, "Permission denied")) == ""


def test_recover_raises_an_end_of_allocation_left_behind(tmp_path: Path) -> None:
    """1 of 20 kills left the superblock's end-of-allocation below data already written
    (plain readers then fail with "addr overflow"); recover raises it to the file's size."""
    path = tmp_path / "crash.h5"
    assert run_python(CRASHER, str(path), "page").returncode == -9
    raw = bytearray(path.read_bytes())
    assert raw[8] == 3 and raw[9] == 8  # superblock v3, 8-byte addresses
    eoa = int.from_bytes(raw[28:36], "little")
    assert eoa == len(raw)
    raw[28:36] = (eoa - 4096).to_bytes(8, "little")  # as if the last growth was not recorded
    raw[44:48] = recovery._lookup3(bytes(raw[:44])).to_bytes(4, "little")
    path.write_bytes(bytes(raw))
    result = recovery.recover_scan(path)
    assert (result.eoa_before, result.eoa_after) == (eoa - 4096, eoa)
    recovery._read_plainly(path)
    assert result.record.n_committed == 1500
