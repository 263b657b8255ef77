"""Reproduce the paper's results: Figures 3, 5, 6, 7 and the claims of Sections III and IV-B, measured.

Each claim is a function returning a row ``{claim, expected, measured, holds}``; the
``reproduce-paper`` command runs them all, writes the figures and prints the table.  The
runs use the paper's own setting: unit speed (V = 1 nm/s here), an ideal stage, no noise,
and the radial field of eq. (26), ``S(r) = -r + 5 sin(r/7)``.

Field (26) in numbers: ``|grad S| = |1 - (5/7) cos(r/7)|`` lies in [2/7, 12/7], so
sigma = 2/7 everywhere; the isolines are circles (``kappa_S = -1/r``, ``kappa_Q = 0``), so
outside the disc Omega_M of radius r_M the curvature bound is eta = 1/r_M.

Section IV-B (a moving source): the field is the cone ``S = -||r - r_t(t)||`` whose source
``r_t`` moves at ``Vt`` (fraction of V), simulated as sample drift in the plant
(:mod:`instruments.sim`), so law (28) sees only the heights.  For the cone sigma = 1 and,
outside Omega_M, eta = 1/r_M; Proposition 1's gains are Theorem 1's times Theta1, Theta2 of
(39, 40).  Figs 5-7 use the paper's K1 Theta1 = 2.25, K2 Theta2 = 2, which are (39, 40) at
Vmax = 0.5 with Theta = 1; the paper does not give the target's speed, we use Vt = 0.4.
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
from spm_scan.base.rows import COL_HEADING_RAD, COL_T_S, COL_X_NM, COL_Y_NM
from spm_scan.control.design import design_gains
from spm_scan.control.laws import ControllerConfig, Gains
from spm_scan.engine.climb_config import ClimbConfig, heading_grid
from spm_scan.engine.lock import LockConfig, loop_starts
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import MemorySink, StopRules, run_scan
from spm_scan.reports import style
from spm_scan.sample.surface import RadialSurface, Surface, curvatures

__all__ = [
    "climb_paper_field",
    "reproduce_paper",
]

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
    """One noise-free climb on field (26); returns ``(rows, ScanResult)``.  Without
    ``stop_on_lock`` the law runs alone (no lock: its test orbit would change the radius)."""
    cc = ControllerConfig(
        law="ascend", gains=Gains(k1_rad_s=k1, k2_s_nm=k2), speed_nm_s=SPEED, dt_s=DT
    )
    stage = DirectStage(paper_field(), dt_s=DT, seed=0, start_nm=start)
    planner = ReactivePlanner(
        ClimbConfig(
            start_nm=start,
            heading_rad=heading,
            controller=cc,
            lock=LockConfig() if stop_on_lock else None,
        )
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
    starts = loop_starts(rows[:, COL_HEADING_RAD], loops)
    if starts is None:
        return math.nan
    seg = rows[starts[0] :]
    return fit_circle(seg[:, COL_X_NM], seg[:, COL_Y_NM]).radius_nm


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
        r = np.hypot(rows[:, COL_X_NM], rows[:, COL_Y_NM])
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
    r = np.hypot(rows[:, COL_X_NM], rows[:, COL_Y_NM])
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

    rows, _ = climb_paper_field(
        k1=5.0, k2=40.0, start=(30.0, 20.0), heading=0.5, max_path_nm=4000.0, stop_on_lock=True
    )
    surf = paper_field()
    gx, gy = surf.grid(0.25, (-40.0, 40.0, -40.0, 40.0))
    m, _, _ = curvatures(surf.derivatives(gx, gy))
    fig = style.new_figure(6.4, 5.6, dpi=120)
    ax = fig.subplots()
    # the paper's own frame (y up), as its Figure 3: a field, not an image file
    im = ax.imshow(m, origin="lower", extent=(-40, 40, -40, 40), cmap=style.MAGNITUDE_CMAP)
    ax.plot(rows[:, COL_X_NM], rows[:, COL_Y_NM], color="tab:red", lw=0.6, label="tip trajectory")
    ax.plot(rows[0, 3], rows[0, 4], "o", color="tab:blue", label="start")
    ax.plot(0, 0, "+", color="yellow", ms=10, mew=2, label="maximum")
    ax.set_xlabel(style.X_LABEL)
    ax.set_ylabel(style.Y_LABEL)
    ax.set_title("Fig. 3: K1 = 5 rad/s, K2 = 40 s/nm, field (26), V = 1 nm/s")
    fig.colorbar(im, ax=ax, label="|grad S| (nm/nm)")
    ax.legend(loc="lower left", fontsize=8)
    path = out_dir / "figure3.png"
    fig.savefig(path)
    return path


# --------------------------------------------------------------------------------------
# Section IV-B: a moving source (Proposition 1, Figs 5-7)
# --------------------------------------------------------------------------------------
#: Figs 5-7's gains: K1 Theta1 = 2.25, K2 Theta2 = 2, i.e. (39, 40) at Vmax = 0.5, Theta = 1
FIG_VMAX = 0.5
FIG_THETA1 = (1.0 + FIG_VMAX) ** 2  # 2.25
FIG_THETA2 = (FIG_THETA1 + FIG_VMAX) / (FIG_THETA1 * (1.0 - FIG_VMAX))  # 2.444
FIG_GAINS = Gains(
    k1_rad_s=2.25 / FIG_THETA1, k2_s_nm=2.0 / FIG_THETA2, theta1=FIG_THETA1, theta2=FIG_THETA2
)
#: the target of Figs 5-7: speed (a fraction of V = 1 nm/s) and direction
FIG_TARGET_SPEED = 0.4
FIG_TARGET_DIRECTION = math.pi / 6


def cone_field() -> Surface:
    """The paper's Section IV-B field: S = -||r|| (the distance to the source), V = 1."""
    return RadialSurface("cone", half_width_nm=150.0)


