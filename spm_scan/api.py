"""The Python API: every job of the command line as a call that returns what it wrote.

::

    import spm_scan

    sample = spm_scan.load_sample("pto-particles")          # a bundled image, a file, an array
    run = spm_scan.scan(sample, (9674, 4132), out="climb.h5", noise_nm=0.2)
    run                                                      # Scan(climb.h5: climb success, ...)
    run.lock, run.columns["x_nm"], run.path                  # the estimate, the rows, the record
    m = spm_scan.reconstruct(run, out="map.h5", method="linear")
    again = spm_scan.read_scan("climb.h5")                   # the same rows, from disk
    spm_scan.raster(sample, region_nm=(9300, 3900, 9800, 4400), lines=16, out="raster.h5")
    spm_scan.track(sample, (9674, 4132), drift_nm_s=(0.5, -0.3), duration_s=10, out="t.h5")
    spm_scan.contour(sample, (9674, 4132), fraction=0.5, out="contour.h5")
    spm_scan.sweep(sample, grid={"k2_scale": [0.5, 1, 2]}, seeds_per_point=8, out="sweep.h5")
    spm_scan.compare(sample, out="report.h5", features=1)
    found = spm_scan.explore(sample, out="explore.h5", noise_nm=0.2)   # every feature, no seeds
    found.features["x_nm"], found.features["uncertainty_nm"], found.figure()

One call per subcommand (``scan``, ``replay`` for ``scan --config``, ``raster``, ``track``,
``contour``, ``explore``, ``gains``, ``reconstruct``, ``compare``, ``sweep``, ``inspect``,
``plot``, ``recover``, ``datasets``).  Each call that runs something writes the file the matching
``spm-scan`` subcommand writes (the same configuration, the same rows) and returns it read back
from disk, with its path: what a notebook shows is what is on disk.

**The options are the configuration's fields.**  A call's keyword options are the fields of the
configuration classes its subcommand builds, taken from those classes (:func:`_split`), so a
field added to one is an option here at once: the job's (``ScanJob``, ``RasterJob``,
``TrackJob``, ``ContourJob``, ``SweepConfig``, ``CompareConfig``, ``ReconstructJob``), the
climb's (:class:`~spm_scan.jobs.climb.ClimbSettings`: ``law``, ``speed_nm_s``, ``k1_rad_s``,
``k2_s_nm``, ``orbit_radius_nm``, ``precision_nm``, ...), the simulated instrument's (``plant``,
``noise_nm``: ``--plant``, ``--noise-nm``) and, as one argument, the stage's (``stage=``:
``"direct"``, ``"can"``, a plug-in's name, or a mapping of
:class:`~instruments.factory.StageConfig` fields plus python-can's bus keys; see
:func:`stage_config`).  An unknown option is a :class:`~spm_scan.base.errors.ConfigError` naming
it (with the closest name), never a ``TypeError``.

**Errors are the project's** (:class:`~spm_scan.base.errors.SpmScanError` and its subclasses),
one line naming what was wrong: the paths are checked as the command line checks them
(:func:`spm_scan.base.files.check_paths`), the values by the configuration classes.

**Objects are short.**  ``repr`` of every returned object says what it is, its file and its key
numbers; the arrays are attributes.  Figures are made with matplotlib's object API
(:class:`matplotlib.figure.Figure`, no ``pyplot``): the global backend is left alone, and each
``figure(ax=None)`` draws into the given axes (one panel of your own figure) or a new figure.

A new job is one more function of the same shape as :func:`explore` (its ``ExploreJob`` has
``climb``, ``stage``, ``out`` and ``overwrite`` like ``ScanJob``).

docs/python_api.md has a worked example per job (run by tests/spm_scan/test_api.py).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from spm_scan.base.errors import ConfigError

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from instruments.factory import StageConfig
    from instruments.sim import PlantConfig
    from spm_scan.engine.runner import ScanResult
    from spm_scan.jobs.common import PreparedSample
    from spm_scan.jobs.compare import Comparison
    from spm_scan.jobs.explore import ExploreResult
    from spm_scan.jobs.sweep import SweepResult
    from spm_scan.records.scan import ScanRecord
    from spm_scan.records.sweep import SweepState
    from spm_scan.sample.spec import SampleSpec
    from spm_scan.sample.surface import Surface
    from spm_scan.sample.topography import Topography

__all__ = [
    "PLANT_OPTIONS",
    "Contour",
    "Design",
    "Exploration",
    "Map",
    "Report",
    "Sample",
    "Scan",
    "Sweep",
    "Track",
    "compare",
    "contour",
    "datasets",
    "explore",
    "gains",
    "inspect",
    "load_sample",
    "plot",
    "raster",
    "read_scan",
    "read_sweep",
    "reconstruct",
    "recover",
    "replay",
    "scan",
    "stage_config",
    "sweep",
    "track",
]

PathLike = str | os.PathLike[str]

PLANT_OPTIONS = ("plant", "noise_nm")
"""The simulated instrument's options (``--plant``, ``--noise-nm``): ``plant`` a scanner class
name (``auto``, the default: matched to the image; ``flexure-100um``, ``flexure-10um``,
``tube-1um``, ``realistic``, ``ideal``) or a :class:`~instruments.sim.PlantConfig`;
``noise_nm`` the probe's RMS height noise (default: the plant's)."""

_SET_BY_THE_CALL = frozenset(
    {"sample", "start_nm", "stage", "climb", "plant", "out", "overwrite", "keep_rows"}
)
"""Configuration fields a call fills itself (from its arguments), never options."""


# -- the objects ------------------------------------------------------------------------------
def _n(v: float, unit: str = "nm") -> str:
    return f"{v:.4g} {unit}" if math.isfinite(v) else "n/a"


def _own_figure(ax: Axes | None, width_in: float = 5.6, height_in: float = 4.8) -> Axes:
    """``ax``, or the axes of a new figure (the object API, no pyplot)."""
    if ax is not None:
        return ax
    from spm_scan.reports.style import new_figure

    return new_figure(width_in, height_in).subplots()


@dataclass(frozen=True, repr=False)
class Sample:
    """A topography ready to scan (the file as it is, or prepared as asked).

    Attributes
    ----------
    topography : Topography
        ``height_nm`` (ny, nx), ``pixel_size_nm``, ``origin_nm`` and the reader's metadata.
    spec : SampleSpec
        Where it came from and how it was prepared (what a scan records as its sample).
    surface : Surface or None
        Its continuous surface, what the simulated stage scans (the calls use it: the file is
        read once).
    """

    topography: Topography
    spec: SampleSpec
    surface: Surface | None = field(default=None, compare=False)

    @property
    def height_nm(self) -> np.ndarray:
        """Heights, nm, shape (ny, nx); row 0 at ``y = origin_nm[1]``."""
        return self.topography.height_nm

    @property
    def pixel_size_nm(self) -> float:
        return float(self.topography.pixel_size_nm)

    @property
    def extent_nm(self) -> tuple[float, float, float, float]:
        """``(x0, x1, y0, y1)``, for ``imshow(..., extent=..., origin="lower")``."""
        return self.topography.extent_nm

    @property
    def sha256(self) -> str:
        """The digest of the file's bytes (of an array's float64 bytes), as scans record it."""
        return str(self.topography.metadata.get("sha256", ""))

    def __repr__(self) -> str:
        ny, nx = self.topography.shape
        h = self.height_nm
        steps = len(self.topography.metadata.get("processing", []))
        prepared = f", {steps} preparation step{'s' * (steps != 1)}" if steps else ""
        from spm_scan.sample.spec import IN_MEMORY

        name = self.spec.path
        if name == IN_MEMORY:
            name = str(self.topography.metadata.get("source", name))
        return (
            f"Sample({name!r}: {ny}x{nx} px of {self.pixel_size_nm:.4g} nm, heights "
            f"{float(h.min()):.4g} to {float(h.max()):.4g} nm{prepared}, sha256 "
            f"{self.sha256[:12]})"
        )

    def figure(self, *, ax: Axes | None = None) -> Figure:
        """The image, height in nm, as Gwyddion shows it (row 0 at the top); into ``ax`` when
        given."""
        from spm_scan.reports.plots import sample_figure

        return sample_figure(self.topography, title=str(self.spec.path), ax=ax)


def _planner_kind(record: ScanRecord) -> str:
    """What wrote a record, in a word: climb, raster, serpentine, spiral, track, contour."""
    try:
        name = str(json.loads(record.controller.get("planner", "{}")).get("planner", ""))
    except (TypeError, ValueError, AttributeError):
        name = ""
    if name.startswith(("contour", "feature")):
        return "contour"
    return {"reactive": "climb", "": "scan"}.get(name, name.split(":")[0])


@dataclass(frozen=True, repr=False)
class _Recorded:
    """What every record read back from its file has (a scan's, an exploration's)."""

    path: Path
    record: ScanRecord

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """The rows by column (``t_s``, ``x_nm``, ``y_nm``, ``z_nm``, ...), float64 arrays."""
        return self.record.columns

    @property
    def exit_status(self) -> str | None:
        return self.record.exit_status

    @property
    def reason(self) -> str:
        return self.record.reason

    @property
    def samples(self) -> int:
        """Rows committed."""
        return int(self.record.n_committed)

    @property
    def path_nm(self) -> float:
        """Length of the tip's path, nm."""
        x, y = self.columns["x_nm"], self.columns["y_nm"]
        return float(np.hypot(np.diff(x), np.diff(y)).sum()) if x.size > 1 else 0.0


