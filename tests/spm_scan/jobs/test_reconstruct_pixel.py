"""``reconstruct``'s default pixel is the samples' spacing, not the image's, and it says so."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from spm_scan.base.errors import ConfigError
from spm_scan.cli import main
from spm_scan.jobs.reconstruct import MAX_DEFAULT_PIXELS, samples_spacing_nm
from spm_scan.records.scan import read_scan


@pytest.mark.parametrize("kind", ["scan", "raster", "contour", "track"])
def test_the_default_pixel_is_one_per_sample_over_their_box(every_file, kind, tmp_path, capsys):
    rec = read_scan(every_file[kind])
    x, y = rec.columns["x_nm"], rec.columns["y_nm"]
    out = tmp_path / "m.h5"
    assert main(["reconstruct", str(every_file[kind]), "--out", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    expected = math.sqrt(np.ptp(x) * np.ptp(y) / x.size)
    assert d["pixel_size_nm"] == pytest.approx(expected, rel=1e-12)
    assert d["pixel_size_nm"] < d["image_pixel_size_nm"] / 4  # the image's pixel: 4x5 px
    ny, nx = d["shape"]
    assert nx * ny == pytest.approx(x.size, rel=0.1)
    assert "one pixel per sample" in d["pixel_size_from"]


def test_the_cli_says_which_pixel_it_chose(every_file, tmp_path, capsys):
    assert main(["reconstruct", str(every_file["scan"]), "--out", str(tmp_path / "m.h5")]) == 0
    line = capsys.readouterr().out
    assert "(the samples' spacing: one pixel per sample over their" in line
    assert "the image's pixel is 39.2157 nm)" in line
    args = ["--pixel-size-nm", "10", "--out", str(tmp_path / "n.h5")]
    assert main(["reconstruct", str(every_file["scan"]), *args]) == 0
    assert "px of 10 nm, " in capsys.readouterr().out  # given: nothing to explain


def test_samples_on_a_line_take_their_step_and_a_point_is_an_error():
    x = np.linspace(0.0, 100.0, 101)
    px, why = samples_spacing_nm(x, np.zeros_like(x), (0.0, 0.0, 100.0, 0.0))
    assert px == pytest.approx(1.0) and "median step" in why
    with pytest.raises(ConfigError, match="all at one point"):
        samples_spacing_nm(np.zeros(5), np.zeros(5), (0.0, 0.0, 0.0, 0.0))


def test_more_samples_than_the_pixel_cap_are_capped():
    n = MAX_DEFAULT_PIXELS + MAX_DEFAULT_PIXELS // 4
    x = np.linspace(-1e4, 1e4, n)  # steps of 0.004 nm
    box = (-1e4, -1e4, 1e4, 1e4)
    px, why = samples_spacing_nm(x, np.zeros_like(x), box)
    assert (2e4 / px) ** 2 == pytest.approx(MAX_DEFAULT_PIXELS) and "at most" in why
