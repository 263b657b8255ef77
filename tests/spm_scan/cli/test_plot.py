"""``spm-scan plot`` and ``inspect`` on every file spm-scan writes, and ``plot --follow``
against records being written by other processes: a real ``spm-scan scan`` (a CAN stage on
its own clock), a writer that is killed, one that renames its finished copy, Ctrl-C.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from matplotlib.image import imread

from spm_scan.base.rows import ROW
from spm_scan.cli import main
from spm_scan.records.scan import ScanWriter
from spm_scan.records.tail import RecordTail
from spm_scan.reports.files import KINDS, identify
from spm_scan.reports.plots import Envelope, HeightGrid, PathSample, RecordView
from spm_scan.reports.style import new_figure
from tests.spm_scan.every_file import KINDS as EVERY_KIND

ROOT = Path(__file__).resolve().parents[3]
ENV = {
    **{k: v for k, v in os.environ.items() if k != "DISPLAY"},
    "PYTHONPATH": str(ROOT),
}
TITLES = {k.name: k.title for k in KINDS}


def _png_ok(path: Path) -> np.ndarray:
    img = imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) > 200, img.shape
    assert float(np.ptp(img[..., :3])) > 0.5, "a blank figure"
    return img


# -- every kind of file ------------------------------------------------------------------------


@pytest.mark.parametrize("kind", EVERY_KIND)
def test_inspect_says_what_every_file_is(every_file, kind, capsys):
    path = every_file[kind]
    assert identify(path).name == kind
    assert main(["inspect", str(path)]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith(f"{path}: {TITLES[kind]}"), first
    assert main(["inspect", str(path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["kind"] == kind and d["file"] == str(path)


def test_inspect_a_map_gives_its_pixels_and_coverage(every_file, capsys):
    assert main(["inspect", str(every_file["map"]), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    with h5py.File(every_file["map"], "r") as f:
        valid = f["entry/map/valid"][()].astype(bool)
    assert d["shape"] == list(valid.shape) and d["coverage"] == pytest.approx(valid.mean())
    assert d["method"] == "linear" and d["samples"] > 100


@pytest.mark.parametrize("kind", EVERY_KIND)
def test_plot_draws_every_file(every_file, kind, tmp_path, capsys):
    out = tmp_path / f"{kind}.png"
    assert main(["plot", str(every_file[kind]), "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"{every_file[kind]} -> {out}"
    _png_ok(out)


def test_plot_without_out_and_without_a_display_writes_beside_the_file(
    every_file, tmp_path, monkeypatch, capsys
):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    copy = tmp_path / "m.h5"
    copy.write_bytes(every_file["map"].read_bytes())
    assert main(["plot", str(copy)]) == 0
    _png_ok(tmp_path / "m.png")


def test_a_file_spm_scan_does_not_write_is_one_line(tmp_path, capsys):
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.create_group("entry")
    for command in ("plot", "inspect"):
        assert main([command, str(other)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "not a file spm-scan writes" in err[0], err


def test_follow_on_a_file_written_whole_draws_it_once(every_file, tmp_path, capsys):
    out = tmp_path / "m.png"
    assert main(["plot", str(every_file["map"]), "--follow", "--out", str(out)]) == 0
    assert "written whole" in capsys.readouterr().out
    _png_ok(out)


# -- the bounded summaries -----------------------------------------------------------------------


def test_the_height_grid_grows_without_losing_a_sample():
    rng = np.random.default_rng(1)
    x, y = rng.normal(0, 300, 20_000), rng.normal(0, 300, 20_000)
    z = 0.01 * x + 0.02 * y
    g = HeightGrid(64, bin_nm=0.5)
    for k in range(0, x.size, 1000):  # the span grows block by block
        g.add(x[k : k + 1000], y[k : k + 1000], z[k : k + 1000])
    assert g.count.sum() == x.size and g.sum.sum() == pytest.approx(z.sum())
    x0, x1, y0, y1 = g.extent_nm
    assert x0 <= x.min() and x.max() < x1 and y0 <= y.min() and y.max() < y1
    # the same samples binned at once on the final grid give the same image
    ix = ((x - x0) / g.bin_nm).astype(int)
    iy = ((y - y0) / g.bin_nm).astype(int)
    count = np.zeros((64, 64))
    np.add.at(count, (iy, ix), 1)
    np.testing.assert_array_equal(g.count, count)


def test_the_path_sample_and_the_envelope_stay_bounded_and_faithful():
    n = 1_000_003
    t = np.arange(n) * 1e-3
    z = np.sin(t) + (np.arange(n) == 777_777) * 5.0  # one spike must survive the merges
    rows = np.zeros((n, len(ROW)))
    rows[:, 0], rows[:, 3], rows[:, 4], rows[:, 5] = t, np.cos(t), np.sin(t), z
    p, e = PathSample(cap=1000, recent=100), Envelope(cap=500)
    for k in range(0, n, 65_536):
        p.add(rows[k : k + 65_536])
        e.add(t[k : k + 65_536], z[k : k + 65_536])
    assert 500 <= p.kept.shape[0] <= 1000 and p.recent.shape[0] == 100
    idx = p.kept[:, 0].astype(int)
    assert np.all(idx % p.stride == 0) and idx[0] == 0  # every stride-th sample, uniformly
    assert p.recent[-1, 0] == n - 1 and p.length_nm == pytest.approx(t[-1], rel=1e-3)
    assert e.x.size <= 500 and e.hi.max() == pytest.approx(5.0 + np.sin(777.777))
    assert e.lo.min() == pytest.approx(z[: e.per * e.x.size].min())


def test_a_frame_draws_as_much_after_a_million_rows_as_after_a_thousand():
    """The work of a frame (points drawn) is bounded by the summaries' caps, not the rows."""
    fig = new_figure(11.5, 5.0)
    view = RecordView("scan", title="synthetic", pixel_size_nm=10.0)
    drawn = {}
    n0 = 0
    for n in (1_000, 10_000, 100_000, 1_000_000):
        k = np.arange(n0, n)
        block = np.zeros((k.size, len(ROW)))
        r = 50.0 + 1e-4 * k
        block[:, 0], block[:, 3], block[:, 4] = 1e-3 * k, r * np.cos(1e-2 * k), r * np.sin(1e-2 * k)
        block[:, 5] = np.sin(1e-3 * k)
        for a in range(0, k.size, 65_536):
            view.add(block[a : a + 65_536])
        drawn[n] = view.draw(fig, None, live=True).points
        n0 = n
    assert max(drawn.values()) <= 1.3 * drawn[1_000], drawn