@dataclass(frozen=True, repr=False)
class Scan(_Recorded):
    """A scan record (``scan``, ``raster``, ``replay``), as read from its file.

    Attributes
    ----------
    path : Path
        The record (HDF5/NeXus).
    record : ScanRecord
        Everything the file holds (:func:`spm_scan.records.scan.read_scan`): ``columns``,
        ``lock``, ``exit_status``, ``reason``, ``config``, ``extras`` (``probe``, ``design``,
        ``track``, ``contour``, ...), the metadata groups.
    result : ScanResult or None
        How the run ended, as the runner saw it (None when read from disk).
    """

    result: ScanResult | None = None

    @property
    def kind(self) -> str:
        """``climb``, ``raster``, ``serpentine``, ``spiral``, ``track`` or ``contour``."""
        return _planner_kind(self.record)

    @property
    def lock(self) -> dict[str, float] | None:
        """The extremum estimate (``x_nm``, ``y_nm``, ``uncertainty_nm``, ...), or None."""
        return self.record.lock

    def _lock_text(self) -> str:
        lock = self.lock
        if lock is None:
            return "no lock"
        u = lock.get("uncertainty_nm", math.nan)
        return f"lock ({lock['x_nm']:.2f}, {lock['y_nm']:.2f}) nm +- {u:.2g} nm"

    def _summary(self) -> str:
        return (
            f"{self.path.name}: {self.kind} {self.exit_status or 'incomplete'}, "
            f"{self._lock_text()}, {self.samples:,} samples, {self.path_nm:,.0f} nm path"
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._summary()})"

    def figure(self, sample: Sample | None = None, *, ax: Axes | None = None) -> Figure:
        """The tip's path (over the sample's image when given), the seed and the lock (and a
        track's centres, a contour's polyline); into ``ax`` when given.  ``spm_scan.plot(path)``
        draws ``spm-scan plot``'s two panels."""
        from spm_scan.reports.plots import path_figure

        ax = _own_figure(ax)
        self._overlay(ax)
        return path_figure(
            self.columns["x_nm"],
            self.columns["y_nm"],
            self.lock,
            sample=sample.topography if sample is not None else None,
            title=f"{self.path.name}: {self.kind} {self.exit_status or 'incomplete'}",
            ax=ax,
        )

    def _overlay(self, ax: Axes) -> None:
        """What a kind of record draws over the path (nothing for a climb)."""


@dataclass(frozen=True, repr=False)
class Track(Scan):
    """A ``track`` record: a drifting feature, locked on and followed (``/entry/track``)."""

    @property
    def track(self) -> dict[str, Any]:
        """``/entry/track``: ``acquired``, ``t_acquired_s``, ``lost``, ``drift_vx_nm_s`` with
        ``drift_vx_se_nm_s`` (and ``vy``, ``turn``), the last window's fit, and per loop
        ``pos_t_s``, ``pos_x_nm``, ``pos_y_nm`` (the centres) and ``vx_nm_s``, ``vy_nm_s``."""
        return dict(self.record.extras.get("track", {}))

    @property
    def drift_nm_s(self) -> tuple[float, float]:
        """The drift velocity measured over the track, nm/s (NaN when never locked)."""
        t = self.track
        return (
            float(t.get("drift_vx_nm_s", math.nan)),
            float(t.get("drift_vy_nm_s", math.nan)),
        )

    def _summary(self) -> str:
        t = self.track
        if not t.get("acquired"):
            what = "never locked"
        else:
            vx, vy = self.drift_nm_s
            sx, sy = t.get("drift_vx_se_nm_s", math.nan), t.get("drift_vy_se_nm_s", math.nan)
            lost = f", lost at t = {t['t_lost_s']:.4g} s" if t.get("lost") else ""
            what = (
                f"locked at t = {t.get('t_acquired_s', math.nan):.4g} s{lost}, drift "
                f"({vx:.4g} +- {sx:.2g}, {vy:.4g} +- {sy:.2g}) nm/s"
            )
        return (
            f"{self.path.name}: track {self.exit_status or 'incomplete'}, {what}, "
            f"{self.samples:,} samples"
        )

    def _overlay(self, ax: Axes) -> None:

        t = self.track
        if np.size(t.get("pos_x_nm", [])):
            ax.plot(t["pos_x_nm"], t["pos_y_nm"], ".-", color="tab:orange", ms=4, lw=0.8,
                    label="tracked centre")  # fmt: skip


@dataclass(frozen=True, repr=False)
class Contour(Scan):
    """A ``contour`` record: an isoline followed and closed (``/entry/contour``)."""

    @property
    def contour(self) -> dict[str, Any]:
        """``/entry/contour``: ``level_nm``, ``closed``, ``length_nm``, ``area_nm2``,
        ``equivalent_diameter_nm``, ``closure_gap_nm``, the level errors, the polyline
        ``x_nm``, ``y_nm``, the feature's measured ``feature_base_nm``, ``feature_peak_nm``."""
        return dict(self.record.extras.get("contour", {}))

    def _summary(self) -> str:
        c = self.contour
        level = float(c.get("level_nm", math.nan))
        if c.get("closed"):
            shape = (
                f"closed at {_n(level)}, length {_n(float(c['length_nm']))}, area "
                f"{_n(float(c['area_nm2']), 'nm^2')}"
            )
        else:
            shape = f"open at {_n(level)} ({c.get('stop', 'no contour')})"
        return (
            f"{self.path.name}: contour {self.exit_status or 'incomplete'}, {shape}, "
            f"{self.samples:,} samples"
        )

    def _overlay(self, ax: Axes) -> None:
        from spm_scan.reports import style

        c = self.contour
        if np.size(c.get("x_nm", [])):
            xs, ys = np.asarray(c["x_nm"]), np.asarray(c["y_nm"])
            if c.get("closed"):
                xs, ys = np.append(xs, xs[0]), np.append(ys, ys[0])
            ax.plot(xs, ys, "--", color=style.LOCK, lw=1.0,
                    label=f"contour at {c.get('level_nm', math.nan):.4g} nm")  # fmt: skip


