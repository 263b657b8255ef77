"""Tests of spm_scan.sample.topography: readers, the GSF writer, the Topography type."""

from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from spm_scan.base.errors import ConfigError, FormatNotSupportedError, SpmScanError, TopographyError
from spm_scan.base.units import length_unit_to_nm, pixel_to_xy
from spm_scan.sample import readers
from spm_scan.sample.readers import load_topography, register_reader, supported_suffixes
from spm_scan.sample.readers.gsf import write_gsf
from spm_scan.sample.topography import Topography

DATASETS = Path(__file__).resolve().parents[3] / "datasets"
CHIP = DATASETS / "GwiddionReader_chip.gsf"
PTO_GWY = DATASETS / "PTO_110_Virgin0001.gwy"
PTO_GSF = DATASETS / "pto_110_virgin.gsf"


def make_gsf(
    path: Path,
    data: np.ndarray | None = None,
    *,
    header: dict[str, object] | None = None,
    nx: int | None = None,
    ny: int | None = None,
    drop: tuple[str, ...] = (),
    payload: bytes | None = None,
) -> Path:
    """Write a GSF file by hand (independently of write_gsf), with controllable defects."""
    if data is None:
        data = np.arange(8 * 6, dtype=np.float32).reshape(6, 8) * 1e-9
    ny_, nx_ = data.shape
    fields: dict[str, object] = {
        "XRes": nx if nx is not None else nx_,
        "YRes": ny if ny is not None else ny_,
        "XReal": nx_ * 2e-9,
        "YReal": ny_ * 2e-9,
        "XYUnits": "m",
        "ZUnits": "m",
        "Title": "Height",
    }
    fields.update(header or {})
    for k in drop:
        fields.pop(k, None)
    text = "Gwyddion Simple Field 1.0\n" + "".join(f"{k} = {v}\n" for k, v in fields.items())
    raw = text.encode("utf-8")
    raw += b"\0" * (4 - len(raw) % 4)
    body = payload if payload is not None else np.asarray(data, dtype="<f4").tobytes()
    path.write_bytes(raw + body)
    return path


def sample_topo(ny: int = 12, nx: int = 17, seed: int = 0) -> Topography:
    rng = np.random.default_rng(seed)
    return Topography(
        height_nm=rng.normal(50.0, 20.0, size=(ny, nx)),
        pixel_size_nm=3.25,
        origin_nm=(-100.0, 250.5),
        metadata={"source": "synthetic", "channel": "ZSensor"},
    )


# --------------------------------------------------------------------------------------
# GSF round trip and units
# --------------------------------------------------------------------------------------
def test_gsf_round_trip(tmp_path: Path) -> None:
    topo = sample_topo()
    out = tmp_path / "rt.gsf"
    write_gsf(out, topo)
    back = load_topography(out)
    assert back.shape == topo.shape
    np.testing.assert_allclose(back.height_nm, topo.height_nm, rtol=2e-7, atol=1e-12)
    # stored as float32 metres: the values are those float32 numbers, converted back to nm
    expected = (topo.height_nm * 1e-9).astype(np.float32).astype(np.float64) * 1e9
    np.testing.assert_array_equal(back.height_nm, expected)
    assert back.pixel_size_nm == pytest.approx(topo.pixel_size_nm, rel=1e-12)
    assert back.origin_nm == pytest.approx(topo.origin_nm, rel=1e-12)
    assert back.metadata["channel"] == "ZSensor"
    assert back.metadata["z_units_in_file"] == "m"
    assert back.metadata["xy_units_in_file"] == "m"
    assert back.metadata["format"] == "gsf"
    assert not list(tmp_path.glob(".*tmp")), "temporary file left behind"