def test_a_tail_reads_only_the_rows_added_since_its_last_poll(tmp_path):
    path = tmp_path / "r.h5"
    w = ScanWriter(path, config={}, instrument={}, sample={}, controller={}, page_rows=256)
    rows = np.arange(5000 * len(ROW), dtype=float).reshape(5000, len(ROW))
    w.append(rows[:1000])
    w.flush()
    with RecordTail(path, chunk_rows=300) as tail:
        blocks, state = tail.poll()
        assert [b.shape[0] for b in blocks] == [300, 300, 300, 100] and state.writer == "live"
        np.testing.assert_array_equal(np.concatenate(blocks), rows[:1000])
        assert tail.poll()[0] == []  # nothing new
        w.append(rows[1000:1700])
        w.flush()
        blocks, _ = tail.poll()
        np.testing.assert_array_equal(np.concatenate(blocks), rows[1000:1700])
        w.close("success", "done")
        blocks, state = tail.poll()
        assert blocks == [] and state.done and state.exit_status == "success"
        assert state.reason == "done" and state.n_committed == 1700


# -- following records written by other processes ----------------------------------------------

SCAN = (
    "scan", "pto-particles", "--start", "9674", "4132", "--no-stop-on-lock", "--max-time-s", "6",
    "--stage", "can",
)  # fmt: skip
REALTIME = 'stage = "can"\n[node]\nmode = "realtime"\n'
"""The stage config file of a node on its own clock (``--stage-config``)."""


def _realtime(folder: Path) -> list[str]:
    cfg = folder / "realtime.toml"
    cfg.write_text(REALTIME)
    return ["--stage-config", str(cfg)]


def _spm_scan(*argv: str, **kw: object) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "spm_scan", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        **kw,  # type: ignore[call-overload]
    )


def test_follow_redraws_a_scan_running_in_another_process(tmp_path):
    """A real ``spm-scan scan`` on a CAN stage node running on its own clock (about 6 s):
    frames come while it writes, each reads only the rows added since the previous one, each
    draws about as much as the first (bounded summaries), the PNG is always whole, and the
    follow ends with the writer, saying its exit status."""
    rec, png = tmp_path / "live.h5", tmp_path / "live.png"
    plot = _spm_scan("plot", str(rec), "--follow", "--out", str(png), "--json",
                     "--interval-s", "0.3")  # fmt: skip
    scan = _spm_scan(*SCAN, *_realtime(tmp_path), "--out", str(rec))
    frames: list[dict[str, object]] = []
    live_frames_while_running = 0
    try:
        assert plot.stdout is not None
        for line in plot.stdout:
            if not line.startswith("{"):
                continue
            d = json.loads(line)
            frames.append(d)
            if d["writer"] == "live" and scan.poll() is None:
                live_frames_while_running += 1
                _png_ok(png)  # replaced whole: never half a file
        plot.wait(timeout=60)
        scan.wait(timeout=60)
    finally:
        for p in (plot, scan):
            if p.poll() is None:
                p.kill()
    assert scan.returncode == 0, scan.stderr.read() if scan.stderr else ""
    assert plot.returncode == 0, plot.stderr.read() if plot.stderr else ""
    assert live_frames_while_running >= 3, frames
    rows = [int(d["rows"]) for d in frames]  # type: ignore[call-overload]
    new = [int(d["new_rows"]) for d in frames]  # type: ignore[call-overload]
    assert rows == list(np.cumsum(new)), "a frame read rows it had read before"
    with h5py.File(rec, "r") as f:
        assert rows[-1] == int(f["entry/samples/n_committed"][()]) > 5000
    live = [d for d in frames if d["writer"] == "live"]
    assert int(live[-1]["rows"]) >= 4 * int(live[0]["rows"])  # type: ignore[call-overload]
    points = [int(d["points"]) for d in live]  # type: ignore[call-overload]
    assert max(points) <= 1.3 * points[0], points
    assert frames[-1]["exit_status"] == "success"
    _png_ok(png)
    seconds = [round(float(d["seconds"]), 3) for d in live]  # type: ignore[arg-type]
    print(f"frames: {len(live)} live; rows {rows}; seconds per frame {seconds}")