@dataclass(frozen=True, repr=False)
class Map:
    """A reconstructed map, as read from its file.

    Attributes
    ----------
    path : Path
        The map file (NeXus: ``/entry/map``).
    image_nm : ndarray, shape (ny, nx)
        Heights, nm (NaN where no sample is near).
    valid : ndarray of bool, shape (ny, nx)
        Pixels within ``max_gap_nm`` of a sample.
    x_nm, y_nm : ndarray
        Pixel centres, nm.
    pixel_size_nm : float
    metadata : dict
        What made it (scan, method, pixel, ...).
    """

    path: Path
    image_nm: np.ndarray
    valid: np.ndarray
    x_nm: np.ndarray
    y_nm: np.ndarray
    pixel_size_nm: float
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def coverage(self) -> float:
        """Fraction of valid pixels."""
        return float(self.valid.mean()) if self.valid.size else 0.0

    @property
    def extent_nm(self) -> tuple[float, float, float, float]:
        h = 0.5 * self.pixel_size_nm
        return (
            float(self.x_nm[0]) - h,
            float(self.x_nm[-1]) + h,
            float(self.y_nm[0]) - h,
            float(self.y_nm[-1]) + h,
        )

    def __repr__(self) -> str:
        ny, nx = self.image_nm.shape
        return (
            f"Map({self.path.name}: {self.metadata.get('method', '?')}, {ny}x{nx} px of "
            f"{self.pixel_size_nm:.4g} nm, {100 * self.coverage:.0f}% valid)"
        )

    def figure(self, *, ax: Axes | None = None) -> Figure:
        """The map, pixels without data grey and hatched ("no data"); into ``ax`` when given."""
        from spm_scan.reports.plots import map_figure

        return map_figure(
            self.image_nm,
            self.valid,
            self.extent_nm,
            title=f"{self.path.name}: {100 * self.coverage:.0f}% covered",
            ax=ax,
        )


@dataclass(frozen=True, repr=False)
class Report:
    """A comparison of the climb, atom tracking and the raster on a sample's maxima.

    Attributes
    ----------
    path : Path
        ``report.h5`` (NeXus: ``/summary`` and one entry per feature and method).
    comparison : Comparison
        Every run's rows, estimate, error and bounds (:mod:`spm_scan.jobs.compare`).
    table : dict[str, ndarray]
        One column per quantity, one row per feature (``/summary/features``).
    aggregate : dict[str, float]
        Medians and 90th percentiles (``/summary/aggregate``).
    """

    path: Path
    comparison: Comparison
    table: dict[str, np.ndarray]
    aggregate: dict[str, float]

    def __repr__(self) -> str:
        a = self.aggregate
        n = int(a.get("features", 0))
        errors = ", ".join(
            f"{label} {_n(float(a.get(f'{key}_error_nm_median', math.nan)))}"
            for label, key in (("climb", "nonraster"), ("atom", "atom"), ("raster", "raster"))
        )
        return (
            f"Report({self.path.name}: {n} feature{'s' * (n != 1)}, median error {errors}; "
            f"{int(a.get('locked', 0))} locked)"
        )

    def lines(self) -> list[str]:
        """The table ``spm-scan compare`` prints."""
        from spm_scan.reports.compare import format_table

        return format_table(self.comparison)

    def write_figures(self, out_dir: PathLike) -> list[Path]:
        """Trajectories, reconstructions and error versus path as PNG files; their paths."""
        from spm_scan.reports.compare import write_figures

        return write_figures(self.comparison, Path(out_dir))


@dataclass(frozen=True, repr=False)
class Sweep:
    """A sweep file (``/entry/sweep``), as read from disk: complete, still being written, or
    left by a kill.

    Attributes
    ----------
    path : Path
        The sweep file.
    params : list of str
        The swept parameters (canonical names).
    points : dict[str, ndarray]
        One column per quantity (``lock_rate``, its Wilson interval, ``error_nm_median``, ...,
        and each parameter's value), one row per committed grid point.
    state : SweepState
        Committed points and climbs, planned ones, exit status.
    config : dict
        What the sweep ran (``config_json``).
    result : SweepResult or None
        The run's summary (None when read from disk).
    """

    path: Path
    params: list[str]
    points: dict[str, np.ndarray]
    state: SweepState
    config: dict[str, Any]
    result: SweepResult | None = None

    def climbs(self) -> dict[str, np.ndarray]:
        """Every committed climb's row (start, seed, gains, lock, error, path), read from the
        file now (they can be millions: not kept)."""
        from spm_scan.records.sweep import read_sweep as _read

        return dict(_read(self.path, climbs=True)["climbs"])

    def __repr__(self) -> str:
        st = self.state
        rate = self.points.get("lock_rate", np.empty(0))
        rates = (
            f", lock rate {float(np.nanmin(rate)):.2f} to {float(np.nanmax(rate)):.2f}"
            if np.isfinite(rate).any()
            else ""
        )
        over = ", ".join(self.params) or "no parameter (one point)"
        return (
            f"Sweep({self.path.name}: {st.points_committed} of {st.points_planned} points over "
            f"{over}, {st.climbs_committed:,} climbs, "
            f"{'complete' if st.complete else 'incomplete'}{rates})"
        )

    def lines(self) -> list[str]:
        """The table ``spm-scan sweep`` prints (one line per grid point)."""
        from spm_scan.reports.sweep import format_sweep_table

        return format_sweep_table(self.points, self.params)

    def figure(self) -> Figure | None:
        """Lock rate, error and path over the grid (heat maps or lines; None beyond what one
        figure shows: more than 6 combinations of the parameters beyond the first two)."""
        from spm_scan.records.sweep import read_sweep as _read
        from spm_scan.reports.sweep import sweep_plot

        return sweep_plot(_read(self.path, climbs=not self.params), title=self.path.name)


@dataclass(frozen=True, repr=False)
class Exploration(_Recorded):
    """An ``explore`` record, as read from its file: every feature found in the region.

    Attributes
    ----------
    path : Path
        The record (HDF5/NeXus): every sample, ``/entry/features``, ``/entry/explore/...``.
    record : ScanRecord
        Everything the file holds (:func:`spm_scan.records.scan.read_scan`).
    result : ExploreResult or None
        How the run ended, as the job saw it (None when read from disk).
    """

    result: ExploreResult | None = None

    @property
    def features(self) -> dict[str, np.ndarray]:
        """One array per column of ``/entry/features`` (``x_nm``, ``y_nm``, ``uncertainty_nm``,
        ``prominence_nm``, ``height_nm``, ``lock_z``, ``t_s``, ``row_start``, ...), one entry per
        feature; positions at the run's start (drift-corrected)."""
        table = self.record.extras.get("features", {})
        return {k: np.asarray(v) for k, v in table.items() if k != "n_rows"}

    @property
    def explore(self) -> dict[str, Any]:
        """``/entry/explore``: ``design``, ``candidates``, ``climbs`` (dropped ones with the
        reason), ``segments``, ``reference``, ``drift``, ``map``, ``summary``."""
        return dict(self.record.extras.get("explore", {}))

    def __repr__(self) -> str:
        n = len(self.features.get("x_nm", ()))
        return (
            f"Exploration({self.path.name}: {self.exit_status or 'incomplete'}, {n} feature"
            f"{'' if n == 1 else 's'}, {self.samples:,} samples, "
            f"{self.path_nm:,.0f} nm path)"
        )

    def figure(self, *, ax: Axes | None = None) -> Figure:
        """The survey map, the path, the route and the features; into ``ax`` when given."""
        from spm_scan.reports.explore import explore_figure

        return explore_figure(self.record, title=self.path.name, ax=ax)


