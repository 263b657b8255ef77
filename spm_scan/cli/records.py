"""The subcommands that read the files spm-scan writes: ``reconstruct``, ``inspect`` and
``recover``."""

from __future__ import annotations

import argparse
from typing import Any

from spm_scan.base.files import Output
from spm_scan.base.serial import json_text
from spm_scan.cli.options import Subparsers, declare_paths, finite, positive


def _cmd_reconstruct(a: argparse.Namespace) -> int:
    import sys

    from tqdm import tqdm

    from spm_scan.jobs.reconstruct import ReconstructJob, run_reconstruct_job

    region = tuple(a.region) if a.region is not None else None
    # by stage (read, grid or the kriging's fit and predict, write), on a terminal only
    quiet = a.json or getattr(a, "quiet", False) or not sys.stderr.isatty()
    bar = tqdm(total=0, unit="stage", desc="reconstruct", disable=quiet, leave=False)

    def progress(stage: str, k: int, n: int) -> None:
        bar.total = n
        bar.n = k
        bar.set_postfix_str(stage, refresh=True)

    try:
        d = run_reconstruct_job(
            ReconstructJob(
                scan=a.scan,
                method=a.method,
                pixel_size_nm=a.pixel_size_nm,
                region_nm=region,
                max_gap_nm=a.max_gap_nm,
                out=a.out,
                gsf=a.gsf,
                overwrite=a.overwrite,
            ),
            progress=progress,
        )
    finally:
        bar.close()
    if a.json:
        print(json_text(d))
    else:
        chose = ""
        if a.pixel_size_nm is None:
            image = d["image_pixel_size_nm"]
            chose = f" ({d['pixel_size_from']}" + (
                f"; the image's pixel is {image:g} nm)" if image is not None else ")"
            )
        print(
            f"{d['method']}: {d['shape'][0]}x{d['shape'][1]} px of {d['pixel_size_nm']:.4g} nm"
            f"{chose}, {100 * d['coverage']:.1f}% valid -> {', '.join(d['files'])}"
        )
    return 0


def _gsf_mask(a: argparse.Namespace) -> list[Output]:
    """``--gsf MAP.gsf``'s companion ``MAP.mask.gsf``."""
    from spm_scan.jobs.reconstruct import mask_path

    if a.gsf is None:
        return []
    return [Output(mask_path(a.gsf), "--gsf's mask", replace=a.overwrite)]


def add_reconstruct(sub: Subparsers) -> None:
    """Register ``spm-scan reconstruct`` on ``sub``."""
    p = sub.add_parser(
        "reconstruct",
        help="grid the samples of a scan record into a map (NeXus HDF5, optional Gwyddion GSF)",
        description="Rebuild the surface from a scan's scattered samples.",
    )
    p.add_argument("scan", metavar="SCAN.h5", help="scan record")
    p.add_argument(
        "--method",
        default="linear",
        help="nearest, linear, cubic, rbf, biharmonic or kriging (default linear)",
    )
    p.add_argument(
        "--pixel-size-nm",
        type=positive,
        help="output pixel (default: the samples' spacing, one pixel per sample over the "
        "region, at least their median step; printed)",
    )
    p.add_argument(
        "--region",
        nargs=4,
        type=finite,
        metavar=("X0", "Y0", "X1", "Y1"),
        help="output region, nm (default: the samples' bounding box); a region holding no "
        "sample is an error (exit 2, nothing written)",
    )
    p.add_argument(
        "--max-gap-nm", type=positive, help="pixels farther from every sample are invalid"
    )
    p.add_argument("--out", required=True, metavar="MAP.h5")
    p.add_argument(
        "--gsf",
        metavar="MAP.gsf",
        help="also write the map for Gwyddion, and MAP.mask.gsf: a unitless 0/1 field titled "
        "Mask (1 = valid pixel)",
    )
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--json", action="store_true")
    declare_paths(p, inputs=("scan",), outputs=("out", "gsf"), more=_gsf_mask)
    p.set_defaults(func=_cmd_reconstruct)


