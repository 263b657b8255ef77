"""The studies: many scans and a report.

``compare`` (non-raster versus raster on every feature of an image), ``sweep`` (a parameter
grid through the batch engine), ``batch`` (compare on many images), ``reproduce-paper`` (the
paper's figures and claims) and ``demo``.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from spm_scan.base.errors import ConfigError
from spm_scan.base.files import Output
from spm_scan.base.serial import json_text
from spm_scan.cli.options import (
    Subparsers,
    add_plant_args,
    add_sample_args,
    add_speed_arg,
    at_most,
    count_int,
    declare_paths,
    in_folder,
    int_in,
    nonnegative,
    parse_features,
    plant_config,
    positive,
    prepared_sample,
    progress_off,
    sample_spec,
)

MAX_SEED_RADIUS_PX = 1000.0
"""``--seed-radius-px`` at most (``spm_scan.jobs.compare_setup.MAX_SEED_RADIUS_PX``; not imported
here: it loads numpy and the engine)."""


def add_compare_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("comparison")
    g.add_argument(
        "--features",
        default="auto",
        help="'auto' (all prominent maxima) or N (the N most prominent)",
    )
    g.add_argument(
        "--prominence-nm",
        type=positive,
        default=None,
        help="dynamic a target needs, nm (default: 20%% of the image's height range)",
    )
    g.add_argument(
        "--survey-spacing-px",
        type=positive,
        default=None,
        help="find the seeds by a coarse serpentine survey with this line spacing (px); its path "
        "counts in both methods' paths",
    )
    g.add_argument(
        "--seed-radius-px",
        type=at_most(positive, MAX_SEED_RADIUS_PX),
        default=4.0,
        help="prior: the feature is within this radius of its seed (raster half-width), px "
        f"(at most {MAX_SEED_RADIUS_PX:g})",
    )
    g.add_argument(
        "--seed-offset-px", type=nonnegative, default=3.0, help="simulated seeds' distance, px"
    )
    add_speed_arg(g)
    g.add_argument(
        "--method", default="linear", help="gridding for the neighbourhood maps (default linear)"
    )


def compare_config(a: argparse.Namespace) -> Any:
    from spm_scan.jobs.climb import ClimbSettings
    from spm_scan.jobs.compare import CompareConfig

    features = parse_features(a.features)
    return CompareConfig(
        features=features,
        prominence_nm=a.prominence_nm,
        seed_radius_px=a.seed_radius_px,
        seed_offset_px=a.seed_offset_px,
        # --plant auto: the scanner matched to each image, resolved when it is loaded (a batch
        # holds images of every scale); --noise-nm overrides the plant's height noise
        plant=None if getattr(a, "plant", "auto") == "auto" else plant_config(a),
        noise_nm=getattr(a, "noise_nm", None),
        seed=a.seed,
        climb=ClimbSettings(speed_nm_s=a.speed_nm_s, dt_s=a.dt_s),
        reconstruction_method=a.method,
        survey_spacing_px=a.survey_spacing_px,
    )


def _cmd_compare(a: argparse.Namespace) -> int:
    from tqdm import tqdm

    from spm_scan.jobs.compare import compare_sample, read_seeds
    from spm_scan.reports.compare import format_table, write_figures, write_report

    cfg = compare_config(a)
    seeds = read_seeds(a.seeds) if a.seeds else None
    bar = tqdm(total=None, unit="feature", desc="compare", disable=progress_off(a))

    def progress(k: int, n: int) -> None:
        bar.total = n
        bar.update(k - bar.n)

    cmp = compare_sample(prepared_sample(a), cfg, seeds=seeds, progress=progress)
    bar.close()
    write_report(cmp, a.out, overwrite=a.overwrite)
    figures = write_figures(cmp, a.figures) if a.figures else []
    if a.json:
        print(json_text(cmp.to_json()))
        return 0
    for line in format_table(cmp):
        print(line)
    print(f"report  {a.out}")
    for p in figures:
        print(f"figure  {p}")
    return 0


def _compare_figures(a: argparse.Namespace) -> list[Output]:
    from spm_scan.reports.compare import FIGURE_NAMES

    return in_folder(a, "figures", FIGURE_NAMES)


def add_compare(sub: Subparsers) -> None:
    """Register ``spm-scan compare`` on ``sub``."""
    p = sub.add_parser(
        "compare",
        help="non-raster versus raster on every prominent maximum: report.h5, figures, table",
        description="For each target maximum: a climb from a seed, rasters over the region the same prior "
        "demands with matched path, and a sweep of line counts for the raster path at equal error.",
    )
    add_sample_args(p)
    p.add_argument(
        "--seeds", metavar="FILE", help="seeds (CSV x_nm,y_nm or JSON); default: simulated"
    )
    p.add_argument("--out", required=True, metavar="REPORT.h5")
    p.add_argument("--figures", metavar="DIR", help="write PNG figures here")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument(
        "--json", action="store_true", help='print {"features": [...], "aggregate": {...}}'
    )
    add_compare_args(p)
    add_plant_args(p)
    declare_paths(
        p, inputs=("sample", "seeds"), outputs=("out",), folders=("figures",), more=_compare_figures
    )
    p.set_defaults(func=_cmd_compare)


def _cmd_sweep(a: argparse.Namespace) -> int:
    from tqdm import tqdm

    from spm_scan.jobs.climb import ClimbSettings
    from spm_scan.jobs.sweep import SweepConfig, parse_param, run_sweep
    from spm_scan.records.sweep import read_sweep
    from spm_scan.reports.sweep import format_sweep_table, sweep_figure

    features = parse_features(a.features)
    # the grid and its cap are checked before the sample is read (--plant auto reads it)
    cfg = SweepConfig(
        grid=tuple(parse_param(t) for t in a.param),
        seeds_per_point=a.seeds,
        seed_radius_px=a.seed_radius_px,
        features=features,
        prominence_nm=a.prominence_nm,
        kind=a.extremum,
        climb=ClimbSettings(speed_nm_s=a.speed_nm_s, dt_s=a.dt_s, estimator_tau_s=a.tau_s),
        noise_nm=a.noise_nm,
        max_path_nm=a.max_path_nm,
        batch_size=a.batch_size,
        seed=a.seed,
    )
    if a.resume and a.overwrite:
        raise ConfigError("--resume continues the file, --overwrite replaces it: give one")
    cfg = replace(cfg, plant=plant_config(a, noise=False))  # the sweep's noise_nm overrides it
    # from the start (loading the sample, designing the gains); its total once the file is open
    bar = tqdm(total=None, unit="climb", desc="sweep", disable=progress_off(a))
    committed: list[int] = []  # climbs already in the file (a resumed sweep)

    def progress(done: int, total: int) -> None:
        if not committed:
            committed.append(done)
            bar.reset(total=total)
        bar.update(done - bar.n)

    try:
        res = run_sweep(
            prepared_sample(a),
            cfg,
            a.out,
            overwrite=a.overwrite,
            resume=a.resume,
            progress=progress,
        )
    finally:
        bar.close()
    resumed = committed[0] if committed else 0
    figure = None
    if a.figures:
        Path(a.figures).mkdir(parents=True, exist_ok=True)
        figure = sweep_figure(
            read_sweep(a.out, climbs=not cfg.names),
            Path(a.figures) / (Path(a.out).stem + ".png"),
            title=f"{a.sample}: {res.climbs} climbs, {cfg.seeds_per_point} per point",
        )
    if a.json:
        print(json_text({**res.to_json(), "figure": str(figure) if figure else None}))
        return 0
    for line in format_sweep_table(res.points, list(cfg.names)):
        print(line)
    print(
        f"{res.climbs} climbs ({res.ticks:,} ticks) near {res.targets} targets in {res.seconds:.1f} s"
        + (f" ({resumed} of them committed before --resume)" if resumed else "")
    )
    print(f"sweep   {a.out}")
    if figure is not None:
        print(f"figure  {figure}")
    elif a.figures:
        print("figure  none: more than 6 combinations of the parameters beyond the first two")
    return 0


def _sweep_outputs(a: argparse.Namespace) -> list[Output]:
    """``--out`` (``--resume`` writes into an existing one) and the heat map in --figures."""
    out = Output(
        a.out,
        "--out",
        replace=a.overwrite or a.resume,
        hint=" (or --resume to continue it)",
    )
    return [out, *in_folder(a, "figures", [Path(a.out).stem + ".png"])]


def add_sweep(sub: Subparsers) -> None:
    """Register ``spm-scan sweep`` on ``sub``."""
    p = sub.add_parser(
        "sweep",
        help="gain/noise study: lock rate, error and path to lock over a parameter grid",
        description="At every point of the grid (the product of the --param values), N climbs from "
        "random seeds near the sample's prominent features, through the batch engine; per point the "
        "lock rate (Wilson 95%%), median/p90 error and median path to lock (bootstrap 95%%). "
        "Parameters: k1 (rad/s), k2 (s/nm), k1_scale, k2_scale (x the designed gains), noise_nm, "
        "speed_nm_s, tau_s. Values: v1,v2,..., START:STOP:COUNT or log:START:STOP:COUNT. "
        "At most 1,000,000 climbs (grid points x seeds). SWEEP.h5 is streamed (one commit per "
        "batch of climbs): a killed or interrupted sweep is read by inspect, and --resume "
        "continues it.",
    )
    add_sample_args(p)
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUES",
        help="a swept parameter, e.g. k1=10,20,40 or noise_nm=0:1:5 or k2=log:0.01:1:5 "
        "(repeatable; none: one point at the designed gains)",
    )
    p.add_argument(
        "--seeds",
        type=count_int,
        default=16,
        metavar="N",
        help="climbs per grid point (default 16)",
    )
    p.add_argument("--out", required=True, metavar="SWEEP.h5")
    p.add_argument("--figures", metavar="DIR", help="write the heat-map PNG here")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the killed or interrupted sweep in --out from its last committed climb "
        "(same options; results as if never interrupted); a missing --out starts it",
    )
    p.add_argument("--json", action="store_true", help='print {"points": [...], ...}')
    g = p.add_argument_group("climbs")
    g.add_argument(
        "--features", default="auto", help="'auto' (all targets) or N (the N most prominent)"
    )
    g.add_argument(
        "--prominence-nm",
        type=positive,
        default=None,
        help="dynamic a target needs, nm (default: 20%% of the image's height range)",
    )
    g.add_argument(
        "--seed-radius-px",
        type=nonnegative,
        default=3.0,
        help="seeds are uniform within this radius of a target, px (default 3)",
    )
    g.add_argument(
        "--extremum", choices=["max", "min"], default="max", help="targets (default max)"
    )
    add_speed_arg(g)
    g.add_argument(
        "--tau-s",
        type=nonnegative,
        default=None,
        help="dS/dt low-pass time constant, s (default: designed, 0.25/K1; 0: raw)",
    )
    g.add_argument(
        "--max-path-nm",
        type=positive,
        default=None,
        help="path budget per climb (default: 100 one-pixel orbits + 4 seed radii)",
    )
    g.add_argument(
        "--batch-size",
        type=count_int,
        default=256,
        help="climbs advanced together (memory, default 256)",
    )
    add_plant_args(p)
    declare_paths(p, inputs=("sample",), folders=("figures",), more=_sweep_outputs)
    p.set_defaults(func=_cmd_sweep)


def _cmd_batch(a: argparse.Namespace) -> int:
    from tqdm import tqdm

    from spm_scan.studies.batch import BatchJob, expand_inputs, run_batch

    cfg = compare_config(a)
    spec = sample_spec(argparse.Namespace(**{**vars(a), "sample": "-"}))
    items = expand_inputs(a.inputs)
    jobs = [
        BatchJob(
            name=name,
            path=path,
            channel=channel or a.channel,
            pixel_size_nm=px or a.pixel_size_nm,
            preprocessing=spec.preprocessing,
            compare=cfg,
            figures=not a.no_figures,
        )
        for name, path, channel, px in items
    ]
    bar = tqdm(total=len(jobs), unit="image", desc="batch", disable=progress_off(a))

    def progress(r: dict[str, Any]) -> None:
        bar.update(1)
        bar.set_postfix_str(
            f"{r['name']}: {r.get('status')}, {len(r.get('features', []))} features"
        )

    res = run_batch(
        jobs,
        a.out,
        workers=a.jobs,
        scheduler=a.scheduler,
        resume=a.resume,
        progress=progress,
        figures=not a.no_figures,
    )
    bar.update(len(res.skipped))
    bar.close()
    if a.json:
        print(
            json_text(
                {
                    "images": len(res.results),
                    "skipped": list(res.skipped),
                    "failed": [{"name": r["name"], "error": r.get("error")} for r in res.failed],
                    "seconds": res.seconds,
                    "summary": list(res.summary_files),
                }
            )
        )
        return _batch_exit(res)
    print(
        f"{'image':<28} {'status':<7} {'features':>8} {'nr err px':>10} {'raster px':>10} {'ratio':>7} {'s':>6}"
    )
    for r in res.results:
        agg = r.get("aggregate", {})
        print(
            f"{r['name']:<28} {r.get('status', ''):<7} {len(r.get('features', [])):>8} "
            f"{agg.get('nonraster_error_px_median', math.nan):>10.3f} "
            f"{agg.get('raster_error_px_median', math.nan):>10.3f} "
            f"{agg.get('path_ratio_at_equal_error_median', math.nan):>7.1f} {r.get('seconds', math.nan):>6.1f}"
            + (f"  {r.get('error')}" if r.get("error") else "")
        )
    print(
        f"{len(res.results)} images ({len(res.skipped)} resumed, {len(res.failed)} failed) in {res.seconds:.1f} s"
    )
    for p in res.summary_files:
        print(f"summary {p}")
    return _batch_exit(res)


def _batch_exit(res: Any) -> int:
    """0 when every image was compared; else one line on stderr and exit code 2."""
    if not res.failed:
        return 0
    names = ", ".join(r["name"] for r in res.failed[:5]) + (", ..." if len(res.failed) > 5 else "")
    print(
        f"spm-scan batch: error: {len(res.failed)} of {len(res.results)} images failed ({names});"
        " the others' reports and the summary are written",
        file=sys.stderr,
    )
    return 2


def _batch_summary(a: argparse.Namespace) -> list[Output]:
    from spm_scan.studies.batch import summary_names

    return in_folder(a, "out", summary_names(figures=not a.no_figures))


def add_batch(sub: Subparsers) -> None:
    """Register ``spm-scan batch`` on ``sub``."""
    p = sub.add_parser(
        "batch",
        help="compare on many images (paths, globs, registry names), in parallel, resumable",
        description="Runs compare on every image: per-image reports in OUT/<name>/, a dataset summary "
        "(summary.csv, summary.h5, summary.png). A failing image is reported and does not stop "
        "the others; exit code 2 if any image failed.",
    )
    p.add_argument(
        "inputs", nargs="+", metavar="INPUT", help="image paths, globs or registry names"
    )
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument(
        "--jobs", type=int_in(1, 256), default=1, help="local worker processes (default 1)"
    )
    p.add_argument(
        "--scheduler", metavar="ADDRESS", help="run on a dask.distributed cluster (tcp://host:port)"
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="skip images already finished with the same configuration",
    )
    p.add_argument(
        "--no-figures",
        action="store_true",
        help="no figures: neither the per-image ones nor summary.png",
    )
    p.add_argument("--json", action="store_true")
    sp = p.add_argument_group("sample preparation (for every image)")
    sp.add_argument("--pixel-size-nm", type=positive)
    sp.add_argument("--channel")
    sp.add_argument("--level", default="plane")
    sp.add_argument(
        "--align-rows", choices=["none", "median", "mean", "median_diff"], default="median"
    )
    sp.add_argument("--tip-radius-nm", type=nonnegative, default=0.0)
    sp.add_argument("--smooth-px", type=nonnegative, default=1.0)
    add_compare_args(p)
    add_plant_args(p)
    declare_paths(p, folders=("out",), more=_batch_summary)
    p.set_defaults(func=_cmd_batch)


def _cmd_reproduce(a: argparse.Namespace) -> int:
    from spm_scan.studies.paper import reproduce_paper

    rows = reproduce_paper(a.out, quick=a.quick)
    width = max(len(r["claim"]) for r in rows)
    print(f"{'claim':<{width}}  {'expected':<28} {'measured':<40} verdict")
    for r in rows:
        print(
            f"{r['claim']:<{width}}  {r['expected']:<28} {r['measured']:<40} {'holds' if r['holds'] else 'FAILS'}"
        )
    print(f"figures in {a.out}")
    return 0 if all(r["holds"] for r in rows) else 1


def add_reproduce_paper(sub: Subparsers) -> None:
    """Register ``spm-scan reproduce-paper`` on ``sub``."""
    p = sub.add_parser(
        "reproduce-paper",
        help="regenerate the paper's figures and check its claims",
        description="Figures 3, 5-7 and the claims of Theorem 1, Corollaries 1 and 2 and "
        "Proposition 1 (a moving source, gains (39, 40)), measured.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the figures")
    p.add_argument("--quick", action="store_true", help="fewer headings and gains (for tests)")
    declare_paths(p, folders=("out",))
    p.set_defaults(func=_cmd_reproduce)


def _cmd_demo(a: argparse.Namespace) -> int:
    from spm_scan.studies.demo import run_demo

    for line in run_demo(a.out, overwrite=True):
        print(line)
    return 0


def add_demo(sub: Subparsers) -> None:
    """Register ``spm-scan demo`` on ``sub``."""
    p = sub.add_parser(
        "demo",
        help="climb to features of a bundled real image; HDF5 + PNG",
        description="Climbs to several features of the bundled PTO film image.",
    )
    p.add_argument(
        "--out",
        default="spm-scan-demo",
        metavar="DIR",
        help="output folder (default spm-scan-demo)",
    )
    declare_paths(p, folders=("out",))
    p.set_defaults(func=_cmd_demo)
