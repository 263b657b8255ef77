"""The Python API: the pipeline of the command line as five calls that return plain objects.

::

    import spm_scan

    sample = spm_scan.load_sample("pto-particles")         # a bundled image, or any file
    run = spm_scan.scan(sample, start_nm=(5100, 4500), out="climb.h5")
    run.lock, run.columns["x_nm"], run.path                 # the estimate, the rows, the record
    m = spm_scan.reconstruct(run, out="map.h5")             # m.image_nm, m.valid, m.path
    again = spm_scan.read_scan("climb.h5")                  # the same rows, from disk
    report = spm_scan.compare(sample, out="report.h5", features=1)
    found = spm_scan.explore(sample, out="explore.h5")      # every feature, no seeds
    found.features["x_nm"], found.features["uncertainty_nm"], found.figure()

Every call that runs something writes the file the matching ``spm-scan`` subcommand writes
and returns the arrays read back from it, with the file's path: what a notebook shows is what
is on disk.  Errors are the project's (:class:`~spm_scan.base.errors.SpmScanError` and its
subclasses: one line naming what was wrong).  Figures are made with matplotlib's object API
(:class:`matplotlib.figure.Figure`, no ``pyplot``): the global backend is left alone, and a
notebook shows a returned figure with ``display(fig)`` (or save it with ``fig.savefig``).

docs/python_api.md has a worked example (run by tests/spm_scan/test_api.py).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from spm_scan.engine.runner import ScanResult
    from spm_scan.jobs.common import PreparedSample
    from spm_scan.jobs.compare import Comparison
    from spm_scan.jobs.explore import ExploreResult
    from spm_scan.records.scan import ScanRecord
    from spm_scan.sample.spec import SampleSpec
    from spm_scan.sample.surface import Surface
    from spm_scan.sample.topography import Topography

__all__ = [
    "Exploration",
    "Map",
    "Report",
    "Sample",
    "Scan",
    "compare",
    "explore",
    "load_sample",
    "read_scan",
    "reconstruct",
    "scan",
]

PathLike = str | os.PathLike[str]


# -- the objects ----------------------------------------------------------------------------
@dataclass(frozen=True)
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
    surface: Surface | None = field(default=None, repr=False, compare=False)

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

    def figure(self) -> Figure:
        """The image, height in nm, as Gwyddion shows it (row 0 at the top)."""
        from spm_scan.reports.plots import sample_figure

        return sample_figure(self.topography, title=str(self.spec.path))


@dataclass(frozen=True)
class Scan:
    """A scan record, as read from its file.

    Attributes
    ----------
    path : Path
        The record (HDF5/NeXus).
    record : ScanRecord
        Everything the file holds (:func:`spm_scan.records.scan.read_scan`): ``columns``,
        ``lock``, ``exit_status``, ``reason``, ``config``, the metadata groups.
    result : ScanResult or None
        How the run ended, as the runner saw it (None when read from disk).
    """

    path: Path
    record: ScanRecord
    result: ScanResult | None = None

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """The rows by column (``t_s``, ``x_nm``, ``y_nm``, ``z_nm``, ...), float64 arrays."""
        return self.record.columns

    @property
    def lock(self) -> dict[str, float] | None:
        """The extremum estimate (``x_nm``, ``y_nm``, ``uncertainty_nm``, ...), or None."""
        return self.record.lock

    @property
    def exit_status(self) -> str | None:
        return self.record.exit_status

    @property
    def reason(self) -> str:
        return self.record.reason

    @property
    def path_nm(self) -> float:
        """Length of the tip's path, nm."""
        x, y = self.columns["x_nm"], self.columns["y_nm"]
        return float(np.hypot(np.diff(x), np.diff(y)).sum()) if x.size > 1 else 0.0

    def figure(self, sample: Sample | None = None) -> Figure:
        """The tip's path (over the sample's image when given), the seed and the lock."""
        from spm_scan.reports.plots import path_figure

        return path_figure(
            self.columns["x_nm"],
            self.columns["y_nm"],
            self.lock,
            sample=sample.topography if sample is not None else None,
            title=f"{self.path.name}: {self.exit_status}",
        )


@dataclass(frozen=True)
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

    def figure(self) -> Figure:
        """The map, pixels without data grey and hatched ("no data")."""
        from spm_scan.reports.plots import map_figure

        return map_figure(
            self.image_nm,
            self.valid,
            self.extent_nm,
            title=f"{self.path.name}: {100 * self.coverage:.0f}% covered",
        )


