"""Every kind of HDF5 file the project writes is a NeXus tree that generic tools read:
silx's ``get_default`` finds a plot in each (root ``default`` -> entry ``default`` -> NXdata),
and nexusformat's validator (its bundled NeXus definitions, offline) finds no error but the
one the scatter layout is known to give.

The sweep file is tested with the sweep (tests/spm_scan/jobs/test_sweep.py).
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from spm_scan.api import reconstruct, scan
from spm_scan.jobs.climb import ClimbSettings
from spm_scan.jobs.compare import CompareConfig, compare_sample
from spm_scan.reports.compare import write_report
from spm_scan.reports.summary import write_summary
from spm_scan.sample.readers.gsf import write_gsf
from spm_scan.sample.spec import SampleSpec
from tests.conftest import particle_image

nxdata = pytest.importorskip("silx.io.nxdata")
nxvalidate = pytest.importorskip("nexusformat.nexus.validate")

ROOT = Path(__file__).resolve().parents[3]

SCATTER_AXES = '"@axes" length does not match the signal rank'
"""nexusformat's error on the scatter layout (``axes = [x_nm, y_nm]`` over a 1-D signal),
which silx needs to plot a trajectory as a scatter (spm_scan/records/nexus.py)."""


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("nexus")
    run = scan(
        ROOT / "datasets" / "pto_110_virgin.gsf", (5100, 4500), out=d / "scan.h5", max_path_nm=600
    )
    reconstruct(run, out=d / "map.h5", method="linear")
    write_gsf(d / "particles.gsf", particle_image())
    cmp = compare_sample(
        SampleSpec(path=str(d / "particles.gsf")),
        CompareConfig(
            features=1,
            prominence_nm=10.0,
            border_px=6,
            sweep_lines=(4, 8),
            seed=1,
            climb=ClimbSettings(speed_nm_s=250.0),
        ),
    )
    write_report(cmp, d / "report.h5")
    batch = d / "batch"
    batch.mkdir()
    result = {
        "name": "particles",
        "path": str(d / "particles.gsf"),
        "status": "done",
        "pixel_size_nm": cmp.pixel_size_nm,
        "seconds": 1.0,
        **cmp.to_json(),
    }
    write_summary((result,), batch)
    return {
        "scan": d / "scan.h5",
        "map": d / "map.h5",
        "report": d / "report.h5",
        "batch summary": batch / "summary.h5",
    }


def _nexus_errors(path: Path) -> list[tuple[str, str]]:
    """nexusformat's validation errors of a file, each with the path of its group or field."""
    records: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    logger = nxvalidate.logger
    keep, level, propagate = Keep(), logger.level, logger.propagate
    logger.addHandler(keep)
    logger.setLevel(logging.INFO)
    logger.propagate = False
    try:
        nxvalidate.validate_file(str(path))
    finally:
        logger.removeHandler(keep)
        logger.setLevel(level)
        logger.propagate = propagate
    errors, where = [], "/"
    for r in records:
        msg = r.getMessage()
        m = re.match(r"\s*(?:NX\w+|Field): (/\S*)", msg)
        if m:
            where = m.group(1)
        elif r.levelno == logging.ERROR:  # (CRITICAL: its header and totals)
            errors.append((where, msg.strip()))
    return errors


def _is_scatter(f: h5py.File, where: str) -> bool:
    g = f[where]
    return (
        g.attrs.get("NX_class") == "NXdata"
        and g[g.attrs["signal"]].ndim == 1
        and len(g.attrs["axes"]) == 2
        and all(g.attrs.get(f"{a}_indices") == 0 for a in g.attrs["axes"])
    )


KINDS = ["scan", "map", "report", "batch summary"]


@pytest.mark.parametrize("kind", KINDS)
def test_silx_finds_the_default_plot(files: dict[str, Path], kind: str) -> None:
    with h5py.File(files[kind], "r") as f:
        assert f.attrs["NX_class"] == "NXroot"
        plot = nxdata.get_default(f)
        assert plot is not None, f"{kind}: no default plot"
        assert plot.is_valid, plot.issues
        assert plot.signal.size > 0


@pytest.mark.parametrize("kind", KINDS)
def test_nexusformat_finds_no_error_but_the_scatter_axes(files: dict[str, Path], kind: str) -> None:
    errors = _nexus_errors(files[kind])
    with h5py.File(files[kind], "r") as f:
        other = [(w, e) for w, e in errors if not (e == SCATTER_AXES and _is_scatter(f, w))]
    assert not other, other


def test_the_report_is_plotted_and_indexed_like_a_record(files: dict[str, Path]) -> None:
    with h5py.File(files["report"], "r") as f:
        assert f.attrs["default"] == "summary" and f["summary"].attrs["default"] == "errors"
        errors = f["summary/errors"]
        assert errors.attrs["signal"] == "nonraster_error_nm"
        assert list(errors.attrs["auxiliary_signals"]) == ["atom_error_nm", "raster_error_nm"]
        assert errors.attrs["feature_indices"] == 0
        np.testing.assert_array_equal(errors["feature"][()], [1])
        # links, not copies: the plot is the table
        assert errors["nonraster_error_nm"].id == f["summary/features/nonraster_error_nm"].id
        for which in ("nonraster", "raster", "atom"):
            samples = f[f"feature_01_{which}/samples"]
            assert samples.attrs["x_nm_indices"] == 0 and samples.attrs["y_nm_indices"] == 0
        image = f["feature_01_nonraster/reconstruction"]
        assert (image.attrs["y_nm_indices"], image.attrs["x_nm_indices"]) == (0, 1)
    with h5py.File(files["map"], "r") as f:
        assert f["entry/program_name"].attrs["version"]
        assert (f["entry/map"].attrs["y_nm_indices"], f["entry/map"].attrs["x_nm_indices"]) == (
            0,
            1,
        )
