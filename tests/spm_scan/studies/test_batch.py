"""Batch jobs: parallel, distributed, resumable, and a failing image does not stop the others."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import time

import h5py
import pytest

from spm_scan.jobs.climb import ClimbSettings
from spm_scan.jobs.compare import CompareConfig
from spm_scan.sample.levelling import Preprocessing
from spm_scan.sample.readers.gsf import write_gsf
from spm_scan.studies.batch import BatchJob, expand_inputs, run_batch
from tests.conftest import particle_image

CFG = CompareConfig(
    prominence_nm=10.0,
    border_px=6,
    sweep_lines=(4, 8),
    climb=ClimbSettings(speed_nm_s=250.0),
    features=2,
)


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    d = tmp_path_factory.mktemp("imgs")
    for k in range(3):
        write_gsf(d / f"img{k}.gsf", particle_image(noise_nm=0.05, seed=k))
    (d / "broken.gsf").write_bytes(b"Gwyddion Simple Field 1.0\nXRes = 64\nYRes = 64\n\0\0\0")
    return d


def _jobs(paths):
    return [
        BatchJob(name=n, path=p, preprocessing=Preprocessing(), compare=CFG, figures=False)
        for n, p, _, _ in expand_inputs([str(x) for x in paths])
    ]


def _nan_as_none(v):
    """NaN (an undefined figure, such as a raster's bound) as None, so that equal runs compare
    equal (NaN != NaN once a result has crossed a process boundary)."""
    if isinstance(v, float) and math.isnan(v):
        return None
    if isinstance(v, dict):
        return {k: _nan_as_none(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_nan_as_none(x) for x in v]
    return v


def _stable(results):
    """Results without timing, for comparing runs."""
    return [_nan_as_none({k: v for k, v in r.items() if k != "seconds"}) for r in results]


def test_batch_reports_failures_and_writes_the_summary(images, tmp_path):
    res = run_batch(
        _jobs([images / "img0.gsf", images / "broken.gsf", images / "img1.gsf"]), str(tmp_path)
    )
    status = {r["name"]: r["status"] for r in res.results}
    assert status == {"img0": "done", "broken": "failed", "img1": "done"}
    assert "broken.gsf" in res.failed[0]["error"]
    with open(tmp_path / "summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and {r["image"] for r in rows} == {"img0", "img1"}
    with h5py.File(tmp_path / "summary.h5") as f:
        assert f["summary/aggregate"].attrs["images_failed"] == 1
        assert f["summary/images/broken"].attrs["status"] == "failed"
        assert f["summary/features/nonraster_error_nm"].shape == (4,)
    assert (tmp_path / "summary.png").stat().st_size > 10_000
    assert (tmp_path / "img0" / "report.h5").is_file()


def test_globs_and_duplicates(images):
    items = expand_inputs([str(images / "img*.gsf"), str(images / "img0.gsf")])
    assert [n for n, *_ in items] == ["img0", "img1", "img2"]
    with pytest.raises(Exception, match="no such file"):
        expand_inputs([str(images / "nothing-here.gsf")])


@pytest.mark.parametrize(
    ("make", "says"),
    [
        (lambda p: p.mkdir(), "is a folder; expected a regular file"),
        (lambda p: os.mkfifo(p), "is a FIFO; expected a regular file"),
        (lambda p: p.symlink_to(p), "cannot look at it (Too many levels of symbolic links)"),
    ],
    ids=["folder", "fifo", "link-loop"],
)
def test_an_input_that_is_not_a_file_says_what_it_is(make, says, tmp_path):
    """``batch DIR`` (and a FIFO, a symlink loop) said "no such file, glob match or registry
    name" of something that is there."""
    item = tmp_path / "images"
    make(item)
    with pytest.raises(Exception, match=re.escape(f"batch input {item}: {says}")):
        expand_inputs([str(item)])


def test_processes_and_resume_give_the_same_results(images, tmp_path):
    jobs = _jobs([images / "img0.gsf", images / "img1.gsf"])
    serial = run_batch(jobs, str(tmp_path / "a"))
    parallel = run_batch(jobs, str(tmp_path / "b"), workers=2)
    assert _stable(serial.results) == _stable(parallel.results)
    again = run_batch(jobs, str(tmp_path / "a"), resume=True)
    assert set(again.skipped) == {"img0", "img1"}
    assert _stable(again.results) == _stable(serial.results)
    # a changed configuration is not "finished"
    changed = [
        BatchJob(**{**j.__dict__, "compare": CompareConfig(**{**CFG.__dict__, "seed": 7})})
        for j in jobs
    ]
    assert run_batch(changed, str(tmp_path / "a"), resume=True).skipped == ()


def test_dask_local_cluster_gives_identical_results(images, tmp_path):
    distributed = pytest.importorskip("distributed")
    jobs = _jobs([images / "img0.gsf", images / "img1.gsf"])
    local = run_batch(jobs, str(tmp_path / "local"))
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None, processes=True
    ) as cluster:
        remote = run_batch(jobs, str(tmp_path / "dask"), scheduler=cluster.scheduler_address)
    assert _stable(remote.results) == _stable(local.results)