@dataclass(frozen=True, repr=False)
class Design:
    """What ``gains`` found: the probe at a seed and the climb designed from it, or Theorem 1's
    bounds over a region and the gains they ask for (no file is written).

    Attributes
    ----------
    report : SeedDesign or GainsReport
        :func:`spm_scan.jobs.gains.design_at_seed` or :func:`spm_scan.jobs.gains.gains_report`.
    """

    report: Any

    def to_dict(self) -> dict[str, Any]:
        """What ``spm-scan gains --json`` prints."""
        return dict(self.report.to_dict())

    def __repr__(self) -> str:
        d = self.to_dict()
        if "design" in d:
            g, p = d["design"], d["probe"]
            return (
                f"Design(seed ({d['seed_nm'][0]:g}, {d['seed_nm'][1]:g}) nm: noise "
                f"{p['noise_nm']:.3g} nm, slope {p['slope']:.3g}; K1 {g['k1_rad_s']:.4g} rad/s, "
                f"K2 {g['k2_s_nm']:.4g} s/nm, orbit {g['orbit_radius_nm']:.4g} nm)"
            )
        fails = len(d.get("violations", []))
        return (
            f"Design(region: sigma {d['sigma']:.3g}, eta {d['eta_per_nm']:.3g} /nm; K1 "
            f"{d['k1_rad_s']:.4g} rad/s, K2 {d['k2_s_nm']:.4g} s/nm; "
            + (f"{fails} assumption(s) fail)" if fails else "Theorem 1 holds)")
        )


# -- options: the fields of the configuration classes -------------------------------------------
def _fields(cls: type) -> frozenset[str]:
    """The fields of a configuration class a user may give (those a call fills excluded)."""
    return frozenset(f.name for f in dataclasses.fields(cls) if f.init) - _SET_BY_THE_CALL


def _close(name: str, known: Iterable[str]) -> str | None:
    """The known option a mistyped one most likely meant (``k1``: ``k1_rad_s``)."""
    known = sorted(known)
    near = [k for k in known if k.startswith(name + "_") or k.endswith("_" + name)]
    near += difflib.get_close_matches(name, known, n=1)
    return near[0] if near else None


def _split(call: str, options: Mapping[str, Any], **groups: Iterable[str]) -> dict[str, dict]:
    """Hand each option to the first group (a configuration class's fields) that takes it.

    Raises
    ------
    ConfigError
        An option no group takes (naming it, the closest option, and every option the call
        takes).
    """
    sets = {g: frozenset(names) for g, names in groups.items()}
    out: dict[str, dict[str, Any]] = {g: {} for g in groups}
    for name, value in options.items():
        group = next((g for g, names in sets.items() if name in names), None)
        if group is None:
            known = sorted(frozenset().union(*sets.values()))
            hint = _close(name, known)
            raise ConfigError(
                f"{call}: unknown option {name!r}"
                + (f" (did you mean {hint!r}?)" if hint else "")
                + f"; it takes {', '.join(known)}"
            )
        out[group][name] = value
    return out


_FLOAT = re.compile(r"^float( \| None)?$")
_NUMBER = re.compile(r"^(float|int)( \| None)?$")


def _make(cls: type, **values: Any) -> Any:
    """``cls(**values)``, as the command line makes it: an integer given for a float field is
    the float (``speed_nm_s=800`` is recorded as ``--speed-nm-s 800`` is, 800.0), and a value
    of the wrong type is a ConfigError naming its field (the classes validate their values by
    name, but a comparison with a string raises TypeError first)."""
    kinds = {f.name: str(f.type) for f in dataclasses.fields(cls)}
    for name, v in values.items():
        if _FLOAT.match(kinds.get(name, "")) and isinstance(v, int) and not isinstance(v, bool):
            values[name] = float(v)
    try:
        return cls(**values)
    except TypeError as exc:
        for name, v in values.items():
            if _NUMBER.match(kinds.get(name, "")) and not isinstance(v, int | float | type(None)):
                raise ConfigError(f"{name}: expected a number, got {v!r}") from None
        raise ConfigError(f"a value of the wrong type ({exc})") from None