def test_gsf_written_in_metres_reads_back_in_nm(tmp_path: Path) -> None:
    topo = Topography(height_nm=np.full((5, 6), 42.0), pixel_size_nm=10.0)
    out = tmp_path / "m.gsf"
    write_gsf(out, topo)
    raw = out.read_bytes()
    assert raw.startswith(b"Gwyddion Simple Field 1.0\n")
    header = raw[: raw.index(b"\0")].decode()
    assert "ZUnits = m\n" in header and "XYUnits = m\n" in header
    start = raw.index(b"\0") + 4 - raw.index(b"\0") % 4
    assert start % 4 == 0 and len(raw) - start == 5 * 6 * 4
    stored = np.frombuffer(raw, "<f4", offset=start)
    np.testing.assert_allclose(stored, 42e-9, rtol=1e-7)  # metres in the file
    back = load_topography(out)
    np.testing.assert_allclose(back.height_nm, 42.0, rtol=1e-7)  # nm in memory
    assert back.size_nm == pytest.approx((60.0, 50.0))


def test_gsf_keeps_provenance_in_header(tmp_path: Path) -> None:
    topo = sample_topo().with_height(sample_topo().height_nm + 1, {"step": "shift", "by": 1})
    out = tmp_path / "prov.gsf"
    write_gsf(out, topo)
    back = load_topography(out)
    assert back.metadata["header"]["spm_scan_source"] == "synthetic"
    assert json.loads(back.metadata["header"]["spm_scan_processing"]) == [
        {"step": "shift", "by": 1}
    ]
    assert back.metadata["processing"] == []  # the file is the new starting point


@pytest.mark.parametrize(
    ("xy_unit", "z_unit", "xy_nm", "z_nm"),
    [
        ("m", "m", 1e9, 1e9),
        ("mm", "mm", 1e6, 1e6),
        ("um", "µm", 1e3, 1e3),
        ("µm", "μm", 1e3, 1e3),
        ("nm", "nm", 1.0, 1.0),
        ("pm", "pm", 1e-3, 1e-3),
        ("Å", "Å", 0.1, 0.1),
        ("A", "Å", 0.1, 0.1),
    ],
)
def test_gsf_units_convert_to_nm(
    tmp_path: Path, xy_unit: str, z_unit: str, xy_nm: float, z_nm: float
) -> None:
    data = np.linspace(-1.0, 2.0, 30, dtype=np.float32).reshape(5, 6)
    path = make_gsf(
        tmp_path / "u.gsf",
        data,
        header={
            "XReal": 6 * 0.5,
            "YReal": 5 * 0.5,
            "XOffset": 2.0,
            "YOffset": -3.0,
            "XYUnits": xy_unit,
            "ZUnits": z_unit,
        },
    )
    t = load_topography(path)
    np.testing.assert_allclose(t.height_nm, data.astype(float) * z_nm, rtol=1e-12)
    assert t.pixel_size_nm == pytest.approx(0.5 * xy_nm, rel=1e-12)
    assert t.origin_nm == pytest.approx((2.0 * xy_nm, -3.0 * xy_nm), rel=1e-12)
    assert t.metadata["z_units_in_file"] == z_unit
    assert t.metadata["xy_units_in_file"] == xy_unit


def test_length_unit_table() -> None:
    assert length_unit_to_nm("m") == 1e9
    assert length_unit_to_nm(" nm ") == 1.0
    assert length_unit_to_nm("km") == pytest.approx(1e12)
    assert length_unit_to_nm("fm") == pytest.approx(1e-6)
    assert length_unit_to_nm("A") is None
    assert length_unit_to_nm("A", lateral=True) == pytest.approx(0.1)
    for not_length in ("V", "deg", "Hz", "", "mV", "nA"):
        assert length_unit_to_nm(not_length) is None, not_length


def test_gsf_missing_units_assume_metres(tmp_path: Path) -> None:
    path = make_gsf(tmp_path / "nounits.gsf", drop=("XYUnits", "ZUnits"))
    t = load_topography(path)
    assert t.pixel_size_nm == pytest.approx(2.0)
    assert t.height_nm[0, 1] == pytest.approx(1.0, rel=1e-6)
    assert t.metadata["z_units_in_file"] is None
    assert t.metadata["xy_units_in_file"] is None
    assert len(t.metadata["units_assumed"]) == 2


