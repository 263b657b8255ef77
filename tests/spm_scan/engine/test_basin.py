"""The climb stays in the basin it starts in, and the uncertainty it reports covers its error
(docs/climb.md, "Staying in the basin" and "The uncertainty"; issue 22)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from instruments.direct import DirectStage
from instruments.sim import PlantConfig
from spm_scan.control.laws import ControllerConfig, Gains
from spm_scan.control.probe import ProbeConfig
from spm_scan.engine.climb_config import LEAD_PHASE_RAD, ClimbConfig, lead_turns_rad
from spm_scan.engine.kernel import S_HEADING, S_PHASE, S_TICKS, S_UX, S_UY
from spm_scan.engine.lock import BIAS_CALIBRATION, LockConfig, lock_uncertainty
from spm_scan.engine.planners import ESTIMATE_MIN_LOOPS, ReactivePlanner
from spm_scan.engine.runner import MemorySink, StopRules, run_scan
from spm_scan.engine.swarm import run_climbs
from spm_scan.engine.ticks import K_CLOCKWISE, K_EST_LOOPS, K_LEAD_END, PH_CLIMB, PH_LEAD
from spm_scan.jobs.climb import ClimbSettings, climb_config, resolved_climb
from spm_scan.sample.surface import RadialSurface, image_surface
from spm_scan.sample.synthetic import feature_image
from spm_scan.sample.topography import Topography
from spm_scan.sample.truth import steepest_ascent

R0 = 1.0
CC = ControllerConfig(
    gains=Gains(k1_rad_s=25.0, k2_s_nm=1.0), speed_nm_s=25.0, dt_s=1e-3, estimator_tau_s=0.01
)
CONE = RadialSurface("cone", amplitude_nm=1.0, width_nm=1.0, half_width_nm=100.0)


def _climb(surface, start, *, seed=0, noise=0.01, heading=0.0, **config):
    cfg = ClimbConfig(
        start_nm=start,
        heading_rad=heading,
        controller=CC,
        probe=ProbeConfig(loop_radius_nm=R0),
        design=True,
        tau_follows_orbit=True,
        **config,
    )
    sink = MemorySink()
    planner = ReactivePlanner(cfg)
    stage = DirectStage(surface, dt_s=CC.dt_s, seed=seed, config=PlantConfig(height_noise_nm=noise))
    res = run_scan(
        planner, stage, StopRules(max_path_nm=400 * R0), step_nm=CC.speed_nm_s * CC.dt_s,
        sinks=(sink,),
    )  # fmt: skip
    return planner, res, sink.rows


def test_the_test_loop_circles_the_seed_and_the_climb_starts_centred_on_it():
    """Out r0, a quarter turn, one loop around the seed: the slope is measured at the seed, and
    the climbing orbit's centre of curvature is the seed when law (11) takes over."""
    planner = ReactivePlanner(
        ClimbConfig(
            start_nm=(5.0, -3.0), heading_rad=0.7, controller=CC,
            probe=ProbeConfig(loop_radius_nm=R0), design=True,
        )
    )  # fmt: skip
    stage = DirectStage(CONE, dt_s=CC.dt_s, seed=0)
    rows, _, _ = planner.advance(stage, planner.block_ticks)  # the probe is one block
    dwell, end = planner.config.probe_ticks()
    out = planner.config.probe.out_ticks(CC.speed_nm_s, CC.dt_s)
    loop = rows[dwell + out : end, 1:3]
    assert np.hypot(loop[:, 0] - 5.0, loop[:, 1] + 3.0) == pytest.approx(R0, abs=0.02)
    cs = planner.cstate
    h = cs[S_HEADING]
    centre = (cs[S_UX] - R0 * math.sin(h), cs[S_UY] + R0 * math.cos(h))
    assert math.hypot(centre[0] - 5.0, centre[1] + 3.0) < 0.02 * R0
    # the slope at the seed of a cone of unit slope, pointing at its apex
    assert planner.probe_result.slope == pytest.approx(1.0, rel=0.02)
    assert math.cos(planner.probe_result.slope_direction_rad - math.atan2(3.0, -5.0)) > 0.999


