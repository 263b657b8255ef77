"""What ``explore`` is asked to do and the instrument it does it with: :class:`ExploreConfig`."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.control.survey import SPACING_PER_SIZE
from spm_scan.engine.survey import SURVEY_PATTERNS, check_region

__all__ = ["CLIMB_BUDGET_PX", "SUMMIT_PER_SIZE", "WAY_PER_SIZE", "ExploreConfig"]

#: a climb from a candidate may spend this many scan pixels of path (the robustness
#: benchmark's budget: every right lock there took less, the lattices' up to 286 px)
CLIMB_BUDGET_PX = 400.0
#: a new top is circled at this many D before it is a feature (a summit or a shoulder?)
SUMMIT_PER_SIZE = 0.75
#: the anchor's locks before the survey by default (``anchor_locks``: docs/explore.md, "The
#: anchor"): three on one line tell a drift from a lock that ended on a neighbour.  It finds
#: the features of long surveys on a drifting instrument (the crowded field at 5 nm/px and
#: 0.5 nm/s: recall 0 -> 0.98-1.00), and costs 0.01-0.02 of a raster's path where nothing
#: drifts (its drift fed forward only once a later re-lock confirms it: without that, on two
#: gratings without drift, a drift its locks read from their biases cost 15-25 % of the
#: pillars at one seed in two); 0: none, the first feature is the reference
ANCHOR_LOCKS = 3
#: a new top's saddle is measured on the map's way to higher ground when that way is at most
#: this many D long (the way from a strand's bump along the strand; not across a field)
WAY_PER_SIZE = 12.0


@dataclass(frozen=True, kw_only=True)
class ExploreConfig:
    """What ``explore`` is asked to do and the instrument it does it with.

    Attributes
    ----------
    region_nm : (float, float, float, float)
        ``(x0, y0, x1, y1)`` to explore, nm (inside the sample).
    extremum : str
        ``max`` (ascend) or ``min`` (descend).
    pixel_size_nm : float
        The scan's resolution (the climbing orbit is one pixel by default), nm.
    dt_s : float
        Control period, s.
    climb_speed_nm_s, climb_orbit_nm : float
        The climbs' tip speed and climbing orbit ``r0`` (the job's climb settings).
    min_prominence_nm : float or None
        ``H``: the least prominence of a feature (None: from the survey's height range).
    feature_size_nm : float or None
        ``D``: the smallest feature diameter (at half its prominence) looked for (None: from
        the region, :func:`spm_scan.control.survey.default_feature_size_nm`).
    pattern : str
        Survey pattern (:data:`spm_scan.engine.survey.SURVEY_PATTERNS`).
    spacing_per_size : float
        Survey line spacing over ``D``.
    grid_method : str
        How the survey is gridded for candidates (:data:`reconstruction.grid.METHODS`).
    climb_budget_nm : float or None
        Path one climb may spend (None: ``CLIMB_BUDGET_PX`` pixels).
    relocks : int
        Re-locks of the reference spread over the climbing (one more at the end).
    anchor_locks : int
        Locks in a row of the top the climb from the start finds (the anchor), before the
        survey: the drift measured on them (three on one line at least, and significant) is
        fed forward to every path (the survey, travels, circles: the region is the sample's at
        t = 0) once a later re-lock confirms it, and the anchor is the reference (default
        ``ANCHOR_LOCKS``, 3); 0: no anchor, the first feature is the reference and no drift is
        fed forward.
    merge_sigmas : float
        Two locks within ``merge_sigmas`` times the larger uncertainty (or ``r0``) are one
        extremum.
    summit_per_size : float
        A new top is circled at this many ``D`` (at least two orbits ``r0``) before it is a
        feature, to tell a summit from a shoulder of higher ground (0: not; an ablation).
    way_per_size : float
        When the circle finds no higher ground, the map's way from the top over its key
        saddle to higher ground is walked and its lowest reading bounds the top's prominence,
        if that way is at most this many ``D`` long (0: not; an ablation).
    max_path_nm : float or None
        Path budget of the whole run (None: none beyond the runner's).
    stage_f0_hz, z_bandwidth_hz : float
        The stage's resonance and z bandwidth, where known (the survey's speed respects them).
    seed : int
        Seed of what is random in the design (the µ-path layout, the kriging fit's subsample).
    """

    region_nm: tuple[float, float, float, float]
    extremum: str = "max"
    pixel_size_nm: float
    dt_s: float
    climb_speed_nm_s: float
    climb_orbit_nm: float
    min_prominence_nm: float | None = None
    feature_size_nm: float | None = None
    pattern: str = "serpentine"
    spacing_per_size: float = SPACING_PER_SIZE
    grid_method: str = "kriging"
    climb_budget_nm: float | None = None
    relocks: int = 2
    anchor_locks: int = ANCHOR_LOCKS
    merge_sigmas: float = 5.0
    summit_per_size: float = SUMMIT_PER_SIZE
    way_per_size: float = WAY_PER_SIZE
    max_path_nm: float | None = None
    stage_f0_hz: float = math.inf
    z_bandwidth_hz: float = math.inf
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "region_nm", check_region(self.region_nm))
        if self.extremum not in ("max", "min"):
            raise ConfigError(f"extremum: expected 'max' or 'min', got {self.extremum!r}")
        for name in ("pixel_size_nm", "dt_s", "climb_speed_nm_s", "climb_orbit_nm"):
            check_positive(name, getattr(self, name))
        for name in ("min_prominence_nm", "feature_size_nm", "climb_budget_nm", "max_path_nm"):
            if getattr(self, name) is not None:
                check_positive(name, getattr(self, name))
        if self.pattern not in SURVEY_PATTERNS:
            raise ConfigError(
                f"pattern: expected one of {', '.join(SURVEY_PATTERNS)}, got {self.pattern!r}"
            )
        check_positive("spacing_per_size", self.spacing_per_size)
        check_positive("merge_sigmas", self.merge_sigmas)
        check_positive("summit_per_size", self.summit_per_size, allow_zero=True)
        check_positive("way_per_size", self.way_per_size, allow_zero=True)
        if isinstance(self.relocks, bool) or not isinstance(self.relocks, int):
            raise ConfigError(f"relocks: expected an integer >= 0, got {self.relocks!r}")
        if not 0 <= self.relocks <= 1000:
            raise ConfigError(f"relocks: expected an integer in [0, 1000], got {self.relocks}")
        a = self.anchor_locks
        if isinstance(a, bool) or not isinstance(a, int) or not (a == 0 or 2 <= a <= 20):
            raise ConfigError(f"anchor_locks: expected 0 or an integer in [2, 20], got {a!r}")

    @property
    def start_nm(self) -> tuple[float, float]:
        """Where the probe measures: inside the region's lower-left corner by two orbit radii
        (the test loop turns left of +x, into the region)."""
        x0, y0, x1, y1 = self.region_nm
        m = 2.0 * self.climb_orbit_nm
        return (min(x0 + m, 0.5 * (x0 + x1)), min(y0 + 0.5 * m, 0.5 * (y0 + y1)))

    @property
    def budget_nm(self) -> float:
        return (
            self.climb_budget_nm
            if self.climb_budget_nm is not None
            else CLIMB_BUDGET_PX * self.pixel_size_nm
        )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["region_nm"] = list(self.region_nm)
        return d
