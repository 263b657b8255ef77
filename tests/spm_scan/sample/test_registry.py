"""The dataset registry: entries, checksums, name-or-path samples, path safety, describe."""

from __future__ import annotations

import importlib.util
import json
import os
import site
import sys
from pathlib import Path

import numpy as np
import pytest

from spm_scan.base.errors import ConfigError
from spm_scan.sample import registry as registry
from spm_scan.sample.registry import (
    FEATURES,
    DatasetEntry,
    dataset_dir,
    dataset_path,
    describe,
    get_dataset,
    list_datasets,
    load_dataset,
    resolve_sample,
    verify,
)
from spm_scan.sample.topography import Topography

NAMES = {
    "pto-particles",
    "pto-particles-gwy",
    "chip",
    "bipm-grating",
    "ibw-grains",
    "sxm-grains",
    "stm-lattice",
    "ncafm-lattice",
    "spiepy-vacancies",
}
NEEDS = {"pto-particles-gwy": "gwyfile", "ibw-grains": "igor2"} | {
    n: "nanonispy2" for n in ("sxm-grains", "stm-lattice", "ncafm-lattice")
}
SHAPES = {
    "pto-particles": ((256, 256), 39.2157),
    "pto-particles-gwy": ((256, 256), 39.2157),
    "chip": ((300, 300), 266.667),
    "bipm-grating": ((500, 500), 10.0),
    "ibw-grains": ((256, 256), 7.84314),
    "sxm-grains": ((256, 256), 19.53125),
    "stm-lattice": ((256, 256), 0.015625),
    "ncafm-lattice": ((128, 128), 0.015625),
    "spiepy-vacancies": ((256, 256), 0.1),
}


def _fake_root(tmp_path: Path, datasets: list[dict[str, object]]) -> Path:
    root = tmp_path / "datasets"
    root.mkdir()
    (root / "PROVENANCE.md").write_text("test\n")
    (root / "registry.json").write_text(json.dumps({"version": 1, "datasets": datasets}))
    return root


def _record(**over: object) -> dict[str, object]:
    rec: dict[str, object] = {
        "name": "tiny",
        "file": "tiny.gsf",
        "sha256": "0" * 64,
        "channel": None,
        "pixel_size_nm": None,
        "description": "a test file",
        "features": ["maxima"],
        "licence": "MIT",
        "licence_file": "LICENSE",
        "source": "tests",
    }
    rec.update(over)
    return rec


def test_the_table_lists_every_named_sample() -> None:
    entries = list_datasets()
    assert {e.name for e in entries} == NAMES
    for e in entries:
        assert isinstance(e, DatasetEntry)
        assert set(e.features) <= set(FEATURES) and e.features
        assert (dataset_dir() / e.licence_file).is_file(), e.name
        assert e.description and e.licence and e.source
        json.dumps(e.to_dict())


@pytest.mark.parametrize("name", sorted(NAMES))
def test_checksums_match(name: str) -> None:
    p = verify(get_dataset(name))
    assert p.is_file() and dataset_dir().resolve() in p.parents


@pytest.mark.parametrize("name", sorted(NAMES))
def test_each_entry_loads(name: str) -> None:
    if name in NEEDS:
        pytest.importorskip(NEEDS[name])
    topo = load_dataset(name)
    shape, px = SHAPES[name]
    assert topo.shape == shape
    assert topo.pixel_size_nm == pytest.approx(px, rel=1e-4)
    entry = get_dataset(name)
    if entry.channel is not None:
        assert topo.metadata["channel"] == entry.channel


def test_every_licence_folder_is_shipped() -> None:
    root = dataset_dir()
    for sub in ("scifidatasets", "pyspm", "pynxtools-spm", "spiepy"):
        assert (root / sub / "LICENSE").is_file()
    for kept in ("pto_110_virgin.gsf", "PTO_110_Virgin0001.gwy", "GwiddionReader_chip.gsf"):
        assert (root / kept).is_file()
    assert (root / "LICENSE-scifidatasets").is_file()


def test_unknown_name_lists_the_known_ones() -> None:
    with pytest.raises(ConfigError, match="chip") as info:
        get_dataset("nope")
    assert "'nope'" in str(info.value)


