"""The Python API (``import spm_scan``): lazy, returns what is on disk, and the worked example
of docs/python_api.md runs as written with the figures leaving matplotlib's backend alone."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import spm_scan
from spm_scan.base.errors import SpmScanError

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "python_api.md"
SLOW_MARK = "<!-- slow:"
API = ("load_sample", "scan", "read_scan", "reconstruct", "compare", "__version__")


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
    ns = _run_cells(_cells(slow=False), tmp_path, monkeypatch)
    run, m, sample = ns["run"], ns["m"], ns["sample"]
    for name in ("climb.h5", "map.h5", "climb.png", "map.png", "sample.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert run.path == Path("climb.h5") and run.exit_status == "success"
    assert run.lock is not None and run.lock["uncertainty_nm"] > 0
    assert isinstance(run.columns["z_nm"], np.ndarray) and run.columns["z_nm"].size > 100
    assert sample.height_nm.shape == (256, 256)
    assert m.image_nm.shape == m.valid.shape == (m.y_nm.size, m.x_nm.size)
    assert 0 < m.coverage <= 1


def test_objects_are_what_is_on_disk(tmp_path: Path) -> None:
    from spm_scan.records.scan import read_scan

    sample = spm_scan.load_sample(ROOT / "datasets" / "pto_110_virgin.gsf")
    run = spm_scan.scan(sample, (5100, 4500), out=tmp_path / "s.h5", max_path_nm=400)
    disk = read_scan(tmp_path / "s.h5")
    assert run.result is not None and run.result.samples == disk.n_committed
    for k, v in disk.columns.items():
        np.testing.assert_array_equal(run.columns[k], v)
    m = spm_scan.reconstruct(str(run.path), out=tmp_path / "m.h5", pixel_size_nm=20.0)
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
    spm_scan.scan(sample, (5100, 4500), out=tmp_path / "a.h5", max_path_nm=100)
    assert len(reads) == 1  # the loaded sample itself
    spm_scan.scan(gsf, (5100, 4500), out=tmp_path / "b.h5", max_path_nm=100)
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
        spm_scan.scan("pto-particles", (5100, 4500), out=tmp_path / "s.h5", max_path_nm=10)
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
