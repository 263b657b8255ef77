"""The Python API (``import spm_scan``): lazy, returns what is on disk, and the worked example
of docs/python_api.md runs as written with the figures leaving matplotlib's backend alone."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import spm_scan
from spm_scan.base.errors import ConfigError, SpmScanError

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "python_api.md"
SLOW_MARK = "<!-- slow:"
API = (
    "load_sample",
    "scan",
    "replay",
    "raster",
    "track",
    "contour",
    "gains",
    "read_scan",
    "reconstruct",
    "compare",
    "sweep",
    "read_sweep",
    "inspect",
    "plot",
    "recover",
    "datasets",
    "__version__",
)
SEED = (9674.0, 4132.0)
"""3 px from the tallest particle of pto-particles (110 nm, prominence 125 nm)."""


def _cells(slow: bool) -> list[str]:
    """The doc's ```python cells: those before the slow mark, or every one."""
    text = DOC.read_text()
    fast, _, rest = text.partition(SLOW_MARK)
    cells = re.findall(r"```python\n(.*?)```", fast + (rest if slow else ""), flags=re.S)
    assert cells
    return cells


def _run_cells(cells: list[str], folder: Path, monkeypatch: pytest.MonkeyPatch) -> dict:
    """Run the cells in one namespace in ``folder``; check the figures left the backend (and
    pyplot) alone."""
    import matplotlib

    monkeypatch.chdir(folder)
    before = matplotlib.get_backend()
    # a backend other than the headless default, so that a figure function that selected
    # one (matplotlib.use("Agg"), pyplot) would show
    matplotlib.use("svg")
    pyplot_before = "matplotlib.pyplot" in sys.modules
    try:
        ns: dict = {}
        for cell in cells:
            exec(compile(cell, str(DOC), "exec"), ns)
        assert matplotlib.get_backend() == "svg"
        assert pyplot_before or "matplotlib.pyplot" not in sys.modules
    finally:
        matplotlib.use(before)
    return ns


