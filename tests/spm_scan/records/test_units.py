"""Every numeric dataset of every file the project writes carries its units, from the one
table (spm_scan/records/units.py), and the units are right where the name alone misleads."""

from __future__ import annotations

from pathlib import Path

import h5py
import pytest

from spm_scan.records.units import DIMENSIONLESS, UNITS, units_of
from tests.spm_scan.every_file import KINDS


def _numeric_datasets(path: Path) -> dict[str, tuple[str, str | None]]:
    """Path in the file -> (dataset name, its units attribute or None), numeric datasets only."""
    found: dict[str, tuple[str, str | None]] = {}
    with h5py.File(path, "r") as f:

        def visit(name: str, obj: object) -> None:
            if isinstance(obj, h5py.Dataset) and obj.dtype.kind in "biuf":
                units = obj.attrs.get("units")
                if isinstance(units, bytes):
                    units = units.decode()
                found[name] = (name.rsplit("/", 1)[-1], units)

        f.visititems(visit)
    return found


@pytest.mark.parametrize("kind", KINDS)
def test_every_numeric_dataset_has_the_units_of_the_table(every_file, kind):
    datasets = _numeric_datasets(every_file[kind])
    assert datasets, kind
    missing = sorted(where for where, (_, units) in datasets.items() if units is None)
    assert not missing, f"{kind}: numeric datasets without units (add them to UNITS): {missing}"
    wrong = {
        where: (units, units_of(name))
        for where, (name, units) in datasets.items()
        if units != units_of(name)
    }
    assert not wrong, f"{kind}: units differ from the table: {wrong}"


def test_the_units_a_suffix_would_get_wrong():
    assert units_of("curvature_per_nm") == "1/nm"  # not nm
    assert units_of("curvature_se_per_nm") == "1/nm"
    assert units_of("theorem1_eta_max") == "1/nm"  # a curvature bound
    assert units_of("area_nm2") == "nm^2"
    assert units_of("feature_area_nm2") == "nm^2"
    assert units_of("k2_s_nm") == "s/nm"
    assert units_of("dsdt_nm_s") == "nm/s"
    assert units_of("slope") == DIMENSIONLESS  # nm/nm
    assert units_of("nonraster_psnr") == "dB"
    assert units_of("gain_kp") == "rad/(s nm)"


def test_derived_names_take_the_units_of_their_quantity():
    assert units_of("raster_error_nm") == units_of("atom_error_nm") == "nm"
    assert units_of("nonraster_error_px") == "px"
    assert units_of("path_to_lock_nm_median_lo") == "nm"
    assert units_of("k1_rad_s_median") == "rad/s"
    assert units_of("lock_rate_hi") == DIMENSIONLESS
    assert units_of("no_such_quantity_nm") is None  # never guessed from the spelling
    assert units_of("raster_no_such_nm") is None


def test_the_table_spells_units_one_way():
    spelled = set(UNITS.values())
    allowed = {
        "nm", "s", "nm/s", "rad", "rad/s", "s/nm", "1/nm", "nm^2", "px", "dB", DIMENSIONLESS,
        "rad/(s nm)", "rad/nm", "rad/(s^2 nm)",
    }  # fmt: skip
    assert spelled <= allowed, spelled - allowed