def test_resolve_sample_name_or_path(tmp_path: Path) -> None:
    path, channel, px = resolve_sample("ncafm-lattice")
    assert path == dataset_dir().resolve() / "pynxtools-spm/A151216.123306-02602.sxm"
    assert channel == "Frequency_Shift" and px is None
    assert resolve_sample("spiepy-vacancies")[2] == pytest.approx(0.1)
    f = tmp_path / "mine.gsf"
    assert resolve_sample(str(f)) == (f, None, None)  # a path, existing or not
    assert resolve_sample(f) == (f, None, None)
    assert resolve_sample("some/dir/chip") == (Path("some/dir/chip"), None, None)
    with pytest.raises(ConfigError, match="neither a bundled dataset"):
        resolve_sample("no-such-sample")


def test_resolve_sample_existing_file_with_a_name_like_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "myscan").write_bytes(b"x")
    assert resolve_sample("myscan") == (Path("myscan"), None, None)


def test_verify_reports_a_mismatch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = _fake_root(tmp_path, [_record()])
    (root / "tiny.gsf").write_bytes(b"not the registered bytes")
    monkeypatch.setenv("SPM_SCAN_DATASETS", str(root))
    with pytest.raises(ConfigError, match="sha256 mismatch") as info:
        verify(get_dataset("tiny"))
    assert "0" * 64 in str(info.value)
    (root / "tiny.gsf").unlink()
    with pytest.raises(ConfigError, match="missing"):
        verify(get_dataset("tiny"))


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ("../outside.gsf", r"'\.\.'"),
        ("sub/../../outside.gsf", r"'\.\.'"),
        ("/etc/passwd", "absolute"),
        ("C:/data/x.gsf", "absolute"),
        ("sub\\x.gsf", "separators"),
        ("", "relative file path"),
    ],
)
def test_registry_paths_cannot_escape(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, bad: str, message: str
) -> None:
    root = _fake_root(tmp_path, [_record(file=bad)])
    monkeypatch.setenv("SPM_SCAN_DATASETS", str(root))
    with pytest.raises(ConfigError, match=message):
        list_datasets()
    with pytest.raises(ConfigError):
        dataset_path(bad)


def test_symlink_out_of_the_folder_is_rejected(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    outside = tmp_path / "secret.gsf"
    outside.write_bytes(b"outside")
    root = _fake_root(tmp_path, [_record(file="link.gsf"), _record(name="dir", file="d/x.gsf")])
    os.symlink(outside, root / "link.gsf")
    os.symlink(tmp_path, root / "d")
    (tmp_path / "x.gsf").write_bytes(b"x")
    monkeypatch.setenv("SPM_SCAN_DATASETS", str(root))
    for name in ("tiny", "dir"):
        with pytest.raises(ConfigError, match="outside the datasets folder"):
            resolve_sample(name)
        with pytest.raises(ConfigError, match="outside the datasets folder"):
            verify(get_dataset(name))
    with pytest.raises(ConfigError):
        dataset_path("link.gsf")
    inside = root / "real.gsf"
    inside.write_bytes(b"in")
    os.symlink(inside, root / "ok.gsf")  # a link that stays inside is fine
    assert dataset_path("ok.gsf") == inside.resolve()


@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"name": "Bad Name"}, "name"),
        ({"sha256": "abc"}, "sha256"),
        ({"features": ["peaks"]}, "features"),
        ({"features": []}, "features"),
        ({"pixel_size_nm": -1}, "pixel_size_nm"),
        ({"pixel_size_nm": True}, "pixel_size_nm"),
        ({"channel": ""}, "channel"),
        ({"colour": "red"}, "unknown field"),
        ({"description": ""}, "description"),
    ],
)
def test_malformed_entries_name_the_field(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, over: dict[str, object], message: str
) -> None:
    root = _fake_root(tmp_path, [_record(**over)])
    monkeypatch.setenv("SPM_SCAN_DATASETS", str(root))
    with pytest.raises(ConfigError, match=message):
        list_datasets()