def pursue(
    gains: Gains,
    *,
    target_speed: float,
    target_direction: float = 0.0,
    target_turn: float = 0.0,
    start: tuple[float, float],
    heading: float,
    duration_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Law (28) pursuing the cone's source, which moves at ``target_speed`` (turning at
    ``target_turn`` rad/s).  Returns ``(rows, target_xy (n, 2))``: the pursuer's rows and the
    source's true position at each row's time (ideal stage, no noise)."""
    from instruments.sim import PlantConfig, drift_displacement_nm

    v0 = (target_speed * math.cos(target_direction), target_speed * math.sin(target_direction))
    plant = PlantConfig(drift_nm_s=v0, drift_turn_rad_s=target_turn)
    cc = ControllerConfig(law="track", gains=gains, speed_nm_s=SPEED, dt_s=DT)
    stage = DirectStage(cone_field(), dt_s=DT, config=plant, seed=0, start_nm=start)
    planner = ReactivePlanner(ClimbConfig(start_nm=start, heading_rad=heading, controller=cc))
    sink = MemorySink()
    run_scan(
        planner,
        stage,
        StopRules(max_time_s=duration_s, stop_on_lock=False),
        step_nm=SPEED * DT,
        sinks=(sink,),
    )
    rows = sink.rows
    dx, dy = drift_displacement_nm(plant, rows[:, COL_T_S])
    return rows, np.column_stack([dx, dy])


def proposition1_gains(vmax: float, r_m: float = 1.0, theta: float = 1.05) -> Gains:
    """Theorem 1's gains for the cone outside Omega_M (sigma = 1, eta = 1/r_M) with
    Proposition 1's Theta1, Theta2 from (39, 40) for ``Vmax`` (fraction of V)."""
    from spm_scan.control.design import tracking_thetas

    g = design_gains(sigma=1.0, eta=1.0 / r_m, speed_nm_s=SPEED, theta=theta)
    th1, th2 = tracking_thetas(vmax, theta)
    return Gains(k1_rad_s=g.k1_rad_s, k2_s_nm=g.k2_s_nm, theta1=th1, theta2=th2)


def _pursuit_outcome(
    gains: Gains, vt: float, headings: np.ndarray, r_m: float, r_start: float, duration_s: float
) -> tuple[int, float, float, np.ndarray]:
    """(reached, worst time to reach Omega_M, worst distance after reaching, final distances)."""
    reached, t_worst, r_after = 0, 0.0, 0.0
    finals = []
    for h in headings:
        start = (r_start * math.cos(h + 1.0), r_start * math.sin(h + 1.0))
        rows, tgt = pursue(
            gains, target_speed=vt, start=start, heading=float(h), duration_s=duration_s
        )
        r = np.hypot(rows[:, COL_X_NM] - tgt[:, 0], rows[:, COL_Y_NM] - tgt[:, 1])
        finals.append(float(r[-1]))
        inside = np.flatnonzero(r < r_m)
        if inside.size:
            reached += 1
            t_worst = max(t_worst, float(rows[inside[0], 0]))
            r_after = max(r_after, float(r[inside[0] :].max()))
        else:
            t_worst = math.inf
    return reached, t_worst, r_after, np.asarray(finals)


def claim_proposition1(quick: bool) -> dict[str, Any]:
    """Proposition 1: with (39, 40) for Vmax = 0.5, a pursuer near a source moving at Vt < Vmax
    reaches Omega_M in finite time (and, measured, stays there)."""
    vmax, r_m, r_start = 0.5, 1.0, 4.0
    g = proposition1_gains(vmax, r_m)
    speeds = (0.2, 0.45) if quick else (0.1, 0.25, 0.45)
    headings = heading_grid(4 if quick else 8)
    n, worst_t, worst_after = 0, 0.0, 0.0
    for vt in speeds:
        k, t, after, _ = _pursuit_outcome(g, vt, headings, r_m, r_start, 60.0)
        n += k
        worst_t, worst_after = max(worst_t, t), max(worst_after, after)
    total = len(speeds) * len(headings)
    return _row(
        f"Proposition 1: reach Omega_M (r<{r_m:g}) from r={r_start:g}, Vt={', '.join(f'{v:g}' for v in speeds)}"
        f" < Vmax={vmax:g}, {len(headings)} headings, K1*Th1={g.k1_rad_s * g.theta1:.3g}, "
        f"K2*Th2={g.k2_s_nm * g.theta2:.3g} (Th1={g.theta1:.3g}, Th2={g.theta2:.3g})",
        f"{total}/{total} reach in finite time",
        f"{n}/{total} reach, by t = {worst_t:.3g} s; max r after entry {worst_after:.3f}",
        n == total,
    )