def test_import_is_lazy() -> None:
    """``import spm_scan`` names the API but loads none of it (nor numpy, numba, h5py,
    matplotlib, importlib.metadata's version lookup)."""
    code = (
        "import sys, spm_scan\n"
        f"assert all(n in spm_scan.__all__ for n in {API!r})\n"
        "heavy = [m for m in ('spm_scan.api', 'numpy', 'numba', 'h5py', 'matplotlib') "
        "if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "assert callable(spm_scan.load_sample) and 'spm_scan.api' in sys.modules\n"
        "print(spm_scan.__version__)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip()


def test_unknown_name_is_an_attribute_error() -> None:
    with pytest.raises(AttributeError, match="no attribute 'scna'"):
        spm_scan.scna  # noqa: B018
    assert {"load_sample", "scan", "compare"} <= set(dir(spm_scan))


def test_the_worked_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every fast cell, as written; what each job returned is what its file holds, and the
    example's claims hold (the climb locks on the particle the seed is near, the array's bump
    is found at its pixel centre, the drift is measured, the contour closes)."""
    from spm_scan.sample.truth import prominent_extrema

    ns = _run_cells(_cells(slow=False), tmp_path, monkeypatch)
    run, m, sample = ns["run"], ns["m"], ns["sample"]
    for name in ("climb.h5", "map.h5", "climb.png", "sample.png", "climb_plot.png", "mine.h5"):
        assert (tmp_path / name).stat().st_size > 0, name
    for name in ("raster.h5", "raster_map.h5", "drift.h5", "contour.h5", "sweep.h5", "can.h5"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert run.path == Path("climb.h5") and run.exit_status == "success"
    assert run.lock is not None and run.lock["uncertainty_nm"] > 0
    assert isinstance(run.columns["z_nm"], np.ndarray) and run.columns["z_nm"].size > 100
    assert sample.height_nm.shape == (256, 256)
    assert m.image_nm.shape == m.valid.shape == (m.y_nm.size, m.x_nm.size)
    assert 0 < m.coverage <= 1
    # the seed is 3 px from the tallest particle, and the climb locks on its top
    truth = prominent_extrema(sample.topography, sample.surface, prominence_nm=50.0, kind="max")
    top = min(truth, key=lambda e: np.hypot(e.x_nm - SEED[0], e.y_nm - SEED[1]))
    assert np.hypot(top.x_nm - SEED[0], top.y_nm - SEED[1]) < 3.1 * sample.pixel_size_nm
    assert np.hypot(run.lock["x_nm"] - top.x_nm, run.lock["y_nm"] - top.y_nm) < 2.0
    # the array's bump: its top at pixel (30, 40)'s centre, origin (1000, 2000) nm, 10 nm px
    top = ns["top"].lock
    assert top is not None and abs(top["x_nm"] - 1405.0) < 1.0 and abs(top["y_nm"] - 2305.0) < 1.0
    t, c, sw = ns["t"], ns["c"], ns["sw"]
    assert isinstance(t, spm_scan.Track) and np.allclose(t.drift_nm_s, (0.5, -0.3), atol=0.05)
    assert isinstance(c, spm_scan.Contour) and c.contour["closed"]
    assert sw.state.complete and sw.points["lock_rate"].shape == (3,)
    assert ns["over_can"].record.instrument["transport"] == "virtual"


def test_objects_are_what_is_on_disk(tmp_path: Path) -> None:
    from spm_scan.records.scan import read_scan

    sample = spm_scan.load_sample(ROOT / "datasets" / "pto_110_virgin.gsf")
    run = spm_scan.scan(sample, SEED, out=tmp_path / "s.h5", max_path_nm=400)
    disk = read_scan(tmp_path / "s.h5")
    assert run.result is not None and run.result.samples == disk.n_committed
    for k, v in disk.columns.items():
        np.testing.assert_array_equal(run.columns[k], v)
    m = spm_scan.reconstruct(
        str(run.path), out=tmp_path / "m.h5", method="linear", pixel_size_nm=20.0
    )
    assert m.pixel_size_nm == 20.0 and m.metadata["scan"] == str(run.path)
    assert np.isfinite(m.image_nm[m.valid]).all()


def test_each_call_reads_the_sample_file_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A loaded sample is scanned as it is (not read and prepared again by the job); a path is
    read once per call; the record keeps the file's sha256 either way."""
    from spm_scan.records.scan import read_scan
    from spm_scan.sample import spec as spec_module

    reads: list[str] = []
    real = spec_module.load_topography

    def counting(path, **kw):
        reads.append(str(path))
        return real(path, **kw)

    monkeypatch.setattr(spec_module, "load_topography", counting)
    gsf = ROOT / "datasets" / "pto_110_virgin.gsf"
    sample = spm_scan.load_sample(gsf)
    assert len(reads) == 1
    spm_scan.scan(sample, SEED, out=tmp_path / "a.h5", max_path_nm=100)
    assert len(reads) == 1  # the loaded sample itself
    spm_scan.scan(gsf, SEED, out=tmp_path / "b.h5", max_path_nm=100)
    assert len(reads) == 2  # a path: read once (the scanner and the job share it)
    sha = sample.topography.metadata["sha256"]
    assert sha and {read_scan(tmp_path / f"{n}.h5").sample["sha256"] for n in "ab"} == {sha}


def test_errors_are_the_projects(tmp_path: Path) -> None:
    with pytest.raises(SpmScanError, match=r"no-such-file\.gsf"):
        spm_scan.load_sample(tmp_path / "no-such-file.gsf")
    with pytest.raises(SpmScanError, match="no such scan file"):
        spm_scan.read_scan(tmp_path / "missing.h5")
    (tmp_path / "s.h5").write_bytes(b"keep")
    with pytest.raises(SpmScanError, match="overwrite"):
        spm_scan.scan("pto-particles", SEED, out=tmp_path / "s.h5", max_path_nm=10)
    assert (tmp_path / "s.h5").read_bytes() == b"keep"


