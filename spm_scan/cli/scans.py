"""The scan-like subcommands: one scan of a sample, one record.

``scan`` (a climb to an extremum), ``raster`` (the open-loop baseline), ``gains`` (Theorem 1's
bounds over a region, no scan), ``track`` (a drifting feature) and ``contour`` (an isoline).
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from spm_scan.base.errors import ConfigError
from spm_scan.base.serial import json_text
from spm_scan.cli.options import (
    Subparsers,
    add_climb_args,
    add_drift_args,
    add_plant_args,
    add_record_and_stage_args,
    add_region_arg,
    add_sample_args,
    add_speed_arg,
    add_stage_args,
    check_paths_of,
    climb_settings,
    declare_paths,
    finite,
    fraction,
    given_options,
    in_folder,
    input_path,
    int_in,
    nonnegative,
    positive,
    prepared_sample,
    sample_spec,
    stage_config,
)

EXIT_NO_LOCK = 3
"""``scan --require-lock``: the exit code of a scan that ended without a lock."""

_REPLAY_OPTIONS = {
    "config",
    "out",
    "overwrite",
    "json",
    "require_lock",
    "allow_remote_bus",
}
"""What ``scan --config`` takes besides the record (by destination): the outputs and how to
report (``-v``/``-q`` are not the command's options)."""
_REPLAY_OVERRIDES = {
    "seed": "seed",
    "max_path_nm": "max_path_nm",
    "max_time_s": "max_time_s",
    "no_stop_on_lock": "stop_on_lock",
}
"""The options (by destination) whose recorded job's field ``scan --config`` lets the
command line replace."""


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def _replay_job(a: argparse.Namespace) -> Any:
    """The job ``scan --config FILE`` replays (the outputs and the allowed overrides from
    the command line; any other option is refused, not silently ignored)."""
    from spm_scan.jobs.scan import replay_scan_job

    if a.sample is not None:
        raise ConfigError(
            f"--config: the recorded job's sample is replayed; leave SAMPLE ({a.sample}) out"
        )
    given = given_options(a) - {"sample"}
    other = sorted(_flag(d) for d in given - _REPLAY_OPTIONS - set(_REPLAY_OVERRIDES))
    if other:
        raise ConfigError(
            f"--config: {other[0]} cannot be combined with a replay (the recorded job is run "
            "as it was); besides --out, --overwrite, --json, --require-lock and "
            "--allow-remote-bus only " + ", ".join(map(_flag, _REPLAY_OVERRIDES)) + " may be given"
        )
    overrides: dict[str, Any] = {}
    for dest, name in _REPLAY_OVERRIDES.items():
        if dest in given:
            overrides[name] = False if name == "stop_on_lock" else getattr(a, dest)
    job, prepared = replay_scan_job(
        a.config,
        out=a.out,
        overwrite=a.overwrite,
        allow_remote_bus=a.allow_remote_bus,
        **overrides,
    )
    if job.sample is not None:  # the recorded sample is an input too (--out must not be it)
        check_paths_of(a, [("the recorded sample", input_path("sample", job.sample.path))])
    return job, prepared


def _cmd_scan(a: argparse.Namespace) -> int:
    from spm_scan.jobs.scan import ScanJob, run_scan_job

    if a.config is not None:
        job, prepared = _replay_job(a)
    elif a.allow_remote_bus:
        raise ConfigError("--allow-remote-bus: only with --config (a replayed bus)")
    else:
        if a.start is None:
            raise ConfigError("--start: the seed X_NM Y_NM is required (or --config FILE)")
        stage = stage_config(a)  # the transport first; the sample read once (--plant auto)
        prepared = prepared_sample(a)
        job = ScanJob(
            sample=sample_spec(a) if a.sample is not None else None,
            start_nm=(a.start[0], a.start[1]),
            heading_rad=a.heading,
            climb=climb_settings(a),
            max_path_nm=a.max_path_nm,
            max_time_s=a.max_time_s,
            stop_on_lock=not a.no_stop_on_lock,
            seed=a.seed,
            stage=stage,
            out=a.out,
            overwrite=a.overwrite,
        )
    result, _ = run_scan_job(job, prepared=prepared)
    locked = result.lock is not None
    if a.json:
        d = result.to_dict()
        print(
            json_text(
                {
                    "lock": d["lock"],
                    "locked": locked,
                    "path_nm": d["path_nm"],
                    "samples": d["samples"],
                    "exit_status": d["exit_status"],
                    "stop": d["stop"],
                    "reason": d["reason"],
                    "out": a.out,
                }
            )
        )
    else:
        # a scan that spent its budget (or left the sample) without a lock says so first
        print(f"{result.exit_status}: {'' if locked else 'no lock: '}{result.reason}")
        print(
            f"{result.samples} samples, {result.path_nm:.6g} nm path, {result.time_s:.6g} s -> {a.out}"
        )
    if a.require_lock and not locked:
        print(
            f"spm-scan scan: no lock (--require-lock): exit {EXIT_NO_LOCK}; the record {a.out} "
            "is complete",
            file=sys.stderr,
        )
        return EXIT_NO_LOCK
    return 0


def add_scan(sub: Subparsers) -> None:
    """Register ``spm-scan scan`` on ``sub``."""
    p = sub.add_parser(
        "scan",
        usage="%(prog)s SAMPLE --start X_NM Y_NM --out FILE.h5 [options]\n"
        "       %(prog)s --config FILE.h5|FILE.json --out FILE.h5 [options]\n"
        "       %(prog)s --stage-config FILE.toml --start X_NM Y_NM --out FILE.h5 [options]",
        help="climb to an extremum from a seed and record the scan",
        description="Run one climb on a simulated sample and stream it to HDF5: the probe measures the "
        "noise and the slope at the seed, the gains are designed from them (docs/climb.md), law (11) "
        "climbs, a statistical test finds the extremum and the orbit centre estimates it. With "
        "--stage can and an external node, SAMPLE may be left out (the node carries it).  "
        "--config replays a recorded scan: the same rows, bit for bit.  Exit codes: 0 done "
        "(locked or not: the first printed line says 'no lock' when not), 2 bad input, "
        f"{EXIT_NO_LOCK} no lock with --require-lock, 130 Ctrl-C, 143 SIGTERM.",
    )
    add_sample_args(p, required=False)
    p.add_argument(
        "--start",
        nargs=2,
        type=finite,
        metavar=("X_NM", "Y_NM"),
        help="seed position, nm (required unless --config)",
    )
    p.add_argument(
        "--config",
        metavar="FILE.h5|FILE.json",
        help="replay the job recorded in a scan record (its /entry/config_json, or a JSON file "
        "of the same content): same sample (its sha256 checked), seed, stage and settings, so "
        "the same rows bit for bit; give --out, and optionally --overwrite, --json, "
        "--require-lock and the overrides --seed, --max-path-nm, --max-time-s, "
        "--no-stop-on-lock (no other option).  A scan on an external CAN node cannot be "
        "replayed (exit 2)",
    )
    p.add_argument(
        "--allow-remote-bus",
        action="store_true",
        help="with --config: replay a scan whose recorded bus connects to another machine "
        "(a bus_config host that is not loopback; refused otherwise)",
    )
    p.add_argument(
        "--require-lock",
        action="store_true",
        help=f"exit with code {EXIT_NO_LOCK} when the scan ends without a lock (budget spent, "
        "tip off the sample); the record is written and complete either way",
    )
    p.add_argument(
        "--heading", type=finite, default=0.0, metavar="RAD", help="initial heading, rad (0 = +x)"
    )
    add_climb_args(p)
    p.add_argument(
        "--max-path-nm",
        type=positive,
        metavar="L",
        help="path budget, nm (the budget is at most 10^8 control periods: L / (V dt) and "
        "T / dt; a larger one is refused, exit 2)",
    )
    p.add_argument("--max-time-s", type=positive, metavar="T", help="time budget, s")
    p.add_argument(
        "--no-stop-on-lock", action="store_true", help="keep orbiting after the estimate"
    )
    add_record_and_stage_args(p)
    declare_paths(p, inputs=("sample", "config"), outputs=("out",))
    p.set_defaults(func=_cmd_scan)


def _cmd_raster(a: argparse.Namespace) -> int:
    from spm_scan.jobs.raster import RasterJob, run_raster_job

    x0, y0, x1, y1 = a.region
    stage = stage_config(a)
    job = RasterJob(
        sample=sample_spec(a),
        region_nm=(x0, y0, x1, y1),
        lines=a.lines,
        pattern=a.pattern,
        speed_nm_s=a.speed_nm_s,
        dt_s=a.dt_s,
        seed=a.seed,
        stage=stage,
        out=a.out,
        overwrite=a.overwrite,
    )
    r = run_raster_job(job, prepared=prepared_sample(a))
    if a.json:
        print(
            json_text(
                {
                    "path_nm": r.path_nm,
                    "samples": r.samples,
                    "exit_status": r.exit_status,
                    "out": a.out,
                }
            )
        )
    else:
        print(f"{r.exit_status}: {r.reason}")
        print(f"{r.samples} samples, {r.path_nm:.6g} nm path, {r.time_s:.6g} s -> {a.out}")
    return 0


def add_raster(sub: Subparsers) -> None:
    """Register ``spm-scan raster`` on ``sub``."""
    p = sub.add_parser(
        "raster",
        help="open-loop baseline scan (raster, serpentine, spiral) with the same record layout",
        description="Scan a region open-loop at the same tip speed and sampling as a climb; same HDF5 columns.",
    )
    add_sample_args(p)
    add_region_arg(p)
    p.add_argument(
        "--lines", type=int_in(1, 100_000), required=True, help="line count (spiral: turns)"
    )
    p.add_argument(
        "--pattern",
        choices=["raster", "serpentine", "spiral"],
        default="raster",
        help="raster: trace lines with fly-back (default); serpentine; Archimedean spiral",
    )
    add_speed_arg(p)
    p.add_argument("--out", required=True, metavar="FILE.h5", help="HDF5 scan record to create")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--json", action="store_true")
    add_plant_args(p)
    add_stage_args(p)
    declare_paths(p, inputs=("sample",), outputs=("out",))
    p.set_defaults(func=_cmd_raster)


def _print_seed_design(rep: Any) -> None:
    p, d = rep.probe, rep.design
    x, y = rep.seed_nm
    print(
        f"probe at ({x:g}, {y:g}) nm: dwell {p.dwell_samples} samples, test loop {p.loop_samples} samples"
    )
    print(
        f"height noise      {p.noise_nm:.4g} nm per sample (dwell; test loop: {p.noise_loop_nm:.4g} nm)"
    )
    sig = "" if p.slope_significant else "  NOT above its noise: Assumption 1 doubtful here"
    print(
        f"slope |grad S|    {p.slope:.4g} +- {p.slope_se:.2g} nm/nm, uphill at "
        f"{p.slope_direction_rad:.3g} rad{sig}"
    )
    print(f"speed V           {d.speed_nm_s:.4g} nm/s, control period {d.dt_s:g} s")
    print(
        f"orbit r0          {d.orbit_radius_nm:.4g} nm (K1 = V/r0 = {d.k1_rad_s:.4g} rad/s); "
        f"test orbit {d.test_radius_nm:.4g} nm"
    )
    print(
        f"K2                {d.k2_s_nm:.4g} s/nm (limited by the {d.k2_limited_by}; climb "
        f"regulated to dS/dt = {d.climb_rate_nm_s:.4g} nm/s)"
    )
    print(f"estimator         first-order low-pass, tau = {d.estimator_tau_s:.4g} s")
    print(f"heading jitter    {d.heading_jitter_rad:.3g} rad (K1 K2 sigma_z; capped at 0.25)")
    snr = d.dsdt_signal_nm_s / d.dsdt_noise_nm_s if d.dsdt_noise_nm_s > 0 else math.inf
    print(
        f"dS/dt             signal {d.dsdt_signal_nm_s:.4g} nm/s, estimator noise "
        f"{d.dsdt_noise_nm_s:.4g} nm/s (SNR {snr:.3g} per tick)"
    )
    print(f"centre ascent     dc/dt = {d.centre_gain_nm_s:.4g} nm/s x grad S (near the top)")
    print(
        f"Theorem 1         holds where |grad S| >= {d.theorem1_sigma_min:.3g} and curvatures <= "
        f"{d.theorem1_eta_max:.3g} /nm (sufficient, not necessary)"
    )
    print(
        "precision         per axis sigma_z sqrt(2/N) / (h r1) over N samples of the test orbit, "
        "h the top's curvature (measured by the lock's test)"
    )
    for note in d.notes:
        print(f"note: {note}")


def _cmd_gains(a: argparse.Namespace) -> int:
    from spm_scan.control.laws import Gains
    from spm_scan.jobs.gains import design_at_seed, gains_report

    if (a.start is None) == (a.region is None):
        raise ConfigError(
            "gains: give --start X Y (the climb's design from the probe there) or --region"
        )
    if a.start is not None:
        stage = stage_config(a)
        design = design_at_seed(
            prepared_sample(a),
            (a.start[0], a.start[1]),
            settings=climb_settings(a),
            stage=stage,
            seed=a.seed,
        )
        if a.json:
            print(json_text(design.to_dict()))
        else:
            _print_seed_design(design)
        return 0
    if (a.k1 is None) != (a.k2 is None):
        raise ConfigError(
            "gains: give both --k1 and --k2 to check gains, or neither to design them"
        )
    given = Gains(k1_rad_s=a.k1, k2_s_nm=a.k2) if a.k1 is not None else None
    x0, y0, x1, y1 = a.region
    rep = gains_report(
        sample_spec(a),
        (x0, y0, x1, y1),
        speed_nm_s=a.speed_nm_s,
        extremum="min" if a.law == "descend" else "max",
        given=given,
    )
    d = rep.to_dict()
    if a.json:
        print(json_text(d))
        return 0
    print(
        f"region            ({x0:g}, {y0:g}) - ({x1:g}, {y1:g}) nm, "
        f"Omega_M radius {d['excluded_radius_nm']:.4g} nm excluded"
    )
    print(f"sigma (grad >=)   {d['sigma']:.4g} nm/nm   (5% quantile of |grad S|)")
    print(f"eta (curv <=)     {d['eta_per_nm']:.4g} 1/nm   (95% quantile of |kappa_S|, |kappa_Q|)")
    print(
        f"{'flat':<18}{100 * d['flat_fraction']:.1f}% of the region (slope < {rep.bounds.flat_slope:.3g})"
    )
    print(f"speed V           {d['speed_nm_s']:.4g} nm/s")
    what = "given" if given is not None else "designed"
    print(
        f"{'K1 (' + what + ')':<18}{d['k1_rad_s']:.4g} rad/s  (Theorem 1: >= Theta*sqrt(2)*V*eta)"
    )
    print(
        f"{'K2 (' + what + ')':<18}{d['k2_s_nm']:.4g} s/nm   (Theorem 1: >= (1 + V*eta/K1)/(V*sigma))"
    )
    print(f"orbit radius V/K1 {d['orbit_radius_nm']:.4g} nm")
    if d["violations"]:
        print("assumptions that fail:")
        for v in d["violations"]:
            print(f"  - {v}")
    else:
        print("Assumptions 1 and 2 hold over the region; the gains satisfy Theorem 1.")
    return 0


def add_gains(sub: Subparsers) -> None:
    """Register ``spm-scan gains`` on ``sub``."""
    p = sub.add_parser(
        "gains",
        help="the climb's design from the probe at a seed; or Theorem 1 over a region of the image",
        description="With --start: run the probe at the seed (a dwell and a test loop on the "
        "instrument, no record), and print what it measured and the climb's design with its "
        "predictions (docs/climb.md). With --region: the field's bounds sigma, eta over a region of "
        "the image and the Theorem 1 gains they ask for (an analysis of the sample; the climb does "
        "not use it), or a check of --k1 --k2 against them.",
    )
    add_sample_args(p)
    p.add_argument(
        "--start", nargs=2, type=finite, metavar=("X_NM", "Y_NM"), help="seed of the probe, nm"
    )
    p.add_argument(
        "--region",
        nargs=4,
        type=finite,
        metavar=("X0", "Y0", "X1", "Y1"),
        help="region of the image for Theorem 1's bounds, nm",
    )
    add_climb_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_plant_args(p)
    add_stage_args(p)
    declare_paths(p, inputs=("sample",))
    p.set_defaults(func=_cmd_gains)


def _cmd_track(a: argparse.Namespace) -> int:
    from spm_scan.jobs.track import TrackJob, run_track_job

    if (a.k1 is None) != (a.k2 is None):
        raise ConfigError("gains: give both --k1 and --k2, or neither (automatic gains)")
    stage = stage_config(a)
    job = TrackJob(
        sample=sample_spec(a) if a.sample is not None else None,
        start_nm=(a.start[0], a.start[1]),
        heading_rad=a.heading,
        drift_nm_s=(a.drift_nm_s[0], a.drift_nm_s[1]),
        drift_turn_rad_s=a.drift_turn_rad_s,
        drift_profile=a.drift_profile,
        vmax_nm_s=a.vmax_nm_s,
        k1_rad_s=a.k1,
        k2_s_nm=a.k2,
        orbit_radius_nm=a.orbit_radius_nm,
        speed_nm_s=a.speed_nm_s,
        dt_s=a.dt_s,
        estimator_tau_s=a.tau_s,
        duration_s=a.duration_s,
        window_loops=a.window_loops,
        strict=a.strict,
        seed=a.seed,
        stage=stage,
        out=a.out,
        overwrite=a.overwrite,
    )
    from tqdm import tqdm

    # by simulated time, to stderr, on a terminal only
    quiet = a.json or getattr(a, "quiet", False) or not sys.stderr.isatty()
    bar = tqdm(
        total=job.duration_s,
        unit="s",
        desc="track",
        disable=quiet,
        leave=False,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.4g}/{total:.4g} s simulated "
        "[{elapsed}<{remaining}]",
    )

    def progress(t_s: float) -> None:
        bar.update(min(t_s, job.duration_s) - bar.n)

    try:
        result, _ = run_track_job(job, progress=progress, prepared=prepared_sample(a))
    finally:
        bar.close()
    t = result.track
    if a.json:
        d = result.to_dict()
        keys = ("lock", "track", "vmax_nm_s", "samples", "exit_status", "stop", "reason", "out")
        print(json_text({k: d[k] for k in keys}))
        return 0
    print(f"{result.scan.exit_status}: {result.scan.reason}")
    if not t["acquired"]:
        print(f"never locked on the feature in {result.scan.time_s:.6g} s ({t['loops']} loops)")
    else:
        print(
            f"locked at t = {t['t_acquired_s']:.4g} s; "
            + (f"LOST at t = {t['t_lost_s']:.4g} s" if t["lost"] else "stayed locked")
            + f"; {t['good_loops']} loops of radius {t['orbit_radius_nm']:.4g} nm"
        )
        print(
            f"drift ({t['drift_vx_nm_s']:.4g} +- {t['drift_vx_se_nm_s']:.2g}, "
            f"{t['drift_vy_nm_s']:.4g} +- {t['drift_vy_se_nm_s']:.2g}) nm/s over the track; "
            f"last {a.window_loops} loops ({t['window_vx_nm_s']:.4g} +- {t['window_vx_se_nm_s']:.2g}, "
            f"{t['window_vy_nm_s']:.4g} +- {t['window_vy_se_nm_s']:.2g}) nm/s; "
            f"turn {t['drift_turn_rad_s']:.3g} +- {t['drift_turn_se_rad_s']:.2g} rad/s"
        )
    print(f"Vmax {result.vmax_nm_s:.4g} nm/s (Proposition 1) -> {a.out}")
    return 0