def _batch(surface, settings, seeds, noise_nm, **config):
    """The batch engine's climbs from ``seeds`` (``(start, heading)`` pairs) with the resolved
    ``settings`` and ``config`` overrides, one noise seed each, 400 nm of path; each must lock."""
    planners = [
        ReactivePlanner(
            replace(
                climb_config(settings, start_nm=s, heading_rad=h, pixel_size_nm=1.0, plant=None),
                **config,
            )
        )
        for s, h in seeds
    ]
    stages = [
        DirectStage(surface, dt_s=settings.dt_s, config=PlantConfig(height_noise_nm=noise_nm),
                    seed=i, start_nm=s)
        for i, (s, _) in enumerate(seeds)
    ]  # fmt: skip
    out = run_climbs(planners, stages, StopRules(max_path_nm=400.0))
    assert all(o.stop == "lock" for o in out)
    return out


def test_on_a_steep_flank_the_orbit_keeps_circling_up_the_gradient():
    """With K2 V M above 1 the law's trapping region runs the tip straight across the contour
    lines (60 degrees off the gradient at the design's K2 V M0 = 2): on a cone it swings 4-7 r0
    off the line to the apex.  The approach holds K2 V M at 0.5: the orbit's centre climbs the
    gradient, the tip never more than its orbit's diameter off the line."""
    for seed in range(3):
        _, res, rows = _climb(CONE, (12.0, 0.0), seed=seed, heading=1.3 * seed)
        _, res0, rows0 = _climb(
            CONE, (12.0, 0.0), seed=seed, heading=1.3 * seed, approach_kappa=0.0
        )
        assert res.stop == res0.stop == "lock"
        far, far0 = rows[:, 1] > 2.0, rows0[:, 1] > 2.0
        assert np.abs(rows[far, 2]).max() < 2.2 * R0
        assert np.abs(rows0[far0, 2]).max() > 4.0 * R0


def test_seeds_in_a_small_features_basin_next_to_a_big_one_stay_there():
    """A 4 nm bump 8.5 px from an 8 nm one, 0.5 % noise: of 40 seeds 2.5-3 px from the small
    top in its basin (steepest ascent ends there), the trapping region's runs carried 5 over the
    saddle to the big one; the approach 2 (measured; the threshold leaves one of margin).  Both
    without the lead-in (which alone takes them to 0: the next test) and the curving orbit (with
    it the trapping region's runs carry 3)."""
    n = 64
    yy, xx = (np.mgrid[0:n, 0:n] + 0.5) * 1.0

    def bump(cx, a, w):
        return a * np.exp(-((xx - cx) ** 2 + (yy - 32.0) ** 2) / (2 * w * w))

    topo = Topography(height_nm=bump(28.0, 4.0, 2.5) + bump(36.5, 8.0, 3.0), pixel_size_nm=1.0)
    surf = image_surface(topo)
    top = steepest_ascent(surf, 27.5, 32.0, step_nm=0.02)
    rng = np.random.default_rng(0)
    seeds = []
    for _ in range(48):
        a, d = 2 * math.pi * rng.uniform(), rng.uniform(2.5, 3.0)
        s = (top[0] + d * math.cos(a), top[1] + d * math.sin(a))
        end = steepest_ascent(surf, *s, step_nm=0.02)
        if math.hypot(end[0] - top[0], end[1] - top[1]) < 0.3:
            seeds.append((s, rng.uniform(0, 2 * math.pi)))
    assert len(seeds) == 40
    settings = resolved_climb(ClimbSettings(), 1.0, None)
    escaped = {}
    for kappa in (0.0, 0.5):
        out = _batch(
            surf, settings, seeds, 0.02, approach_kappa=kappa, lead_phase_rad=None,
            curving_orbit_scale=1.0,
        )  # fmt: skip
        escaped[kappa] = sum(
            math.hypot(o.lock.x_nm - top[0], o.lock.y_nm - top[1]) > 1.0 for o in out
        )
    assert escaped[0.0] >= 4 and escaped[0.5] <= 3, escaped