def test_gsf_caller_pixel_size_fills_missing_real_size(tmp_path: Path) -> None:
    path = make_gsf(tmp_path / "noreal.gsf", drop=("XReal", "YReal"))
    t = load_topography(path, pixel_size_nm=7.5)
    assert t.pixel_size_nm == 7.5
    assert t.metadata["pixel_size_source"] == "caller"


def test_caller_pixel_size_overrides_file(tmp_path: Path) -> None:
    path = make_gsf(tmp_path / "over.gsf")
    assert load_topography(path).pixel_size_nm == pytest.approx(2.0)
    assert load_topography(path, pixel_size_nm=3.0).pixel_size_nm == 3.0


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), "x"])
def test_bad_caller_pixel_size_is_config_error(tmp_path: Path, bad: object) -> None:
    path = make_gsf(tmp_path / "ok.gsf")
    with pytest.raises(ConfigError, match="pixel_size_nm"):
        load_topography(path, pixel_size_nm=bad)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------
# bundled data
# --------------------------------------------------------------------------------------
def test_bundled_chip_gsf() -> None:
    t = load_topography(CHIP)
    assert t.shape == (300, 300)
    assert t.pixel_size_nm == pytest.approx(80_000.0 / 300, rel=1e-9)  # ~266.7 nm
    assert t.metadata["channel"] == "Topography"
    assert t.metadata["sha256"] == hashlib.sha256(CHIP.read_bytes()).hexdigest()
    assert t.metadata["source"] == str(CHIP)
    relief = float(np.ptp(t.height_nm))
    assert 5_000 < relief < 9_000  # ~7 µm of relief, in nm


def test_bundled_pto_gsf_needs_no_extra() -> None:
    t = load_topography(PTO_GSF)
    assert t.shape == (256, 256)
    assert t.pixel_size_nm == pytest.approx(39.2157, rel=1e-5)
    assert t.metadata["channel"] == "HeightRetrace"
    assert t.metadata["header"]["spm_scan_source"] == "PTO_110_Virgin0001.gwy"
    assert (
        t.metadata["header"]["spm_scan_sha256"] == hashlib.sha256(PTO_GWY.read_bytes()).hexdigest()
    )
    h = t.height_nm
    assert 100 < h.max() < 120 and -20 < h.min() < 0  # particles up to ~110 nm, in nm
    assert abs(float(np.median(h))) < 2


def test_bundled_pto_gwy() -> None:
    pytest.importorskip("gwyfile")
    t = load_topography(PTO_GWY)
    assert t.shape == (256, 256)
    assert t.pixel_size_nm == pytest.approx(39.2157, rel=1e-5)
    assert t.metadata["channel"] == "HeightRetrace"  # default: first with "height"
    assert t.metadata["format"] == "gwy"
    assert t.metadata["sha256"] == hashlib.sha256(PTO_GWY.read_bytes()).hexdigest()
    assert t.metadata["channels_in_file"] == [
        "HeightRetrace",
        "AmplitudeRetrace",
        "DeflectionRetrace",
        "PhaseRetrace",
    ]
    # the shipped GSF is this channel, converted to nm, raw
    g = load_topography(PTO_GSF)
    np.testing.assert_allclose(g.height_nm, t.height_nm, rtol=2e-7, atol=1e-9)
    amp = load_topography(PTO_GWY, channel="amplituderetrace")  # case-insensitive fallback
    assert amp.metadata["channel"] == "AmplitudeRetrace"
    assert float(amp.height_nm.max()) < 2.0  # 1.6e-9 m = 1.6 nm


def test_gwy_missing_channel_lists_available() -> None:
    pytest.importorskip("gwyfile")
    with pytest.raises(TopographyError) as info:
        load_topography(PTO_GWY, channel="Topo")
    msg = str(info.value)
    assert PTO_GWY.name in msg and "'Topo'" in msg
    assert "HeightRetrace" in msg and "PhaseRetrace" in msg


