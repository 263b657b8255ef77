"""Robustness of the climb on samples it was not tuned on, against atom tracking and a raster.

Every cell runs the three methods users have, on the same simulated instrument, from the same
seeds (2.5-3 px from the target, random direction and heading), with defaults only:

* **climb**: ``spm-scan scan`` defaults (probe, design from the measured noise, statistical
  lock, estimate; docs/climb.md), on the batch engine;
* **atom tracking**: the tuned tracker (:mod:`spm_scan.engine.atom_tracking`,
  docs/atom_tracking.md), the same probe, its classic convergence rule;
* **raster**: an 8x8 px raster with fly-back over the prior square (the feature within 4 px of
  the seed), 8 lines, at the same tip speed and sampling; argmax + local quadratic.

Fields: the single-feature classes of :func:`spm_scan.sample.synthetic.feature_image` (Gaussian
tops of 2.5 and 4 px, elliptical, skewed, Lorentzian; 48x48 px) at 0.02-40 nm/px, and the
bundled real images (their prominent maxima, as ``compare`` finds them).  Noise: a fraction of
the feature's height (synthetic: its height; real: each target's prominence).  Instruments:
``matched`` (the scanner class ``--plant auto`` picks for the sample, its height noise set to
the cell's) and ``ideal`` (the paper's vehicle plus the height noise).  Scored against the
continuous surface's own maximum: *right* = stopped with a lock within 1 px of it; error and
path (px) over the right ones.

``--false-locks N``: N climbs (and tracker runs) on each field without an extremum (flat,
tilted, ridge, saddle; 256x256 px so that the climbs use their whole budget) at each noise.

Examples::

    python benchmarks/bench_robustness.py                  # synthetic classes, 50 per cell
    python benchmarks/bench_robustness.py --climbs 100 --real
    python benchmarks/bench_robustness.py --false-locks 1000 --skip-cells
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from instruments.direct import DirectStage
from instruments.factory import fit_travel
from instruments.sim import PlantConfig
from spm_scan.control.design import APPROACH_KAPPA, CURVING_ORBIT_SCALE
from spm_scan.engine.atom_tracking import AtomTrackConfig, AtomTrackingPlanner
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import StopRules
from spm_scan.engine.swarm import run_climbs
from spm_scan.jobs.climb import ClimbSettings, climb_config, resolved_climb
from spm_scan.jobs.compare import CompareConfig, run_raster, target_prominence_nm
from spm_scan.sample.spec import Preprocessing, SampleSpec, load_sample
from spm_scan.sample.surface import Surface, image_surface
from spm_scan.sample.synthetic import FEATURE_KINDS, NO_EXTREMUM_KINDS, feature_image
from spm_scan.sample.topography import Topography
from spm_scan.sample.truth import (
    Extremum,
    basin_at,
    basin_labels,
    near_watershed,
    prominent_extrema,
    steepest_ascent,
)

SCALES = (0.02, 0.2, 1.0, 5.0, 40.0)
NOISES = (0.001, 0.005, 0.01)
REAL = (
    "pto-particles",
    "chip",
    "bipm-grating",
    "ibw-grains",
    "sxm-grains",
    "stm-lattice",
    "spiepy-vacancies",
)
BUDGET_PX = 400.0
#: seeds nearer their basin's watershed than this are counted apart (Score.basin_far)
WATERSHED_MARGIN_PX = 0.5
#: the climb's approach K2 V M (--approach-kappa; 0: the designed K2 throughout)
APPROACH = [APPROACH_KAPPA]
#: the climbing orbit's fraction of r0 where the probe's ascent path curves (--curving-orbit-scale;
#: 1: r0 throughout)
CURVING = [CURVING_ORBIT_SCALE]
RIGHT_PX = 1.0


def matched_plant(topo: Topography) -> PlantConfig:
    """The scanner class ``--plant auto`` picks for this sample."""
    from instruments.sim import scanner_for

    return scanner_for(topo)


def plant_for(kind: str, topo: Topography, surface: Surface, noise_nm: float) -> PlantConfig:
    base = matched_plant(topo) if kind == "matched" else PlantConfig()
    return fit_travel(replace(base, height_noise_nm=noise_nm), surface.bounds_nm)


@dataclass
class Score:
    """One method's runs of a cell.

    *right*: stopped with a lock within ``RIGHT_PX`` of the seed's target; error and path over
    those.  *basin*: of the seeds whose steepest ascent ends in the target's basin (the basins
    the noise lets an instrument tell apart: :func:`~spm_scan.sample.truth.basin_labels` at three
    times the height noise), the share whose lock lies in another basin (steepest ascent from
    the lock ends elsewhere); *basin_far*: the same share over the in-basin seeds at least
    ``WATERSHED_MARGIN_PX`` from their basin's watershed
    (:func:`~spm_scan.sample.truth.near_watershed`: nearer, a shift of the seed by that much
    can change its basin, and between pixels the basin is the image's interpolation, not the
    sample's).  *coverage*: the share of right locks whose error is at most twice
    their stated uncertainty; *sigma_ratio*: the median stated uncertainty over the error's own
    spread (the median error / 1.1774, the median of a 2-D normal's radius in sigmas).
    """

    right: int = 0
    n: int = 0
    left: int = 0
    in_basin: int = 0
    escaped: int = 0
    in_basin_far: int = 0  # in-basin seeds at least WATERSHED_MARGIN_PX from the watershed
    escaped_far: int = 0
    errors: list[float] = field(default_factory=list)
    paths: list[float] = field(default_factory=list)
    sigmas: list[float] = field(default_factory=list)

    def add(
        self,
        locked: bool,
        err_px: float,
        path_px: float,
        left: bool = False,
        *,
        in_basin: bool = False,
        same_basin: bool = True,
        near_watershed: bool = False,
        sigma_px: float = math.nan,
    ) -> None:
        self.n += 1
        self.left += left
        self.in_basin += in_basin
        escaped = in_basin and locked and not same_basin
        self.escaped += escaped
        far = in_basin and not near_watershed
        self.in_basin_far += far
        self.escaped_far += far and escaped
        if locked and err_px < RIGHT_PX:
            self.right += 1
            self.errors.append(err_px)
            self.paths.append(path_px)
            self.sigmas.append(sigma_px)

    def row(self) -> dict[str, float]:
        e = np.asarray(self.errors, float)
        p = np.asarray(self.paths, float)
        sg = np.asarray(self.sigmas, float)
        ok = np.isfinite(sg)
        spread = float(np.median(e)) / 1.1774 if e.size else math.nan
        return {
            "right": self.right / self.n if self.n else math.nan,
            "median_px": float(np.median(e)) if e.size else math.nan,
            "p90_px": float(np.percentile(e, 90)) if e.size else math.nan,
            "path_px": float(np.median(p)) if p.size else math.nan,
            "n": self.n,
            "in_basin": self.in_basin,
            "basin": self.escaped / self.in_basin if self.in_basin else math.nan,
            "in_basin_far": self.in_basin_far,
            "basin_far": self.escaped_far / self.in_basin_far if self.in_basin_far else math.nan,
            "coverage": float(np.mean(e[ok] <= 2.0 * sg[ok])) if ok.any() else math.nan,
            "sigma_ratio": float(np.median(sg[ok])) / spread
            if ok.any() and spread > 0
            else math.nan,
        }


def seeds(
    truth: Extremum, px: float, n: int, rng: np.random.Generator
) -> list[tuple[tuple[float, float], float]]:
    """``n`` seeds 2.5-3 px from ``truth``, at ``n`` evenly spread directions (each jittered
    within its sector), random headings."""
    out = []
    for k in range(n):
        a = 2.0 * math.pi * (k + rng.uniform(0.0, 1.0)) / n
        d = rng.uniform(2.5, 3.0) * px
        out.append(
            (
                (truth.x_nm + d * math.cos(a), truth.y_nm + d * math.sin(a)),
                rng.uniform(0, 2 * math.pi),
            )
        )
    return out


def run_cell(
    surface: Surface,
    topo: Topography,
    truths: list[Extremum],
    plant: PlantConfig,
    n: int,
    seed: int,
    methods: tuple[str, ...],
) -> dict[str, dict[str, float]]:
    """Every method from the same seeds, ``n`` per target in ``truths``."""
    px = float(topo.pixel_size_nm)
    settings = resolved_climb(ClimbSettings(), px, plant)
    v, dt = float(settings.speed_nm_s or 0.0), settings.dt_s
    rules = StopRules(max_path_nm=BUDGET_PX * px)
    rng = np.random.default_rng(seed)
    jobs = [(t, s) for t in truths for s in seeds(t, px, n, rng)]
    out: dict[str, dict[str, float]] = {}
    tx = np.array([t.x_nm for t in truths])
    ty = np.array([t.y_nm for t in truths])
    labels = basin_labels(topo, resolvable_nm=max(3.0 * plant.height_noise_nm, 1e-12))

    def basin(x: float, y: float) -> int:
        return basin_at(labels, topo, *steepest_ascent(surface, x, y, step_nm=0.05 * px))

    target_basin = {id(t): basin_at(labels, topo, t.x_nm, t.y_nm) for t in truths}
    seed_in_basin = [basin(s[0][0], s[0][1]) == target_basin[id(t)] for t, s in jobs]
    seed_near = near_watershed(
        surface,
        topo,
        labels,
        np.array([s[0][0] for _, s in jobs]),
        np.array([s[0][1] for _, s in jobs]),
        radius_nm=WATERSHED_MARGIN_PX * px,
    )

    def score(target: Extremum, x: float, y: float) -> float:
        j = int(np.argmin(np.hypot(tx - x, ty - y)))  # the right feature: the seed's target
        err = math.hypot(x - target.x_nm, y - target.y_nm) / px
        return err if truths[j] is target else math.inf

    def scored(planners: list[Any], runs: list[Any]) -> dict[str, float]:
        sc = Score()
        for (t, _), inb, near, o in zip(jobs, seed_in_basin, seed_near, runs, strict=True):
            lk = o.lock
            ok = o.stop == "lock" and lk is not None
            same = ok and basin(lk.x_nm, lk.y_nm) == target_basin[id(t)]
            sc.add(
                ok,
                score(t, lk.x_nm, lk.y_nm) if ok else math.inf,
                o.path_nm / px,
                o.stop == "left-sample",
                in_basin=inb,
                same_basin=same,
                near_watershed=bool(near),
                sigma_px=lk.uncertainty_nm / px if ok else math.nan,
            )
        return sc.row()

    def batched(make: Any) -> dict[str, float]:
        runs: list[Any] = []
        planners: list[Any] = []
        for k in range(0, len(jobs), 128):
            chunk = jobs[k : k + 128]
            ps = [make(s) for _, s in chunk]
            stages = [
                DirectStage(surface, dt_s=dt, config=plant, seed=seed * 7919 + k + i, start_nm=s[0])
                for i, (_, s) in enumerate(chunk)
            ]
            runs += run_climbs(ps, stages, rules)
            planners += ps
        return scored(planners, runs)

    if "climb" in methods:

        def climber(s: tuple[tuple[float, float], float]) -> ReactivePlanner:
            cfg = climb_config(
                settings, start_nm=s[0], heading_rad=s[1], pixel_size_nm=px, plant=plant
            )
            return ReactivePlanner(
                replace(cfg, approach_kappa=APPROACH[0], curving_orbit_scale=CURVING[0])
            )

        out["climb"] = batched(climber)
    if "atom" in methods:
        out["atom"] = batched(
            lambda s: AtomTrackingPlanner(
                AtomTrackConfig.for_pixel(
                    px,
                    start_nm=s[0],
                    heading_rad=s[1],
                    speed_nm_s=v,
                    dt_s=dt,
                    dac_lsb_nm=plant.dac_lsb_nm,
                    dac_zero_nm=plant.travel_min_nm,
                    stage_f0_hz=plant.f0_hz if plant.f0_hz > 0 else math.inf,
                    z_bandwidth_hz=plant.z_bandwidth_hz,
                )
            )
        )
    if "raster" in methods:
        sc = Score()
        ccfg = CompareConfig(climb=settings, plant=plant, seed=seed)
        for i, (t, s) in enumerate(jobs):
            r4 = 4.0 * px
            region = (s[0][0] - r4, s[0][1] - r4, s[0][0] + r4, s[0][1] + r4)
            res, _, _ = run_raster(surface, ccfg, region, 8, t, seed * 7919 + i, px)
            sc.add(res.ok, score(t, res.x_nm, res.y_nm), res.path_nm / px)
        out["raster"] = sc.row()
    return out


def synthetic_cells(args: argparse.Namespace) -> list[dict]:
    rows = []
    for kind in args.kinds:
        for px in args.scales:
            topo = feature_image(kind, pixel_size_nm=px, seed=int(px * 1000) % 97)
            surface = image_surface(topo)
            truths = prominent_extrema(
                topo, surface, prominence_nm=0.5 * px, kind="max", border_px=4
            )
            height = px  # the feature's height: one pixel (feature_image's default)
            for noise in args.noises:
                for pk in args.plants:
                    if pk == "ideal" and px != args.scales[0] and not args.all_ideal:
                        continue  # the ideal stage is scale-free: one scale shows it
                    plant = plant_for(pk, topo, surface, noise * height)
                    t0 = time.perf_counter()
                    res = run_cell(
                        surface, topo, truths, plant, args.climbs, args.seed, args.methods
                    )
                    rows.append(
                        {
                            "field": kind,
                            "pixel_nm": px,
                            "noise": noise,
                            "plant": pk,
                            **{m: r for m, r in res.items()},
                            "seconds": time.perf_counter() - t0,
                        }
                    )
                    print(line(rows[-1]), flush=True)
    return rows


def image_spec(text: str) -> SampleSpec:
    """A bundled name or a file, with levelling asked after a colon:
    ``FILE[:plane][:polyN][:align=median]`` (the user's own images, which the file alone may
    not make climbable: raw tilt, scan lines)."""
    path, *opts = text.split(":")
    prep: dict[str, Any] = {}
    for o in opts:
        if o == "plane":
            prep["plane"] = True
        elif o.startswith("poly"):
            prep["polynomial_order"] = int(o[4:])
        elif o.startswith("align="):
            prep["align_rows"] = o.split("=", 1)[1]
        elif o:
            raise SystemExit(f"--images: unknown option {o!r} in {text!r}")
    return SampleSpec(path=path, preprocessing=Preprocessing(**prep))


def real_cells(args: argparse.Namespace) -> list[dict]:
    rows = []
    for name in [*args.real_names, *args.images]:
        topo, surface = load_sample(image_spec(name))
        prom = target_prominence_nm(topo, CompareConfig())
        truths = prominent_extrema(topo, surface, prominence_nm=prom, kind="max", border_px=8)[
            : args.features
        ]
        if not truths:
            print(f"{name}: no maximum with a dynamic >= {prom:.3g} nm 8 px inside the border")
            continue
        height = float(np.median([t.prominence_nm for t in truths]))
        for noise in args.noises:
            for pk in args.plants:
                plant = plant_for(pk, topo, surface, noise * height)
                t0 = time.perf_counter()
                res = run_cell(
                    surface,
                    topo,
                    truths,
                    plant,
                    max(1, args.climbs // len(truths)),
                    args.seed,
                    args.methods,
                )
                rows.append(
                    {
                        "field": name,
                        "pixel_nm": float(topo.pixel_size_nm),
                        "noise": noise,
                        "plant": pk,
                        **res,
                        "seconds": time.perf_counter() - t0,
                    }
                )
                print(line(rows[-1]), flush=True)
    return rows


def false_lock_cells(args: argparse.Namespace) -> list[dict]:
    """Climbs and tracker runs on fields without an extremum: every lock is a false one."""
    rows = []
    px = 1.0
    for kind in NO_EXTREMUM_KINDS:
        topo = feature_image(kind, n_px=256, pixel_size_nm=px, seed=1)
        surface = image_surface(topo)
        for noise in args.noises:
            for pk in args.plants:
                plant = plant_for(pk, topo, surface, noise * px)
                settings = resolved_climb(ClimbSettings(), px, plant)
                rules = StopRules(max_path_nm=BUDGET_PX * px)
                rng = np.random.default_rng(args.seed)
                locks = left = tests = 0
                for k in range(0, args.false_locks, 256):
                    m = min(256, args.false_locks - k)
                    starts = [
                        (
                            (rng.uniform(100, 156) * px, rng.uniform(100, 156) * px),
                            rng.uniform(0, 2 * math.pi),
                        )
                        for _ in range(m)
                    ]
                    planners = [
                        ReactivePlanner(
                            climb_config(
                                settings, start_nm=s, heading_rad=h, pixel_size_nm=px, plant=plant
                            )
                        )
                        for s, h in starts
                    ]
                    stages = [
                        DirectStage(
                            surface,
                            dt_s=settings.dt_s,
                            config=plant,
                            seed=args.seed * 104729 + k + i,
                            start_nm=s,
                        )
                        for i, (s, _) in enumerate(starts)
                    ]
                    for p, o in zip(planners, run_climbs(planners, stages, rules), strict=True):
                        locks += o.stop == "lock"
                        left += o.stop == "left-sample"
                        tests += len(p.tests)
                rows.append(
                    {
                        "field": kind,
                        "noise": noise,
                        "plant": pk,
                        "climbs": args.false_locks,
                        "false_locks": locks,
                        "left_sample": left,
                        "extremum_tests": tests,
                    }
                )
                print(
                    f"{kind:>7} noise {100 * noise:.1f} % {pk:>8}: {locks} false locks in "
                    f"{args.false_locks} climbs ({tests} extremum tests, {left} left the sample)",
                    flush=True,
                )
    return rows


def fmt(r: dict[str, float] | None) -> str:
    if not r:
        return "-"
    out = f"{r['right']:.2f} / {r['median_px']:.4f} / {r['p90_px']:.3f} / {r['path_px']:.0f}"
    if math.isfinite(r.get("basin", math.nan)):
        out += f" / basin {r['basin']:.3f} of {r['in_basin']}"
        if math.isfinite(r.get("basin_far", math.nan)):
            out += f" (far {r['basin_far']:.3f} of {r['in_basin_far']})"
    if math.isfinite(r.get("coverage", math.nan)):
        out += f" / cov {r['coverage']:.2f} x{r['sigma_ratio']:.1f}"
    return out


def line(row: dict) -> str:
    return (
        f"{row['field']:>16} {row['pixel_nm']:>6g} nm/px {100 * row['noise']:>4.1f} % {row['plant']:>8}: "
        + "  ".join(f"{m} {fmt(row.get(m))}" for m in ("climb", "atom", "raster"))
        + f"   ({row['seconds']:.0f} s)"
    )


def _cell(r: dict[str, float] | None, *, basin: bool = True, coverage: bool = False) -> str:
    if not r:
        return "-"
    out = f"{r['right']:.2f} / {r['median_px']:.4f} / {r['p90_px']:.3f} / {r['path_px']:.0f}"
    if basin and r.get("in_basin"):
        out += f" / {100 * r['basin']:.1f} %"
        if math.isfinite(r.get("basin_far", math.nan)):
            out += f" ({100 * r['basin_far']:.1f} %)"
    if coverage and math.isfinite(r.get("coverage", math.nan)):
        out += f" / {r['coverage']:.2f} (x{r['sigma_ratio']:.1f})"
    return out


def markdown(out: dict[str, list[dict]]) -> str:
    """The tables of docs/robustness.md, as this run measured them."""
    lines: list[str] = []
    head = (
        "| {first} | noise | climb: right / median px / p90 px / path px / basin / coverage "
        "(sigma/spread) | atom tracking: right / median / p90 / path / basin | raster |"
    )
    if out.get("synthetic"):
        lines += [head.format(first="field (0.02-40 nm/px, matched)"), "|---|---|---|---|---|"]
        groups: dict[tuple[str, float], list[dict]] = {}
        for r in out["synthetic"]:
            if r["plant"] == "matched":
                groups.setdefault((r["field"], r["noise"]), []).append(r)
        for (field_, noise), rs in groups.items():
            cells = []
            for m in ("climb", "atom", "raster"):
                ok = [r[m] for r in rs if r.get(m)]
                if not ok:
                    cells.append("-")
                    continue
                med = [x["median_px"] for x in ok]
                n_in = sum(x.get("in_basin", 0) for x in ok)
                esc = sum(
                    round(x.get("basin", 0) * x.get("in_basin", 0)) for x in ok if x.get("in_basin")
                )
                c = f"{min(x['right'] for x in ok):.2f} / {min(med):.4f}-{max(med):.4f} / "
                c += f"{max(x['p90_px'] for x in ok):.3f} / {max(x['path_px'] for x in ok):.0f}"
                if m != "raster" and n_in:
                    c += f" / {100 * esc / n_in:.1f} %"
                if m == "climb":
                    cov = [x["coverage"] for x in ok if math.isfinite(x.get("coverage", math.nan))]
                    rat = [
                        x["sigma_ratio"]
                        for x in ok
                        if math.isfinite(x.get("sigma_ratio", math.nan))
                    ]
                    if cov:
                        c += f" / {min(cov):.2f}-{max(cov):.2f} (x{min(rat):.1f}-{max(rat):.1f})"
                cells.append(c)
            lines.append(f"| {field_} | {100 * noise:g} % | " + " | ".join(cells) + " |")
        lines.append("")
    if out.get("real"):
        lines += [head.format(first="image"), "|---|---|---|---|---|"]
        for r in out["real"]:
            name = Path(r["field"].split(":")[0]).name if "/" in r["field"] else r["field"]
            lines.append(
                f"| {name} | {100 * r['noise']:g} % | {_cell(r.get('climb'), coverage=True)} | "
                f"{_cell(r.get('atom'))} | {_cell(r.get('raster'), basin=False)} |"
            )
        lines.append("")
    if out.get("false_locks"):
        lines += [
            "| field | noise | instrument | false locks | extremum tests run | climbs that left the sample |",
            "|---|---|---|---|---|---|",
        ]
        for r in out["false_locks"]:
            lines.append(
                f"| {r['field']} | {100 * r['noise']:.1f} % | {r['plant']} | {r['false_locks']} / "
                f"{r['climbs']} | {r['extremum_tests']} | {r['left_sample']} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--climbs", type=int, default=50, help="runs per cell and method (default 50)")
    ap.add_argument("--kinds", default=",".join(FEATURE_KINDS))
    ap.add_argument("--scales", default=",".join(map(str, SCALES)))
    ap.add_argument("--noises", default=",".join(map(str, NOISES)))
    ap.add_argument("--plants", default="matched,ideal")
    ap.add_argument("--methods", default="climb,atom,raster")
    ap.add_argument("--all-ideal", action="store_true", help="the ideal stage at every scale too")
    ap.add_argument("--real", action="store_true", help="also the bundled real images")
    ap.add_argument("--real-names", default=",".join(REAL))
    ap.add_argument(
        "--images",
        nargs="*",
        default=[],
        metavar="FILE[:plane][:polyN][:align=median]",
        help="further images (yours, or public ones the project has never seen), with --real",
    )
    ap.add_argument("--features", type=int, default=8, help="targets per real image (default 8)")
    ap.add_argument("--false-locks", type=int, default=0, metavar="N")
    ap.add_argument("--skip-cells", action="store_true", help="no synthetic cells")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--approach-kappa",
        type=float,
        default=APPROACH_KAPPA,
        help="the climb's approach K2 V M (default %(default)s; 0: the designed K2 throughout, "
        "the trapping region's runs: what the approach changed)",
    )
    ap.add_argument(
        "--curving-orbit-scale",
        type=float,
        default=CURVING_ORBIT_SCALE,
        help="the climbing orbit's fraction of r0 where the probe's ascent path curves "
        "(default %(default)s; 1: r0 throughout, as before)",
    )
    ap.add_argument(
        "--from-json",
        metavar="FILE",
        nargs="*",
        help="no runs: --markdown from earlier --json files",
    )
    ap.add_argument("--json", metavar="FILE", help="write every row here")
    ap.add_argument("--markdown", metavar="FILE", help="write docs/robustness.md's tables here")
    args = ap.parse_args()
    APPROACH[0] = args.approach_kappa
    CURVING[0] = args.curving_orbit_scale
    args.kinds = [k for k in args.kinds.split(",") if k]
    args.scales = [float(v) for v in args.scales.split(",")]
    args.noises = [float(v) for v in args.noises.split(",")]
    args.plants = args.plants.split(",")
    args.methods = tuple(args.methods.split(","))
    args.real_names = args.real_names.split(",")
    if args.from_json:
        merged: dict[str, list[dict]] = {}
        for f in args.from_json:
            for k, v in json.loads(Path(f).read_text()).items():
                merged.setdefault(k, []).extend(v)
        if args.markdown:
            Path(args.markdown).write_text(markdown(merged))
        print(markdown(merged))
        return
    print(
        "cells: right-feature lock rate / median error px / p90 px / median path px / "
        "in-basin seeds ending in another basin (of N in-basin seeds) / coverage of 2 sigma, "
        "sigma over the error's spread",
        flush=True,
    )
    t0 = time.perf_counter()
    out: dict[str, list[dict]] = {}
    if not args.skip_cells:
        out["synthetic"] = synthetic_cells(args)
    if args.real:
        out["real"] = real_cells(args)
    if args.false_locks:
        out["false_locks"] = false_lock_cells(args)
    print(f"{time.perf_counter() - t0:.0f} s in all")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))
    if args.markdown:
        Path(args.markdown).write_text(markdown(out))


if __name__ == "__main__":
    main()