def add_track(sub: Subparsers) -> None:
    """Register ``spm-scan track`` on ``sub``."""
    p = sub.add_parser(
        "track",
        usage="%(prog)s SAMPLE --start X_NM Y_NM --out FILE.h5 [options]\n"
        "       %(prog)s --stage-config FILE.toml --start X_NM Y_NM --out FILE.h5 [options]",
        help="lock onto a feature of a drifting sample, stay locked, measure the drift",
        description="Track a feature with law (28) and Proposition 1's gains (39, 40): the lock centre "
        "over time goes to /entry/track/{t_s,x_nm,y_nm,...} with the drift velocity estimated from it. "
        "The drift flags move the simulated sample (an external node carries its own drift).",
    )
    add_sample_args(p, required=False)
    p.add_argument(
        "--start", nargs=2, type=finite, metavar=("X_NM", "Y_NM"), required=True, help="seed, nm"
    )
    p.add_argument(
        "--heading", type=finite, default=0.0, metavar="RAD", help="initial heading, rad"
    )
    add_drift_args(p)
    p.add_argument(
        "--vmax-nm-s",
        type=positive,
        metavar="VMAX",
        help="Proposition 1's bound on the drift speed, drift < Vmax < V (default: twice the "
        "drift, at least 1%% of V)",
    )
    p.add_argument("--k1", type=positive, metavar="RAD_S", help="Theorem 1 K1, rad/s; with --k2")
    p.add_argument("--k2", type=positive, metavar="S_NM", help="Theorem 1 K2, s/nm; with --k1")
    p.add_argument(
        "--orbit-radius-nm",
        type=positive,
        help="with automatic gains: orbit radius (default 1 px)",
    )
    p.add_argument(
        "--speed-nm-s", type=positive, metavar="V", help="tip speed, nm/s (default 25 px/s)"
    )
    p.add_argument("--tau-s", type=nonnegative, default=0.0, help="dS/dt low-pass time constant, s")
    p.add_argument(
        "--duration-s",
        type=positive,
        default=60.0,
        metavar="T",
        help="tracking time, s (60); at most 10^8 control periods (T / --dt-s; 27.8 h at "
        "1 ms), a longer track is refused (exit 2)",
    )
    p.add_argument(
        "--window-loops",
        type=int_in(3, 10_000),
        default=16,
        metavar="N",
        help="loops in the sliding drift fit (default 16)",
    )
    p.add_argument("--strict", action="store_true", help="gains outside Theorem 1 are an error")
    add_record_and_stage_args(p, out_help="HDF5 record to create")
    declare_paths(p, inputs=("sample", "drift_profile"), outputs=("out",))
    p.set_defaults(func=_cmd_track)


