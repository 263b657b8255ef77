"""The subcommands that read scan records: ``reconstruct``, ``inspect`` and ``recover``."""

from __future__ import annotations

import argparse
import json
from typing import Any

from spm_scan.cli.options import Subparsers, finite, positive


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
        print(json.dumps(d))
    else:
        print(
            f"{d['method']}: {d['shape'][0]}x{d['shape'][1]} px of {d['pixel_size_nm']:g} nm, "
            f"{100 * d['coverage']:.1f}% valid -> {', '.join(d['files'])}"
        )
    return 0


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
    p.add_argument("--pixel-size-nm", type=positive, help="output pixel (default: the sample's)")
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
    p.set_defaults(func=_cmd_reconstruct)


def _sweep_state_line(file: str, st: Any) -> str:
    """``FILE: sweep, complete|incomplete, P of N points and C of M climbs committed (why)``."""
    counts = (
        f"{st.points_committed} of {st.points_planned} points and "
        f"{st.climbs_committed} of {st.climbs_planned} climbs committed"
    )
    resume = "; `spm-scan sweep ... --resume` continues it"
    if st.complete:
        why = ", exit_status success"
    elif st.closed:
        why = f", closed with exit_status {st.exit_status}" + (
            f" ({st.reason})" if st.reason else ""
        )
        why += resume
    elif st.writer.state == "live":
        why = f" (no exit status yet: still being written ({st.writer.describe()}))"
    elif st.writer.state == "gone":
        why = " (no exit status: the writer is gone, killed or crashed)" + resume
    else:
        why = " (no exit status: running or crashed)"
    return f"{file}: sweep, {'complete' if st.complete else 'incomplete'}, {counts}{why}"


def _inspect_sweep(a: argparse.Namespace) -> int:
    from spm_scan.records.sweep import read_sweep

    st = read_sweep(a.file, climbs=False)["state"]
    if a.json:
        d = {
            "file": a.file,
            "kind": "sweep",
            "state": "complete" if st.complete else "incomplete",
            "exit_status": st.exit_status,
            "reason": st.reason,
            "points_committed": st.points_committed,
            "points_planned": st.points_planned,
            "climbs_committed": st.climbs_committed,
            "climbs_planned": st.climbs_planned,
            "climbs_on_disk": st.climbs_on_disk,
            "resumed": st.resumed,
            "start_time": st.start_time,
            "end_time": st.end_time,
            "writer": st.writer.state,
            "writer_pid": st.writer.pid,
            "writer_host": st.writer.host,
        }
        print(json.dumps(d, default=str))
        return 0
    print(_sweep_state_line(a.file, st))
    return 0


def _cmd_inspect(a: argparse.Namespace) -> int:
    from spm_scan.records.scan import read_scan
    from spm_scan.records.sweep import is_sweep_file

    if is_sweep_file(a.file):
        return _inspect_sweep(a)
    rec = read_scan(a.file)
    state = "complete" if rec.complete else "incomplete"
    w = rec.writer
    d = {
        "file": a.file,
        "state": state,
        "exit_status": rec.exit_status,
        "reason": rec.reason,
        "rows_committed": rec.n_committed,
        "rows_on_disk": rec.n_rows_on_disk,
        "start_time": rec.start_time,
        "end_time": rec.end_time,
        "lock": rec.lock,
        "writer": w.state,
        "writer_pid": w.pid,
        "writer_host": w.host,
    }
    features = rec.extras.get("features")  # an explore record's table
    if isinstance(features, dict):
        d["features"] = len(features.get("x_nm", ()))
    if a.json:
        print(json.dumps(d, default=str))
        return 0
    if rec.complete:
        why = f", exit_status {rec.exit_status}: {rec.reason}"
    elif w.state == "live":
        why = f" (no exit status yet: still being written ({w.describe()}))"
    elif w.state == "gone":
        why = " (no exit status: the writer is gone, killed or crashed)"
    else:
        why = " (no exit status: running or crashed)"
    print(f"{a.file}: {state}, {rec.n_committed} rows committed{why}")
    if rec.lock:
        lk = rec.lock
        print(
            f"lock at ({lk['x_nm']:.6g}, {lk['y_nm']:.6g}) nm +- {lk['uncertainty_nm']:.3g} nm, "
            f"orbit {lk['orbit_radius_nm']:.4g} nm, after {lk['path_to_lock_nm']:.6g} nm of path"
        )
    if "features" in d:
        print(f"{d['features']} features in /entry/features")
    return 0


def add_inspect(sub: Subparsers) -> None:
    """Register ``spm-scan inspect`` on ``sub``."""
    p = sub.add_parser(
        "inspect",
        help="state of a scan record or a sweep file: complete or incomplete, rows, exit status",
        description="Opens a scan record or a sweep file (also one still being written or left "
        "by a crash) and reports what it holds: 'complete' (an exit status was written) or "
        "'incomplete' (still being written, or the writer was killed), with the rows committed "
        "(a sweep's grid points and climbs).  Exit 0 for any readable file, 2 if the file is "
        "not one (missing, truncated, corrupt).",
    )
    p.add_argument("file", metavar="FILE.h5")
    p.add_argument("--json", action="store_true")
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
    p.set_defaults(func=_cmd_recover)
