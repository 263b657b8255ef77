"""Issue 21: a contour is ``closed`` only when the loop's end is within the close radius of its
start.

Reproduced first: on a shallow radial Gaussian bump (20 nm high, sigma 60 px at 1 nm/px), the
trace started on the 10 nm isoline (a loop of ~71 nm radius) turned its heading by more than
a whole loop while it swept 146 degrees around the bump (the law's heading wobbles on a slope of
0.12), and the planner then "closed" it at its nearest approach: ``closed`` with
``closure_gap_nm`` = 137 nm and 377 nm of the ~444 nm circumference.  It is now open, with the
gap, and the exit line says so; a bump the trace does close is unchanged.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from spm_scan.base.rows import COL_X_NM, COL_X_SET_NM, COL_Y_NM, COL_Y_SET_NM, ROW
from spm_scan.cli import main
from spm_scan.engine.contour import contour_result
from spm_scan.records.scan import read_scan


def _bump(folder: Path, height_nm: float, sigma_px: float) -> Path:
    n = 256
    ii, jj = np.mgrid[0:n, 0:n] + 0.5
    z = height_nm * np.exp(-((ii - 128) ** 2 + (jj - 128) ** 2) / (2 * sigma_px**2))
    p = folder / f"bump_{height_nm:g}_{sigma_px:g}.npy"
    np.save(p, z)
    p.with_suffix(".json").write_text(json.dumps({"pixel_size_nm": 1.0}))
    return p


@pytest.mark.parametrize(
    ("height", "sigma", "closed"),
    [(20.0, 60.0, False), (100.0, 33.1, True)],
    ids=["open", "closed"],
)
def test_a_loop_is_closed_only_within_the_close_radius(
    height: float, sigma: float, closed: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sample = _bump(tmp_path, height, sigma)
    out = tmp_path / "c.h5"
    args = ["contour", str(sample), "--start", "199", "128", "--level-nm", "10", "--out", str(out)]
    assert main(args) == 0
    first, second = capsys.readouterr().out.splitlines()[:2]
    c = read_scan(out).extras["contour"]
    gap = float(c["closure_gap_nm"])
    assert bool(c["closed"]) is closed
    if closed:
        assert gap <= 1.0 and "closed (loop closed)" in first and "area" in second
    else:
        assert gap > 100.0 and math.isnan(float(c["area_nm2"]))
        assert "nm open (a turn and a quarter of the heading" in first and "gap 137" in first
        assert f"open: its end {gap:.4g} nm from its start" in second


def test_contour_result_applies_the_radius_whoever_asks() -> None:
    rows = np.zeros((50, len(ROW)))
    t = np.linspace(0.0, 1.8 * math.pi, 50)  # 90 % of a circle: the end is 6 nm from the start
    rows[:, COL_X_SET_NM], rows[:, COL_Y_SET_NM] = 10 * np.cos(t), 10 * np.sin(t)
    rows[:, COL_X_NM], rows[:, COL_Y_NM] = rows[:, COL_X_SET_NM], rows[:, COL_Y_SET_NM]
    kw = dict(level_nm=0.0, loop=(0, 50), follow_row=0, polyline_step_nm=1.0)
    r = contour_result(rows, closed=True, close_radius_nm=1.0, **kw)  # type: ignore[arg-type]
    assert not r.closed and r.closure_gap_nm == pytest.approx(20 * math.sin(0.1 * math.pi))
    r = contour_result(rows, closed=True, close_radius_nm=7.0, **kw)  # type: ignore[arg-type]
    assert r.closed and r.area_nm2 > 0
