"""The tables an ``explore`` run fills as it goes, and the rows it writes into them.

:class:`~spm_scan.engine.explore.ExplorePlanner` declares :data:`TABLES` (its
:class:`~spm_scan.engine.events.HasTables` face); its events carry their rows to the record
(:mod:`spm_scan.engine.events`, "Tables"), which commits each at once.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from spm_scan.control.survey import SurveyDesign
from spm_scan.engine.events import TableSpec

__all__ = ["CLIMB_KEYS", "DESIGN_KEYS", "FEATURE_COLUMNS", "TABLES", "design_row"]

FEATURE_COLUMNS: TableSpec = (
    ("x_nm", "f"),
    ("y_nm", "f"),
    ("uncertainty_nm", "f"),
    ("height_nm", "f"),
    ("prominence_nm", "f"),
    ("saddle_nm", "f"),
    ("curvature_per_nm", "f"),
    ("lock_z", "f"),
    ("t_s", "f"),
    ("row_start", "i"),
    ("row_end", "i"),
    ("candidate", "i"),
    ("climbs", "i"),
    ("x_measured_nm", "f"),
    ("y_measured_nm", "f"),
    ("uncertainty_measured_nm", "f"),
    ("drift_corrected", "i"),
)
"""``/entry/features``: one row per feature, written the moment it is accepted.  ``x_nm,
y_nm`` are the position at the run's start once the run ends (``drift_corrected`` 1; before
that, and without a measured drift, the lock's own, also in ``x_measured_nm``, measured at
``t_s``); ``uncertainty_nm`` the lock's (plus the drift correction's); ``height_nm`` the top's
height from the climb's samples, ``prominence_nm`` its height above the key saddle the survey
map gives it (``saddle_nm``), or less where a way to higher ground was walked (the summit
circle's, or the map's) and its lowest reading bounds it; ``curvature_per_nm`` and ``lock_z`` the lock test's;
``row_start``/``row_end`` the climb's rows in ``/entry/samples``; ``candidate`` the survey
candidate it was climbed from; ``climbs`` how many climbs (merged ones and re-locks included)
ended on it."""

TABLES: Mapping[str, TableSpec] = {
    "features": FEATURE_COLUMNS,
    "explore/design": (
        ("survey_pass", "i"),
        ("pattern", "s16"),
        ("x0_nm", "f"),
        ("y0_nm", "f"),
        ("x1_nm", "f"),
        ("y1_nm", "f"),
        ("feature_size_nm", "f"),
        ("feature_size_given", "i"),
        ("spacing_nm", "f"),
        ("speed_nm_s", "f"),
        ("speed_limited_by", "s16"),
        ("grid_pixel_nm", "f"),
        ("min_prominence_nm", "f"),
        ("prominence_given", "i"),
        ("candidate_fraction", "f"),
        ("noise_sigmas", "f"),
        ("noise_nm", "f"),
        ("slope", "f"),
        ("dt_s", "f"),
        ("survey_path_nm", "f"),
        ("width_measured_nm", "f"),
        ("profile_peaks", "i"),
        ("notes", "s1024"),
    ),
    "explore/candidates": (
        ("x_nm", "f"),
        ("y_nm", "f"),
        ("height_nm", "f"),
        ("prominence_nm", "f"),
        ("saddle_nm", "f"),
        ("floor_nm", "f"),
        ("t_seen_s", "f"),
        ("route_order", "i"),
    ),
    "explore/climbs": (
        ("kind", "s8"),
        ("candidate", "i"),
        ("feature", "i"),
        ("outcome", "s16"),
        ("reason", "s200"),
        ("row_start", "i"),
        ("row_end", "i"),
        ("t_s", "f"),
        ("x_nm", "f"),
        ("y_nm", "f"),
        ("uncertainty_nm", "f"),
        ("height_nm", "f"),
        ("prominence_nm", "f"),
        ("lock_z", "f"),
        ("path_nm", "f"),
    ),
    "explore/segments": (
        ("kind", "s8"),
        ("index", "i"),
        ("row_start", "i"),
        ("row_end", "i"),
        ("t_start_s", "f"),
        ("t_end_s", "f"),
        ("path_nm", "f"),
    ),
    "explore/reference": (
        ("t_s", "f"),
        ("x_nm", "f"),
        ("y_nm", "f"),
        ("uncertainty_nm", "f"),
        ("repeat_nm", "f"),
        ("climb", "i"),
    ),
}
"""The tables an explore run fills as it goes (:mod:`spm_scan.engine.events`, "Tables"): the
design after the probe (one row per survey pass: the in-fill's, when the first pass measured
smaller features than it was designed for, after it; ``width_measured_nm`` and
``profile_peaks`` what a pass's line profiles measured, NaN and 0 when it measured nothing),
the candidates (with their place on the route) after the survey, one row per segment (a
``summit`` segment: the circle round a new top, and the way to higher ground when it found
some, or else the map's way to higher ground when it is walked), per climb (dropped ones
with the reason), per feature, per lock of the reference (its uncertainty, and
``repeat_nm``, the share of it that differs from one lock of the top to the next:
:attr:`spm_scan.engine.lock.LockResult.repeat_uncertainty_nm`)."""

DESIGN_KEYS = (
    "pattern",
    "feature_size_nm",
    "spacing_nm",
    "speed_nm_s",
    "speed_limited_by",
    "grid_pixel_nm",
    "min_prominence_nm",
    "candidate_fraction",
    "noise_sigmas",
    "noise_nm",
    "slope",
    "dt_s",
)
"""The design's keys taken as they are from :class:`~spm_scan.control.survey.SurveyDesign`."""

#: the keys of one ``explore/climbs`` row taken from a climb's lock summary (the outcome and
#: the reason are the planner's verdict)
CLIMB_KEYS = (
    "kind",
    "candidate",
    "feature",
    "row_start",
    "row_end",
    "t_s",
    "x_nm",
    "y_nm",
    "uncertainty_nm",
    "height_nm",
    "prominence_nm",
    "lock_z",
    "path_nm",
)


def design_row(
    design: SurveyDesign, *, prominence_given: bool, survey_path_nm: float, survey_pass: int = 0
) -> dict[str, Any]:
    """The ``explore/design`` row of a survey pass's design (the first written once the probe
    is done, the in-fill's once the first pass has measured the feature size).

    Parameters
    ----------
    design : SurveyDesign
        The pass's design.
    survey_pass : int
        0 for the first pass, 1 for the in-fill.
    prominence_given : bool
        ``H`` was asked for (not taken from the survey's height range).
    survey_path_nm : float
        The survey path's length, nm.
    """
    x0, y0, x1, y1 = design.region_nm
    return {
        "survey_pass": survey_pass,
        **{k: getattr(design, k) for k in DESIGN_KEYS},
        "x0_nm": x0,
        "y0_nm": y0,
        "x1_nm": x1,
        "y1_nm": y1,
        "feature_size_given": int(design.feature_size_given),
        "prominence_given": int(prominence_given),
        "survey_path_nm": survey_path_nm,
        "width_measured_nm": float("nan"),
        "profile_peaks": 0,
        "notes": "; ".join(design.notes),
    }
