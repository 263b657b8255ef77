"""The paper's claims, measured: each test can fail if the law or the engine is wrong."""

from __future__ import annotations

import numpy as np

from spm_scan.studies.paper import (
    FIG_GAINS,
    claim_beyond_vmax,
    claim_corollary1,
    claim_corollary2,
    claim_proposition1,
    claim_theorem1,
    figure3,
    figures5to7,
    pursue,
)


def test_corollary1_orbit_radius_within_2_percent_all_headings():
    row = claim_corollary1(quick=False)
    assert row["holds"], row


def test_theorem1_reaches_omega_m_from_16_headings():
    row = claim_theorem1(quick=False)
    assert row["holds"], row
    assert "16/16 reach" in row["measured"]


def test_corollary2_climb_rate_decreasing_in_k2():
    row = claim_corollary2(quick=False)
    assert row["holds"], row


def test_figure3_is_written(tmp_path):
    p = figure3(tmp_path)
    assert p.stat().st_size > 20_000


def test_proposition1_reaches_omega_m_for_every_source_slower_than_vmax():
    row = claim_proposition1(quick=False)
    assert row["holds"], row
    assert "24/24 reach" in row["measured"]


def test_beyond_vmax_is_measured_and_a_source_faster_than_the_tip_escapes():
    row = claim_beyond_vmax(quick=False)
    assert row["holds"], row


def test_fig6_distance_settles_near_the_orbit_of_k1_theta1():
    rows, tgt = pursue(
        FIG_GAINS, target_speed=0.4, start=(6.0, -4.0), heading=np.pi, duration_s=40.0
    )
    r = np.hypot(rows[:, 3] - tgt[:, 0], rows[:, 4] - tgt[:, 1])
    late = r[rows[:, 0] > 25.0]
    assert late.max() < 1.0 and late.min() > 0.1  # orbiting the moving target, V/(K1 Th1) = 0.44


def test_figures5to7_are_written(tmp_path):
    for p in figures5to7(tmp_path):
        assert p.stat().st_size > 20_000