@pytest.mark.slow
def test_the_whole_worked_example_with_compare(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The comparison cells too, and the report's figure functions (object API)."""
    ns = _run_cells(_cells(slow=True), tmp_path, monkeypatch)
    report = ns["report"]
    assert report.path == Path("report.h5") and (tmp_path / "report.h5").is_file()
    assert [p.name for p in ns["paths"]] == [
        "trajectories.png",
        "reconstructions.png",
        "error_vs_path.png",
    ]
    assert report.table["nonraster_error_nm"].shape == (1,)


# -- the options are the configuration classes' fields ------------------------------------------
def _options_of(call, *args, **kw) -> set[str]:
    """The options a call says it takes (from the error of an unknown one)."""
    with pytest.raises(ConfigError, match="unknown option 'no_such_option'") as info:
        call(*args, no_such_option=1, **kw)
    return set(str(info.value).split("; it takes ")[1].split(", "))


def test_every_field_of_the_configuration_is_an_option(tmp_path: Path) -> None:
    """A field added to ClimbSettings (``min_prominence_nm``, ...) or to a job is an option of
    the calls that build them, with nothing to add to the API; the fields the call fills
    itself are not."""
    from dataclasses import fields

    from spm_scan.jobs.climb import ClimbSettings
    from spm_scan.jobs.contour import ContourJob
    from spm_scan.jobs.raster import RasterJob
    from spm_scan.jobs.scan import ScanJob
    from spm_scan.jobs.sweep import SweepConfig
    from spm_scan.jobs.track import TrackJob

    def names(cls: type) -> set[str]:
        own = {"sample", "start_nm", "stage", "climb", "plant", "out", "overwrite", "keep_rows"}
        return {f.name for f in fields(cls)} - own

    out = tmp_path / "x.h5"
    climb = names(ClimbSettings)
    assert _options_of(spm_scan.scan, "pto-particles", SEED, out=out) == (
        climb | names(ScanJob) | {"plant", "noise_nm"}
    )
    assert _options_of(spm_scan.track, "pto-particles", SEED, out=out) == (
        names(TrackJob) | {"plant", "noise_nm"}
    )
    assert _options_of(spm_scan.contour, "pto-particles", SEED, out=out) == (
        names(ContourJob) | {"plant", "noise_nm"}
    )
    region = (9300, 3900, 9800, 4400)
    assert _options_of(spm_scan.raster, "pto-particles", region_nm=region, lines=4, out=out) == (
        names(RasterJob) - {"region_nm", "lines"} | {"plant", "noise_nm"}
    )
    assert _options_of(spm_scan.sweep, "pto-particles", out=out) == (
        climb | names(SweepConfig) - {"grid"} | {"plant"}
    )
    assert not out.exists()  # refused before any work


def test_options_are_checked_as_the_command_line_checks_them(tmp_path: Path) -> None:
    """A mistyped option names the closest one; a value of the wrong type names its field; the
    noise is bounded as --noise-nm is; nothing is written."""
    out = tmp_path / "x.h5"
    cases = [
        ({"noize_nm": 0.2}, r"unknown option 'noize_nm' \(did you mean 'noise_nm'\?\)"),
        ({"k1": 30}, r"'k1' \(did you mean 'k1_rad_s'\?\)"),
        ({"tau_s": 0.1}, r"did you mean 'estimator_tau_s'"),
        ({"speed_nm_s": "fast"}, r"^speed_nm_s: expected a number, got 'fast'$"),
        ({"refine": "2"}, r"^refine: expected a number, got '2'$"),
        ({"k1_rad_s": 30.0}, r"give both --k1 and --k2"),
        ({"noise_nm": 1e300}, r"^noise_nm: expected at most 1e\+06 nm"),
        ({"noise_nm": -1}, r"^noise_nm: expected a finite number >= 0"),
        ({"plant": "flexure-1mm"}, r"plant"),
        ({"law": "sideways"}, r"^law: expected ascend, descend"),
    ]
    for options, message in cases:
        with pytest.raises(ConfigError, match=message):
            spm_scan.scan("pto-particles", SEED, out=out, **options)
    with pytest.raises(ConfigError, match=r"^start_nm: expected \(x_nm, y_nm\)"):
        spm_scan.scan("pto-particles", (1.0,), out=out)
    with pytest.raises(ConfigError, match=r"^--start: \(-1e\+06, 0\) nm is outside the sample"):
        spm_scan.scan("pto-particles", (-1e6, 0), out=out)
    with pytest.raises(ConfigError, match=r"unknown option 'plane_fit' \(did you mean 'plane'"):
        spm_scan.load_sample("pto-particles", plane_fit=True)
    assert not out.exists()


def test_the_stage_is_one_argument(tmp_path: Path) -> None:
    """``stage=``: the command line's stage options in one mapping (StageConfig's fields and
    python-can's bus keys), refused as the command line refuses them."""
    out = tmp_path / "x.h5"
    cases = [
        ("toy", r"^stage: expected one of direct, can"),
        ({"kind": "direct", "interface": "virtual"}, r"interface: there is no bus on the direct"),
        ({"kind": "can", "stage_options": {"a": "b"}}, r"^stage_options: the can stage takes none"),
        ({"kind": "can", "nod_id": 3}, r"unknown option 'nod_id' \(did you mean 'node_id'\?\)"),
        ({"kind": "can", "node_id": 300}, r"^node_id: expected an integer 1..127"),
        ({"kind": "can", "interface": "nosuch"}, r"unknown python-can interface 'nosuch'"),
        ({"kind": "can", "node_faults": {"drop_p": 2}}, r"drop_p: expected a probability"),
        ({"kind": "direct", "can_log": "x.asc"}, r"^can_log: there is no CAN traffic"),
        (5, r"^stage: expected 'direct', 'can', a plug-in's name"),
    ]
    for stage, message in cases:
        with pytest.raises(ConfigError, match=message):
            spm_scan.scan("pto-particles", SEED, out=out, stage=stage, max_path_nm=10)
    assert not out.exists()
    run = spm_scan.scan(
        "pto-particles",
        SEED,
        out=out,
        stage={"kind": "can", "interface": "virtual", "node_id": 5, "timeout_s": 2.0},
        max_path_nm=300,
    )
    stage = json.loads(run.record.instrument["stage_config"])
    assert run.record.instrument["transport"] == "virtual" and run.samples > 100
    assert (stage["kind"], stage["node_id"], stage["timeout_s"]) == ("can", 5, 2.0)


def test_a_plugin_stage_from_python(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """docs/own_stage.md's toy stage, by name with its options, as ``--stage toy
    --stage-option noise_nm=0.02``."""
    import importlib

    from tests.instruments.test_stage_plugins import TOY, register

    monkeypatch.syspath_prepend(str(TOY))
    monkeypatch.syspath_prepend(str(register(tmp_path / "site")))
    importlib.invalidate_caches()
    try:
        run = spm_scan.scan(
            "pto-particles",
            SEED,
            out=tmp_path / "toy.h5",
            stage={"kind": "toy", "stage_options": {"noise_nm": "0.02"}},
        )
    finally:
        sys.modules.pop("toy_stage", None)
    assert run.record.instrument["stage"] == "toy" and run.lock is not None
    assert json.loads(run.record.instrument["stage_config"])["stage_options"] == {
        "noise_nm": "0.02"
    }


def test_an_array_is_a_sample_recorded_as_one(tmp_path: Path) -> None:
    """Heights in nm with their pixel (and origin): scanned as they are, recorded as an
    in-memory array with the sha256 of their float64 bytes; a replay says a file is needed."""
    import hashlib

    from spm_scan.base.errors import TopographyError

    y, x = np.mgrid[0:48, 0:48]
    h = (20 * np.exp(-((x - 20.0) ** 2 + (y - 28.0) ** 2) / 50.0)).astype(np.float32)
    mine = spm_scan.load_sample(h, pixel_size_nm=5.0, origin_nm=(-100.0, 50.0))
    assert mine.extent_nm == (-100.0, 140.0, 50.0, 290.0)
    assert mine.sha256 == hashlib.sha256(h.astype(np.float64).tobytes()).hexdigest()
    run = spm_scan.scan(mine, (10.0, 170.0), out=tmp_path / "a.h5")
    assert run.lock is not None
    assert abs(run.lock["x_nm"] - 2.5) < 0.5 and abs(run.lock["y_nm"] - 192.5) < 0.5
    s = run.record.sample
    assert (s["source"], s["format"], s["sha256"]) == ("in-memory array", "array", mine.sha256)
    with pytest.raises(
        TopographyError, match=r"given in memory \(an array, a Topography\), which no file holds"
    ):
        spm_scan.replay(run.path, out=tmp_path / "b.h5")
    levelled = spm_scan.load_sample(h, pixel_size_nm=5.0, plane=True)
    flat = spm_scan.scan(levelled, (50, 50), out=tmp_path / "c.h5", max_path_nm=50)
    assert json.loads(flat.record.sample["processing"])[0]["step"] == "level_plane"
    from spm_scan.sample.synthetic import gaussian_particles

    synthetic = spm_scan.load_sample(gaussian_particles(seed=1, n_px=64, n_particles=2).topography)
    assert repr(synthetic).startswith("Sample('synthetic:gaussian_particles': 64x64 px")
    assert synthetic.spec.path == "in memory"  # no file holds it: a replay says so
    with pytest.raises(ConfigError, match=r"^pixel_size_nm: an array has no pixel size"):
        spm_scan.load_sample(h)
    with pytest.raises(TopographyError, match="2-D"):
        spm_scan.load_sample(h[0], pixel_size_nm=1.0)
    with pytest.raises(ConfigError, match=r"^origin_nm: a file has its own"):
        spm_scan.load_sample("pto-particles", origin_nm=(0, 0))


def test_reconstruct_defaults_and_records_its_method(tmp_path: Path) -> None:
    """The gridding defaults to linear as the command line's --method does, and the map says so."""
    run = spm_scan.scan("pto-particles", SEED, out=tmp_path / "s.h5", max_path_nm=300)
    assert "linear" in repr(spm_scan.reconstruct(run, out=tmp_path / "d.h5"))
    with pytest.raises(ConfigError, match=r"^--method: expected one of nearest, linear"):
        spm_scan.reconstruct(run, out=tmp_path / "m.h5", method="spline")
    with pytest.raises(ConfigError, match=r"is the input"):
        spm_scan.reconstruct(run, out=run.path, method="linear", overwrite=True)
    assert not (tmp_path / "m.h5").exists()
    m = spm_scan.reconstruct(run, out=tmp_path / "m.h5", method="nearest", gsf=tmp_path / "m.gsf")
    assert m.metadata["method"] == "nearest" and (tmp_path / "m.mask.gsf").is_file()


def test_reprs_are_short_and_figures_take_an_axes(tmp_path: Path) -> None:
    """``repr`` says what an object is, its file and its key numbers, in one short line (the
    record's arrays stay attributes); every one-panel figure draws into the axes given."""
    from matplotlib.figure import Figure

    sample = spm_scan.load_sample("pto-particles")
    run = spm_scan.scan(sample, SEED, out=tmp_path / "s.h5")
    m = spm_scan.reconstruct(run, out=tmp_path / "m.h5", method="linear")
    t = spm_scan.track(sample, SEED, drift_nm_s=(0.5, 0), duration_s=3, out=tmp_path / "t.h5")
    c = spm_scan.contour(sample, SEED, fraction=0.5, out=tmp_path / "c.h5")
    design = spm_scan.gains(sample, SEED)
    for obj, head in [
        (sample, "Sample('pto-particles': 256x256 px of 39.22 nm"),
        (run, "Scan(s.h5: climb success, lock (9556."),
        (m, "Map(m.h5: linear, "),
        (t, "Track(t.h5: track success, locked at t = "),
        (c, "Contour(c.h5: contour success, closed at "),
        (design, "Design(seed (9674, 4132) nm: noise "),
    ]:
        text = repr(obj)
        assert text.startswith(head) and len(text) < 160 and "\n" not in text, text
        assert "array(" not in text
    fig = Figure()
    axes = fig.subplots(2, 3).ravel()
    assert run.figure(sample, ax=axes[0]) is fig
    assert m.figure(ax=axes[1]) is fig and sample.figure(ax=axes[2]) is fig
    assert t.figure(ax=axes[3]) is fig and c.figure(ax=axes[4]) is fig
    labels = axes[3].get_legend_handles_labels()[1] + axes[4].get_legend_handles_labels()[1]
    assert "tracked centre" in labels and any(s.startswith("contour at") for s in labels)
    assert isinstance(spm_scan.plot(c.path), Figure)  # spm-scan plot's two panels
    assert spm_scan.inspect(t.path)["kind"] == "track"
    assert isinstance(spm_scan.read_scan(t.path), spm_scan.Track)
