"""Map files read back: a damaged or edited map is one line naming the file and what is wrong."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

from spm_scan.base.errors import RecordingError, SpmScanError
from spm_scan.cli import main
from spm_scan.records.maps import read_map, write_map


def _map(folder: Path) -> Path:
    img = np.arange(12.0).reshape(3, 4)
    meta = {"method": "linear", "pixel_size_nm": 0.5, "scan": "s.h5", "samples": 10}
    return write_map(
        folder / "m.h5", img, img > 2, x0_nm=1.0, y0_nm=2.0, pixel_size_nm=0.5, metadata=meta
    )


def _replace(name: str, value: object) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        del f[name]
        if value is not None:
            f[name] = value

    return edit


DAMAGE = {
    "no x_nm": (_replace("entry/map/x_nm", None), "/entry/map/x_nm is not a 1-D array"),
    "string y_nm": (_replace("entry/map/y_nm", "abc"), "/entry/map/y_nm is not a 1-D array"),
    "nan x_nm": (_replace("entry/map/x_nm", np.full(4, np.nan)), "x_nm or y_nm holds a value"),
    "short x_nm": (_replace("entry/map/x_nm", np.zeros(3)), "x_nm (3,): expected one"),
    "no valid": (_replace("entry/map/valid", None), "/entry/map/valid is not a 2-D array"),
    "3-D valid": (_replace("entry/map/valid", np.zeros((3, 2, 2))), "valid is not a 2-D"),
    "string image": (_replace("entry/map/image_nm", "abc"), "image_nm is not a 2-D array"),
    "config not JSON": (_replace("entry/config_json", "abc"), "/entry/config_json: not JSON"),
    "config an array": (_replace("entry/config_json", np.zeros(3)), "config_json is not a str"),
    "config a list": (_replace("entry/config_json", "[1]"), "config_json is not a JSON object"),
    "pixel a string": (
        _replace("entry/config_json", '{"pixel_size_nm": "x"}'),
        "the pixel size 'x' nm is not a finite number > 0",
    ),
}


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_a_damaged_map_is_one_line(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each was "internal error (a bug...)" in inspect and plot (KeyError, ValueError,
    TypeError, JSONDecodeError, matplotlib's NaN axis limits)."""
    edit, says = DAMAGE[case]
    path = _map(tmp_path)
    with h5py.File(path, "r+") as f:
        edit(f)
    with pytest.raises(SpmScanError, match=str(path)) as err:
        read_map(path)
    assert says in str(err.value) and "cannot read the map" not in str(err.value)
    for args in (["inspect", str(path)], ["plot", str(path), "--out", str(tmp_path / "p.png")]):
        assert main(args) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and says in lines[0], lines


def test_an_intact_map_reads_back(tmp_path: Path) -> None:
    m = read_map(_map(tmp_path))
    assert m["image_nm"].shape == m["valid"].shape == (3, 4)
    np.testing.assert_allclose(m["x_nm"], 1.0 + (np.arange(4) + 0.5) * 0.5)
    assert m["pixel_size_nm"] == 0.5 and m["metadata"]["method"] == "linear"
    with pytest.raises(RecordingError, match="no /entry/map/image_nm"):
        with h5py.File(tmp_path / "e.h5", "w"):
            pass
        read_map(tmp_path / "e.h5")