@dataclass(frozen=True)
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

    def lines(self) -> list[str]:
        """The table ``spm-scan compare`` prints."""
        from spm_scan.reports.compare import format_table

        return format_table(self.comparison)

    def write_figures(self, out_dir: PathLike) -> list[Path]:
        """Trajectories, reconstructions and error versus path as PNG files; their paths."""
        from spm_scan.reports.compare import write_figures

        return write_figures(self.comparison, Path(out_dir))


@dataclass(frozen=True)
class Exploration:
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

    path: Path
    record: ScanRecord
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

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """Every sample of the run (survey, travel, climbs), by column."""
        return self.record.columns

    @property
    def exit_status(self) -> str | None:
        return self.record.exit_status

    @property
    def reason(self) -> str:
        return self.record.reason

    def figure(self) -> Figure:
        """The survey map, the path, the route and the features."""
        from spm_scan.reports.explore import explore_figure

        return explore_figure(self.record, title=self.path.name)


# -- the calls ------------------------------------------------------------------------------
def _prepared(sample: Sample | PathLike) -> PreparedSample:
    """The sample read and prepared once: a loaded :class:`Sample` as it is, a path read here."""
    from spm_scan.jobs.common import PreparedSample, prepare_sample

    if isinstance(sample, Sample) and sample.surface is not None:
        return PreparedSample(
            spec=sample.spec, topography=sample.topography, surface=sample.surface
        )
    return prepare_sample(_sample_spec(sample))


def _sample_spec(sample: Sample | PathLike, **prepare: Any) -> SampleSpec:
    from spm_scan.sample.levelling import Preprocessing
    from spm_scan.sample.spec import SampleSpec

    if isinstance(sample, Sample):
        if prepare:
            raise TypeError("give the preparation to load_sample, not with a loaded Sample")
        return sample.spec
    pixel_size_nm = prepare.pop("pixel_size_nm", None)
    channel = prepare.pop("channel", None)
    return SampleSpec(
        path=os.fspath(sample),
        pixel_size_nm=pixel_size_nm,
        channel=channel,
        preprocessing=Preprocessing(**prepare),
    )


def load_sample(
    source: PathLike,
    *,
    pixel_size_nm: float | None = None,
    channel: str | None = None,
    **preprocessing: Any,
) -> Sample:
    """Read a topography file (``.gsf``, ``.gwy``, ``.sxm``, ``.ibw``, ``.npy``, ...) or a bundled
    dataset by name (``spm-scan datasets list``).

    ``preprocessing``: the fields of :class:`spm_scan.sample.levelling.Preprocessing`
    (``plane``, ``polynomial_order``, ``align_rows``, ``tip_radius_nm``, ``smooth_sigma_px``,
    ``mask_features``); by default none: the file is the sample.
    """
    from spm_scan.sample.spec import load_sample as _load

    spec = _sample_spec(source, pixel_size_nm=pixel_size_nm, channel=channel, **preprocessing)
    topo, surface = _load(spec)
    return Sample(topography=topo, spec=spec, surface=surface)


def scan(
    sample: Sample | PathLike,
    start_nm: tuple[float, float],
    *,
    out: PathLike,
    overwrite: bool = False,
    heading_rad: float = 0.0,
    max_path_nm: float | None = None,
    max_time_s: float | None = None,
    stop_on_lock: bool = True,
    seed: int = 0,
    plant: str = "auto",
    **climb: Any,
) -> Scan:
    """One climb from ``start_nm`` to the extremum, recorded to ``out`` (``spm-scan scan``).

    ``plant``: the simulated scanner, as ``--plant`` (``auto``: matched to the image's size);
    ``climb``: the fields of :class:`spm_scan.jobs.climb.ClimbSettings` (``law``,
    ``speed_nm_s``, ``k1_rad_s`` with ``k2_s_nm``, ``orbit_radius_nm``, ``precision_nm``, ...).
    The in-process stage (``--stage direct``); the CAN stage is the command line's.
    """
    from instruments.factory import StageConfig
    from instruments.sim import PlantConfig, scanner_for
    from spm_scan.jobs.climb import ClimbSettings
    from spm_scan.jobs.scan import ScanJob, run_scan_job
    from spm_scan.records.scan import read_scan as _read

    ps = _prepared(sample)
    plant_config = scanner_for(ps.topography) if plant == "auto" else PlantConfig.named(plant)
    job = ScanJob(
        sample=ps.spec,
        start_nm=(float(start_nm[0]), float(start_nm[1])),
        heading_rad=heading_rad,
        climb=ClimbSettings(**climb),
        max_path_nm=max_path_nm,
        max_time_s=max_time_s,
        stop_on_lock=stop_on_lock,
        seed=seed,
        stage=StageConfig(kind="direct", plant=plant_config),
        out=os.fspath(out),
        overwrite=overwrite,
    )
    result, _ = run_scan_job(job, prepared=ps)
    path = Path(out)
    return Scan(path=path, record=_read(path), result=result)


