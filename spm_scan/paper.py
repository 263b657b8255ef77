"""Reproduce the paper's results: Figure 3 and the claims of Section III, measured.

Each claim is a function returning a row ``{claim, expected, measured, holds}``; the
``reproduce-paper`` command runs them all, writes the figures and prints the table.  The
runs use the paper's own setting: unit speed (V = 1 nm/s here), an ideal stage, no noise,
and the radial field of eq. (26), ``S(r) = -r + 5 sin(r/7)``.

Field (26) in numbers: ``|grad S| = |1 - (5/7) cos(r/7)|`` lies in [2/7, 12/7], so
sigma = 2/7 everywhere; the isolines are circles (``kappa_S = -1/r``, ``kappa_Q = 0``), so
outside the disc Omega_M of radius r_M the curvature bound is eta = 1/r_M.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from instruments.direct import DirectStage
from reconstruction.localisation import fit_circle
from spm_scan.control import ControllerConfig, Gains, design_gains
from spm_scan.lock import LockConfig, loop_starts
from spm_scan.planners import ClimbConfig, ReactivePlanner, heading_grid
from spm_scan.runner import MemorySink, StopRules, run_scan
from spm_scan.surface import RadialSurface, Surface, curvatures

__all__ = ["climb_paper_field", "reproduce_paper"]

SPEED = 1.0  # nm/s, the paper's unit speed
DT = 0.005  # s
FIELD_HALF_WIDTH = 60.0  # nm


def paper_field() -> Surface:
    """The paper's field (26) centred at the origin on a 120 nm square."""
    return RadialSurface("paper26", half_width_nm=FIELD_HALF_WIDTH)


def climb_paper_field(
    *,
    k1: float,
    k2: float,
    start: tuple[float, float],
    heading: float,
    max_path_nm: float,
    stop_on_lock: bool,
) -> tuple[np.ndarray, Any]:
    """One noise-free climb on field (26); returns ``(rows, ScanResult)``."""
    cc = ControllerConfig(
        law="ascend", gains=Gains(k1_rad_s=k1, k2_s_nm=k2), speed_nm_s=SPEED, dt_s=DT
    )
    stage = DirectStage(paper_field(), dt_s=DT, seed=0, start_nm=start)
    planner = ReactivePlanner(
        ClimbConfig(start_nm=start, heading_rad=heading, controller=cc, lock=LockConfig())
    )
    sink = MemorySink()
    res = run_scan(
        planner,
        stage,
        StopRules(max_path_nm=max_path_nm, stop_on_lock=stop_on_lock),
        step_nm=SPEED * DT,
        sinks=(sink,),
    )
    return sink.rows, res


def final_orbit_radius(rows: np.ndarray, loops: int = 2) -> float:
    """Radius of a circle fitted to the last ``loops`` whole loops (nm); NaN if none."""
    starts = loop_starts(rows[:, 6], loops)
    if starts is None:
        return math.nan
    seg = rows[starts[0] :]
    return fit_circle(seg[:, 3], seg[:, 4]).radius_nm


def _row(claim: str, expected: str, measured: str, holds: bool) -> dict[str, Any]:
    return {"claim": claim, "expected": expected, "measured": measured, "holds": bool(holds)}


def claim_corollary1(quick: bool) -> dict[str, Any]:
    """Corollary 1: the limit orbit has radius V/K1, for several K1 and all initial headings."""
    k1s = (2.0, 5.0) if quick else (2.0, 5.0, 10.0)
    headings = heading_grid(4 if quick else 16)
    worst = 0.0
    for k1 in k1s:
        for h in headings:
            rows, _ = climb_paper_field(
                k1=k1,
                k2=10.0,
                start=(12.0, 9.0),
                heading=float(h),
                max_path_nm=400.0,
                stop_on_lock=False,
            )
            r = final_orbit_radius(rows)
            worst = max(worst, abs(r * k1 / SPEED - 1.0)) if math.isfinite(r) else math.inf
    return _row(
        f"Corollary 1: orbit radius -> V/K1 (K1={', '.join(f'{k:g}' for k in k1s)}; {len(headings)} headings)",
        "|r K1/V - 1| <= 2%",
        f"worst |r K1/V - 1| = {100 * worst:.3f}%",
        worst <= 0.02,
    )


def theorem1_gains(r_m: float = 1.0) -> tuple[Gains, float, float]:
    """Gains designed by Theorem 1 for field (26) outside Omega_M of radius ``r_m``."""
    sigma, eta = 2.0 / 7.0, 1.0 / r_m
    return design_gains(sigma=sigma, eta=eta, speed_nm_s=SPEED), sigma, eta


