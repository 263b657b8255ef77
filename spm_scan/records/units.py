"""The ``units`` attribute of every numeric dataset the project writes: one explicit table.

Every numeric dataset in every file spm-scan writes (scan, track, contour and raster records,
maps, comparison reports, sweep files, batch summaries) carries a ``units`` attribute, looked
up here by the dataset's name (:func:`units_of`); nothing is guessed from the name's spelling.
A name the table does not know gets no attribute (a plug-in stage's own metadata, say), and
``tests/spm_scan/records/test_units.py`` fails for any such dataset in the project's own files,
so a new field needs its entry here.

Spelling: SI symbols as UDUNITS and pint read them (``nm``, ``s``, ``nm/s``, ``rad/s``, ``s/nm``,
``1/nm``, ``nm^2``, ``Hz``), ``px`` for image pixels, ``dB`` for the PSNR, and ``1`` for every
dimensionless number (ratios, rates, factors, scores, counts, 0/1 flags, indices: the CF
conventions' "1").

Derived names are composed, not parsed: a per-method column of a comparison report is a
method (:data:`METHOD_PREFIXES`) before a quantity of the table (``raster_error_nm`` is
``error_nm``'s), and a statistic of a sweep's grid point is a quantity of the table before a
statistic (:data:`STATISTIC_SUFFIXES`: ``error_nm_median_lo`` is ``error_nm``'s).

A height channel that is not a length (a Nanonis ``Frequency_Shift`` image, loaded in Hz,
``metadata["height_is_length"] = False``) is still written to ``z_nm`` and ``image_nm``: their
``units`` then say ``nm`` although the values are in the file's unit, which ``/entry/sample``
records (``z_units_in_file``).
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from spm_scan.base.rows import UNITS as ROW_UNITS

__all__ = [
    "DIMENSIONLESS",
    "METHOD_PREFIXES",
    "STATISTIC_SUFFIXES",
    "UNITS",
    "units_of",
]

DIMENSIONLESS = "1"
"""The ``units`` of a dimensionless number (the CF conventions' spelling)."""

_NM = (
    # positions, sizes, heights
    "origin_nm",
    "pixel_size_nm",
    "image_nm",
    "truth_nm",
    "orbit_radius_nm",
    "climb_orbit_radius_nm",
    "orbit_x_nm",
    "orbit_y_nm",
    "two_radius_x_nm",
    "two_radius_y_nm",
    "quadratic_x_nm",
    "quadratic_y_nm",
    "uncertainty_nm",
    "repeat_nm",
    "noise_uncertainty_nm",
    "bias_nm",
    "settle_drift_nm",
    "big_x_nm",
    "big_y_nm",
    "big_residual_nm",
    "quadratic_se_nm",
    "flatness_nm",
    "level_nm",
    "height_nm",
    "rise_nm",
    "min_prominence_nm",
    "path_to_lock_nm",
    "test_radius_nm",
    "stationary_offset_nm",
    "residual_nm",
    "seed_x_nm",
    "seed_y_nm",
    "truth_x_nm",
    "truth_y_nm",
    "prominence_nm",
    "radius_nm",
    "pos_x_nm",
    "pos_y_nm",
    "pos_se_nm",
    "reacquire_jump_nm",
    "close_radius_nm",
    "max_path_nm",
    # heights and noise
    "noise_nm",
    "noise_loop_nm",
    "z_seed_nm",
    "level_nm",
    "feature_level_nm",
    "level_error_max_nm",
    "level_error_mean_nm",
    "level_error_rms_nm",
    # lengths along a path or a contour
    "path_nm",
    "length_nm",
    "closure_gap_nm",
    "equivalent_diameter_nm",
    "feature_equivalent_diameter_nm",
    "feature_perimeter_nm",
    "path_for_equal_error_nm",
    # errors and bounds
    "error_nm",
    "crb_quadratic_nm",
    "crb_translation_nm",
    "rmse_nm",
    "mae_nm",
    # explore (spm_scan.engine.explore): features, candidates, the survey's design
    "height_nm",
    "saddle_nm",
    "floor_nm",
    "x_measured_nm",
    "y_measured_nm",
    "uncertainty_measured_nm",
    "x0_nm",
    "y0_nm",
    "x1_nm",
    "y1_nm",
    "feature_size_nm",
    "spacing_nm",
    "grid_pixel_nm",
    "min_prominence_nm",
    "survey_path_nm",
    "width_measured_nm",
    "route_nm",
)
_S = (
    "dt_s",
    "estimator_tau_s",
    "tau_s",
    "t_lock_s",
    "est_t_s",
    "event_t_s",
    "loop_period_s",
    "pos_t_s",
    "t_acquired_s",
    "t_lost_s",
    "window_t_s",
    "time_s",
    "seconds",
    "t_seen_s",
    "t_start_s",
    "t_end_s",
    "span_s",
    "feed_forward_from_s",
)
_NM_S = (
    "speed_nm_s",
    "climb_rate_nm_s",
    "centre_gain_nm_s",
    "drift_nm_s",
    "dsdt_noise_nm_s",
    "dsdt_signal_nm_s",
    "drift_vx_nm_s",
    "drift_vy_nm_s",
    "drift_vx_se_nm_s",
    "drift_vy_se_nm_s",
    "vmax_nm_s",
    "vx_nm_s",
    "vy_nm_s",
    "vx_se_nm_s",
    "vy_se_nm_s",
    "window_vx_nm_s",
    "window_vy_nm_s",
    "window_vx_se_nm_s",
    "window_vy_se_nm_s",
    "feed_forward_vx_nm_s",
    "feed_forward_vy_nm_s",
)
_RAD = ("heading_jitter_rad", "slope_direction_rad", "lead_phase_rad", "lead_turn_rad")
_RAD_S = (
    "a_rad_s",
    "k1_rad_s",
    "gain_k1_rad_s",
    "k1_min_rad_s",
    "bandwidth_rad_s",
    "drift_turn_rad_s",
    "drift_turn_se_rad_s",
)
_S_NM = ("b_s_nm", "k2_s_nm", "gain_k2_s_nm", "k2_min_s_nm", "k2_approach_s_nm")
_PER_NM = (
    "curvature_per_nm",
    "curvature_se_per_nm",
    "theorem1_eta_max",
    "eta_per_nm",
    # the probe's second harmonic and the ascent path's turn (spm_scan.control.probe)
    "hessian_d_per_nm",
    "hessian_e_per_nm",
    "hessian_aniso_se_per_nm",
    "path_turn_per_nm",
    "path_turn_se_per_nm",
    "path_curvature_per_nm",
)
_NM2 = ("area_nm2", "feature_area_nm2")
_PX = ("error_px", "shape")
_ONE = (
    # ratios, factors, slopes (nm/nm), scores
    "approach_kappa",
    "orbit_scale",
    "curving_orbit_scale",
    "cross_z_score",
    "uncertainty_coverage",
    "slope",
    "slope_se",
    "slope_designed",
    "known_slope",
    "gain_known_slope",
    "theorem1_sigma_min",
    "theta1",
    "theta2",
    "gain_theta1",
    "gain_theta2",
    "sign",
    "shrink",
    "k1_scale",
    "k2_scale",
    "curvature_z",
    "z_score",
    "path_turn_z",
    "path_turn_side",
    "dsdt_snr_per_tick",
    "lock_z",
    "candidate_fraction",
    "noise_sigmas",
    "error_over_bound",
    "path_ratio",
    "path_ratio_at_equal_error",
    "coverage",
    "ssim",
    "lock_rate",
    "on_target_rate",
    "theorem1_ok_fraction",
    # counts
    "n_committed",
    "samples",
    "dwell_samples",
    "loop_samples",
    "loops",
    "good_loops",
    "lines",
    "losses",
    "reacquisitions",
    "climbs",
    "n_climbs",
    "climbs_planned",
    "points_planned",
    "ticks",
    "resumed",
    "images",
    "images_failed",
    "features",
    "candidates",
    "n_rows",
    "reference_locks",
    "feed_forward_refused",
    # 0/1 flags
    "present",
    "locked",
    "locked_at_end",
    "acquired",
    "lost",
    "good",
    "closed",
    "reached",
    "passed",
    "slope_significant",
    "path_turn_significant",
    "theorem1_ok",
    "nearest_is_target",
    "two_radius_used",
    "big_centre_weight",
    "embedded_node",
    "valid",
    "roi",
    "censored",
    "path_for_equal_error_censored",
    "drift_corrected",
    "corrected",
    "line_consistent",
    "feature_size_given",
    "prominence_given",
    # indices and identifiers
    "seed",
    "row",
    "feature",
    "point",
    "climb",
    "nearest_feature",
    "follow_first_row",
    "loop_first_row",
    "loop_end_row",
    "row_start",
    "row_end",
    "candidate",
    "index",
    "route_order",
    "survey_pass",
    "profile_peaks",
    "reference_feature",
)

UNITS: Mapping[str, str] = MappingProxyType(
    {
        **ROW_UNITS,  # the sample columns: t_s, x_set_nm, ..., dsdt_nm_s
        **dict.fromkeys(_NM, "nm"),
        **dict.fromkeys(_S, "s"),
        **dict.fromkeys(_NM_S, "nm/s"),
        **dict.fromkeys(_RAD, "rad"),
        **dict.fromkeys(_RAD_S, "rad/s"),
        **dict.fromkeys(_S_NM, "s/nm"),
        **dict.fromkeys(_PER_NM, "1/nm"),
        **dict.fromkeys(_NM2, "nm^2"),
        **dict.fromkeys(_PX, "px"),
        **dict.fromkeys(_ONE, DIMENSIONLESS),
        "psnr": "dB",
        # the contour follower's PID gains on the level error (spm_scan.engine.contour)
        "gain_kp": "rad/(s nm)",
        "gain_kd": "rad/nm",
        "gain_ki": "rad/(s^2 nm)",
    }
)
"""Dataset name -> its ``units`` attribute."""

METHOD_PREFIXES: tuple[str, ...] = ("nonraster_", "raster_", "atom_")
"""The methods a comparison report's per-feature columns are named after."""

STATISTIC_SUFFIXES: tuple[str, ...] = ("_median_lo", "_median_hi", "_median", "_p90", "_lo", "_hi")
"""Statistics of a quantity (same units as the quantity), longest first."""


def units_of(name: str) -> str | None:
    """The ``units`` attribute of a dataset called ``name``, or ``None`` if the table lacks it.

    Parameters
    ----------
    name : str
        The dataset's name (the last part of its path).

    Returns
    -------
    str or None
        From :data:`UNITS`: the name itself, else a method's column (:data:`METHOD_PREFIXES`)
        or a statistic (:data:`STATISTIC_SUFFIXES`) of a name in the table.
    """
    found = UNITS.get(name)
    if found is not None:
        return found
    for prefix in METHOD_PREFIXES:
        if name.startswith(prefix) and name[len(prefix) :] in UNITS:
            return UNITS[name[len(prefix) :]]
    for suffix in STATISTIC_SUFFIXES:
        if name.endswith(suffix) and name[: -len(suffix)] in UNITS:
            return UNITS[name[: -len(suffix)]]
    return None