def claim_beyond_vmax(quick: bool) -> dict[str, Any]:
    """Beyond Proposition 1 (measured, not claimed): Vmax < Vt < V and Vt > V."""
    vmax, r_m, r_start = 0.5, 1.0, 4.0
    g = proposition1_gains(vmax, r_m)
    headings = heading_grid(4 if quick else 8)
    out = []
    finals: dict[float, np.ndarray] = {}
    for vt in (0.8, 1.2):
        k, _, _, final = _pursuit_outcome(g, vt, headings, r_m, r_start, 40.0)
        finals[vt] = final
        out.append(
            f"Vt={vt:g}: {k}/{len(headings)} reach Omega_M, final r {final.min():.3g}..{final.max():.3g}"
        )
    # a source faster than the tip must escape: r grows about (Vt - V) t
    return _row(
        "Beyond Proposition 1 (same gains): Vmax < Vt < V, and Vt > V",
        "no guarantee; Vt > V escapes",
        "; ".join(out),
        bool((finals[1.2] > r_start).all()),
    )


def _pursuit_figure(rows: np.ndarray, tgt: np.ndarray, title: str, path: Path) -> Path:
    fig = style.new_figure(6.4, 5.2, dpi=120)
    ax = fig.subplots()
    ax.plot(tgt[:, 0], tgt[:, 1], color="tab:blue", lw=2.0, label="target (source)")
    ax.plot(rows[:, COL_X_NM], rows[:, COL_Y_NM], color="tab:red", lw=0.7, label="pursuer")
    ax.plot(rows[0, 3], rows[0, 4], "o", color="tab:red", label="pursuer start")
    ax.plot(tgt[0, 0], tgt[0, 1], "s", color="tab:blue", label="target start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(style.X_LABEL)
    ax.set_ylabel(style.Y_LABEL)
    ax.set_title(title, fontsize=style.FONT_TITLE)
    ax.legend(loc="best", fontsize=8)
    fig.savefig(path)
    return path


def figures5to7(out_dir: Path) -> list[Path]:
    """Figs 5-7: pursuit of a constant-velocity target (trajectories, distance) and of a
    target turning at omega_t = 0.1, with K1 Theta1 = 2.25, K2 Theta2 = 2 on S = -||r||."""

    kw: dict[str, Any] = {
        "start": (6.0, -4.0),
        "heading": math.pi,
        "target_speed": FIG_TARGET_SPEED,
    }
    rows, tgt = pursue(FIG_GAINS, target_direction=FIG_TARGET_DIRECTION, duration_s=40.0, **kw)
    gains = "K1 Th1 = 2.25, K2 Th2 = 2"
    paths = [
        _pursuit_figure(
            rows,
            tgt,
            f"Fig. 5: pursuit of a target at Vt = {FIG_TARGET_SPEED:g} V, {gains}",
            out_dir / "figure5.png",
        )
    ]
    r = np.hypot(rows[:, COL_X_NM] - tgt[:, 0], rows[:, COL_Y_NM] - tgt[:, 1])
    fig = style.new_figure(6.4, 4.0, dpi=120)
    ax = fig.subplots()
    ax.plot(rows[:, COL_T_S], r, color="tab:red", lw=0.8)
    ax.axhline(1.0 / 2.25, color="gray", ls="--", lw=0.8, label="V/(K1 Th1)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("||r|| (nm)")
    ax.set_title(
        f"Fig. 6: distance pursuer-target, Vt = {FIG_TARGET_SPEED:g} V, {gains}", fontsize=10
    )
    ax.legend(fontsize=8)
    fig.savefig(out_dir / "figure6.png")
    paths.append(out_dir / "figure6.png")
    rows7, tgt7 = pursue(FIG_GAINS, target_turn=0.1, duration_s=63.0, **kw)
    paths.append(
        _pursuit_figure(
            rows7,
            tgt7,
            f"Fig. 7: target turning at omega_t = 0.1 rad/s, Vt = {FIG_TARGET_SPEED:g} V, {gains}",
            out_dir / "figure7.png",
        )
    )
    return paths


CLAIMS: tuple[Callable[[bool], dict[str, Any]], ...] = (
    claim_corollary1,
    claim_theorem1,
    claim_corollary2,
    claim_proposition1,
    claim_beyond_vmax,
)


def reproduce_paper(out_dir: str | Path, *, quick: bool = False) -> list[dict[str, Any]]:
    """Run every claim, write the figures into ``out_dir``, return the table rows."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = [claim(quick) for claim in CLAIMS]
    figure3(out)
    figures5to7(out)
    return rows