def test_the_estimate_ends_early_only_where_the_tops_asymmetry_outweighs_the_noise():
    """A symmetric top at 1 % noise: no asymmetry to correct, every loop is averaged (17, or
    the finer orbit's 26 where the test resolved the top well); an asymmetric (skewed) top
    without noise: more loops would not shrink the error (it is the asymmetry's), the estimate
    takes the fewest; a precision the user asks is never cut short."""
    top = RadialSurface("gaussian", amplitude_nm=1.0, width_nm=4.0 * R0, half_width_nm=100.0)
    lk = LockConfig()
    for seed in range(3):
        planner, res, _ = _climb(top, (3.0, 0.0), noise=0.01, seed=seed)
        fine = res.lock.orbit_radius_nm < planner.r0_nm / lk.shrink
        assert res.stop == "lock" and res.lock.loops == (
            lk.fine_loops if fine else lk.estimate_loops
        )
    skew = image_surface(feature_image("skew", pixel_size_nm=R0, seed=1))
    x0, x1, y0, y1 = skew.bounds_nm
    c = (0.5 * (x0 + x1) + 2.0 * R0, 0.5 * (y0 + y1) + 1.5 * R0)
    _, res, _ = _climb(skew, c, noise=0.0)
    assert res.stop == "lock" and res.lock.estimator == "two-radius"
    assert res.lock.loops == ESTIMATE_MIN_LOOPS
    planner, res, _ = _climb(skew, c, noise=0.002, precision_nm=0.001)
    asked = int(planner.cparams[K_EST_LOOPS])
    assert asked > ESTIMATE_MIN_LOOPS and res.lock.loops == asked


def test_the_lock_is_never_worse_than_its_best_component_by_more_than_its_uncertainty():
    """Issue 22's case: a broad bump with given gains that converge slowly (K1 1, K2 2, V 10,
    dt 0.01, no noise, refine 8).  The small orbit used to be averaged while it still moved
    and the lock landed 1.18 nm from the top, its quadratic second opinion 0.003 nm, with an
    uncertainty of 0; now the estimate waits for the orbit to settle."""
    bump = RadialSurface(
        "gaussian", centre_nm=(128.3, 127.7), amplitude_nm=20.0, width_nm=40.0, half_width_nm=128.0
    )
    cc = ControllerConfig(gains=Gains(k1_rad_s=1.0, k2_s_nm=2.0), speed_nm_s=10.0, dt_s=0.01)
    for start in ((124.0, 124.0), (114.0, 134.0)):
        planner = ReactivePlanner(
            ClimbConfig(
                start_nm=start, controller=cc, probe=ProbeConfig(loop_radius_nm=10.0),
                design=False, lock=LockConfig(shrink=8.0, fine_shrink=1.0),  # --refine 8
            )
        )  # fmt: skip
        res = run_scan(
            planner, DirectStage(bump, dt_s=cc.dt_s, seed=0, config=PlantConfig()),
            StopRules(max_path_nm=1e5), step_nm=0.1,
        )  # fmt: skip
        lk = res.lock
        assert res.stop == "lock" and lk is not None
        err = math.hypot(lk.x_nm - 128.3, lk.y_nm - 127.7)
        parts = [
            math.hypot(x - 128.3, y - 127.7)
            for x, y in (
                (lk.orbit_x_nm, lk.orbit_y_nm),
                (lk.two_radius_x_nm, lk.two_radius_y_nm),
                (lk.quadratic_x_nm, lk.quadratic_y_nm),
            )
        ]
        assert err <= min(parts) + lk.uncertainty_nm
        assert err < 0.05  # was 1.18 nm