def test_gwy_non_length_channel_is_rejected() -> None:
    pytest.importorskip("gwyfile")
    with pytest.raises(TopographyError, match=r"unit 'deg'") as info:
        load_topography(PTO_GWY, channel="PhaseRetrace")
    assert PTO_GWY.name in str(info.value)


def test_gwy_without_gwyfile_says_install_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "gwyfile", None)  # makes `import gwyfile` fail
    with pytest.raises(FormatNotSupportedError, match=r"spm-scan\[formats\]") as info:
        load_topography(PTO_GWY)
    assert PTO_GWY.name in str(info.value)


# --------------------------------------------------------------------------------------
# bad files: every one raises TopographyError naming the file
# --------------------------------------------------------------------------------------
def _raises_naming(path: Path, match: str, **kw: object) -> TopographyError:
    with pytest.raises(TopographyError, match=match) as info:
        load_topography(path, **kw)  # type: ignore[arg-type]
    assert path.name in str(info.value), str(info.value)
    assert isinstance(info.value, ValueError) and isinstance(info.value, SpmScanError)
    return info.value


def test_missing_file(tmp_path: Path) -> None:
    _raises_naming(tmp_path / "nothere.gsf", "not found")


def test_directory_is_not_a_file(tmp_path: Path) -> None:
    d = tmp_path / "folder.gsf"
    d.mkdir()
    _raises_naming(d, "not a regular file")


@pytest.mark.parametrize("suffix", [".gsf", ".npy", ".gwy"])
def test_empty_file(tmp_path: Path, suffix: str) -> None:
    p = tmp_path / f"empty{suffix}"
    p.write_bytes(b"")
    if suffix == ".gwy":
        pytest.importorskip("gwyfile")
    _raises_naming(p, "empty")


def test_unknown_suffix_lists_supported(tmp_path: Path) -> None:
    p = tmp_path / "scan.xyz"
    p.write_text("1 2 3\n")
    with pytest.raises(FormatNotSupportedError) as info:
        load_topography(p)
    msg = str(info.value)
    assert "scan.xyz" in msg and ".gsf" in msg and ".npy" in msg and ".gwy" in msg


def test_suffix_is_case_insensitive(tmp_path: Path) -> None:
    p = make_gsf(tmp_path / "UPPER.GSF")
    assert load_topography(p).shape == (6, 8)


def test_gsf_wrong_magic(tmp_path: Path) -> None:
    p = tmp_path / "garbage.gsf"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 8)
    _raises_naming(p, "not a Gwyddion Simple Field")


def test_gsf_truncated_data(tmp_path: Path) -> None:
    data = np.ones((6, 8), np.float32)
    p = make_gsf(tmp_path / "trunc.gsf", data, payload=data.tobytes()[:-10])
    err = _raises_naming(p, "truncated")
    assert "192" in str(err)  # 8*6*4 bytes expected


def test_gsf_too_many_bytes(tmp_path: Path) -> None:
    data = np.ones((6, 8), np.float32)
    p = make_gsf(tmp_path / "long.gsf", data, payload=data.tobytes() + b"\0" * 8)
    _raises_naming(p, "wrong sizes")


def test_gsf_sizes_disagree_with_data(tmp_path: Path) -> None:
    p = make_gsf(tmp_path / "sizes.gsf", np.ones((6, 8), np.float32), nx=9)
    _raises_naming(p, "truncated")


def test_gsf_header_without_nul(tmp_path: Path) -> None:
    p = tmp_path / "nonul.gsf"
    p.write_bytes(b"Gwyddion Simple Field 1.0\nXRes = 4\nYRes = 4\n")
    _raises_naming(p, "header is truncated")


def test_gsf_bad_padding(tmp_path: Path) -> None:
    for extra in range(4):  # pad the title until the header needs >= 2 NULs
        p = make_gsf(tmp_path / "pad.gsf", header={"Title": "H" + " " * extra})
        raw = bytearray(p.read_bytes())
        nul = raw.index(0)
        if 4 - nul % 4 >= 2:
            break
    raw[nul + 1] = ord("x")
    p.write_bytes(bytes(raw))
    _raises_naming(p, "padding")


