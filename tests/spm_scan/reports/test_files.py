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


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("report")
    y, x = np.mgrid[0:32, 0:32]
    z = 3 * np.exp(-((x - 10) ** 2 + (y - 12) ** 2) / 8) + 2 * np.exp(
        -((x - 22) ** 2 + (y - 20) ** 2) / 6
    )
    np.save(folder / "bumps.npy", z)
    out = folder / "rep.h5"
    args = ["compare", str(folder / "bumps.npy"), "--pixel-size-nm", "1", "--features", "2"]
    assert main([*args, "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize(
    ("value", "code", "says"),
    [
        (None, 0, ""),
        ("abc", 2, "/summary/features/atom_path_nm: expected a column of 2 rows, got shape ()"),
        (np.zeros((2, 2)), 2, "atom_path_nm: expected a column of 2 rows, got shape (2, 2)"),
        (np.zeros(3), 2, "atom_path_nm: expected a column of 2 rows, got shape (3,)"),
    ],
    ids=["missing", "string", "2-D", "longer"],
)
def test_a_report_with_a_damaged_column_is_drawn_or_one_line(
    value: object,
    code: int,
    says: str,
    report: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``plot`` of a comparison report whose ``/summary/features/atom_path_nm`` was lost or
    edited: "internal error" (KeyError, IndexError, matplotlib's shape ValueError) before."""
    import shutil

    import h5py

    bad = tmp_path / "rep.h5"
    shutil.copy(report, bad)
    with h5py.File(bad, "r+") as f:
        del f["summary/features/atom_path_nm"]
        if value is not None:
            f["summary/features/atom_path_nm"] = value
    capsys.readouterr()
    assert main(["plot", str(bad), "--out", str(tmp_path / "p.png")]) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [] if code == 0 else (len(err) == 1 and says in err[0] and str(bad) in err[0])


@pytest.fixture(scope="module")
def explored(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("explored")
    y, x = np.mgrid[0:48, 0:48]
    z = 3 * np.exp(-((x - 14) ** 2 + (y - 16) ** 2) / 8) + 2 * np.exp(
        -((x - 32) ** 2 + (y - 30) ** 2) / 8
    )
    np.save(folder / "b.npy", z)
    out = folder / "e.h5"
    assert (
        main(["explore", str(folder / "b.npy"), "--pixel-size-nm", "1", "--out", str(out), "-q"])
        == 0
    )
    return out


@pytest.mark.parametrize(
    ("field", "damage"),
    [
        ("explore/drift/vx_nm_s", "delete"),
        ("explore/drift/corrected", "3-D"),
        ("explore/design/feature_size_nm", "text"),
        ("explore/design/x0_nm", "text"),
        ("explore/segments/path_nm", "text"),
        ("explore/segments/row_end", "text"),
        ("explore/candidates/route_order", "3-D"),
        ("explore/map/x0_nm", "delete"),
        ("explore/map/image_nm", "3-D"),
        ("features/x_nm", "text"),
    ],
)
def test_a_damaged_explore_record_is_said_and_drawn(
    explored: Path, field: str, damage: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``inspect`` and ``plot`` of an explore record whose ``/entry/explore`` or
    ``/entry/features`` field is lost, text or of another shape ended with "internal error"
    (KeyError, ValueError, TypeError: 25 of 445 such damages for inspect, 41 for plot). What is
    damaged now reads as nan; the rest is said and drawn."""
    import shutil

    import h5py

    path = tmp_path / "damaged.h5"
    shutil.copy(explored, path)
    with h5py.File(path, "r+") as f:
        name = f"entry/{field}"
        assert name in f, name
        del f[name]
        if damage == "text":
            f[name] = "garbage"
        elif damage == "3-D":
            f.create_dataset(name, data=np.zeros((3, 2, 2)))
    capsys.readouterr()
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr()
    assert out.err == "" and "features in /entry/features" in out.out
    assert main(["plot", str(path), "--out", str(tmp_path / "p.png"), "--no-window"]) == 0
    assert "internal error" not in capsys.readouterr().err
    assert (tmp_path / "p.png").stat().st_size > 0
