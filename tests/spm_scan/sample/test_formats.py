"""Native SPM readers (spm_scan.sample.readers) on every bundled file, orientation, corrupt files."""

from __future__ import annotations

import contextlib
import json
import signal
import struct
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from spm_scan.base.errors import FormatNotSupportedError, TopographyError
from spm_scan.sample.readers import load_topography, supported_suffixes
from spm_scan.sample.readers.afmreader import AFMREADER_SUFFIXES
from spm_scan.sample.registry import dataset_dir

DATA = dataset_dir()
SPIEPY_PX = 0.1  # the registry's nominal pixel size for the SPIEPy demo image

# relative path -> (library needed, load kwargs, shape, pixel nm, z unit in file, length?)
EXPECTED: dict[str, tuple[str | None, dict[str, object], tuple[int, int], float, str, bool]] = {
    "pto_110_virgin.gsf": (None, {}, (256, 256), 39.2157, "m", True),
    "GwiddionReader_chip.gsf": (None, {}, (300, 300), 266.667, "m", True),
    "PTO_110_Virgin0001.gwy": ("gwyfile", {}, (256, 256), 39.2157, "m", True),
    "scifidatasets/GwiddionReader_chip.gsf": (None, {}, (300, 300), 266.667, "m", True),
    "scifidatasets/PTO_110_Virgin0001.gwy": ("gwyfile", {}, (256, 256), 39.2157, "m", True),
    "scifidatasets/GwiddionReader_bipm.gwy": (None, {}, (500, 500), 10.0, "nm", True),
    "scifidatasets/IgorIBWReader_P0089OP0027.ibw": ("igor2", {}, (256, 256), 7.84314, "m", True),
    "pyspm/test.sxm": ("nanonispy2", {}, (256, 256), 19.53125, "m", True),
    "pynxtools-spm/STM_nanonis_generic_4_5.sxm": (
        "nanonispy2",
        {},
        (256, 256),
        0.015625,
        "m",
        True,
    ),
    "pynxtools-spm/A151216.123306-02602.sxm": (
        "nanonispy2",
        {"channel": "Frequency_Shift"},
        (128, 128),
        0.015625,
        "Hz",
        False,
    ),
    "spiepy/image_with_defects.dat": (
        None,
        {"pixel_size_nm": SPIEPY_PX},
        (256, 256),
        SPIEPY_PX,
        "m",
        True,
    ),
    "afmreader/sample_0.jpk-qi-image": ("tifffile", {}, (100, 100), 5.0, "m", True),
}
JPK_QI = DATA / "afmreader/sample_0.jpk-qi-image"
#: its Grid-x0, Grid-y0 TIFF tags (0x8040, 0x8041), m -> nm
JPK_QI_ORIGIN_NM = (1.1259206611488062e-05 * 1e9, -4.3855214887521794e-07 * 1e9)
NOT_IMAGES = {".md", ".json"}