@pytest.mark.parametrize("key", ["XRes", "YRes"])
def test_gsf_missing_resolution(tmp_path: Path, key: str) -> None:
    p = make_gsf(tmp_path / "nores.gsf", drop=(key,))
    _raises_naming(p, key)


def test_gsf_non_integer_resolution(tmp_path: Path) -> None:
    p = make_gsf(tmp_path / "float.gsf", header={"XRes": "8.5"})
    _raises_naming(p, "not an integer")


def test_gsf_malformed_header_line(tmp_path: Path) -> None:
    p = make_gsf(tmp_path / "line.gsf", header={"Comment without equals sign\nX": "1"})
    _raises_naming(p, "Key = Value")


def test_gsf_huge_header_values_do_not_hang(tmp_path: Path) -> None:
    p = make_gsf(tmp_path / "huge.gsf", nx=10**9, ny=10**9)
    t0 = time.perf_counter()
    err = _raises_naming(p, "exceeds the limit")
    assert time.perf_counter() - t0 < 2.0
    assert str(2**26) in str(err)


def test_gsf_negative_resolution(tmp_path: Path) -> None:
    _raises_naming(make_gsf(tmp_path / "neg.gsf", nx=-8), "not positive")


@pytest.mark.parametrize(("ny", "nx"), [(1, 1), (3, 10), (10, 2)])
def test_images_smaller_than_4x4_are_rejected(tmp_path: Path, ny: int, nx: int) -> None:
    p = make_gsf(tmp_path / "tiny.gsf", np.ones((ny, nx), np.float32))
    err = _raises_naming(p, "4x4")
    assert f"{ny}x{nx}" in str(err)


def test_gsf_nan_and_inf_are_counted(tmp_path: Path) -> None:
    data = np.ones((6, 8), np.float32)
    data[1, 2] = np.nan
    data[3, 4] = np.nan
    data[5, 5] = np.inf
    err = _raises_naming(make_gsf(tmp_path / "nan.gsf", data), "not finite")
    assert "3 of 48" in str(err) and "2 NaN" in str(err) and "1 inf" in str(err)


def test_gsf_no_pixel_size(tmp_path: Path) -> None:
    p = make_gsf(tmp_path / "nopx.gsf", drop=("XReal", "YReal"))
    _raises_naming(p, "pixel_size_nm")


def test_gsf_non_square_pixels(tmp_path: Path) -> None:
    p = make_gsf(tmp_path / "rect.gsf", header={"YReal": 6 * 3e-9})
    err = _raises_naming(p, "not square")
    assert "2 nm" in str(err) and "3 nm" in str(err)


@pytest.mark.parametrize(
    ("key", "value"),
    [("XReal", "0"), ("XReal", "-1e-9"), ("XReal", "abc"), ("YReal", "nan"), ("XOffset", "inf")],
)
def test_gsf_bad_real_values(tmp_path: Path, key: str, value: str) -> None:
    _raises_naming(make_gsf(tmp_path / "real.gsf", header={key: value}), key)


@pytest.mark.parametrize(("key", "unit"), [("ZUnits", "V"), ("XYUnits", "deg"), ("ZUnits", "A")])
def test_gsf_unknown_unit_is_named(tmp_path: Path, key: str, unit: str) -> None:
    err = _raises_naming(make_gsf(tmp_path / "unit.gsf", header={key: unit}), "unknown")
    assert repr(unit) in str(err)


def test_gsf_wrong_channel(tmp_path: Path) -> None:
    err = _raises_naming(make_gsf(tmp_path / "ch.gsf"), "not found", channel="Phase")
    assert "'Height'" in str(err)


def test_gwy_garbage(tmp_path: Path) -> None:
    pytest.importorskip("gwyfile")
    p = tmp_path / "garbage.gwy"
    p.write_bytes(b"GWYP" + b"\xff" * 100)
    _raises_naming(p, "not a readable Gwyddion 2")
    p.write_bytes(b"hello world, not a gwy file")
    _raises_naming(p, "not a Gwyddion")
    p.write_bytes(b"GWYO" + b"\0" * 64)
    _raises_naming(p, "Gwyddion 1")


