"""``spm-scan explore``: find and locate every feature of a region, no seeds, no overview raster.

The sample, plant and stage options are ``scan``'s (the same option groups, declared once in
:mod:`spm_scan.cli.options`), and so are the climb's (every climb is ``scan``'s).  Its files
(the record, ``FILE.csv`` and the figure beside it, a CAN log) are declared for the one path
check before any work (:func:`~spm_scan.cli.options.declare_paths`).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from spm_scan.base.errors import ConfigError
from spm_scan.base.rows import COL_T_S
from spm_scan.base.serial import json_text
from spm_scan.cli.argtypes import anchor_locks
from spm_scan.cli.options import (
    Subparsers,
    add_climb_args,
    add_drift_args,
    add_record_and_stage_args,
    add_sample_args,
    climb_settings,
    declare_paths,
    finite,
    int_in,
    positive,
    prepared_sample,
    progress_off,
    sample_spec,
    stage_config,
)
from spm_scan.engine.explore_config import ANCHOR_LOCKS


def _figure(a: argparse.Namespace) -> Path | None:
    """The figure ``explore`` writes: ``--figure``, else FILE.png beside ``--out`` (None with
    ``--no-figure``)."""
    if a.no_figure:
        return None
    return Path(a.figure) if a.figure is not None else Path(a.out).with_suffix(".png")


def _companions(a: argparse.Namespace) -> list[Any]:
    """The files beside the record: FILE.csv, and FILE.png unless ``--figure`` names another
    (declared as an output itself) or ``--no-figure``."""
    from spm_scan.base.files import Output
    from spm_scan.jobs.explore import csv_path_for

    if not Path(a.out).name or Path(a.out).is_dir():  # the record's own check names it
        return []
    out = [Output(csv_path_for(a.out), "--out's FILE.csv", replace=a.overwrite)]
    if a.figure is None and not a.no_figure:
        out.append(Output(Path(a.out).with_suffix(".png"), "--out's FILE.png", replace=a.overwrite))
    return out


class _ExploreBar:
    """The run's progress on stderr (a :class:`~spm_scan.engine.events.Sink`): each survey pass
    as a share of its path (the time its design says it takes at its speed), then the climbs
    over the candidates, with the features found so far -- so that a long run says how long
    it will take (a white-noise image gives a thousand candidates).  Off with ``-q``,
    ``--json``, or when stderr is not a terminal."""

    def __init__(self, disable: bool, file: Any = None, mininterval: float = 0.1) -> None:
        self.disable = disable
        self._file = file  # default: stderr
        self._mininterval = mininterval  # s between two redraws
        self._bar: Any = None
        self._t = 0.0  # the last row's time, s
        self._pass_start = self._pass_s = 0.0
        self._climbed: set[int] = set()
        self._features = 0

    def _new(self, **kw: Any) -> None:
        from tqdm import tqdm

        if self._bar is not None and self._pass_s > 0:  # a survey pass ended: all of it ran
            self._bar.update(self._bar.total - self._bar.n)
            self._bar.refresh()
        self.close("")
        self._bar = tqdm(
            disable=self.disable, leave=False, file=self._file, mininterval=self._mininterval, **kw
        )

    def start(self, document: Any) -> None:
        pass

    def append(self, block: Any) -> None:
        if block.shape[0]:
            self._t = float(block[-1, COL_T_S])
        if self._bar is not None and self._pass_s > 0:
            done = min(max(self._t - self._pass_start, 0.0) / self._pass_s, 1.0)
            self._bar.update(round(100 * done) - self._bar.n)

    def event(self, name: str, document: Any) -> None:
        from spm_scan.engine.events import ROWS_KEY

        if ROWS_KEY in document:
            return
        if name == "explore/design":
            k = int(document.get("survey_pass", 0))
            path, speed = document.get("survey_path_nm"), document.get("speed_nm_s")
            self._pass_start = self._t
            self._pass_s = float(path) / float(speed) if path and speed else 0.0
            self._new(total=100, unit="%", desc="survey" if k == 0 else "in-fill")
        elif name == "explore/candidates":
            n = len(document.get("x_nm", ()))
            self._new(total=n, unit="candidate", desc="climbs")
            self._pass_s = 0.0
        elif name == "explore/climbs" and self._bar is not None:
            if document.get("kind") == "climb":
                self._climbed.add(int(document.get("candidate", -1)))
                self._bar.update(len(self._climbed) - self._bar.n)
        elif name == "features" and self._bar is not None:
            self._features += 1
            self._bar.set_postfix(features=self._features, refresh=False)

    def close(self, exit_status: str, reason: str = "") -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _cmd_explore(a: argparse.Namespace) -> int:
    from spm_scan.jobs.explore import ExploreJob, run_explore_job

    stage = stage_config(a)  # the transport first; the sample read once (--plant auto)
    if a.sample is None and not (stage.kind == "can" and not stage.embedded):
        raise ConfigError(
            "SAMPLE: required (only an external CAN node runs without one: the node carries the "
            "sample; a stage config file with [node] embedded = false, or a bus other than "
            "virtual)"
        )
    figure = _figure(a)
    if figure is not None and figure.suffix.lower() != ".png":
        raise ConfigError(f"--figure {figure}: expected a .png file name")
    job = ExploreJob(
        sample=sample_spec(a) if a.sample is not None else None,
        region_nm=tuple(a.region) if a.region is not None else None,
        min_prominence_nm=a.min_prominence_nm,
        feature_size_nm=a.feature_size_nm,
        climb=climb_settings(a),
        pattern=a.pattern,
        relocks=a.relocks,
        anchor_locks=a.anchor_locks,
        max_path_nm=a.max_path_nm,
        max_time_s=a.max_time_s,
        seed=a.seed,
        stage=stage,
        out=a.out,
        overwrite=a.overwrite,
    )
    bar = _ExploreBar(disable=progress_off(a))
    try:
        r = run_explore_job(job, prepared=prepared_sample(a), sinks=(bar,))
    finally:
        bar.close("")
    files = [a.out, r.csv]
    if figure is not None:
        from spm_scan.records.scan import read_scan
        from spm_scan.reports.explore import write_figure

        write_figure(read_scan(a.out), figure, title=f"{a.sample or 'external node'}: explore")
        files.append(str(figure))
    if a.json:
        print(json_text({**r.to_dict(), "figure": str(figure) if figure else None}))
        return 0
    from spm_scan.reports.explore import format_features

    print(f"{r.exit_status}: {r.reason}")
    d = r.drift
    if math.isnan(r.min_prominence_nm):
        print("the survey did not finish: no candidates")
    else:
        print(
            f"{r.candidates} candidates (prominence >= {r.min_prominence_nm:.4g} nm asked), "
            f"{len(r.features)} features, {r.dropped} dropped"
        )
    if d["corrected"] or (r.features and d["reference_locks"] >= 2):
        print(
            f"drift ({d['vx_nm_s']:.4g} +- {d['vx_se_nm_s']:.2g}, {d['vy_nm_s']:.4g} +- "
            f"{d['vy_se_nm_s']:.2g}) nm/s from {d['reference_locks']} locks of feature "
            f"{d['reference_feature']}"
            + (
                f" over {d['span_s']:.4g} s; positions at t = 0"
                if d["corrected"]
                else ": not told from zero, positions as locked (their uncertainty counts it)"
            )
        )
    elif r.features:
        print("drift not measured (the reference was locked once): positions as locked")
    if r.features:
        for line in format_features(r.features):
            print(line)
    print(f"{r.samples} samples, {r.path_nm:.6g} nm path -> " + ", ".join(files))
    return 0


def add_explore(sub: Subparsers) -> None:
    """Register ``spm-scan explore`` on ``sub``."""
    p = sub.add_parser(
        "explore",
        usage="%(prog)s SAMPLE [--region X0 Y0 X1 Y1] [--min-prominence-nm H] "
        "[--feature-size-nm D] [--law ascend|descend] --out FILE.h5 [options]\n"
        "       %(prog)s --stage-config FILE.toml --region X0 Y0 X1 Y1 --out FILE.h5 [options]",
        help="find and locate every feature of a region: survey, candidates, a climb at each, drift",
        description="Explore a region with the instrument alone (docs/explore.md): the probe measures "
        "the noise and the slope, a sparse survey designed from them and the smallest feature asked "
        "for (--feature-size-nm D, --min-prominence-nm H) is gridded into a map, its peaks that clear "
        "H by a margin the noise cannot fake are climbed in a short route with scan's climb (its "
        "design, statistical lock and estimate), a reference feature is re-locked to measure the "
        "drift, and every feature's position is brought back to the start.  The record "
        "(/entry/features, /entry/explore/..., every sample) is written as it happens; FILE.csv and "
        "FILE.png go beside it.  Exit codes: 0 done, 2 bad input, 130 Ctrl-C, 143 SIGTERM.",
    )
    add_sample_args(p, required=False)
    g = p.add_argument_group("exploration")
    g.add_argument(
        "--region",
        nargs=4,
        type=finite,
        metavar=("X0", "Y0", "X1", "Y1"),
        help="the region, nm (default: the whole sample; required with an external node)",
    )
    g.add_argument(
        "--min-prominence-nm",
        type=positive,
        metavar="H",
        help="the least prominence (dynamic) of a feature, nm (default: a fifth of the height "
        "range the survey measures)",
    )
    g.add_argument(
        "--feature-size-nm",
        type=positive,
        metavar="D",
        help="the smallest feature diameter (at half its prominence) looked for, nm; the survey's "
        "lines are 3D/4 apart (default: 1/32 of the region's shorter side, at least 4 px, and "
        "when the first pass's line profiles measure narrower features, lines filled in for them)",
    )
    g.add_argument(
        "--pattern",
        choices=["serpentine", "spiral", "mupath"],
        default="serpentine",
        help="survey pattern (default serpentine: the least path for a given line spacing, "
        "docs/explore.md)",
    )
    g.add_argument(
        "--relocks",
        type=int_in(0, 1000),
        default=2,
        metavar="N",
        help="re-locks of the reference feature spread over the climbs, for the drift (one more "
        "at the end; default 2)",
    )
    g.add_argument(
        "--anchor-locks",
        type=anchor_locks,
        default=ANCHOR_LOCKS,
        metavar="N",
        help="for a drifting instrument: the first pass runs in bands until one shows a "
        "candidate, whose top (the anchor) is locked N times (3 tell a drift from a lock on a "
        "neighbour) and is the reference; a drift its locks tell from zero, once a later "
        "re-lock confirms it, is fed forward to every path and the survey is mapped on the "
        f"sample at t = 0 (default {ANCHOR_LOCKS}; 0: no anchor, the first feature is the "
        "reference; docs/explore.md)",
    )
    g.add_argument("--max-path-nm", type=positive, metavar="L", help="path budget of the run, nm")
    g.add_argument(
        "--max-time-s",
        type=positive,
        metavar="T",
        help="time budget of the run, s (at most 10^8 control periods)",
    )
    fig = g.add_mutually_exclusive_group()
    fig.add_argument(
        "--figure", metavar="FILE.png", help="the figure (default: FILE.png beside --out)"
    )
    fig.add_argument("--no-figure", action="store_true", help="write no figure")
    add_climb_args(p, lock_prominence=False)
    add_drift_args(p)  # the simulated sample's (the anchor measures and follows it)
    add_record_and_stage_args(p, out_help="HDF5 record to create (FILE.csv and FILE.png beside it)")
    declare_paths(
        p, inputs=("sample", "drift_profile"), outputs=("out", "figure"), more=_companions
    )
    p.set_defaults(func=_cmd_explore)