@contextlib.contextmanager
def within(seconds: float) -> Iterator[None]:
    """Fail (instead of hanging) if the block runs longer than ``seconds``."""

    def alarm(signum: int, frame: object) -> None:
        raise TimeoutError(f"took longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _need(lib: str | None) -> None:
    if lib is not None:
        pytest.importorskip(lib)


def _rel(p: Path) -> str:
    return p.relative_to(DATA).as_posix()


def test_every_bundled_image_has_an_expectation() -> None:
    files = {
        _rel(p)
        for p in DATA.rglob("*")
        if p.is_file() and not p.name.startswith("LICENSE") and p.suffix not in NOT_IMAGES
    }
    assert files == set(EXPECTED)


@pytest.mark.parametrize("rel", sorted(EXPECTED))
def test_bundled_file_loads(rel: str) -> None:
    lib, kwargs, shape, px, z_unit, is_length = EXPECTED[rel]
    _need(lib)
    topo = load_topography(DATA / rel, **kwargs)  # type: ignore[arg-type]
    md = topo.metadata
    assert topo.shape == shape
    assert topo.pixel_size_nm == pytest.approx(px, rel=1e-4)
    assert md["z_units_in_file"] == z_unit
    assert md.get("height_is_length", True) is is_length
    assert md["source"] == str(DATA / rel)
    for key in ("sha256", "format", "channel", "xy_units_in_file", "processing"):
        assert key in md
    assert np.isfinite(topo.height_nm).all()
    assert topo.height_nm.std() > 0


def test_heights_are_in_nm() -> None:
    # PROVENANCE: chip relief ~7 um; bipm grating ~140 nm; Nanonis Z of a few nm..100 nm
    ranges = {
        "scifidatasets/GwiddionReader_bipm.gwy": (100.0, 200.0),
        "spiepy/image_with_defects.dat": (0.5, 2.0),
    }
    for rel, (lo, hi) in ranges.items():
        kw = EXPECTED[rel][1]
        h = load_topography(DATA / rel, **kw).height_nm  # type: ignore[arg-type]
        assert lo < float(np.ptp(h)) < hi, rel
    pytest.importorskip("nanonispy2")
    h = load_topography(DATA / "pyspm/test.sxm").height_nm
    assert 50 < float(np.ptp(h)) < 200  # 116 nm of relief on grains of gold


def test_gwyo_reads_base_si_units_and_needs_no_gwyfile(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "gwyfile", None)
    topo = load_topography(DATA / "scifidatasets/GwiddionReader_bipm.gwy")
    md = topo.metadata
    assert md["container"].startswith("GWYO")
    assert md["xy_units_in_file"] == "\u00b5m" and md["units_prefix_ignored"] is True
    assert topo.size_nm == pytest.approx((5000.0, 5000.0))
    assert 16_000 < topo.height_nm.mean() < 18_000  # 1.69e-5 m stored, not 1.69e-5 nm
    # a 1-D grating of ~294 nm pitch, lines along y: one Fourier peak at (ky, kx) = (0, 17)
    ny, nx = topo.shape
    yy, xx = np.mgrid[0:ny, 0:nx]
    a = np.c_[xx.ravel(), yy.ravel(), np.ones(xx.size)]
    plane = a @ np.linalg.lstsq(a, topo.height_nm.ravel(), rcond=None)[0]
    spec = np.abs(np.fft.fft2(topo.height_nm - plane.reshape(ny, nx)))
    spec[0, 0] = 0
    ky, kx = np.unravel_index(int(np.argmax(spec)), spec.shape)
    assert ky == 0
    assert topo.size_nm[0] / min(kx, nx - kx) == pytest.approx(294, rel=0.03)


def test_gwyo_channel_not_found_lists_channels() -> None:
    with pytest.raises(TopographyError, match="channel 0"):
        load_topography(DATA / "scifidatasets/GwiddionReader_bipm.gwy", channel="Phase")


# --------------------------------------------------------------------------------------
# Nanonis
# --------------------------------------------------------------------------------------
def _row_aligned(a: np.ndarray) -> np.ndarray:
    return a - np.median(a, axis=1, keepdims=True)


def _best_match(a: np.ndarray, b: np.ndarray) -> tuple[int, float]:
    """``(column shift, correlation)`` of ``b`` best matching ``a``, shifts up to nx/8."""
    m = a.shape[1] // 8
    a = _row_aligned(a)[:, m:-m].ravel()
    scores = {
        s: float(np.corrcoef(a, _row_aligned(np.roll(b, s, axis=1))[:, m:-m].ravel())[0, 1])
        for s in range(-m, m + 1)
    }
    best = max(scores, key=scores.__getitem__)
    return best, scores[best]


@pytest.mark.parametrize(
    ("rel", "channel"),
    [
        ("pynxtools-spm/STM_nanonis_generic_4_5.sxm", "Z"),  # SCAN_DIR down
        ("pynxtools-spm/A151216.123306-02602.sxm", "Frequency_Shift"),  # SCAN_DIR up
        ("pyspm/test.sxm", "Z"),  # SCAN_DIR up
    ],
)
def test_sxm_forward_and_backward_coincide(rel: str, channel: str) -> None:
    """Backward lines are stored right to left: once mirrored, the features coincide."""
    pytest.importorskip("nanonispy2")
    fw = load_topography(DATA / rel, channel=channel)
    bw = load_topography(DATA / rel, channel=f"{channel}_backward")
    assert bw.metadata["direction"] == "backward"
    assert bw.metadata["orientation"]["flipped_cols"] is True
    assert fw.metadata["orientation"]["flipped_cols"] is False
    # the same features, up to the forward/backward lag of the feedback loop (1-20 px here)
    shift, corr = _best_match(fw.height_nm, bw.height_nm)
    assert corr > 0.85
    assert abs(shift) < fw.shape[1] // 8
    # what an unmirrored read would give: no match at any small shift
    _, corr_raw = _best_match(fw.height_nm, bw.height_nm[:, ::-1])
    assert corr_raw < corr - 0.4


def test_sxm_rows_follow_scan_dir() -> None:
    """Nanonis stores lines in acquisition order; in Gwyddion's frame row 0 is the frame's top
    line: a 'down' frame starts there (kept), an 'up' frame ends there (flipped); backward
    channels are mirrored left-right (tests/spm_scan/sample/test_gwyddion_frame.py checks
    the same against Gwyddion itself)."""
    nread = pytest.importorskip("nanonispy2.read")
    down = DATA / "pynxtools-spm/STM_nanonis_generic_4_5.sxm"
    raw = nread.Scan(str(down)).signals["Z"]
    fw = load_topography(down)
    bw = load_topography(down, channel="Z_backward")
    assert fw.metadata["scan_dir"] == "down" and not fw.metadata["orientation"]["flipped_rows"]
    np.testing.assert_allclose(fw.height_nm, raw["forward"] * 1e9)
    np.testing.assert_allclose(bw.height_nm, raw["backward"][:, ::-1] * 1e9)
    up = DATA / "pyspm/test.sxm"
    raw_up = nread.Scan(str(up)).signals["Z"]["forward"]
    up_topo = load_topography(up)
    assert up_topo.metadata["orientation"]["flipped_rows"]
    np.testing.assert_allclose(up_topo.height_nm, raw_up[::-1, :] * 1e9)


def test_sxm_scan_dir_flip_on_an_edited_header(tmp_path: Path) -> None:
    pytest.importorskip("nanonispy2")
    blob = (DATA / "pyspm/test.sxm").read_bytes()
    assert b":SCAN_DIR:\nup\n" in blob
    p = tmp_path / "down.sxm"
    p.write_bytes(blob.replace(b":SCAN_DIR:\nup\n", b":SCAN_DIR:\ndown\n", 1))
    up = load_topography(DATA / "pyspm/test.sxm")
    down = load_topography(p)
    np.testing.assert_array_equal(down.height_nm, up.height_nm[::-1, :])


def test_sxm_origin_from_scan_offset() -> None:
    pytest.importorskip("nanonispy2")
    topo = load_topography(DATA / "pynxtools-spm/STM_nanonis_generic_4_5.sxm")
    # SCAN_OFFSET -5.280251E-7 1.130423E-8 m is the frame centre; the frame is 4 nm wide
    assert topo.origin_nm == pytest.approx((-528.0251 - 2.0, 11.30423 - 2.0))
    assert topo.extent_nm[1] - topo.extent_nm[0] == pytest.approx(4.0)


def test_sxm_channel_syntax_and_errors() -> None:
    pytest.importorskip("nanonispy2")
    p = DATA / "pynxtools-spm/A151216.123306-02602.sxm"
    a = load_topography(p, channel="frequency shift")  # case and space forgiven
    assert a.metadata["channel"] == "Frequency_Shift"
    assert load_topography(p, channel="Frequency_Shift_forward").metadata["direction"] == "forward"
    assert load_topography(p).metadata["channel"] == "Z"
    with pytest.raises(TopographyError, match=r"'Frequency_Shift_backward'") as info:
        load_topography(p, channel="Height")
    assert str(p) in str(info.value)


def test_sxm_non_length_channel_keeps_its_unit() -> None:
    pytest.importorskip("nanonispy2")
    topo = load_topography(DATA / "pynxtools-spm/A151216.123306-02602.sxm", channel="Current")
    assert topo.metadata["z_units_in_file"] == "A"
    assert topo.metadata["height_is_length"] is False
    assert np.abs(topo.height_nm).max() < 1e-6  # amperes, not scaled by 1e9


# --------------------------------------------------------------------------------------
# Igor
# --------------------------------------------------------------------------------------
def test_ibw_layers_by_label() -> None:
    pytest.importorskip("igor2")
    p = DATA / "scifidatasets/IgorIBWReader_P0089OP0027.ibw"
    topo = load_topography(p)
    assert topo.metadata["channel"] == "HeightRetrace"
    # igor2 returns 'DeflectionRetracee' / 'PhaseRetracerace': labels are re-read from the file
    assert topo.metadata["channels_in_file"] == [
        "HeightRetrace",
        "AmplitudeRetrace",
        "DeflectionRetrace",
        "PhaseRetrace",
        "UserIn0Retrace",
    ]
    amp = load_topography(p, channel="AmplitudeRetrace")
    assert not np.array_equal(amp.height_nm, topo.height_nm)
    with pytest.raises(TopographyError, match="not found"):
        load_topography(p, channel="Height")


def test_ibw_orientation_is_igor_x_first() -> None:
    """Igor's first index is x, its second y; Gwyddion's frame puts the last y index in row 0,
    the wave offset sfB (0 here) at the image corner."""
    igor2 = pytest.importorskip("igor2.binarywave")
    p = DATA / "scifidatasets/IgorIBWReader_P0089OP0027.ibw"
    w = igor2.load(str(p))["wave"]["wData"][:, :, 0]
    np.testing.assert_allclose(load_topography(p).height_nm, w.T[::-1, :].astype(float) * 1e9)
    topo = load_topography(p)
    assert topo.origin_nm == (0.0, 0.0)


# --------------------------------------------------------------------------------------
# SPIEPy raw
# --------------------------------------------------------------------------------------
def test_spiepy_dat_needs_a_pixel_size(tmp_path: Path) -> None:
    p = DATA / "spiepy/image_with_defects.dat"
    with pytest.raises(TopographyError, match="no pixel size"):
        load_topography(p)
    q = tmp_path / "img.dat"
    q.write_bytes(p.read_bytes())
    (tmp_path / "img.json").write_text('{"pixel_size_nm": 0.2, "z_units": "nm"}')
    topo = load_topography(q)
    assert topo.pixel_size_nm == 0.2 and topo.metadata["pixel_size_source"] == "sidecar"
    np.testing.assert_allclose(topo.height_nm * 1e9, load_topography(p, pixel_size_nm=1).height_nm)


def test_spiepy_dat_rejects_other_dat_files(tmp_path: Path) -> None:
    p = tmp_path / "spectrum.dat"
    p.write_bytes(b"Experiment\tbias spectroscopy\nDate\t01.01.2020\n" * 10)
    with pytest.raises(TopographyError, match="SPIEPy raw image"):
        load_topography(p, pixel_size_nm=1.0)


# --------------------------------------------------------------------------------------
# AFMReader formats (no sample files ship: a synthetic WSxM file and the error paths)
# --------------------------------------------------------------------------------------
def _wsxm_stp(path: Path, z: np.ndarray, width_nm: float) -> None:
    ny, nx = z.shape
    body = (
        "\r\n[Control]\r\n\r\n"
        f"    X Amplitude: {width_nm:g} nm\r\n    Y Amplitude: {width_nm:g} nm\r\n\r\n"
        f"[General Info]\r\n\r\n    Number of columns: {nx}\r\n    Number of rows: {ny}\r\n"
        f"    Z Amplitude: {float(np.ptp(z)):g} nm\r\n\r\n[Header end]\r\n"
    )
    size = 0
    for _ in range(3):  # the size field counts itself
        head = f"WSxM file copyright UAM\r\nSxM Image file\r\nImage header size: {size}\r\n"
        size = len((head + body).encode("latin-1"))
    head = f"WSxM file copyright UAM\r\nSxM Image file\r\nImage header size: {size}\r\n"
    path.write_bytes((head + body).encode("latin-1") + z.astype("<f8").tobytes())


def test_wsxm_stp_through_afmreader(tmp_path: Path) -> None:
    pytest.importorskip("AFMReader")
    z = np.random.default_rng(3).normal(size=(12, 12))
    p = tmp_path / "synthetic.stp"
    _wsxm_stp(p, z, width_nm=60.0)
    topo = load_topography(p)
    assert topo.shape == (12, 12)
    assert topo.pixel_size_nm == pytest.approx(5.0)
    np.testing.assert_allclose(topo.height_nm, z)
    assert topo.metadata["units_from"] == "AFMReader"


@pytest.mark.parametrize("suffix", [".spm", ".001", ".asd", ".stp", ".top"])
def test_afmreader_garbage_is_a_topography_error(tmp_path: Path, suffix: str) -> None:
    pytest.importorskip("AFMReader")
    p = tmp_path / f"garbage{suffix}"
    for blob in (np.random.default_rng(4).bytes(5000), b"\\*File list\r\n" + b"x" * 3000):
        p.write_bytes(blob)
        with within(20), pytest.raises(TopographyError) as info:
            load_topography(p)
        assert str(p) in str(info.value)


def test_bruker_header_without_end_does_not_hang(tmp_path: Path) -> None:
    pytest.importorskip("AFMReader")
    p = tmp_path / "cut.spm"
    p.write_bytes(b"\\*File list\r\n\\Version: 0x09200000\r\n\\*Ciao image list\r\n")
    with within(5), pytest.raises(TopographyError, match="truncated"):
        load_topography(p)


# --------------------------------------------------------------------------------------
# corrupt and truncated files: a TopographyError naming the file, fast
# --------------------------------------------------------------------------------------
def _cut_lengths(rel: str, n: int) -> list[int]:
    # the Asylum .ibw carries 82 kB after its last Igor record, which igor2 (rightly) ignores
    top = 1_332_624 if rel.endswith(".ibw") else n
    return sorted({1, 3, 4, 8, 17, 100, 1000, 5000, top // 10, top // 3, top // 2, top - 1})


@pytest.mark.parametrize("rel", sorted(EXPECTED))
def test_truncated_files(tmp_path: Path, rel: str) -> None:
    lib, kwargs, *_ = EXPECTED[rel]
    _need(lib)
    blob = (DATA / rel).read_bytes()
    p = tmp_path / f"cut{Path(rel).suffix}"
    for n in _cut_lengths(rel, len(blob)):
        p.write_bytes(blob[:n])
        t0 = time.perf_counter()
        with within(10), pytest.raises(TopographyError) as info:
            load_topography(p, **kwargs)  # type: ignore[arg-type]
        assert str(p) in str(info.value), (n, str(info.value))
        assert time.perf_counter() - t0 < 5, n


@pytest.mark.parametrize(
    "suffix", sorted({".sxm", ".ibw", ".gwy", ".dat", ".gsf", ".jpk", ".jpk-qi-image"})
)
def test_random_bytes(tmp_path: Path, suffix: str) -> None:
    rng = np.random.default_rng(7)
    p = tmp_path / f"random{suffix}"
    magics = [b"", b"GWYO", b"GWYP", b":NANONIS_VERSION:\n", b"\x05\x00", b"II*\x00", b"MM\x00*"]
    for k in range(10):
        p.write_bytes(magics[k % len(magics)] + rng.bytes(int(rng.integers(1, 30_000))))
        with within(10), pytest.raises(TopographyError) as info:
            load_topography(p, pixel_size_nm=1.0)
        assert str(p) in str(info.value)


def test_gwyp_truncated_before_gwyfile_can_hang(tmp_path: Path) -> None:
    """gwyfile loops for ever on some truncated files; the bounds check rejects them first."""
    pytest.importorskip("gwyfile")
    p = tmp_path / "cut.gwy"
    p.write_bytes((DATA / "PTO_110_Virgin0001.gwy").read_bytes()[:100])
    with within(5), pytest.raises(TopographyError, match="not a readable Gwyddion 2"):
        load_topography(p)


def test_gwyo_claims_more_than_the_file_holds(tmp_path: Path) -> None:
    p = tmp_path / "lie.gwy"
    body = b"GwyContainer\0" + struct.pack("<I", 10**9)
    p.write_bytes(b"GWYO" + body + b"\0" * 100)
    with pytest.raises(TopographyError, match=r"Gwyddion 1 .*truncated"):
        load_topography(p)


# --------------------------------------------------------------------------------------
# optional libraries missing
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("rel", "modules", "package"),
    [
        ("pyspm/test.sxm", ("nanonispy2", "nanonispy2.read"), "nanonispy2"),
        ("scifidatasets/IgorIBWReader_P0089OP0027.ibw", ("igor2", "igor2.binarywave"), "igor2"),
        ("afmreader/sample_0.jpk-qi-image", ("tifffile",), "tifffile"),
    ],
)
def test_missing_library(
    monkeypatch: pytest.MonkeyPatch, rel: str, modules: tuple[str, ...], package: str
) -> None:
    for m in modules:
        monkeypatch.setitem(sys.modules, m, None)
    with pytest.raises(FormatNotSupportedError) as info:
        load_topography(DATA / rel)
    msg = str(info.value)
    assert f"'{package}'" in msg and "pip install 'spm-scan[formats]'" in msg
    assert str(DATA / rel) in msg


@pytest.mark.parametrize("suffix", [".spm", ".003", ".asd", ".stp", ".top"])
def test_missing_afmreader(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, suffix: str) -> None:
    for m in ("AFMReader", "AFMReader.spm", "AFMReader.jpk", "AFMReader.asd", "AFMReader.stp"):
        monkeypatch.setitem(sys.modules, m, None)
    monkeypatch.setitem(sys.modules, "AFMReader.top", None)
    p = tmp_path / f"x{suffix}"
    p.write_bytes(b"anything")
    with pytest.raises(
        FormatNotSupportedError, match=r"'AFMReader'.*pip install 'spm-scan\[afmreader\]'"
    ):
        load_topography(p)


def test_registered_suffixes() -> None:
    assert {".sxm", ".ibw", ".gwy", ".dat", *AFMREADER_SUFFIXES} <= set(supported_suffixes())
    assert {".jpk", ".jpk-qi-image"} <= set(supported_suffixes())


def test_ibw_header_claiming_more_than_the_file_is_refused_before_igor2(tmp_path: Path) -> None:
    """Found by fuzz/fuzz_readers.py: igor2 allocated 680 MB for a 1.4 MB file whose header
    claimed a 16 MB data-units string; the sizes are now checked against the file first."""
    import tracemalloc

    pytest.importorskip("igor2")
    blob = bytearray((DATA / "scifidatasets/IgorIBWReader_P0089OP0027.ibw").read_bytes())
    struct.pack_into("<i", blob, 16, 16_711_680)  # BinHeader5.dataEUnitsSize
    p = tmp_path / "claims.ibw"
    p.write_bytes(bytes(blob))
    tracemalloc.start()
    try:
        with within(5), pytest.raises(TopographyError, match="header claims 18044304 bytes"):
            load_topography(p)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20e6  # the file itself is 1.4 MB


def test_ibw_other_versions_and_negative_sizes(tmp_path: Path) -> None:
    pytest.importorskip("igor2")
    seed = (DATA / "scifidatasets/IgorIBWReader_P0089OP0027.ibw").read_bytes()
    p = tmp_path / "v.ibw"
    p.write_bytes(struct.pack("<h", 2) + seed[2:])
    with pytest.raises(TopographyError, match="version 2 holds 1-D data only"):
        load_topography(p)
    neg = bytearray(seed)
    struct.pack_into("<i", neg, 12, -5)  # noteSize
    p.write_bytes(bytes(neg))
    with pytest.raises(TopographyError, match="truncated or corrupt"):
        load_topography(p)


# --------------------------------------------------------------------------------------
# JPK (tifffile)
# --------------------------------------------------------------------------------------
def test_jpk_qi_image_shape_pixel_and_origin_from_its_tiff_tags(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``spm-scan datasets show FILE.jpk-qi-image --json``: shape, pixel size and the scan
    origin of the Grid-x0/y0 tags (AFMReader drops it: origin (0, 0))."""
    pytest.importorskip("tifffile")
    from spm_scan.cli import main

    assert main(["datasets", "show", str(JPK_QI), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["shape"] == [100, 100]
    assert d["pixel_size_nm"] == pytest.approx(5.0, rel=1e-12)  # 0.5 um / 100 px
    assert d["origin_nm"] == pytest.approx(list(JPK_QI_ORIGIN_NM), rel=1e-12)
    assert d["size_nm"] == pytest.approx([500.0, 500.0], rel=1e-12)
    assert d["channel"] == "height_trace" and d["format"] == "jpk-qi-image"
    assert d["z_units_in_file"] == "m" and d["height_is_length"] is True
    assert d["orientation"]["flipped_rows"] is True and d["pixel_size_source"] == "file"
    # renamed to .jpk it is the same image, origin kept
    topo = load_topography(JPK_QI)
    assert topo.metadata["channels_in_file"] == [
        "measuredHeight_trace",
        "vDeflection_trace",
        "measuredHeight_trace#2",
        "adhesion_trace",
        "height_trace",
        "slope_trace",
    ]
    assert topo.metadata["calibration_slot"] == "calibrated"
    assert 3000 < float(topo.height_nm.mean()) < 3300  # 3.16 um: absolute piezo height, nm


def test_jpk_renamed_to_jpk_keeps_its_origin(tmp_path: Path) -> None:
    pytest.importorskip("tifffile")
    p = tmp_path / "qi.jpk"
    p.write_bytes(JPK_QI.read_bytes())
    topo = load_topography(p)
    assert topo.origin_nm == pytest.approx(JPK_QI_ORIGIN_NM, rel=1e-12)
    assert topo.metadata["format"] == "jpk"
    np.testing.assert_array_equal(topo.height_nm, load_topography(JPK_QI).height_nm)


@pytest.mark.parametrize(
    ("ours", "afmreader"),
    [
        ("height_trace", "height_trace"),
        ("measuredHeight_trace#2", "measuredHeight_trace"),  # AFMReader keeps the last page
        ("adhesion_trace", "adhesion_trace"),
        ("vDeflection_trace", "vDeflection_trace"),
        ("slope_trace", "slope_trace"),
    ],
)
def test_jpk_values_are_afmreaders(ours: str, afmreader: str) -> None:
    """The heights (and the force, slope channels) equal AFMReader's for the same file with
    its display flip (row 0 = the last line, as Gwyddion shows it): both apply the default
    slot's linear calibration."""
    pytest.importorskip("tifffile")
    jpk = pytest.importorskip("AFMReader.jpk")
    from loguru import logger

    logger.disable("AFMReader")
    ref, px = jpk.load_jpk(JPK_QI, afmreader, flip_image=True)
    topo = load_topography(JPK_QI, channel=ours)
    assert topo.pixel_size_nm == px
    np.testing.assert_array_equal(topo.height_nm, ref)
    assert topo.metadata["height_is_length"] is ours.startswith(("height", "measuredHeight"))


def _jpk_with_tags(tmp_path: Path, **tags: float) -> Path:
    """A copy of the QI image with some first-page grid tags overwritten (tifffile)."""
    tifffile = pytest.importorskip("tifffile")
    codes = {"reflect": 0x8045, "theta": 0x8044, "ulength": 0x8042}
    p = tmp_path / "edited.jpk-qi-image"
    p.write_bytes(JPK_QI.read_bytes())
    with tifffile.TiffFile(p, mode="r+b") as tif:
        for name, value in tags.items():
            tif.pages[0].tags[codes[name]].overwrite(value)
    return p


def test_jpk_reflected_grid_keeps_the_file_order(tmp_path: Path) -> None:
    """Gwyddion's JPK import reverses the rows unless Grid-Reflect = 1; the origin stays the
    grid origin."""
    plain = load_topography(JPK_QI)
    topo = load_topography(_jpk_with_tags(tmp_path, reflect=1))
    np.testing.assert_array_equal(topo.height_nm, plain.height_nm[::-1, :])
    assert topo.metadata["orientation"]["flipped_rows"] is False
    assert topo.origin_nm == pytest.approx(JPK_QI_ORIGIN_NM, rel=1e-12)


def test_jpk_rotated_grid_is_recorded(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level("WARNING"):
        topo = load_topography(_jpk_with_tags(tmp_path, theta=0.25))
    assert topo.metadata["scan_angle_rad"] == 0.25
    assert any("rotated by 0.25 rad" in r.getMessage() for r in caplog.records)


def test_jpk_non_square_pixels_are_refused(tmp_path: Path) -> None:
    with pytest.raises(TopographyError, match="pixels are not square"):
        load_topography(_jpk_with_tags(tmp_path, ulength=1e-6))


def test_jpk_unknown_channel_lists_the_channels() -> None:
    pytest.importorskip("tifffile")
    with pytest.raises(TopographyError, match=r"'phase_trace' not found.*'height_trace'"):
        load_topography(JPK_QI, channel="phase_trace")


def test_a_tiff_that_is_not_jpk_is_refused(tmp_path: Path) -> None:
    tifffile = pytest.importorskip("tifffile")
    p = tmp_path / "plain.jpk"
    tifffile.imwrite(p, np.zeros((2, 8, 8), dtype="int32"))
    with pytest.raises(TopographyError, match="not a JPK image"):
        load_topography(p)


def test_a_caller_pixel_size_that_differs_from_the_files_prints_both_so_they_differ(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # the sidecar's 1/48 nm prints as 0.0208333 with %g; typed back it differs by 1.6e-6 of
    # itself, beyond the tolerance: the warning must show digits that tell the two apart, not
    # "0.0208333 instead of 0.0208333"
    np.save(tmp_path / "z.npy", np.zeros((8, 8)))
    (tmp_path / "z.json").write_text(json.dumps({"pixel_size_nm": 1 / 48}))
    with caplog.at_level("WARNING"):
        topo = load_topography(tmp_path / "z.npy", pixel_size_nm=0.0208333)
    assert topo.pixel_size_nm == 0.0208333
    (msg,) = [r.getMessage() for r in caplog.records if "given by the caller" in r.getMessage()]
    assert "pixel_size_nm=0.0208333 given" in msg and "file's 0.02083333333 nm" in msg
