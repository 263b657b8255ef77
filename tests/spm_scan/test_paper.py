"""The paper's claims, measured: each test can fail if the law or the engine is wrong."""

from __future__ import annotations

from spm_scan.paper import claim_corollary1, claim_corollary2, claim_theorem1, figure3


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
