"""The seven images from outside the repository that the benchmarks check the climb and explore
on (docs/robustness.md "Real images", docs/explore.md "Images from outside the repository"),
fetched from their projects' public repositories at pinned commits and made into the files the
tables name, each checked against its SHA-256.

They are public test data of other projects, not redistributed here.  Four are copied byte for
byte; three become ``.npy`` arrays with a JSON sidecar (spm-scan's ``.npy`` reader,
docs/readers.md):

* ``minicircle.npy``: TopoStats' ``minicircle_small.topostats`` (HDF5), dataset
  ``image_original`` (nm, not levelled), its own ``pixel_to_nm_scaling`` (1.976 nm);
* ``au_mica_current.npy``: pynxtools-spm's ``Au_mica_2023_Y_A_diPAMY_195.sxm``, channel
  ``Current`` forward, negated (the molecule as peaks), in A;
* ``imagex_df.npy``: imagex's ``demo/Image_445.sxm``, channel ``Frequency_Shift`` forward, in Hz.

Both ``.sxm`` arrays are kept in the file's row order (nanonispy2's array): the tables were
measured so, before the ``.sxm`` reader turned ``SCAN_DIR = up`` frames top to bottom
(Gwyddion's frame); ``Image_445.sxm`` is such a frame.

    python benchmarks/outside_images.py DIR                      # git and the network
    python benchmarks/outside_images.py DIR --git-mirrors MIRRORS  # bare clones already here

``--git-mirrors`` names a folder holding a bare clone of each repository as ``owner+name`` (or
``owner+name/repo``); without it each is cloned (``git clone --bare --filter=blob:none``) into
a temporary folder.  Then the benchmarks take, for example::

    python benchmarks/bench_explore.py --no-synthetic --no-featureless --noises 0.005 \\
        --images DIR/afmr_sample_0.stp:poly2:align=median DIR/minicircle.npy \\
        DIR/old_bruker_002.spm:plane DIR/old_bruker_004.spm:plane DIR/au_mica_current.npy \\
        DIR/imagex_df.npy DIR/afmr_sample_0.jpk:poly2:align=median
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

AFMREADER = ("AFM-SPM/AFMReader", "062b98453fb6abae9b7a9312f164ac82f771c6a4")
TOPOSTATS = ("AFM-SPM/TopoStats", "41cfcc5697f55e2ee1d1de1dffd801d5d0fbbc1e")
PYNXTOOLS = ("FAIRmat-NFDI/pynxtools-spm", "8e29c85598340df2256001036d1e28628ba45e56")
IMAGEX = ("alexriss/imagex", "4d67799af8959a75cc1590522855b960485ea726")

COPIES = {
    "afmr_sample_0.stp": (AFMREADER, "tests/resources/sample_0.stp"),
    "afmr_sample_0.jpk": (AFMREADER, "tests/resources/sample_0.jpk"),
    "old_bruker_002.spm": (TOPOSTATS, "tests/resources/old_bruker.002"),
    "old_bruker_004.spm": (TOPOSTATS, "tests/resources/old_bruker.004"),
}
MINICIRCLE = (TOPOSTATS, "tests/resources/test_image/minicircle_small.topostats")
AU_MICA = (
    PYNXTOOLS,
    "tests/data/nanonis/stm/version_gen_5_with_default_config/Au_mica_2023_Y_A_diPAMY_195.sxm",
)
IMAGE_445 = (IMAGEX, "demo/Image_445.sxm")

#: what the tables were measured on
SHA256 = {
    "afmr_sample_0.jpk": "7b1945c97936f005446b2d75be49643a364ecaf8798a2d2b97b092d40f21de2e",
    "afmr_sample_0.stp": "977569f7fdbdc5de92fd8b2172c9ff8fd38f3b8df6de0b4f95a547a8b12da8c5",
    "au_mica_current.npy": "fd03df67832ad18dd144a205298cd0b10b74ac1df662604d016d4e48d516a305",
    "imagex_df.npy": "8b8f7fe7cd61f04c892afbd0c835b845cb11562daebe5c58e3b5e2916ad0af4c",
    "minicircle.npy": "08496652411dd7f429f5ea7a5fb4c4997f583c05af75355b091749f010c0d5ad",
    "old_bruker_002.spm": "55a6dbaa290d9ea97571786caa624dc504653ba8788c4d1d162e0839811bf133",
    "old_bruker_004.spm": "f6c4d5f7e6abfa64c2b793b5c450c3387a518f693c3afbed31570996f209b591",
}


class Sources:
    """Bare git repositories by ``owner/name``: found under ``mirrors``, else cloned into
    ``scratch``."""

    def __init__(self, mirrors: Path | None, scratch: Path) -> None:
        self.mirrors, self.scratch = mirrors, scratch

    def gitdir(self, repo: str) -> Path:
        flat = repo.replace("/", "+")
        if self.mirrors is not None:
            for d in (self.mirrors / flat / "repo", self.mirrors / flat, self.mirrors / repo):
                if (d / "HEAD").is_file():
                    return d
            raise SystemExit(f"outside_images: no bare clone of {repo} under {self.mirrors}")
        d = self.scratch / flat
        if not d.exists():
            url = f"https://github.com/{repo}.git"
            done = subprocess.run(
                ["git", "clone", "-q", "--bare", "--filter=blob:none", url, str(d)],
                capture_output=True,
                text=True,
            )
            if done.returncode:
                raise SystemExit(f"outside_images: git clone {url} failed: {done.stderr.strip()}")
        return d

    def blob(self, src: tuple[tuple[str, str], str]) -> bytes:
        (repo, commit), path = src
        done = subprocess.run(
            ["git", f"--git-dir={self.gitdir(repo)}", "show", f"{commit}:{path}"],
            capture_output=True,
        )
        if done.returncode:
            raise SystemExit(
                f"outside_images: {repo} {commit[:12]}:{path}: {done.stderr.decode().strip()}"
            )
        return done.stdout


def sxm_file_order(blob: bytes, name: str, channel: str) -> tuple[np.ndarray, float]:
    """The forward ``channel`` of an ``.sxm`` file through spm-scan's reader, its rows in the
    file's order (checked against nanonispy2's array), and its pixel size, nm."""
    import nanonispy2.read as nread

    from spm_scan.sample.readers import load_topography

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / name
        p.write_bytes(blob)
        topo = load_topography(p, channel=channel)
        raw = np.asarray(nread.Scan(str(p)).signals[channel]["forward"], dtype=np.float64)
    z = np.asarray(topo.height_nm, dtype=np.float64)
    if topo.metadata["orientation"]["flipped_rows"]:  # SCAN_DIR = up: reversed by the reader
        z = z[::-1, :]
    if not np.array_equal(z, raw):
        raise SystemExit(f"outside_images: {name} {channel}: not the file's row order")
    return np.ascontiguousarray(z), float(topo.pixel_size_nm)


def save_npy(out: Path, name: str, z: np.ndarray, side: dict) -> None:
    np.save(out / name, z)
    (out / name).with_suffix(".json").write_text(json.dumps(side, indent=1) + "\n")


def build(out: Path, src: Sources) -> None:
    import h5py

    out.mkdir(parents=True, exist_ok=True)
    for name, where in COPIES.items():
        (out / name).write_bytes(src.blob(where))
    with h5py.File(io.BytesIO(src.blob(MINICIRCLE)), "r") as f:
        mc = np.asarray(f["image_original"][()], dtype=np.float64)
        mc_px = float(f["pixel_to_nm_scaling"][()])
    save_npy(out, "minicircle.npy", mc, {
        "pixel_size_nm": mc_px, "channel": "image_original",
        "description": f"DNA minicircles: TopoStats {MINICIRCLE[1]} ({TOPOSTATS[1]}), "
        "image_original (nm, not levelled), pixel_to_nm_scaling",
    })  # fmt: skip
    cur, cur_px = sxm_file_order(src.blob(AU_MICA), Path(AU_MICA[1]).name, "Current")
    save_npy(out, "au_mica_current.npy", -cur, {
        "pixel_size_nm": cur_px, "channel": "-Current",
        "description": f"STM molecule on Au: pynxtools-spm {AU_MICA[1]} ({PYNXTOOLS[1]}), "
        "Current forward, negated, in A; rows in the file's order",
    })  # fmt: skip
    df, df_px = sxm_file_order(src.blob(IMAGE_445), "Image_445.sxm", "Frequency_Shift")
    save_npy(out, "imagex_df.npy", df, {
        "pixel_size_nm": df_px, "channel": "Frequency_Shift",
        "description": f"nc-AFM molecular chain: imagex {IMAGE_445[1]} ({IMAGEX[1]}), "
        "Frequency_Shift forward, in Hz; rows in the file's order (SCAN_DIR = up)",
    })  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="folder to write the seven files in")
    ap.add_argument("--git-mirrors", type=Path, metavar="DIR", help="bare clones already here")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as scratch:
        build(a.out, Sources(a.git_mirrors, Path(scratch)))
    bad = 0
    for name, want in SHA256.items():
        got = hashlib.sha256((a.out / name).read_bytes()).hexdigest()
        ok = got == want
        bad += not ok
        print(f"{'ok  ' if ok else 'DIFF'} {name}  {got}")
    if bad:
        print(f"outside_images: {bad} file(s) differ from the ones the tables were measured on")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