def _point(name: str, value: Any) -> tuple[float, float]:
    """``(x_nm, y_nm)``: two finite numbers."""
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected (x_nm, y_nm), got {value!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ConfigError(f"{name}: expected finite numbers, got {value!r}")
    return x, y


def _plant(
    ps: PreparedSample | None, plant: Any = "auto", noise_nm: float | None = None
) -> PlantConfig:
    """The simulated instrument of ``plant`` and ``noise_nm`` (:data:`PLANT_OPTIONS`), as
    ``--plant`` and ``--noise-nm`` make it (``spm_scan.cli.options.plant_config``)."""
    from dataclasses import replace

    from instruments.sim import PlantConfig, scanner_for
    from spm_scan.base.errors import check_positive
    from spm_scan.cli.options import MAX_NOISE_NM

    if isinstance(plant, PlantConfig):
        config = plant
    elif isinstance(plant, str) and plant.strip().lower() == "auto":
        # no image here (an external node carries it): the 100 um class, as on the command line
        config = (
            scanner_for(ps.topography) if ps is not None else PlantConfig.named("flexure-100um")
        )
    else:
        config = PlantConfig.named(plant)
    if noise_nm is None:
        return config
    if check_positive("noise_nm", noise_nm, allow_zero=True) > MAX_NOISE_NM:
        raise ConfigError(f"noise_nm: expected at most {MAX_NOISE_NM:g} nm, got {noise_nm!r}")
    return replace(config, height_noise_nm=float(noise_nm))


def _stage_description(stage: Any) -> Any:
    """The :class:`~spm_scan.cli.transport.StageFile` a ``stage=`` describes in the stage config
    file's terms (a ``.toml`` path or a mapping with the file's keys), else None."""
    from spm_scan.cli.transport import SECTIONS, read_stage_file, stage_document

    if isinstance(stage, os.PathLike) or (isinstance(stage, str) and stage.endswith(".toml")):
        _check_paths(inputs={"stage": stage})
        return read_stage_file(os.fspath(stage))
    if isinstance(stage, Mapping) and set(stage) & {"stage", "options", *SECTIONS}:
        return stage_document(stage, "stage")
    return None


def stage_config(stage: Any, plant: PlantConfig) -> StageConfig:
    """The :class:`~instruments.factory.StageConfig` of a call's ``stage=`` (the command line's
    stage options, as one argument), on the simulated instrument ``plant``.

    ``stage`` is one of

    * None or ``"direct"``: the plant in-process (``--stage direct``, the default);
    * ``"can"`` or an installed plug-in's name (``--stage NAME``), with the defaults;
    * a mapping: ``kind`` and any other :class:`~instruments.factory.StageConfig` field
      (``node_id``, ``embedded_node`` (False: ``--external-node``), ``mode``, ``timeout_s``,
      ``retries``, ``retry_s``, ``can_log``, ``stage_options`` (``--stage-option``, a
      plug-in's), ``node_faults`` (a :class:`~instruments.faults.BusFaults` or its fields),
      ``bus_config`` (``--can-config``)) and python-can's bus keys ``interface``, ``channel``,
      ``bitrate``, ``fd``, ``data_bitrate``, ``timing`` (``--can-interface`` ...).  As on the
      command line, a CAN bus not named comes from python-can's configuration
      (``CAN_INTERFACE``, ``~/.canrc``), else a fresh virtual bus;
    * a :class:`~instruments.factory.StageConfig` (its plant replaced by ``plant``);
    * a stage config file (``--stage-config``: a path ending in ``.toml``, or any
      :class:`os.PathLike`), or its content as a mapping (``{"stage": "can", "node": {"id":
      4}, "driver": {"timeout_s": 2.0}}``: the file's keys, docs/stage_config.md), read and
      checked as the command line reads it (:mod:`spm_scan.cli.transport`).

    Raises
    ------
    ConfigError
        An unknown stage or option, bus options for a stage without a bus, plug-in options for
        ``direct`` or ``can`` (the command line's messages).
    """
    from dataclasses import replace

    from instruments.factory import StageConfig

    if stage is None:
        stage = "direct"
    if isinstance(stage, StageConfig):
        return replace(stage, plant=plant)
    described = _stage_description(stage)
    if described is not None:  # the stage config file's description: the CLI's reader
        from spm_scan.cli.transport import file_settings

        return _make(StageConfig, **file_settings(described), plant=plant)
    if isinstance(stage, str):
        stage = {"kind": stage}
    if not isinstance(stage, Mapping):
        raise ConfigError(
            "stage: expected 'direct', 'can', a plug-in's name, a mapping of StageConfig "
            f"fields or a StageConfig, got {stage!r}"
        )
    from instruments.busconfig import BUS_FLAGS, resolve_bus

    opt = _split("stage", stage, bus=BUS_FLAGS, config=_fields(StageConfig) - {"bus_source"})
    config, bus = opt["config"], opt["bus"]
    kind = config.get("kind", "direct")
    if kind != "can" and (bus or "bus_config" in config):
        name = next(iter(bus), "bus_config")
        raise ConfigError(f"stage: {name}: there is no bus on the {kind} stage (give kind 'can')")
    if config.get("stage_options") and kind in ("direct", "can"):
        raise ConfigError(f"stage_options: the {kind} stage takes none (plug-in stages do)")
    faults = config.get("node_faults")
    if isinstance(faults, Mapping):
        from instruments.faults import BusFaults

        config["node_faults"] = _make(
            BusFaults, **_split("node_faults", faults, f=_fields(BusFaults))["f"]
        )
    if kind == "can":  # the bus as the command line resolves it (instruments.busconfig)
        choice = resolve_bus(bus, config.pop("bus_config", None))
        config.update(
            interface=choice.interface,
            channel=choice.channel,
            bus_config=choice.config,
            bus_source=choice.source,
        )
    return _make(StageConfig, **config, plant=plant)


# -- samples ------------------------------------------------------------------------------------
def _prepared(sample: Any) -> PreparedSample | None:
    """The sample read and prepared once: a loaded :class:`Sample` as it is, an array or a
    topography made one (:func:`load_sample`), a file or a dataset name read here; None: no
    sample (an external stage node carries it)."""
    from spm_scan.jobs.common import PreparedSample, prepare_sample
    from spm_scan.sample.surface import image_surface
    from spm_scan.sample.topography import Topography

    if sample is None:
        return None
    if isinstance(sample, np.ndarray | Topography):
        sample = load_sample(sample)
    if isinstance(sample, Sample):
        surface = sample.surface if sample.surface is not None else image_surface(sample.topography)
        return PreparedSample(spec=sample.spec, topography=sample.topography, surface=surface)
    if not isinstance(sample, str | os.PathLike):
        raise ConfigError(
            "sample: expected a file, a dataset name, a Sample (spm_scan.load_sample), a 2-D "
            f"array or a Topography, got {type(sample).__name__}"
        )
    _check_paths(inputs={"sample": sample})
    return prepare_sample(_sample_spec(sample))


def _spec(ps: PreparedSample | None) -> SampleSpec | None:
    return ps.spec if ps is not None else None


def _sample_spec(source: PathLike, **prepare: Any) -> SampleSpec:
    from spm_scan.sample.levelling import Preprocessing
    from spm_scan.sample.spec import SampleSpec

    opt = _split(
        "load_sample", prepare, spec={"pixel_size_nm", "channel"}, pre=_fields(Preprocessing)
    )
    return SampleSpec(
        path=os.fspath(source),
        pixel_size_nm=opt["spec"].get("pixel_size_nm"),
        channel=opt["spec"].get("channel"),
        preprocessing=_make(Preprocessing, **opt["pre"]),
    )


def load_sample(
    source: PathLike | np.ndarray | Topography,
    *,
    pixel_size_nm: float | None = None,
    origin_nm: tuple[float, float] | None = None,
    channel: str | None = None,
    **preprocessing: Any,
) -> Sample:
    """A sample to scan: a topography file (``.gsf``, ``.gwy``, ``.sxm``, ``.ibw``, ``.npy``,
    ...), a bundled dataset by name (``spm-scan datasets list``: ``"pto-particles"``), a 2-D
    array of heights in nm (with ``pixel_size_nm=`` and optionally ``origin_nm=(x0, y0)``), or
    a :class:`~spm_scan.sample.topography.Topography` (a synthetic sample's, a reader's).

    ``preprocessing``: the fields of :class:`spm_scan.sample.levelling.Preprocessing`
    (``plane``, ``polynomial_order``, ``align_rows``, ``tip_radius_nm``, ``smooth_sigma_px``,
    ``mask_features``); by default none: the file is the sample.

    An array is recorded as what it is: ``source`` "in-memory array", ``format`` "array" and
    the sha256 of its float64 bytes in every record's ``/entry/sample`` (a replay needs a
    file: save it first).
    """
    from spm_scan.sample.levelling import Preprocessing, preprocess
    from spm_scan.sample.spec import IN_MEMORY, SampleSpec, array_topography
    from spm_scan.sample.spec import load_sample as _load
    from spm_scan.sample.surface import image_surface
    from spm_scan.sample.topography import Topography

    if isinstance(source, np.ndarray | Topography):
        if channel is not None:
            raise ConfigError("channel: an array (a Topography) has one channel; leave it out")
        if isinstance(source, np.ndarray):
            if pixel_size_nm is None:
                raise ConfigError("pixel_size_nm: an array has no pixel size; give pixel_size_nm=")
            topo = array_topography(
                source,
                pixel_size_nm=pixel_size_nm,
                origin_nm=(0.0, 0.0) if origin_nm is None else origin_nm,
            )
            path = IN_MEMORY
        else:
            if pixel_size_nm is not None or origin_nm is not None:
                raise ConfigError("pixel_size_nm, origin_nm: a Topography has its own")
            # its file, when it is one as read (a replay reads it again), else in memory
            file = str(source.metadata.get("source", ""))
            as_read = os.path.isfile(file) and not source.metadata.get("processing")
            topo, path = source, file if as_read else IN_MEMORY
        pre = _make(
            Preprocessing, **_split("load_sample", preprocessing, p=_fields(Preprocessing))["p"]
        )
        topo = preprocess(topo, pre)
        spec = SampleSpec(path=path, pixel_size_nm=topo.pixel_size_nm, preprocessing=pre)
        return Sample(topography=topo, spec=spec, surface=image_surface(topo))
    if origin_nm is not None:
        raise ConfigError("origin_nm: a file has its own origin (only an array takes one)")
    _check_paths(inputs={"sample": source})
    spec = _sample_spec(source, pixel_size_nm=pixel_size_nm, channel=channel, **preprocessing)
    topo, surface = _load(spec)
    return Sample(topography=topo, spec=spec, surface=surface)


def datasets() -> list[str]:
    """The bundled datasets' names (``spm-scan datasets list``), each a ``load_sample`` source."""
    from spm_scan.sample.registry import list_datasets

    return [e.name for e in list_datasets()]


# -- the paths, checked as the command line checks them -----------------------------------------
def _check_paths(
    *,
    inputs: Mapping[str, Any] | None = None,
    outputs: Mapping[str, Any] | None = None,
    overwrite: bool = False,
    rewritten: Mapping[str, Any] | None = None,
    folders: Mapping[str, Any] | None = None,
) -> None:
    """:func:`spm_scan.base.files.check_paths` of a call's files, labelled by argument name
    (None values skipped): an existing output needs ``overwrite`` (``rewritten`` ones are
    always replaced: the files a call writes into its own folder), no output is an input, every
    folder exists or can be made."""
    from spm_scan.base.files import Input, Output, check_paths
    from spm_scan.sample.registry import resolve_sample

    ins = [
        Input(resolve_sample(os.fspath(v))[0] if label == "sample" else v, label)
        for label, v in (inputs or {}).items()
        if v is not None
    ]
    outs = [
        Output(v, label, replace=replace)
        for group, replace in ((outputs, overwrite), (rewritten, True))
        for label, v in (group or {}).items()
        if v is not None
    ]
    outs += [Output(v, label, folder=True) for label, v in (folders or {}).items() if v is not None]
    check_paths(outs, ins)


def _outputs(out: PathLike, overwrite: bool, ps: PreparedSample | None, **more: Any) -> dict:
    """``out`` and ``overwrite`` of a job, its paths checked (against the sample's file too)."""
    _check_paths(
        inputs={"sample file": _sample_file(ps)}, outputs={"out": out, **more}, overwrite=overwrite
    )
    return {"out": os.fspath(out), "overwrite": overwrite}


def _sample_file(ps: PreparedSample | None) -> str | None:
    """The file a prepared sample was read from (None: an array, a synthetic topography)."""
    source = ps.topography.metadata.get("source") if ps is not None else None
    return str(source) if source is not None and os.path.isfile(str(source)) else None


# -- the calls ------------------------------------------------------------------------------
def _read(out: PathLike, result: Any = None) -> Scan:
    """A record read back from disk, as the object of its kind (Scan, Track, Contour)."""
    from spm_scan.records.scan import read_scan as _read_record

    path = Path(out)
    record = _read_record(path)
    cls = {"track": Track, "contour": Contour}.get(_planner_kind(record), Scan)
    return cls(path=path, record=record, result=result)


def read_scan(path: PathLike) -> Scan:
    """A scan, raster, track or contour record from disk (:class:`Scan`, :class:`Track`,
    :class:`Contour`): complete, still being written, or left by a crash."""
    return _read(path)


def scan(
    sample: Any,
    start_nm: tuple[float, float],
    *,
    out: PathLike,
    overwrite: bool = False,
    stage: Any = None,
    **options: Any,
) -> Scan:
    """One climb from ``start_nm`` to the extremum, recorded to ``out`` (``spm-scan scan``).

    ``sample``: a :class:`Sample`, a file, a dataset name, an array (with ``load_sample``) or
    None (an external CAN node carries it).  ``options``: the fields of
    :class:`spm_scan.jobs.scan.ScanJob` (``heading_rad``, ``max_path_nm``, ``max_time_s``,
    ``stop_on_lock``, ``seed``), of :class:`spm_scan.jobs.climb.ClimbSettings` (``law``,
    ``speed_nm_s``, ``dt_s``, ``k1_rad_s`` with ``k2_s_nm``, ``orbit_radius_nm``,
    ``estimator_tau_s``, ``refine``, ``precision_nm``, ``strict``, ...) and
    :data:`PLANT_OPTIONS`; ``stage``: :func:`stage_config`.  ``--require-lock``'s test is
    ``run.lock is None``.
    """
    from spm_scan.jobs.climb import ClimbSettings
    from spm_scan.jobs.scan import ScanJob, run_scan_job

    opt = _split(
        "scan", options, plant=PLANT_OPTIONS, climb=_fields(ClimbSettings), job=_fields(ScanJob)
    )
    ps = _prepared(sample)
    job = _make(
        ScanJob,
        sample=_spec(ps),
        start_nm=_point("start_nm", start_nm),
        climb=_make(ClimbSettings, **opt["climb"]),
        stage=stage_config(stage, _plant(ps, **opt["plant"])),
        **_outputs(out, overwrite, ps),
        **opt["job"],
    )
    result, _ = run_scan_job(job, prepared=ps)
    return _read(out, result)


def replay(
    record: PathLike,
    *,
    out: PathLike,
    overwrite: bool = False,
    allow_remote_bus: bool = False,
    **overrides: Any,
) -> Scan:
    """Run a recorded scan again (``spm-scan scan --config``): the same sample (its sha256
    checked), seed, stage and settings, so the same rows bit for bit.  ``overrides``: ``seed``,
    ``max_path_nm``, ``max_time_s``, ``stop_on_lock`` (then it is no longer the recorded run)."""
    from spm_scan.jobs.scan import replay_scan_job, run_scan_job

    opt = _split("replay", overrides, o={"seed", "max_path_nm", "max_time_s", "stop_on_lock"})
    _check_paths(inputs={"record": record}, outputs={"out": out}, overwrite=overwrite)
    job, prepared = replay_scan_job(  # the recorded sample read once, its sha256 checked
        Path(record),
        out=os.fspath(out),
        overwrite=overwrite,
        allow_remote_bus=allow_remote_bus,
        **opt["o"],
    )
    if job.sample is not None:
        from spm_scan.sample.registry import resolve_sample

        sample_file = resolve_sample(job.sample.path)[0]
        _check_paths(
            inputs={"the recorded sample": sample_file}, outputs={"out": out}, overwrite=overwrite
        )
    result, _ = run_scan_job(job, prepared=prepared)
    return _read(out, result)


def raster(
    sample: Any,
    *,
    region_nm: tuple[float, float, float, float],
    lines: int,
    out: PathLike,
    overwrite: bool = False,
    stage: Any = None,
    **options: Any,
) -> Scan:
    """An open-loop baseline over ``region_nm = (x0, y0, x1, y1)`` with ``lines`` lines (a
    spiral: turns), recorded like a climb (``spm-scan raster``).  ``options``: the fields of
    :class:`spm_scan.jobs.raster.RasterJob` (``pattern``: raster, serpentine, spiral;
    ``speed_nm_s``, ``dt_s``, ``seed``) and :data:`PLANT_OPTIONS`."""
    from spm_scan.jobs.raster import RasterJob, run_raster_job

    job_fields = _fields(RasterJob) - {"region_nm", "lines"}  # arguments of the call
    opt = _split("raster", options, plant=PLANT_OPTIONS, job=job_fields)
    ps = _prepared(sample)
    if ps is None:
        raise ConfigError("sample: a raster needs its sample")
    x0, y0, x1, y1 = _region("region_nm", region_nm)
    job = _make(
        RasterJob,
        sample=ps.spec,
        region_nm=(x0, y0, x1, y1),
        lines=lines,
        stage=stage_config(stage, _plant(ps, **opt["plant"])),
        **_outputs(out, overwrite, ps),
        **opt["job"],
    )
    return _read(out, run_raster_job(job, prepared=ps))


def _region(name: str, value: Any) -> tuple[float, float, float, float]:
    try:
        x0, y0, x1, y1 = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected (x0, y0, x1, y1) in nm, got {value!r}") from None
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
        raise ConfigError(f"{name}: expected finite numbers, got {value!r}")
    return x0, y0, x1, y1


def track(
    sample: Any,
    start_nm: tuple[float, float],
    *,
    out: PathLike,
    overwrite: bool = False,
    stage: Any = None,
    **options: Any,
) -> Track:
    """Lock onto a feature of a drifting sample, stay locked and measure the drift
    (``spm-scan track``).  ``options``: the fields of :class:`spm_scan.jobs.track.TrackJob`
    (``drift_nm_s``, ``drift_turn_rad_s``, ``drift_profile``, ``duration_s``, ``vmax_nm_s``,
    ``k1_rad_s`` with ``k2_s_nm``, ``orbit_radius_nm``, ``speed_nm_s``, ``dt_s``,
    ``estimator_tau_s``, ``window_loops``, ``heading_rad``, ``strict``, ``seed``) and
    :data:`PLANT_OPTIONS`."""
    from dataclasses import replace

    from instruments.sim import load_drift_profile
    from spm_scan.jobs.track import TrackJob, run_track_job

    opt = _split("track", options, plant=PLANT_OPTIONS, job=_fields(TrackJob))
    ps = _prepared(sample)
    j = opt["job"]
    _check_paths(inputs={"drift_profile": j.get("drift_profile")})
    j["drift_nm_s"] = _point("drift_nm_s", j.get("drift_nm_s", (0.0, 0.0)))
    profile = j.get("drift_profile")
    plant = replace(  # the stage's plant drifts, as --drift-nm-s makes it
        _plant(ps, **opt["plant"]),
        drift_nm_s=j["drift_nm_s"],
        drift_turn_rad_s=j.get("drift_turn_rad_s", 0.0),
        drift_profile=load_drift_profile(profile) if profile else (),
    )
    job = _make(
        TrackJob,
        sample=_spec(ps),
        start_nm=_point("start_nm", start_nm),
        stage=stage_config(stage, plant),
        **_outputs(out, overwrite, ps),
        **j,
    )
    result, _ = run_track_job(job, prepared=ps)
    return _read(out, result)  # type: ignore[return-value]


def contour(
    sample: Any,
    start_nm: tuple[float, float],
    *,
    out: PathLike,
    overwrite: bool = False,
    stage: Any = None,
    **options: Any,
) -> Contour:
    """Follow the contour at ``level_nm=C``, or climb first and trace the feature at
    ``fraction=F`` of its measured height, until the loop closes (``spm-scan contour``).
    ``options``: the fields of :class:`spm_scan.jobs.contour.ContourJob` (``level_nm`` or
    ``fraction``, ``side`` (+1: the higher ground on the left, ``--higher-side left``),
    ``heading_rad``, ``speed_nm_s``, ``dt_s``, ``estimator_tau_s``, ``eta_per_nm``, ``slope``,
    ``close_radius_nm``, ``max_path_nm``, ``seed``) and :data:`PLANT_OPTIONS`."""
    from spm_scan.jobs.contour import ContourJob, run_contour_job

    opt = _split("contour", options, plant=PLANT_OPTIONS, job=_fields(ContourJob))
    ps = _prepared(sample)
    if ps is None:
        raise ConfigError("sample: contour needs the sample here (truth and gains)")
    job = _make(
        ContourJob,
        sample=ps.spec,
        start_nm=_point("start_nm", start_nm),
        stage=stage_config(stage, _plant(ps, **opt["plant"])),
        **_outputs(out, overwrite, ps),
        **opt["job"],
    )
    rep = run_contour_job(job, prepared=ps)
    return _read(out, rep.scan)  # type: ignore[return-value]


def explore(
    sample: Any,
    *,
    out: PathLike,
    overwrite: bool = False,
    stage: Any = None,
    **options: Any,
) -> Exploration:
    """Every feature of a region, found and located with the instrument alone, recorded to
    ``out`` (``spm-scan explore``; ``out``'s ``.csv`` beside it).

    ``sample``: as for :func:`scan` (None: an external CAN node carries it; then ``region_nm``
    is required).  ``options``: the fields of :class:`spm_scan.jobs.explore.ExploreJob`
    (``region_nm`` ``(x0, y0, x1, y1)``, ``min_prominence_nm``, ``feature_size_nm``,
    ``pattern``, ``relocks``, ``anchor_locks``, ``max_path_nm``, ``max_time_s``, ``seed``), of
    :class:`spm_scan.jobs.climb.ClimbSettings` (``law``: ``ascend`` for maxima, ``descend`` for
    minima, ...) and :data:`PLANT_OPTIONS`; ``stage``: :func:`stage_config`.
    """
    from spm_scan.jobs.climb import ClimbSettings
    from spm_scan.jobs.explore import ExploreJob, run_explore_job
    from spm_scan.records.scan import read_scan as _read_record

    opt = _split(
        "explore",
        options,
        plant=PLANT_OPTIONS,
        job=_fields(ExploreJob),  # before the climb's: min_prominence_nm is the features'
        climb=_fields(ClimbSettings),
    )
    j = opt["job"]
    if j.get("region_nm") is not None:
        j["region_nm"] = _region("region_nm", j["region_nm"])
    ps = _prepared(sample)
    job = _make(
        ExploreJob,
        sample=_spec(ps),
        climb=_make(ClimbSettings, **opt["climb"]),
        stage=stage_config(stage, _plant(ps, **opt["plant"])),
        **_outputs(out, overwrite, ps),
        **j,
    )
    result = run_explore_job(job, prepared=ps)
    path = Path(out)
    return Exploration(path=path, record=_read_record(path), result=result)


def gains(
    sample: Any,
    start_nm: tuple[float, float] | None = None,
    *,
    region_nm: tuple[float, float, float, float] | None = None,
    stage: Any = None,
    **options: Any,
) -> Design:
    """``spm-scan gains``: with ``start_nm``, the probe at the seed on the instrument and the
    climb's design from it (options: :class:`~spm_scan.jobs.climb.ClimbSettings`' fields,
    ``seed`` and :data:`PLANT_OPTIONS`); with ``region_nm``, Theorem 1's bounds over the region
    of the image and the gains they ask for (``speed_nm_s``, ``law``, and ``k1_rad_s`` with
    ``k2_s_nm`` to check given gains).  Nothing is written."""
    from spm_scan.jobs.climb import ClimbSettings
    from spm_scan.jobs.gains import design_at_seed, gains_report

    if (start_nm is None) == (region_nm is None):
        raise ConfigError(
            "gains: give start_nm (the climb's design from the probe there) or region_nm"
        )
    opt = _split("gains", options, plant=PLANT_OPTIONS, climb=_fields(ClimbSettings), job={"seed"})
    settings = _make(ClimbSettings, **opt["climb"])
    ps = _prepared(sample)
    if start_nm is not None:
        return Design(
            design_at_seed(
                ps,
                _point("start_nm", start_nm),
                settings=settings,
                stage=stage_config(stage, _plant(ps, **opt["plant"])),
                seed=opt["job"].get("seed", 0),
            )
        )
    if ps is None:
        raise ConfigError("sample: the region's bounds need the sample")
    x0, y0, x1, y1 = _region("region_nm", region_nm)
    return Design(
        gains_report(
            ps.spec,
            (x0, y0, x1, y1),
            speed_nm_s=settings.speed_nm_s,
            extremum="min" if settings.law == "descend" else "max",
            given=settings.given_gains,
        )
    )


def reconstruct(
    scan: Scan | PathLike,
    *,
    out: PathLike,
    method: str = "linear",
    overwrite: bool = False,
    **options: Any,
) -> Map:
    """Grid a scan's samples into a map written to ``out`` (``spm-scan reconstruct``).

    ``method``: ``nearest``, ``linear`` (the default, as on the command line), ``cubic``,
    ``rbf``, ``biharmonic`` or ``kriging`` (``reconstruction.grid.METHODS``); the map records
    it.  ``options``: the fields of
    :class:`spm_scan.jobs.reconstruct.ReconstructJob` (``pixel_size_nm``, default the samples'
    spacing; ``region_nm``; ``max_gap_nm``; ``gsf``: also a Gwyddion file and its mask).
    """
    from spm_scan.jobs.reconstruct import ReconstructJob, mask_path, run_reconstruct_job
    from spm_scan.records.maps import read_map

    opt = _split("reconstruct", options, job=_fields(ReconstructJob) - {"scan", "method"})
    j = opt["job"]
    source = scan.path if isinstance(scan, Scan) else Path(scan)
    gsf = j.get("gsf")
    more = {"gsf": gsf, "gsf's mask": mask_path(gsf) if gsf is not None else None}
    _check_paths(inputs={"scan": source}, outputs={"out": out, **more}, overwrite=overwrite)
    if j.get("region_nm") is not None:
        j["region_nm"] = _region("region_nm", j["region_nm"])
    if gsf is not None:
        j["gsf"] = os.fspath(gsf)
    run_reconstruct_job(
        _make(
            ReconstructJob,
            scan=os.fspath(source),
            method=method,
            out=os.fspath(out),
            overwrite=overwrite,
            **j,
        )
    )
    return Map(path=Path(out), **read_map(Path(out)))


def compare(
    sample: Any,
    *,
    out: PathLike,
    overwrite: bool = False,
    seeds: Sequence[tuple[float, float]] | PathLike | None = None,
    figures: PathLike | None = None,
    **options: Any,
) -> Report:
    """The climb, atom tracking and the raster on the sample's prominent maxima, written to
    ``out`` (``spm-scan compare``); ``seeds``: the seeds (a list of (x, y) nm, or a CSV/JSON
    file as ``--seeds``; default simulated), ``figures``: a folder for the PNG figures.

    ``options``: the fields of :class:`spm_scan.jobs.compare.CompareConfig` (``features``,
    ``prominence_nm``, ``seed``, ``noise_nm``, ``sweep_lines``, ``reconstruction_method``,
    ``survey_spacing_px``, ...), those of :class:`~spm_scan.jobs.climb.ClimbSettings` and
    ``plant``.
    """
    from spm_scan.jobs.climb import ClimbSettings
    from spm_scan.jobs.compare import CompareConfig, compare_sample, read_seeds
    from spm_scan.reports.compare import FIGURE_NAMES, feature_table, write_figures, write_report

    opt = _split(
        "compare",
        options,
        config=_fields(CompareConfig),
        climb=_fields(ClimbSettings),
        plant={"plant"},
    )
    c = opt["config"]
    ps = _prepared(sample)
    if ps is None:
        raise ConfigError("sample: a comparison needs its sample")
    name = opt["plant"].get("plant", "auto")
    # auto: the scanner matched to the image, resolved by the comparison (as --plant auto)
    auto = isinstance(name, str) and name.strip().lower() == "auto"
    plant = None if auto else _plant(ps, name, c.get("noise_nm"))
    figs = {f"figures' {n}": Path(figures) / n for n in FIGURE_NAMES} if figures else {}
    seed_file = seeds if isinstance(seeds, str | os.PathLike) else None
    _check_paths(
        inputs={"seeds": seed_file, "sample file": _sample_file(ps)},
        outputs={"out": out},
        overwrite=overwrite,
        rewritten=figs,
        folders={"figures": figures},
    )
    if "sweep_lines" in c:
        c["sweep_lines"] = tuple(c["sweep_lines"])
    cfg = _make(CompareConfig, **c, climb=_make(ClimbSettings, **opt["climb"]), plant=plant)
    given: Any = read_seeds(os.fspath(seed_file)) if seed_file is not None else seeds
    points = None if given is None else [_point("seeds", p) for p in given]
    cmp = compare_sample(ps, cfg, seeds=points)
    path = write_report(cmp, Path(out), overwrite=overwrite)
    if figures is not None:
        write_figures(cmp, Path(figures))
    return Report(
        path=path, comparison=cmp, table=feature_table(cmp), aggregate=dict(cmp.aggregate())
    )


def _grid(grid: Any) -> tuple[tuple[str, tuple[float, ...]], ...]:
    """A sweep's grid from ``{name: values}`` (a sequence, or ``--param``'s text: ``"0:1:5"``,
    ``"log:0.01:1:5"``), read by ``--param``'s parser (names, aliases, bounds, messages)."""
    from spm_scan.jobs.sweep import parse_param

    if isinstance(grid, Mapping):
        grid = list(grid.items())
    try:
        items = [(str(name), values) for name, values in grid]
    except (TypeError, ValueError):
        raise ConfigError(
            f"grid: expected {{name: values}}, e.g. {{'k2_scale': [0.5, 1, 2]}}, got {grid!r}"
        ) from None
    out = []
    for name, values in items:
        text = values if isinstance(values, str) else ",".join(repr(float(v)) for v in values)
        out.append(parse_param(f"{name}={text}"))
    return tuple(out)


def sweep(
    sample: Any,
    *,
    out: PathLike,
    grid: Any = (),
    overwrite: bool = False,
    resume: bool = False,
    **options: Any,
) -> Sweep:
    """A gain/noise study (``spm-scan sweep``): at every point of ``grid`` (``{name: values}``:
    ``k1_rad_s``/``k1``, ``k2_s_nm``/``k2``, ``k1_scale``, ``k2_scale``, ``noise_nm``,
    ``speed_nm_s``, ``tau_s``; values a list or ``--param``'s text ``"0:1:5"``), the same
    ``seeds_per_point`` climbs from random seeds near the prominent features.  ``resume``:
    continue the killed sweep in ``out``.  ``options``: the fields of
    :class:`spm_scan.jobs.sweep.SweepConfig` (``seeds_per_point``, ``seed_radius_px``,
    ``features``, ``prominence_nm``, ``kind``, ``noise_nm``, ``max_path_nm``, ``batch_size``,
    ``seed``), :class:`~spm_scan.jobs.climb.ClimbSettings`' and ``plant``."""
    from spm_scan.jobs.climb import ClimbSettings
    from spm_scan.jobs.sweep import SweepConfig, run_sweep

    opt = _split(
        "sweep",
        options,
        config=_fields(SweepConfig) - {"grid"},
        climb=_fields(ClimbSettings),
        plant={"plant"},
    )
    if resume and overwrite:
        raise ConfigError("resume continues the file, overwrite replaces it: give one")
    ps = _prepared(sample)
    if ps is None:
        raise ConfigError("sample: a sweep needs its sample")
    _outputs(out, overwrite or resume, ps)
    cfg = _make(
        SweepConfig,
        grid=_grid(grid),
        climb=_make(ClimbSettings, **opt["climb"]),
        plant=_plant(ps, opt["plant"].get("plant", "auto")),
        **opt["config"],
    )
    result = run_sweep(ps, cfg, os.fspath(out), overwrite=overwrite, resume=resume)
    return read_sweep(out, result)


def read_sweep(path: PathLike, result: SweepResult | None = None) -> Sweep:
    """A sweep file from disk (complete, being written, or left by a kill)."""
    from spm_scan.records.sweep import read_sweep as _read_sweep

    d = _read_sweep(path, climbs=False)
    return Sweep(
        path=Path(path),
        params=list(d["params"]),
        points=dict(d["points"]),
        state=d["state"],
        config=json.loads(d["config_json"]) if d.get("config_json") else {},
        result=result,
    )


def inspect(path: PathLike) -> dict[str, Any]:
    """What any file spm-scan wrote is and holds (``spm-scan inspect --json``): ``kind``, a
    record's state and rows, a map's pixels, a report's results."""
    from spm_scan.reports.files import identify

    _check_paths(inputs={"file": path})
    kind = identify(path)
    d = kind.describe(Path(path))
    d["file"] = os.fspath(path)
    return {k: v for k, v in d.items() if k != "writer_says"}


def plot(path: PathLike, *, out: PathLike | None = None) -> Figure:
    """``spm-scan plot``'s figure of any file spm-scan wrote (the right picture for each kind);
    ``out``: also write it as a PNG."""
    from spm_scan.reports.files import identify

    _check_paths(inputs={"file": path}, rewritten={"out": out})
    fig = identify(path).figure(Path(path))
    if out is not None:
        fig.savefig(os.fspath(out), dpi=110)
    return fig


def recover(path: PathLike) -> dict[str, Any]:
    """Make a crashed scan record or sweep openable without SWMR (``spm-scan recover``, like
    ``h5clear --status``); what it did and the file's state."""
    from spm_scan.records.recovery import recover_scan
    from spm_scan.records.sweep import is_sweep_file, recover_sweep

    _check_paths(inputs={"file": path})
    r: Any = recover_sweep(path) if is_sweep_file(path) else recover_scan(path)
    state = r.state if hasattr(r, "state") else r.record
    return {
        "cleared": bool(r.cleared),
        "flags_before": int(r.flags_before),
        "eoa_before": int(r.eoa_before),
        "eoa_after": int(r.eoa_after),
        "complete": bool(state.complete),
    }