def read_scan(path: PathLike) -> Scan:
    """A scan record from disk: complete, still being written, or left by a crash."""
    from spm_scan.records.scan import read_scan as _read

    return Scan(path=Path(path), record=_read(path))


def reconstruct(
    scan: Scan | PathLike,
    *,
    out: PathLike,
    method: str = "linear",
    pixel_size_nm: float | None = None,
    region_nm: tuple[float, float, float, float] | None = None,
    max_gap_nm: float | None = None,
    overwrite: bool = False,
) -> Map:
    """Grid a scan's samples into a map written to ``out`` (``spm-scan reconstruct``)."""
    from spm_scan.jobs.reconstruct import ReconstructJob, run_reconstruct_job
    from spm_scan.records.maps import read_map

    source = scan.path if isinstance(scan, Scan) else Path(scan)
    run_reconstruct_job(
        ReconstructJob(
            scan=os.fspath(source),
            method=method,
            pixel_size_nm=pixel_size_nm,
            region_nm=region_nm,
            max_gap_nm=max_gap_nm,
            out=os.fspath(out),
            overwrite=overwrite,
        )
    )
    m = read_map(Path(out))
    return Map(path=Path(out), **m)


def compare(
    sample: Sample | PathLike,
    *,
    out: PathLike,
    overwrite: bool = False,
    seeds: list[tuple[float, float]] | None = None,
    **config: Any,
) -> Report:
    """The climb, atom tracking and the raster on the sample's prominent maxima, written to
    ``out`` (``spm-scan compare``).

    ``config``: the fields of :class:`spm_scan.jobs.compare.CompareConfig` (``features``,
    ``seed``, ``noise_nm``, ``sweep_lines``, ``reconstruction_method``, ...).
    """
    from spm_scan.jobs.compare import CompareConfig, compare_sample
    from spm_scan.reports.compare import feature_table, write_report

    cmp = compare_sample(_prepared(sample), CompareConfig(**config), seeds=seeds)
    path = write_report(cmp, Path(out), overwrite=overwrite)
    return Report(
        path=path, comparison=cmp, table=feature_table(cmp), aggregate=dict(cmp.aggregate())
    )


def explore(
    sample: Sample | PathLike,
    *,
    out: PathLike,
    region_nm: tuple[float, float, float, float] | None = None,
    min_prominence_nm: float | None = None,
    feature_size_nm: float | None = None,
    law: str = "ascend",
    overwrite: bool = False,
    seed: int = 0,
    plant: str = "auto",
    noise_nm: float = 0.0,
    pattern: str = "serpentine",
    relocks: int = 2,
    max_path_nm: float | None = None,
    **climb: Any,
) -> Exploration:
    """Every feature of a region, found and located with the instrument alone, recorded to
    ``out`` (``spm-scan explore``; ``out``'s ``.csv`` beside it).

    ``region_nm``: ``(x0, y0, x1, y1)`` (default: the whole sample); ``min_prominence_nm``
    (``H``) and ``feature_size_nm`` (``D``): the least prominence and the smallest diameter
    looked for (defaults: docs/explore.md); ``law``: ``ascend`` (maxima) or ``descend``
    (minima); ``plant``: as ``--plant``; ``noise_nm``: the probe's height noise (0: the
    plant's); ``climb``: the other fields of :class:`spm_scan.jobs.climb.ClimbSettings`.
    The in-process stage (``--stage direct``); the CAN stage is the command line's.
    """
    from instruments.factory import StageConfig
    from instruments.sim import PlantConfig, scanner_for
    from spm_scan.jobs.climb import ClimbSettings
    from spm_scan.jobs.explore import ExploreJob, run_explore_job
    from spm_scan.records.scan import read_scan as _read

    ps = _prepared(sample)
    plant_config = scanner_for(ps.topography) if plant == "auto" else PlantConfig.named(plant)
    job = ExploreJob(
        sample=ps.spec,
        region_nm=region_nm,
        min_prominence_nm=min_prominence_nm,
        feature_size_nm=feature_size_nm,
        climb=ClimbSettings(law=law, **climb),
        pattern=pattern,
        relocks=relocks,
        max_path_nm=max_path_nm,
        noise_nm=noise_nm,
        seed=seed,
        stage=StageConfig(kind="direct", plant=plant_config),
        out=os.fspath(out),
        overwrite=overwrite,
    )
    result = run_explore_job(job, prepared=ps)
    path = Path(out)
    return Exploration(path=path, record=_read(path), result=result)