def test_killed_batch_resumes_without_redoing(images, tmp_path):
    out = tmp_path / "killed"
    args = [
        sys.executable,
        "-m",
        "spm_scan.cli",
        "batch",
        str(images / "img*.gsf"),
        "--out",
        str(out),
        "--level",
        "none",
        "--align-rows",
        "none",
        "--smooth-px",
        "0",
        "--prominence-nm",
        "10",
        "--features",
        "2",
        "--speed-nm-s",
        "250",
        "--no-figures",
        "--json",
    ]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "img0" / "result.json"
    deadline = time.monotonic() + 120
    while not first.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert first.exists()
    t_first = first.stat().st_mtime_ns
    done = [p.parent.name for p in out.glob("*/result.json")]
    r = subprocess.run([*args, "--resume"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert set(done) <= set(d["skipped"]) and d["images"] == 3 and not d["failed"]
    assert first.stat().st_mtime_ns == t_first  # not redone
    with open(out / "summary.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 6
    assert not list(out.rglob("*.partial"))


def test_batch_cli_exits_2_naming_the_failed_images(images, tmp_path, capsys):
    """A batch in which an image fails says so in one line and exits 2 (scripts see it);
    the other images are still compared and summarised."""
    from spm_scan.cli import main

    rc = main(
        [
            "batch",
            str(images / "broken.gsf"),
            str(images / "img0.gsf"),
            "--out",
            str(tmp_path / "b"),
            "--features",
            "1",
            "--prominence-nm",
            "10",
            "--speed-nm-s",
            "250",
            "--no-figures",
            "--json",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err[-1].startswith("spm-scan batch: error: 1 of 2 images failed (broken)")
    assert (tmp_path / "b" / "img0" / "report.h5").is_file()


def test_no_figures_writes_no_summary_png(images, tmp_path, capsys):
    """``--no-figures``: no figure at all, ``summary.png`` included (the CSV and HDF5 stay)."""
    from spm_scan.cli import main

    out = tmp_path / "nofig"
    rc = main(["batch", str(images / "broken.gsf"), "--out", str(out), "--no-figures", "--json"])
    assert rc == 2  # the one image failed; the summary is still written
    assert (out / "summary.csv").is_file() and (out / "summary.h5").is_file()
    assert not (out / "summary.png").exists()
    assert json.loads(capsys.readouterr().out)["summary"] == [
        str(out / "summary.csv"),
        str(out / "summary.h5"),
    ]


@pytest.mark.parametrize(
    ("address", "says"),
    [
        ("garbage", "missing port number"),
        ("xyz://host:1", "unknown address scheme"),
    ],
)
def test_a_bad_scheduler_address_is_one_line(images, tmp_path, capsys, address, says):
    pytest.importorskip("distributed")
    from spm_scan.cli import main

    rc = main(
        ["batch", str(images / "img0.gsf"), "--out", str(tmp_path / "s"), "--scheduler", address]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"spm-scan batch: error: --scheduler {address}: cannot connect")
    assert says in err[0]
    assert not (tmp_path / "s" / "img0").exists()  # nothing was run


def test_resume_redoes_an_image_whose_report_is_gone_or_broken(images, tmp_path):
    """--resume trusts a finished image only when its report.h5 opens, not its result.json
    alone (a report deleted, or cut short by a full disk, is compared again)."""
    jobs = _jobs([images / "img0.gsf", images / "img1.gsf"])
    first = run_batch(jobs, str(tmp_path))
    (tmp_path / "img0" / "report.h5").unlink()
    (tmp_path / "img1" / "report.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 40)
    again = run_batch(jobs, str(tmp_path), resume=True)
    assert again.skipped == ()
    assert _stable(again.results) == _stable(first.results)
    with h5py.File(tmp_path / "img0" / "report.h5", "r") as f:
        assert "summary" in f


def test_sigterm_stops_a_parallel_batch_at_once_and_resume_finishes_it(images, tmp_path):
    """SIGTERM (a scheduler's or a container's stop) ends a --jobs 2 batch in one line with
    exit 143, and --resume then completes it.  (These images take ~2 s each, so the bound
    below does not tell a stop at once from a stop after the running images: the workers'
    termination is by construction, measured by hand on the bundled images.)"""
    out = tmp_path / "term"
    args = [
        sys.executable,
        "-m",
        "spm_scan.cli",
        "batch",
        str(images / "img*.gsf"),
        "--out",
        str(out),
        "--prominence-nm",
        "10",
        "--features",
        "2",
        "--speed-nm-s",
        "250",
        "--jobs",
        "2",
        "--no-figures",
    ]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(out.glob("*/result.json")) and time.monotonic() < deadline:
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    stopped_s = time.monotonic() - t0
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "spm-scan batch: terminated (SIGTERM)"
    assert stopped_s < 10.0, stopped_s
    r = subprocess.run([*args, "--resume", "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["images"] == 3 and not d["failed"]