KILLED_WRITER = """
import os, sys, time
import numpy as np
from spm_scan.records.scan import ScanWriter
w = ScanWriter(sys.argv[1], config={}, instrument={}, sample={}, controller={})
for k in range(8):
    w.append(np.full((500, 8), float(k)))
    w.flush()
    time.sleep(0.25)
os._exit(9)  # killed: no exit status
"""

RENAMING_WRITER = """
import sys, time
import numpy as np
from spm_scan.records.scan import ScanWriter
w = ScanWriter(sys.argv[1], config={}, instrument={}, sample={}, controller={})
for k in range(8):
    w.append(np.column_stack([np.arange(500) + 500.0 * k] + [np.full(500, float(k))] * 7))
    w.flush()
    time.sleep(0.25)
w.set_extra("contour", {"level_nm": 2.0, "x_nm": np.arange(3.0), "y_nm": np.arange(3.0)})
w.close("success", "the last block")  # a new group: a finished copy renamed over the file
"""


@pytest.mark.parametrize(
    ("writer", "says", "rows"),
    [
        (KILLED_WRITER, "the writer is gone (killed or crashed) without an exit status", 4000),
        (RENAMING_WRITER, "closed with exit_status success: the last block", 4000),
    ],
    ids=["killed", "renamed-copy"],
)
def test_follow_ends_with_its_writer(tmp_path, writer, says, rows):
    rec, png = tmp_path / "w.h5", tmp_path / "w.png"
    proc = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(writer), str(rec)], env=ENV, stderr=subprocess.PIPE
    )
    try:
        plot = subprocess.run(
            [sys.executable, "-m", "spm_scan", "plot", str(rec), "--follow", "--out", str(png),
             "--interval-s", "0.2"],
            capture_output=True, text=True, env=ENV, timeout=60,
        )  # fmt: skip
    finally:
        proc.wait(timeout=30)
    assert plot.returncode == 0, plot.stderr
    last = plot.stdout.strip().splitlines()[-1]
    assert says in last and f"{rows:,} rows" in last, plot.stdout
    _png_ok(png)


@pytest.mark.parametrize(
    ("sig", "code", "says"), [(signal.SIGINT, 130, "Ctrl-C"), (signal.SIGTERM, 143, "SIGTERM")]
)
def test_a_signal_keeps_the_last_frame_and_exits_with_its_code(tmp_path, sig, code, says):
    rec, png = tmp_path / "w.h5", tmp_path / "w.png"
    slow = KILLED_WRITER.replace("range(8)", "range(200)")  # still writing when stopped
    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent(slow), str(rec)], env=ENV)
    plot = _spm_scan("plot", str(rec), "--follow", "--out", str(png), "--json",
                     "--interval-s", "0.2")  # fmt: skip
    try:
        assert plot.stdout is not None
        for line in plot.stdout:
            if line.startswith("{") and json.loads(line)["frame"] >= 2:
                break
        plot.send_signal(sig)
        plot.wait(timeout=30)
    finally:
        for p in (plot, proc):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=30)
    assert plot.returncode == code
    err = (plot.stderr.read() if plot.stderr else "").strip().splitlines()
    assert len(err) == 1 and "stopped following" in err[0] and f"({says})" in err[0], err
    _png_ok(png)


def test_follow_waits_for_a_file_that_does_not_exist_yet(tmp_path):
    rec = tmp_path / "later.h5"
    plot = _spm_scan("plot", str(rec), "--follow", "--out", str(tmp_path / "l.png"),
                     "--interval-s", "0.2")  # fmt: skip
    time.sleep(1.0)
    assert plot.poll() is None  # waiting
    w = ScanWriter(rec, config={}, instrument={}, sample={}, controller={})
    w.append(np.ones((10, len(ROW))))
    w.close("success")
    out, err = plot.communicate(timeout=60)
    assert plot.returncode == 0, err
    assert "waiting for the file" in out and "closed with exit_status success" in out


def test_follow_gives_up_on_a_file_that_never_appears(tmp_path):
    """A scan that failed to start never writes its record: one line and exit 2, not a hang."""
    t0 = time.monotonic()
    plot = _spm_scan("plot", str(tmp_path / "never.h5"), "--follow", "--wait-s", "0.5",
                     "--out", str(tmp_path / "n.png"))  # fmt: skip
    _out, err = plot.communicate(timeout=60)
    assert plot.returncode == 2 and time.monotonic() - t0 < 30
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "no such file after waiting 0.5 s (--wait-s)" in lines[0], err
    assert not (tmp_path / "n.png").exists()