def test_the_uncertainty_adds_the_bias_the_estimators_disagree_by():
    c = BIAS_CALIBRATION
    sigma, bias = lock_uncertainty(0.01, (0.0, 0.0), ((0.3, 0.4), (0.0, 0.0)))
    assert bias == pytest.approx(0.5 * c) and sigma == pytest.approx(math.hypot(0.01, 0.5 * c))
    # a drift of the averaged orbit and an unfinished big orbit add in quadrature
    sigma, bias = lock_uncertainty(
        0.0, (0.0, 0.0), ((0.0, 0.0),), settle_drift_nm=0.3, big_residual_nm=0.4
    )
    assert bias == pytest.approx(0.5 * c)
    # a second opinion far beyond both uncertainties is covered; one within them is not added
    s1, _ = lock_uncertainty(0.01, (0.0, 0.0), ((0.0, 0.0),), second_opinion_nm=(1.0, 0.0))
    assert s1 == pytest.approx(1.0)
    s2, _ = lock_uncertainty(
        0.1, (0.0, 0.0), ((0.0, 0.0),), second_opinion_nm=(0.2, 0.0), second_opinion_se_nm=0.1
    )
    assert s2 == pytest.approx(0.1)


def _ellipse(px=1.0):
    """An elliptical Gaussian top (4 px by 1.5 px) at the image's centre: ascent paths off its
    axes curve."""
    n = 48
    yy, xx = (np.mgrid[0:n, 0:n] - n / 2 + 0.5) * px
    z = np.exp(-0.5 * ((xx / 4.0) ** 2 + (yy / 1.5) ** 2))
    topo = Topography(height_nm=z, pixel_size_nm=px, origin_nm=(-n / 2 * px, -n / 2 * px))
    return image_surface(topo)


def _turned(surface, start, turn, *, heading=0.4, noise=0.002):
    """A climb with ``turn``: the planner, the result, the rows and ``/entry/design``."""
    cfg = ClimbConfig(
        start_nm=start, heading_rad=heading, controller=CC, probe=ProbeConfig(loop_radius_nm=R0),
        design=True, tau_follows_orbit=True, turn=turn,
    )  # fmt: skip
    sink = MemorySink()
    planner = ReactivePlanner(cfg)
    stage = DirectStage(surface, dt_s=CC.dt_s, seed=0, config=PlantConfig(height_noise_nm=noise))
    res = run_scan(
        planner, stage, StopRules(max_path_nm=400 * R0), step_nm=CC.speed_nm_s * CC.dt_s,
        sinks=(sink,),
    )  # fmt: skip
    design = next(d for name, d in sink.events if name == "design")
    return planner, res, sink.rows, design


def test_a_lock_on_the_small_orbit_states_its_bias_as_on_a_cusp_and_weighs_the_big_residual():
    """Where the small orbit's centre E1 is reported, the bias counts at least its distance to
    the big orbit's centre over ``s^1.5 - 1`` (docs/climb.md section 5), and the lock records
    the big centre's weight in the two-radius estimate, ``1 / (s^2 - 1)``."""
    from spm_scan.engine.lock import small_orbit_bias

    surface = image_surface(feature_image("gauss4", pixel_size_nm=1.0, seed=3))
    for seed in range(3):
        planner, res, _ = _climb(surface, (26.5, 24.5), seed=seed, noise=0.01)
        lk = res.lock
        assert res.stop == "lock" and lk is not None and lk.estimator == "orbit"
        s = planner.r0_nm / lk.orbit_radius_nm
        assert lk.big_centre_weight == pytest.approx(1.0 / (s * s - 1.0))
        bound = small_orbit_bias((lk.orbit_x_nm, lk.orbit_y_nm), (lk.big_x_nm, lk.big_y_nm), s)
        assert bound > 0.0 and lk.bias_nm >= BIAS_CALIBRATION * bound * (1.0 - 1e-9)
        assert lk.uncertainty_nm >= math.hypot(lk.noise_uncertainty_nm, lk.bias_nm) * (1 - 1e-9)


