"""Every reader puts its image in Gwyddion's frame: each bundled file, read by spm-scan and by
Gwyddion itself (``gwyddion --convert-to-gwy``, then the .gwy it writes read with gwyfile, the
library spm-scan's .gwy reader uses), holds the same values at the same pixels, with the same
pixel size and origin, so a feature read off Gwyddion at (x, y) is at (x, y) for ``--start``
(docs/readers.md, "Coordinates").

Needs Gwyddion's command line (Debian: ``apt-get install gwyddion``; .ci/run installs it as
root); it runs headless (no display needed).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from spm_scan.sample.readers import load_topography
from spm_scan.sample.registry import dataset_dir, get_dataset

GWYDDION = shutil.which("gwyddion")
pytestmark = pytest.mark.skipif(
    GWYDDION is None, reason="gwyddion not installed (apt-get install gwyddion)"
)

QI = "afmreader/sample_0.jpk-qi-image"

# (registry name or file under datasets/, spm-scan's channel, Gwyddion's title of that channel)
CHANNELS: tuple[tuple[str, str | None, str | None], ...] = (
    ("pto-particles", None, "HeightRetrace"),
    ("pto-particles-gwy", "HeightRetrace", "HeightRetrace"),
    ("chip", None, "Topography"),
    ("bipm-grating", None, None),  # a Gwyddion 1 container: its field has no title
    ("ibw-grains", "HeightRetrace", "HeightRetrace"),
    ("ibw-grains", "PhaseRetrace", "PhaseRetrace"),
    ("sxm-grains", "Z", "Z (Forward)"),  # SCAN_DIR up
    ("sxm-grains", "Z_backward", "Z (Backward)"),
    ("sxm-grains", "Current", "Current (Forward)"),
    ("stm-lattice", "Z", "Z (Forward)"),  # SCAN_DIR down
    ("stm-lattice", "Z_backward", "Z (Backward)"),
    ("ncafm-lattice", "Frequency_Shift", "Frequency_Shift (Forward)"),  # in Hz
    ("ncafm-lattice", "Frequency_Shift_backward", "Frequency_Shift (Backward)"),
    (QI, "height_trace", "Height"),
    (QI, "measuredHeight_trace", "Height (measured)"),
    (QI, "adhesion_trace", "Adhesion"),
)

NOT_READ_BY_GWYDDION = {"spiepy-vacancies": "SPIEPy's raw .dat demo format"}


def _path(name: str) -> Path:
    return dataset_dir() / (name if "/" in name else get_dataset(name).file)


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Each file of :data:`CHANNELS` converted by Gwyddion (its settings in a scratch home)."""
    d = tmp_path_factory.mktemp("gwyddion")
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"} | {"HOME": str(d)}
    out: dict[str, Path] = {}
    for name in dict.fromkeys(n for n, _, _ in CHANNELS):
        gwy = d / f"{Path(name).name}.gwy"
        run = subprocess.run(
            [str(GWYDDION), f"--convert-to-gwy={gwy}", str(_path(name))],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
            check=False,
        )
        assert run.returncode == 0 and gwy.is_file(), (name, run.stderr[-500:])
        out[name] = gwy
    return out


def _gwyddion_field(
    gwy: Path, title: str | None, length: bool
) -> tuple[np.ndarray, float, float, tuple[float, float]]:
    """Gwyddion's reading of a channel: values (from metres to nm if ``length``, else as they
    are), pixel sizes x and y (nm), origin (nm)."""
    gwyfile = pytest.importorskip("gwyfile")
    c = gwyfile.load(str(gwy))
    keys = [k for k in c if k.endswith("/data") and c.get(f"{k}/title") == title]
    assert len(keys) >= 1, (gwy, title)
    f = c[keys[0]]
    # Gwyddion keeps SI base units: metres for a length (it labels an Igor wave's phase layer
    # metres too, the wave's unit: spm-scan's length test decides, from the file's own units)
    data = np.asarray(f.data, dtype=np.float64) * (1e9 if length else 1.0)
    dx, dy = 1e9 * f["xreal"] / f["xres"], 1e9 * f["yreal"] / f["yres"]
    return data, dx, dy, (1e9 * f.get("xoff", 0.0), 1e9 * f.get("yoff", 0.0))


@pytest.mark.parametrize(("name", "channel", "title"), CHANNELS)
def test_gwyddion_reads_the_same_values_at_the_same_coordinates(converted, name, channel, title):
    ours = load_topography(_path(name), channel=channel)
    length = bool(ours.metadata.get("height_is_length", True))  # (.gsf, .gwy: lengths)
    data, dx, dy, origin = _gwyddion_field(converted[name], title, length)
    assert ours.shape == data.shape
    np.testing.assert_allclose((ours.pixel_size_nm,) * 2, (dx, dy), rtol=1e-12)
    np.testing.assert_allclose(ours.origin_nm, origin, rtol=0, atol=1e-9 * max(ours.size_nm))
    # value by value, pixel by pixel
    np.testing.assert_allclose(ours.height_nm, data, rtol=1e-12, atol=0)
    assert not np.array_equal(ours.height_nm, ours.height_nm[::-1]), "a flip would go unseen"
    assert not np.array_equal(ours.height_nm, ours.height_nm[:, ::-1]), "a mirror too"


def test_every_bundled_dataset_is_compared_or_said_why_not():
    from spm_scan.sample.registry import list_datasets

    compared = {n for n, _, _ in CHANNELS}
    missing = {e.name for e in list_datasets()} - compared - set(NOT_READ_BY_GWYDDION)
    assert not missing, f"bundled datasets not compared with Gwyddion: {sorted(missing)}"