def test_duplicate_names_and_bad_json(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = _fake_root(tmp_path, [_record(), _record()])
    monkeypatch.setenv("SPM_SCAN_DATASETS", str(root))
    with pytest.raises(ConfigError, match="twice"):
        list_datasets()
    (root / "registry.json").write_text("{not json")
    with pytest.raises(ConfigError, match="cannot read"):
        list_datasets()
    (root / "registry.json").unlink()
    with pytest.raises(ConfigError, match="missing"):
        list_datasets()


def test_describe_keys_and_values() -> None:
    topo = load_dataset("pto-particles")
    d = describe(topo)
    for key in ("shape", "pixel_size_nm", "z_min_nm", "z_max_nm", "channel", "orientation"):
        assert key in d
    assert d["shape"] == [256, 256]
    assert d["z_min_nm"] == pytest.approx(float(topo.height_nm.min()))
    assert d["z_max_nm"] == pytest.approx(109.64, abs=0.01)
    assert d["channel"] == "HeightRetrace" and d["z_units"] == "nm"
    assert d["orientation"]["row0"] == "smallest y"
    json.dumps(d)


@pytest.mark.skipif(importlib.util.find_spec("nanonispy2") is None, reason="needs nanonispy2")
def test_describe_a_potential_field() -> None:
    d = describe(load_dataset("ncafm-lattice"))
    assert d["height_is_length"] is False and d["z_units"] == "Hz"
    assert d["z_units_in_file"] == "Hz" and d["orientation"]["flipped_rows"] is True  # SCAN_DIR up


def test_describe_synthetic() -> None:
    topo = Topography(height_nm=np.arange(16.0).reshape(4, 4), pixel_size_nm=2.0)
    d = describe(topo)
    assert d["shape"] == [4, 4] and d["z_max_nm"] == 15.0 and d["size_nm"] == [8.0, 8.0]
    assert d["channel"] is None and d["height_is_length"] is True


def test_dataset_path_still_finds_the_demo_file() -> None:
    assert dataset_path("pto_110_virgin.gsf").name == "pto_110_virgin.gsf"
    assert dataset_path("pyspm/test.sxm").name == "test.sxm"
    with pytest.raises(ConfigError, match="no bundled file"):
        dataset_path("nothing.gsf")
    assert registry.REGISTRY_FILE == "registry.json"


# -- where the datasets folder is found ----------------------------------------------------------
def _installed_copy(where: Path) -> Path:
    """A datasets folder as ``pip`` installs it under a scheme's data directory."""
    share = where / "share" / "spm-scan" / "datasets"
    share.mkdir(parents=True)
    (share / "PROVENANCE.md").write_text("installed copy\n")
    return share


def test_a_pip_install_user_copy_is_found(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``pip install --user`` puts the data files under ``site.getuserbase()`` (e.g.
    ``~/.local/share/spm-scan/datasets``), not under ``sys.prefix``: found there too, after the
    environment's own copy."""
    monkeypatch.delenv("SPM_SCAN_DATASETS", raising=False)
    monkeypatch.setattr(registry, "SOURCE_DATASETS", tmp_path / "no-checkout" / "datasets")
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "venv"))
    user = _installed_copy(tmp_path / "userbase")
    monkeypatch.setattr(site, "getuserbase", lambda: str(tmp_path / "userbase"))
    assert dataset_dir() == user
    prefix_copy = _installed_copy(tmp_path / "venv")
    assert dataset_dir() == prefix_copy  # the environment's own copy comes first


def test_no_datasets_folder_names_every_place_looked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("SPM_SCAN_DATASETS", raising=False)
    monkeypatch.setattr(registry, "SOURCE_DATASETS", tmp_path / "no-checkout" / "datasets")
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "venv"))
    monkeypatch.setattr(site, "getuserbase", lambda: str(tmp_path / "userbase"))
    with pytest.raises(ConfigError) as info:
        dataset_dir()
    msg = str(info.value)
    assert str(tmp_path / "userbase" / "share" / "spm-scan" / "datasets") in msg
    assert str(tmp_path / "venv" / "share" / "spm-scan" / "datasets") in msg
    assert "SPM_SCAN_DATASETS" in msg and "\n" not in msg