def test_gwy_truncated(tmp_path: Path) -> None:
    pytest.importorskip("gwyfile")
    p = tmp_path / "cut.gwy"
    p.write_bytes(PTO_GWY.read_bytes()[:100_000])
    _raises_naming(p, "not a readable Gwyddion 2")


# --------------------------------------------------------------------------------------
# .npy
# --------------------------------------------------------------------------------------
def test_npy_with_explicit_pixel_size(tmp_path: Path) -> None:
    h = np.random.default_rng(1).normal(size=(9, 11))
    p = tmp_path / "img.npy"
    np.save(p, h)
    t = load_topography(p, pixel_size_nm=2.5)
    np.testing.assert_array_equal(t.height_nm, h)
    assert t.pixel_size_nm == 2.5 and t.origin_nm == (0.0, 0.0)
    assert t.metadata["format"] == "npy"
    assert t.metadata["sha256"] == hashlib.sha256(p.read_bytes()).hexdigest()
    assert t.metadata["z_units_in_file"] == "nm"


def test_npy_with_sidecar(tmp_path: Path) -> None:
    h = np.arange(30, dtype=np.float32).reshape(5, 6)
    p = tmp_path / "img.npy"
    np.save(p, h)
    side = {
        "pixel_size_nm": 0.8,
        "origin_nm": [10, -5.5],
        "z_units": "pm",
        "channel": "Z",
        "description": "test image",
    }
    (tmp_path / "img.json").write_text(json.dumps(side))
    t = load_topography(p)
    assert t.pixel_size_nm == 0.8 and t.origin_nm == (10.0, -5.5)
    np.testing.assert_allclose(t.height_nm, h * 1e-3)
    assert t.metadata["channel"] == "Z"
    assert t.metadata["description"] == "test image"
    assert t.metadata["z_units_in_file"] == "pm"
    assert t.metadata["pixel_size_source"] == "sidecar"
    assert (
        t.metadata["sidecar_sha256"]
        == hashlib.sha256((tmp_path / "img.json").read_bytes()).hexdigest()
    )
    # an explicit pixel size wins over the sidecar
    assert load_topography(p, pixel_size_nm=1.5).pixel_size_nm == 1.5


def test_npy_integer_array_is_accepted(tmp_path: Path) -> None:
    p = tmp_path / "int.npy"
    np.save(p, np.arange(16, dtype=np.int16).reshape(4, 4))
    t = load_topography(p, pixel_size_nm=1.0)
    assert t.height_nm.dtype == np.float64 and t.height_nm[3, 3] == 15.0


def test_npy_fortran_order_keeps_orientation(tmp_path: Path) -> None:
    h = np.asfortranarray(np.arange(20.0).reshape(4, 5))
    p = tmp_path / "f.npy"
    np.save(p, h)
    np.testing.assert_array_equal(load_topography(p, pixel_size_nm=1.0).height_nm, h)


def test_npy_no_pixel_size_says_how(tmp_path: Path) -> None:
    p = tmp_path / "nopx.npy"
    np.save(p, np.zeros((5, 5)))
    err = _raises_naming(p, "no pixel size")
    assert "pixel_size_nm" in str(err) and "nopx.json" in str(err)


@pytest.mark.parametrize("shape", [(16,), (4, 4, 4), ()])
def test_npy_not_2d(tmp_path: Path, shape: tuple[int, ...]) -> None:
    p = tmp_path / "dims.npy"
    np.save(p, np.zeros(shape))
    _raises_naming(p, "2-D", pixel_size_nm=1.0)


def test_npy_too_small(tmp_path: Path) -> None:
    p = tmp_path / "one.npy"
    np.save(p, np.zeros((1, 1)))
    err = _raises_naming(p, "4x4", pixel_size_nm=1.0)
    assert "1x1" in str(err)