def test_a_clockwise_climb_stays_centred_on_the_seed_and_locks_as_well():
    """turn="cw": at the end of the test loop the heading reverses (and the dS/dt estimate with
    it), so the clockwise orbit's centre of curvature is still the seed; the lock is as close."""
    surface = _ellipse()
    start = (3.0, 1.2)
    planner = ReactivePlanner(
        ClimbConfig(
            start_nm=start, heading_rad=0.4, controller=CC, probe=ProbeConfig(loop_radius_nm=R0),
            design=True, turn="cw",
        )
    )  # fmt: skip
    planner.advance(DirectStage(surface, dt_s=CC.dt_s, seed=0), planner.block_ticks)  # the probe
    cs = planner.cstate
    h = cs[S_HEADING]
    centre = (cs[S_UX] + R0 * math.sin(h), cs[S_UY] - R0 * math.cos(h))  # to the right
    assert math.hypot(centre[0] - start[0], centre[1] - start[1]) < 0.05 * R0
    end = planner.config.probe_ticks()[1]
    for turn in ("ccw", "cw"):
        p, res, rows, design = _turned(surface, start, turn)
        assert design["turn"] == turn and res.stop == "lock"
        assert math.hypot(p.lock.x_nm, p.lock.y_nm) < 0.05 * R0
        after = rows[end + 5 :, 6]  # the heading after the probe
        assert np.sign(after[-1] - after[0]) == (1 if turn == "ccw" else -1)


def _path_turns_left(surface, start, step=0.01, n=40):
    """The oracle: does the steepest-ascent path from ``start`` curve to the left?"""
    p = np.array(start, float)
    heads = []
    for _ in range(n):
        gx, gy = surface.gradient(p[0], p[1])
        g = np.array([float(gx), float(gy)])
        heads.append(g / np.linalg.norm(g))
        p = p + step * heads[-1]
    a, b = heads[0], heads[-1]
    return a[0] * b[1] - a[1] * b[0] > 0


def test_auto_turns_clockwise_where_the_probe_measured_the_ascent_path_curving_left():
    """The rule (docs/climb.md, section 4): the probe's second harmonic gives the turn of the
    steepest-ascent path through the seed; ``auto`` orbits clockwise where it curves
    significantly left, counter-clockwise where it curves right or not measurably (the cone)."""
    surface = _ellipse()
    seen = set()
    for start in ((3.0, 1.2), (3.0, -1.2), (-3.0, 1.2)):
        p, res, _, design = _turned(surface, start, "auto", heading=1.0)
        assert design["path_turn_significant"]
        assert design["turn"] == ("cw" if _path_turns_left(surface, start) else "ccw")
        assert res.stop == "lock" and math.hypot(p.lock.x_nm, p.lock.y_nm) < 0.05 * R0
        seen.add(design["turn"])
    assert seen == {"cw", "ccw"}
    _, _, _, design = _turned(CONE, (6.0, 2.0), "auto", noise=0.01)  # straight ascent paths
    assert design["turn"] == "ccw" and not design["path_turn_significant"]


@pytest.mark.parametrize("turn", ["ccw", "cw", "short"])
def test_the_lead_in_hands_over_at_the_chosen_phase_on_the_probes_circle(turn):
    """After the test loop the tip goes on around the seed (in the climb's sense of turn) until
    its heading leads the measured gradient by ``lead_phase_rad``; law (11) takes over there,
    the orbit still centred on the seed."""
    start = (3.0, 1.2)
    for heading in (0.0, 2.0, 4.0):
        planner = ReactivePlanner(
            ClimbConfig(
                start_nm=start, heading_rad=heading, controller=CC,
                probe=ProbeConfig(loop_radius_nm=R0), design=True, turn=turn,
            )
        )  # fmt: skip
        stage = DirectStage(_ellipse(), dt_s=CC.dt_s, seed=0)
        planner.advance(stage, planner.block_ticks)  # the probe
        assert planner.cstate[S_PHASE] in (PH_LEAD, PH_CLIMB)
        while planner.cstate[S_PHASE] == PH_LEAD:
            planner.advance(stage, 1)
        cs, pm = planner.cstate, planner.probe_result
        sense = -1.0 if planner.cparams[K_CLOCKWISE] > 0 else 1.0
        assert sense == {"ccw": 1.0, "cw": -1.0}.get(turn, sense)
        lead = sense * (cs[S_HEADING] - pm.slope_direction_rad)
        step = CC.speed_nm_s / R0 * CC.dt_s  # one tick's turn
        assert abs(math.remainder(lead - LEAD_PHASE_RAD, 2 * math.pi)) <= step
        assert math.hypot(cs[S_UX] - start[0], cs[S_UY] - start[1]) == pytest.approx(R0, abs=0.02)