def _cmd_inspect(a: argparse.Namespace) -> int:
    from pathlib import Path

    from spm_scan.reports.files import identify

    kind = identify(a.file)
    d = kind.describe(Path(a.file))
    d["file"] = a.file
    if a.json:
        print(json_text({k: v for k, v in d.items() if k != "writer_says"}))
        return 0
    for line in kind.lines(d):
        print(line)
    return 0


def add_inspect(sub: Subparsers) -> None:
    """Register ``spm-scan inspect`` on ``sub``."""
    p = sub.add_parser(
        "inspect",
        help="what a file spm-scan wrote is and holds: a record's state (complete or "
        "incomplete, rows, exit status), a map's pixels, a report's or summary's results",
        description="Opens any file spm-scan writes and says what it is and holds: a scan, "
        "track, contour or raster record or a sweep (also one still being written or left by a "
        "crash: 'complete' (an exit status was written) or 'incomplete' (still being written, "
        "or the writer was killed), with the rows committed, a sweep's grid points and "
        "climbs), a map (pixels, pixel size, coverage), a comparison report or a batch summary "
        "(features, median errors).  --json: one object, with 'kind'.  Exit 0 for any readable "
        "file, 2 if the file is not one (missing, truncated, corrupt, not spm-scan's).",
    )
    p.add_argument("file", metavar="FILE.h5")
    p.add_argument("--json", action="store_true")
    declare_paths(p, inputs=("file",))
    p.set_defaults(func=_cmd_inspect)


def _what_recover_did(r: Any) -> str:
    """What ``recover`` changed in a file (a scan's or a sweep's recovery result), one phrase."""
    done = []
    if r.cleared:
        done.append(f"cleared the open-for-write flags (0x{r.flags_before:02x})")
    if r.eoa_after != r.eoa_before:
        done.append(f"raised the end of allocation from {r.eoa_before} to {r.eoa_after} B")
    return " and ".join(done) or "nothing to clear"


def _recover_sweep(a: argparse.Namespace) -> int:
    from spm_scan.records.sweep import recover_sweep

    r = recover_sweep(a.file)
    st = r.state
    done = _what_recover_did(r)
    print(
        f"{a.file}: {done}; sweep "
        f"{'complete' if st.complete else 'incomplete'}, {st.points_committed} points and "
        f"{st.climbs_committed} climbs committed, {st.climbs_on_disk} climb rows on disk "
        "(rows beyond n_committed kept, untrusted)"
    )
    return 0


def _cmd_recover(a: argparse.Namespace) -> int:
    from spm_scan.records.recovery import recover_scan
    from spm_scan.records.sweep import is_sweep_file

    if is_sweep_file(a.file):
        return _recover_sweep(a)
    r = recover_scan(a.file)
    rec = r.record
    done = _what_recover_did(r)
    state = "complete" if rec.complete else "incomplete"
    print(
        f"{a.file}: {done}; {state}, "
        f"{rec.n_committed} rows committed, "
        f"{rec.n_rows_on_disk} on disk (rows beyond n_committed kept, untrusted)"
    )
    return 0


def add_recover(sub: Subparsers) -> None:
    """Register ``spm-scan recover`` on ``sub``."""
    p = sub.add_parser(
        "recover",
        help="make a crashed scan record or sweep file openable without SWMR (h5clear --status)",
        description="Clears the superblock's open-for-write flags a killed writer leaves, so "
        "plain HDF5 readers (h5dump, h5py without swmr) open the file.  Changes nothing else: "
        "no row is removed; rows beyond n_committed stay untrusted.  Refuses a record whose "
        "writer is still running.  Exit 0 when the file opens afterwards, 2 otherwise.",
    )
    p.add_argument("file", metavar="FILE.h5")
    declare_paths(p, inputs=("file",))
    p.set_defaults(func=_cmd_recover)
