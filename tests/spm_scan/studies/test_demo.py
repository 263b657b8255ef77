"""The demo on the bundled real image: every feature locked, sub-pixel."""

from __future__ import annotations

import re

from spm_scan.records.scan import read_scan
from spm_scan.studies.demo import run_demo


def test_demo_locks_every_feature_subpixel(tmp_path):
    lines = run_demo(tmp_path, features=3, compare=False)
    text = "\n".join(lines)
    assert "locked 3/3" in text
    median_px = float(re.search(r"median error [0-9.]+ nm = ([0-9.]+) px", text).group(1))
    assert median_px < 0.2
    assert (tmp_path / "climbs.png").stat().st_size > 10_000
    assert (tmp_path / "climb_01_map.gsf").is_file()
    for k in (1, 2, 3):
        rec = read_scan(tmp_path / f"climb_{k:02d}.h5")
        assert rec.exit_status == "success" and rec.lock is not None