def test_the_lead_in_keeps_seeds_next_to_a_watershed_in_their_basin():
    """Two equal tops 5 px apart (sigma 2 px), seeds 0.1-0.2 px from the watershed on its
    right, 16 headings each, 0.5 % noise: with law (11) taking over where the test loop ends,
    10 of 64 ended on the other top (all where the watershed is on the gradient's left); with
    the lead-in none (measured; the thresholds leave margin)."""
    n = 48
    yy, xx = np.mgrid[0:n, 0:n] - n / 2 + 0.5
    z = sum(np.exp(-0.5 * ((xx - c) ** 2 + yy**2) / 4.0) for c in (2.5, -2.5))
    surf = image_surface(Topography(height_nm=z, pixel_size_nm=1.0, origin_nm=(-n / 2, -n / 2)))
    settings = resolved_climb(ClimbSettings(), 1.0, None)
    seeds = [
        ((x, y), 2 * math.pi * k / 16) for x in (0.1, 0.2) for y in (-2.5, 2.5) for k in range(16)
    ]
    assert all(steepest_ascent(surf, *s, step_nm=0.02)[0] > 2.0 for s, _ in seeds)
    escaped = {}
    for lead in (None, LEAD_PHASE_RAD):
        out = _batch(surf, settings, seeds, 0.005, lead_phase_rad=lead)
        escaped[lead] = sum(o.lock.x_nm < 0 for o in out)
    assert escaped[None] >= 6 and escaped[LEAD_PHASE_RAD] <= 2, escaped


def test_each_way_of_the_lead_in_turns_the_heading_to_its_phase():
    """``lead_turns_rad``: turned counter-clockwise by the first, the test loop's heading leads
    the gradient by the lead; reversed and turned clockwise by the second, it trails it by the
    lead (the mirror image); both turns in [0, 2 pi)."""
    rng = np.random.default_rng(3)
    for heading, gradient, lead in rng.uniform(-7.0, 7.0, size=(200, 3)):
        ccw, cw = lead_turns_rad(heading, gradient, lead)
        assert 0.0 <= ccw < 2 * math.pi and 0.0 <= cw < 2 * math.pi
        assert math.remainder(heading + ccw - gradient - lead, 2 * math.pi) == pytest.approx(
            0.0, abs=1e-9
        )
        back = heading + math.pi - cw  # reversed, then turned clockwise
        assert math.remainder(back - gradient + lead, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def _lead_ticks(turn, heading, start=(3.0, 1.2)):
    """After the probe with ``turn``: the lead-in's ticks and whether the climb turns clockwise."""
    planner = ReactivePlanner(
        ClimbConfig(
            start_nm=start, heading_rad=heading, controller=CC,
            probe=ProbeConfig(loop_radius_nm=R0), design=True, turn=turn,
        )
    )  # fmt: skip
    planner.advance(DirectStage(_ellipse(), dt_s=CC.dt_s, seed=0), planner.block_ticks)
    cs, cp = planner.cstate, planner.cparams
    ticks = cp[K_LEAD_END] - cs[S_TICKS] if cs[S_PHASE] == PH_LEAD else 0.0
    return ticks, bool(cp[K_CLOCKWISE] > 0)


def test_the_short_turn_takes_the_shorter_lead_in_from_what_the_probe_measured():
    """turn="short" picks, per climb, the way whose lead-in is the shorter: never longer than
    forcing either way (the same seed and noise, so the same probe), and over the first
    headings both ways are chosen."""
    chosen = set()
    for heading in np.arange(12) * (2 * math.pi / 12):
        ccw, _ = _lead_ticks("ccw", heading)
        cw, _ = _lead_ticks("cw", heading)
        short, clockwise = _lead_ticks("short", heading)
        assert short == min(ccw, cw) and (clockwise == (cw < ccw))
        chosen.add(clockwise)
    assert chosen == {True, False}