def claim_theorem1(quick: bool) -> dict[str, Any]:
    """Theorem 1: with designed gains the tip reaches Omega_M from every heading, staying in Omega_S."""
    r_m, r_s, r_start = 1.0, 40.0, 25.0
    gains, _, eta = theorem1_gains(r_m)
    headings = heading_grid(8 if quick else 16)
    reached = 0
    worst_r = 0.0
    for h in headings:
        rows, _ = climb_paper_field(
            k1=gains.k1_rad_s,
            k2=gains.k2_s_nm,
            start=(r_start, 0.0),
            heading=float(h),
            max_path_nm=2000.0,
            stop_on_lock=True,
        )
        r = np.hypot(rows[:, 3], rows[:, 4])
        reached += bool((r < r_m).any())
        worst_r = max(worst_r, float(r.max()))
    return _row(
        f"Theorem 1: reach Omega_M (r<{r_m:g}) from r={r_start:g}, {len(headings)} headings, "
        f"K1={gains.k1_rad_s:.3g}, K2={gains.k2_s_nm:.3g} (sigma=2/7, eta={eta:g})",
        f"{len(headings)}/{len(headings)} reach, r(t) <= {r_s:g}",
        f"{reached}/{len(headings)} reach, max r(t) = {worst_r:.3g}",
        reached == len(headings) and worst_r <= r_s,
    )


def climb_rate(k1: float, k2: float) -> float:
    """Mean dS/dt (nm/s) while the tip climbs from r = 20 to r = 5 on field (26)."""
    rows, _ = climb_paper_field(
        k1=k1, k2=k2, start=(22.0, 0.0), heading=math.pi / 2, max_path_nm=6000.0, stop_on_lock=True
    )
    r = np.hypot(rows[:, 3], rows[:, 4])
    inside = np.flatnonzero(r <= 20.0)
    below = np.flatnonzero(r <= 5.0)
    if inside.size == 0 or below.size == 0:
        return math.nan
    a, b = inside[0], below[0]
    return float((rows[b, 5] - rows[a, 5]) / (rows[b, 0] - rows[a, 0]))


def claim_corollary2(quick: bool) -> dict[str, Any]:
    """Corollary 2: the climb rate is a decreasing function of K2 (and tends to 1/K2)."""
    k2s = (5.0, 10.0, 20.0) if quick else (5.0, 10.0, 20.0, 40.0, 80.0)
    rates = [climb_rate(5.0, k2) for k2 in k2s]
    decreasing = all(b < a for a, b in itertools.pairwise(rates)) and all(map(math.isfinite, rates))
    pairs = ", ".join(f"{k:g}:{v:.4g}" for k, v in zip(k2s, rates, strict=True))
    return _row(
        "Corollary 2: climb rate dS/dt decreasing in K2 (K1=5)",
        "strictly decreasing, ~1/K2",
        f"K2:rate {pairs}",
        decreasing,
    )


def figure3(out_dir: Path) -> Path:
    """The paper's Figure 3: trajectory for K1=5, K2=40 on field (26) over a map of |grad S|."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, _ = climb_paper_field(
        k1=5.0, k2=40.0, start=(30.0, 20.0), heading=0.5, max_path_nm=4000.0, stop_on_lock=True
    )
    surf = paper_field()
    gx, gy = surf.grid(0.25, (-40.0, 40.0, -40.0, 40.0))
    m, _, _ = curvatures(surf.derivatives(gx, gy))
    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=120)
    im = ax.imshow(m, origin="lower", extent=(-40, 40, -40, 40), cmap="gray")
    ax.plot(rows[:, 3], rows[:, 4], color="tab:red", lw=0.6, label="tip trajectory")
    ax.plot(rows[0, 3], rows[0, 4], "o", color="tab:blue", label="start")
    ax.plot(0, 0, "+", color="yellow", ms=10, mew=2, label="maximum")
    ax.set_xlabel("x (nm)")
    ax.set_ylabel("y (nm)")
    ax.set_title("Fig. 3: K1 = 5 rad/s, K2 = 40 s/nm, field (26), V = 1 nm/s")
    fig.colorbar(im, ax=ax, label="|grad S| (nm/nm)")
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    path = out_dir / "figure3.png"
    fig.savefig(path)
    plt.close(fig)
    return path


CLAIMS: tuple[Callable[[bool], dict[str, Any]], ...] = (
    claim_corollary1,
    claim_theorem1,
    claim_corollary2,
)


def reproduce_paper(out_dir: str | Path, *, quick: bool = False) -> list[dict[str, Any]]:
    """Run every claim, write the figures into ``out_dir``, return the table rows."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = [claim(quick) for claim in CLAIMS]
    figure3(out)
    return rows
