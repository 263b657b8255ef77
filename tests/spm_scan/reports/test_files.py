"""What ``inspect`` says and ``plot`` draws of a scan record whose lock lacks fields."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spm_scan.cli import main
from spm_scan.records.scan import ScanWriter


def test_a_lock_without_its_standard_fields_is_said_and_drawn(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The writer takes any lock fields (``set_lock({"x_nm": 1.0})``) and the reader returns
    what is there; ``inspect`` and ``plot`` of such a record (or of one whose ``/entry/lock/y_nm``
    was lost) ended with "internal error (a bug...)": KeyError 'y_nm'.  A missing field is nan."""
    path = tmp_path / "partial.h5"
    rows = np.zeros((64, 8))
    rows[:, 0] = np.arange(64) * 1e-3
    rows[:, 1] = np.linspace(0.0, 5.0, 64)
    w = ScanWriter(path, config={}, instrument={}, sample={}, controller={})
    w.append(rows)
    w.set_lock({"x_nm": 1.0})
    w.close("success")
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr()
    assert out.err == ""
    assert "lock at (1, nan) nm +- nan nm, orbit nan nm" in out.out
    assert main(["plot", str(path), "--out", str(tmp_path / "p.png"), "--no-window"]) == 0
    assert capsys.readouterr().err == ""
    assert (tmp_path / "p.png").stat().st_size > 0