def test_npy_object_array_is_rejected_without_unpickling(tmp_path: Path) -> None:
    p = tmp_path / "obj.npy"
    np.save(p, np.array([[object()] * 4] * 4, dtype=object), allow_pickle=True)
    _raises_naming(p, "objects", pixel_size_nm=1.0)


def test_npy_complex_is_rejected(tmp_path: Path) -> None:
    p = tmp_path / "cplx.npy"
    np.save(p, np.zeros((4, 4), complex))
    _raises_naming(p, "real numbers", pixel_size_nm=1.0)


def test_npy_truncated(tmp_path: Path) -> None:
    p = tmp_path / "cut.npy"
    np.save(p, np.zeros((50, 50)))
    p.write_bytes(p.read_bytes()[:-100])
    _raises_naming(p, "truncated", pixel_size_nm=1.0)


def test_npy_garbage(tmp_path: Path) -> None:
    p = tmp_path / "junk.npy"
    p.write_bytes(b"this is not numpy at all" * 10)
    _raises_naming(p, "not a valid .npy", pixel_size_nm=1.0)


def test_npy_nan(tmp_path: Path) -> None:
    h = np.zeros((6, 6))
    h[0, 0] = np.nan
    p = tmp_path / "nan.npy"
    np.save(p, h)
    err = _raises_naming(p, "not finite", pixel_size_nm=1.0)
    assert "1 of 36" in str(err)


def test_a_corrupt_huge_height_is_named_with_its_pixel(tmp_path: Path) -> None:
    h = np.random.default_rng(0).random((8, 8))
    h[2, 5] = 1e300  # once: an infinite slope, and an error about the designed K2
    p = tmp_path / "spike.npy"
    np.save(p, h)
    err = _raises_naming(p, "a height of 1e\\+300 nm", pixel_size_nm=1.0)
    assert "row 2, column 5" in str(err)
    h[2, 5] = 1e8  # large, but a surface
    np.save(p, h)
    assert load_topography(p, pixel_size_nm=1.0).height_nm[2, 5] == 1e8


@pytest.mark.parametrize(
    ("side", "match"),
    [
        ("{not json", "sidecar"),
        ("[1, 2]", "JSON object"),
        ('{"pixel_size_nm": -1}', "pixel_size_nm"),
        ('{"pixel_size_nm": 1, "origin_nm": [1]}', "origin_nm"),
        ('{"pixel_size_nm": 1, "z_units": "V"}', "unknown"),
    ],
)
def test_npy_bad_sidecar(tmp_path: Path, side: str, match: str) -> None:
    p = tmp_path / "bad.npy"
    np.save(p, np.zeros((5, 5)))
    (tmp_path / "bad.json").write_text(side)
    _raises_naming(p, match)


# --------------------------------------------------------------------------------------
# the Topography object
# --------------------------------------------------------------------------------------
def test_topography_geometry_uses_project_convention() -> None:
    t = sample_topo(ny=12, nx=17)
    assert t.shape == (12, 17)
    x0, x1, y0, y1 = t.extent_nm
    assert (x0, y0) == pytest.approx(t.origin_nm)
    assert x1 - x0 == pytest.approx(17 * 3.25) and y1 - y0 == pytest.approx(12 * 3.25)
    assert t.size_nm == pytest.approx((17 * 3.25, 12 * 3.25))
    cx, cy = pixel_to_xy(0, 0, t.pixel_size_nm, t.origin_nm)
    assert (float(cx), float(cy)) == pytest.approx((x0 + 3.25 / 2, y0 + 3.25 / 2))


def test_topography_is_immutable_and_copies_input() -> None:
    h = np.zeros((5, 5))
    t = Topography(height_nm=h, pixel_size_nm=1.0, metadata={"processing": [{"step": "a"}]})
    h[0, 0] = 99.0
    assert t.height_nm[0, 0] == 0.0
    with pytest.raises(ValueError):
        t.height_nm[0, 0] = 1.0
    with pytest.raises(TypeError):
        t.metadata["source"] = "x"  # type: ignore[index]
    with pytest.raises(AttributeError):
        t.pixel_size_nm = 2.0  # type: ignore[misc]
    assert t.metadata["processing"] == [{"step": "a"}]


