"""One small file of every kind the project writes, made as a user makes them (the CLI's own
``main``), for the tests that must hold for every file: units (records/test_units.py),
``inspect`` and ``plot`` (cli/test_plot.py).  The session fixture ``every_file``
(tests/spm_scan/conftest.py) makes them once (~20 s)."""

from __future__ import annotations

from pathlib import Path

from spm_scan.cli import main
from spm_scan.sample.readers.gsf import write_gsf
from tests.conftest import particle_image

KINDS: tuple[str, ...] = (
    "scan",
    "track",
    "contour",
    "raster",
    "explore",
    "map",
    "report",
    "sweep",
    "batch summary",
)
"""Every kind of file, as ``inspect`` names them."""


def _run(*argv: str) -> None:
    code = main(["-q", *argv])
    if code != 0:
        raise AssertionError(f"spm-scan {' '.join(argv)}: exit {code}")


def write_every_file(d: Path) -> dict[str, Path]:
    """Write one file of each of :data:`KINDS` into ``d``; their paths by kind."""
    particles = d / "particles.gsf"
    write_gsf(particles, particle_image())
    p = {kind: d / f"{kind.replace(' ', '_')}.h5" for kind in KINDS}
    _run("scan", "pto-particles", "--start", "9674", "4132", "--max-path-nm", "4000",
         "--out", str(p["scan"]))  # fmt: skip
    _run("track", "pto-particles", "--start", "9674", "4132", "--drift-nm-s", "0.5", "-0.3",
         "--duration-s", "2", "--out", str(p["track"]))  # fmt: skip
    _run("contour", "pto-particles", "--start", "9549", "3900", "--level-nm", "50",
         "--out", str(p["contour"]))  # fmt: skip
    _run("raster", "pto-particles", "--region", "9400", "4000", "9700", "4300", "--lines", "4",
         "--out", str(p["raster"]))  # fmt: skip
    _run("explore", "pto-particles", "--region", "9400", "3900", "9950", "4450",
         "--out", str(p["explore"]))  # fmt: skip
    _run("reconstruct", str(p["scan"]), "--out", str(p["map"]))
    _run("compare", str(particles), "--features", "1", "--prominence-nm", "10",
         "--out", str(p["report"]))  # fmt: skip
    _run("sweep", str(particles), "--param", "k1_scale=1,0.5", "--seeds", "2", "--features", "1",
         "--prominence-nm", "10", "--max-path-nm", "3000", "--out", str(p["sweep"]))  # fmt: skip
    batch = d / "batch"
    _run("batch", str(particles), "--features", "1", "--prominence-nm", "10", "--jobs", "1",
         "--no-figures", "--out", str(batch))  # fmt: skip
    p["batch summary"] = batch / "summary.h5"
    return p