def _cmd_contour(a: argparse.Namespace) -> int:
    from spm_scan.jobs.contour import ContourJob, run_contour_job

    stage = stage_config(a)
    if stage.kind == "can" and not stage.embedded:
        raise ConfigError(
            "the stage's node is external (node.embedded = false, or a bus other than virtual): "
            "contour needs the sample here (truth and gains)"
        )
    job = ContourJob(
        sample=sample_spec(a),
        start_nm=(a.start[0], a.start[1]),
        level_nm=a.level_nm,
        fraction=a.fraction,
        heading_rad=a.heading,
        side=-1 if a.higher_side == "right" else 1,
        speed_nm_s=a.speed_nm_s,
        dt_s=a.dt_s,
        estimator_tau_s=a.tau_s,
        eta_per_nm=a.eta_per_nm,
        slope=a.slope,
        close_radius_nm=a.close_radius_nm,
        max_path_nm=a.max_path_nm,
        seed=a.seed,
        stage=stage,
        out=a.out,
        overwrite=a.overwrite,
        keep_rows=a.figures is not None,
    )
    rep = run_contour_job(job, prepared=prepared_sample(a))
    if a.figures is not None:
        from spm_scan.reports.contour import contour_figures

        rep.files.extend(contour_figures(a.figures, rep, title=str(job.sample.path)))
    if a.json:
        print(json_text(rep.to_dict()))
        return 0
    c, e = rep.contour, rep.errors
    state = "closed" if c.closed else "open"
    why = rep.stop.removeprefix("open: ")
    print(f"{rep.scan.exit_status}: contour at {c.level_nm:.6g} nm {state} ({why})")
    line = f"length {c.length_nm:.6g} nm"
    if c.closed:
        line += (
            f", area {c.area_nm2:.6g} nm^2, equivalent diameter {c.equivalent_diameter_nm:.6g} nm"
        )
    elif math.isfinite(c.closure_gap_nm):
        line += f", open: its end {c.closure_gap_nm:.4g} nm from its start (no area)"
    print(line)
    print(
        f"level error (measured z - c): mean {c.level_error_mean_nm:.3g}, rms "
        f"{c.level_error_rms_nm:.3g}, max {c.level_error_max_nm:.3g} nm"
    )
    if e:
        msg = f"vs surface contour: mean distance {e['mean_distance_nm']:.3g} nm, Hausdorff {e['hausdorff_nm']:.3g} nm"
        if "length_error" in e:
            msg += f", length {100 * e['length_error']:+.2f} %, area {100 * e['area_error']:+.2f} %"
        print(msg)
    f = rep.feature
    if "base_nm" in f:
        print(
            f"feature: base {f['base_nm']:.4g} nm, peak {f['peak_nm']:.4g} nm (measured on the climb), "
            f"level {f['level_nm']:.4g} nm = {100 * f['fraction']:g} %"
        )
    print(
        f"{rep.scan.samples} samples, {rep.scan.path_nm:.6g} nm path, {rep.scan.time_s:.6g} s -> "
        + ", ".join(rep.files)
    )
    return 0


