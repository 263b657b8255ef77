"""``spm_scan.explore``: the command's job from Python, returning the record read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import spm_scan
from tests.spm_scan.jobs.explore_fields import field, plant_for, write_field


def test_explore_returns_the_record_read_back(tmp_path: Path) -> None:
    topo = field()
    path = write_field(tmp_path / "bumps.gsf", topo)
    found = spm_scan.explore(
        path, out=tmp_path / "e.h5", noise_nm=plant_for(topo).height_noise_nm, relocks=0
    )
    assert isinstance(found, spm_scan.Exploration)
    assert found.exit_status == "success" and found.path == tmp_path / "e.h5"
    assert found.features["x_nm"].size == 4
    again = spm_scan.read_scan(found.path)  # what is on disk is what was returned
    assert np.array_equal(again.record.extras["features"]["x_nm"], found.features["x_nm"])
    assert found.result is not None and len(found.result.features) == 4
    assert set(found.explore) >= {"design", "candidates", "climbs", "segments", "drift", "map"}
    fig = found.figure()
    assert fig.axes and fig.axes[0].get_title().startswith("e.h5")
    assert (tmp_path / "e.csv").exists()


def test_a_loaded_sample_is_explored_as_it_is(tmp_path: Path, monkeypatch) -> None:
    """Not read and prepared again by the job (issue 19: jobs take the prepared sample)."""
    from spm_scan.sample import spec as spec_module

    reads: list[str] = []
    real = spec_module.load_topography

    def counting(path, **kw):
        reads.append(str(path))
        return real(path, **kw)

    monkeypatch.setattr(spec_module, "load_topography", counting)
    topo = field()
    sample = spm_scan.load_sample(write_field(tmp_path / "bumps.gsf", topo))
    assert len(reads) == 1
    found = spm_scan.explore(sample, out=tmp_path / "e.h5", region_nm=(30, 30, 60, 60), relocks=0)
    assert len(reads) == 1 and found.exit_status == "success"
    assert found.record.sample["sha256"] == sample.topography.metadata["sha256"]


def test_explore_speaks_as_the_other_calls(tmp_path: Path) -> None:
    """A short repr, a figure into the caller's axes, an unknown option named with its neighbour."""
    import pytest
    from matplotlib.figure import Figure

    from spm_scan.base.errors import ConfigError

    topo = field()
    path = write_field(tmp_path / "bumps.gsf", topo)
    with pytest.raises(ConfigError, match=r"unknown option 'min_prominence'.*'min_prominence_nm'"):
        spm_scan.explore(path, out=tmp_path / "e.h5", min_prominence=1.0)
    assert not (tmp_path / "e.h5").exists()
    found = spm_scan.explore(path, out=tmp_path / "e.h5", relocks=0)
    text = repr(found)
    assert text.startswith("Exploration(e.h5: success, 4 features,") and len(text) < 120, text
    ax = Figure().subplots()
    assert found.figure(ax=ax) is ax.get_figure() and ax.get_title().startswith("e.h5")