def test_with_height_appends_step_and_leaves_original() -> None:
    t = sample_topo()
    t2 = t.with_height(t.height_nm * 2, {"step": "double", "factor": 2})
    t3 = t2.with_height(t2.height_nm - 1, {"step": "shift"})
    assert t.metadata["processing"] == []
    assert [s["step"] for s in t3.metadata["processing"]] == ["double", "shift"]
    assert t3.pixel_size_nm == t.pixel_size_nm and t3.origin_nm == t.origin_nm
    assert t3.metadata["source"] == "synthetic"
    np.testing.assert_allclose(t3.height_nm, t.height_nm * 2 - 1)
    with pytest.raises(TopographyError, match="shape"):
        t.with_height(np.zeros((4, 4)), {"step": "bad"})


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"height_nm": np.zeros((3, 8))}, "3x8"),
        ({"height_nm": np.full((4, 4), np.nan)}, "16 of 16"),
        ({"height_nm": np.zeros(16)}, "2-D"),
        ({"height_nm": np.zeros((4, 4), complex)}, "real"),
        ({"pixel_size_nm": 0.0}, "pixel_size_nm"),
        ({"origin_nm": (0.0,)}, "origin_nm"),
        ({"origin_nm": (0.0, float("inf"))}, "origin_nm"),
    ],
)
def test_topography_validates(kw: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"height_nm": np.zeros((4, 4)), "pixel_size_nm": 1.0}
    args.update(kw)
    with pytest.raises(TopographyError, match=match):
        Topography(**args)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------
# registry
# --------------------------------------------------------------------------------------
def test_builtin_suffixes() -> None:
    assert {".gsf", ".npy", ".gwy"} <= set(supported_suffixes())
    assert supported_suffixes() == sorted(supported_suffixes())


def test_register_reader(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(readers, "_REGISTERED", dict(readers._REGISTERED))
    calls: list[tuple[Path, float | None, str | None]] = []

    def reader(path: Path, *, pixel_size_nm: float | None, channel: str | None) -> Topography:
        calls.append((path, pixel_size_nm, channel))
        return Topography(height_nm=np.ones((4, 4)), pixel_size_nm=pixel_size_nm or 1.0)

    register_reader("TXT", reader)
    assert ".txt" in supported_suffixes()
    p = tmp_path / "a.Txt"
    p.write_text("whatever")
    t = load_topography(p, pixel_size_nm=2.0, channel="c")
    assert calls == [(p, 2.0, "c")]
    # provenance a third-party reader left out is filled in
    assert t.metadata["sha256"] == hashlib.sha256(b"whatever").hexdigest()
    assert t.metadata["source"] == str(p) and t.metadata["format"] == "txt"
    with pytest.raises(TypeError):
        register_reader(".x", "not callable")  # type: ignore[arg-type]


def test_reader_surprises_are_wrapped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(readers, "_REGISTERED", dict(readers._REGISTERED))

    def broken(path: Path, **_: object) -> Topography:
        raise struct_error()

    def struct_error() -> Exception:
        import struct

        try:
            struct.unpack("<i", b"\0")
        except struct.error as exc:
            return exc
        raise AssertionError

    register_reader(".bad", broken)
    p = tmp_path / "f.bad"
    p.write_bytes(b"x")
    err = _raises_naming(p, "cannot read")
    assert "error" in str(err)


# --------------------------------------------------------------------------------------
# writer errors
# --------------------------------------------------------------------------------------
def test_write_gsf_to_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(TopographyError, match="nowhere"):
        write_gsf(tmp_path / "nowhere" / "x.gsf", sample_topo())


def test_write_gsf_overwrites_atomically(tmp_path: Path) -> None:
    out = tmp_path / "x.gsf"
    write_gsf(out, sample_topo(seed=1))
    write_gsf(out, sample_topo(seed=2))
    np.testing.assert_allclose(
        load_topography(out).height_nm, sample_topo(seed=2).height_nm, rtol=2e-7
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.gsf"]