def _contour_figures(a: argparse.Namespace) -> list[Any]:
    from spm_scan.reports.contour import FIGURE_NAMES

    return in_folder(a, "figures", FIGURE_NAMES)


def add_contour(sub: Subparsers) -> None:
    """Register ``spm-scan contour`` on ``sub``."""
    p = sub.add_parser(
        "contour",
        help="follow a contour (isoline) of the surface and close the loop (our law)",
        description="Approach the level C with the paper's climb law, then follow the contour S = C "
        "with our isoline law (omega = side (omega0 - kp e - kd dS/dt - ki int e), not the paper's) "
        "until the loop closes; report the polyline, its length and enclosed area in /entry/contour. "
        "With --fraction F: climb to the feature first and trace it at base + F (peak - base), "
        "base and peak as measured on the climb (start on the substrate next to the feature).",
    )
    add_sample_args(p)
    p.add_argument(
        "--start",
        nargs=2,
        type=finite,
        metavar=("X_NM", "Y_NM"),
        required=True,
        help="seed position, nm",
    )
    lv = p.add_mutually_exclusive_group(required=True)
    lv.add_argument("--level-nm", type=finite, metavar="C", help="contour height, nm")
    lv.add_argument(
        "--fraction",
        type=fraction,
        metavar="F",
        help="climb to the feature, then trace it at this fraction of its measured height",
    )
    p.add_argument(
        "--heading", type=finite, default=0.0, metavar="RAD", help="initial heading, rad (0 = +x)"
    )
    p.add_argument(
        "--higher-side",
        choices=["left", "right"],
        default="left",
        help="keep the higher ground on this side (left: counter-clockwise around a particle)",
    )
    add_speed_arg(p)
    p.add_argument("--tau-s", type=nonnegative, default=0.0, help="dS/dt low-pass time constant, s")
    p.add_argument(
        "--eta-per-nm",
        type=positive,
        metavar="ETA",
        help="contour curvature bound for the gain design, 1/nm (default: 1/(5 pixels))",
    )
    p.add_argument(
        "--slope",
        type=positive,
        metavar="SIGMA",
        help="gradient magnitude on the contour for the gains, nm/nm (default: measured)",
    )
    p.add_argument(
        "--close-radius-nm",
        type=positive,
        metavar="R",
        help="loop closure radius, nm (default: one pixel)",
    )
    p.add_argument("--max-path-nm", type=positive, metavar="L", help="path budget, nm")
    p.add_argument("--out", required=True, metavar="FILE.h5", help="HDF5 scan record to create")
    p.add_argument("--overwrite", action="store_true", help="replace FILE.h5 if it exists")
    p.add_argument("--figures", metavar="DIR", help="write contour.png and level_error.png here")
    p.add_argument("--json", action="store_true", help="print one JSON object with the result")
    add_plant_args(p)
    add_stage_args(p)
    declare_paths(
        p, inputs=("sample",), outputs=("out",), folders=("figures",), more=_contour_figures
    )
    p.set_defaults(func=_cmd_contour)
