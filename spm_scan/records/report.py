"""Report files: the comparison's ``report.h5`` and the batch's ``summary.h5``, written and read.

The reports (:mod:`spm_scan.reports.compare`, :mod:`spm_scan.reports.summary`) decide what a
report says (its columns, aggregates, per-run values, as plain numbers and arrays); this
module owns how it lies in HDF5 (NeXus groups, units, the default plots), and reads back what
``inspect`` and ``plot`` show (:mod:`spm_scan.reports.files`).  Both files are written to a
temporary name and renamed (:func:`spm_scan.records.atomic.atomic_h5`): whole or absent.

Layout of ``report.h5`` (stable paths):

``/`` (NXroot, ``default = summary``)
``/summary`` (NXentry, ``default = errors``)
    ``errors`` (NXdata, the default plot: ``nonraster_error_nm`` over ``feature`` with
    ``atom_error_nm`` and ``raster_error_nm`` as auxiliary signals, hard links into
    ``features``), ``config_json``, ``program_name``, ``sample`` (NXsample: source, sha256,
    pixel size), ``features`` (NXcollection: one column per quantity, one row per feature),
    ``aggregate`` (NXcollection: medians and 90th percentiles), ``sweep`` (NXcollection: the
    raster sweep as columns ``feature``, ``lines``, ``path_nm``, ``error_nm``).
``/feature_NN_nonraster``, ``/feature_NN_raster``, ``/feature_NN_atom`` (NXentry, NN from 01)
    ``samples`` (NXdata: the run's rows, same columns and ``*_indices`` as a scan record), and
    the run's estimate, error and Cramer-Rao bounds as attributes; the climb's and the raster's
    also ``reconstruction`` (NXdata: ``image_nm`` with axes ``y_nm``, ``x_nm`` and ``valid``),
    ``truth`` (NXdata: the continuous surface on the same grid), ``roi`` (the scored region)
    and ``reconstruction_metrics``.

Layout of ``summary.h5``:

``/`` (NXroot, ``default = summary``)
``/summary`` (NXentry, ``default = errors`` when there is a feature)
    ``features`` (NXcollection: one column per quantity, one row per feature; ``image`` as
    strings), ``errors`` (NXdata: ``nonraster_error_px`` over ``row`` with ``atom_error_px``
    and ``raster_error_px``), ``images`` (NXcollection: one group per image, its status,
    path, seconds, error and aggregates as attributes), ``aggregate`` (NXcollection).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeAlias

import h5py
import numpy as np

from spm_scan.base.errors import RecordingError
from spm_scan.base.rows import ROW
from spm_scan.records.atomic import atomic_h5
from spm_scan.records.nexus import (
    PROGRAM_NAME,
    _decode,
    _program_version,
    nexus_root,
    set_units,
    write_columns,
    write_default_nxdata,
    write_image,
)
from spm_scan.records.opening import H5_ERRORS, open_record

__all__ = [
    "H5File",
    "RunEntry",
    "has_summary",
    "is_dataset",
    "is_group",
    "is_scan_record",
    "read_summary_tables",
    "record_planner",
    "write_batch_summary",
    "write_comparison_report",
]

H5File: TypeAlias = h5py.File
"""An open HDF5 file, as the readers' ``detect`` callables receive it."""


# -- report.h5 ----------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class RunEntry:
    """One method's run on one feature: the entry ``/<name>`` of ``report.h5``.

    Attributes
    ----------
    name : str
        ``feature_NN_<method>``.
    attrs : mapping
        The run's values, written as the entry's attributes in this order.
    rows : ndarray, shape (n, len(ROW))
        The run's samples, one column per :data:`spm_scan.base.rows.ROW` name.
    image : mapping or None
        The reconstruction (``image_nm``, ``truth_nm``, ``valid``, ``roi``, ``x0_nm``,
        ``y0_nm``, ``pixel_size_nm``), or None for a run without a map.
    metrics : mapping
        The reconstruction's scores (written with ``image`` only).
    """

    name: str
    attrs: Mapping[str, Any]
    rows: np.ndarray
    image: Mapping[str, Any] | None = None
    metrics: Mapping[str, float] = field(default_factory=dict)


def _run_entry(f: h5py.File, run: RunEntry) -> None:
    e = f.create_group(run.name)
    e.attrs["NX_class"] = "NXentry"
    e.attrs["default"] = "reconstruction" if run.image else "samples"
    for k, v in run.attrs.items():
        e.attrs[k] = v
    g = e.create_group("samples")
    g.attrs["NX_class"] = "NXdata"
    g.attrs["signal"] = "z_nm"
    g.attrs["axes"] = ["x_nm", "y_nm"]
    # scattered samples, as in a scan record: both coordinates index the one sample dimension
    g.attrs["x_nm_indices"] = 0
    g.attrs["y_nm_indices"] = 0
    for col, name in enumerate(ROW):
        ds = g.create_dataset(
            name, data=run.rows[:, col], compression="gzip", shuffle=True, chunks=True
        )
        set_units(ds, name)
    m = run.image
    if m:
        x0, y0, px = float(m["x0_nm"]), float(m["y0_nm"]), float(m["pixel_size_nm"])
        write_image(
            e, "reconstruction", m["image_nm"], x0, y0, px, valid=m["valid"].astype(np.uint8)
        )
        write_image(e, "truth", m["truth_nm"], x0, y0, px, roi=m["roi"].astype(np.uint8))
        g = e.create_group("reconstruction_metrics")
        g.attrs["NX_class"] = "NXcollection"
        for k, v in run.metrics.items():
            g.attrs[k] = float(v)


def write_comparison_report(
    path: str | Path,
    *,
    config: Mapping[str, Any],
    source: str,
    sha256: str,
    pixel_size_nm: float,
    processing: Sequence[Any],
    features: dict[str, np.ndarray],
    feature_numbers: np.ndarray,
    aggregate: Mapping[str, float],
    sweep: dict[str, np.ndarray],
    runs: Sequence[RunEntry],
    overwrite: bool = False,
) -> Path:
    """Write ``report.h5`` (the layout above); returns its path.

    Parameters
    ----------
    config : mapping
        The comparison's configuration (``/summary/config_json``).
    source, sha256, pixel_size_nm, processing
        The sample (``/summary/sample``): where it came from, its hash, nm/px, the steps that
        prepared it.
    features : dict of ndarray, each shape (n_features,)
        The per-feature table; holds ``{nonraster,atom,raster}_error_nm``.
    feature_numbers : ndarray of int64, shape (n_features,)
        The features' numbers (from 1), the default plot's axis.
    aggregate : mapping
        Medians and percentiles over the features.
    sweep : dict of ndarray
        The raster sweep's columns (``feature``, ``lines``, ``path_nm``, ``error_nm``).
    runs : sequence of RunEntry
        Each method's run on each feature, in the order written.
    """
    out = Path(path)
    with atomic_h5(out, overwrite, "the report") as f:
        nexus_root(f, "summary")
        s = f.create_group("summary")
        s.attrs["NX_class"] = "NXentry"
        s.create_dataset("program_name", data=PROGRAM_NAME).attrs["version"] = _program_version()
        s.create_dataset("config_json", data=json.dumps(config))
        samp = s.create_group("sample")
        samp.attrs["NX_class"] = "NXsample"
        samp.create_dataset("source", data=source)
        samp.create_dataset("sha256", data=sha256)
        set_units(samp.create_dataset("pixel_size_nm", data=pixel_size_nm))
        samp.create_dataset("processing", data=json.dumps(list(processing), default=str))
        t = s.create_group("features")
        t.attrs["NX_class"] = "NXcollection"
        write_columns(t, features)
        if len(feature_numbers):  # the default plot: each method's error, feature by feature
            write_default_nxdata(
                s,
                "errors",
                {
                    **{k: t[k] for k in ("nonraster_error_nm", "atom_error_nm", "raster_error_nm")},
                    "feature": feature_numbers,
                },
                signal="nonraster_error_nm",
                auxiliary=("atom_error_nm", "raster_error_nm"),
                axis="feature",
                title="localisation error per feature: climb (signal), atom tracking, raster",
            )
        a = s.create_group("aggregate")
        a.attrs["NX_class"] = "NXcollection"
        for k, v in aggregate.items():
            a.attrs[k] = float(v)
        sw = s.create_group("sweep")
        sw.attrs["NX_class"] = "NXcollection"
        write_columns(sw, sweep)
        for run in runs:
            _run_entry(f, run)
    return out


def has_summary(path: str | Path) -> bool:
    """Whether ``path`` is an HDF5 file that opens and holds ``/summary`` (a whole report)."""
    try:
        with h5py.File(path, "r") as f:
            return "summary" in f
    except (OSError, ValueError):
        return False


# -- summary.h5 ---------------------------------------------------------------------------------


def write_batch_summary(
    path: str | Path,
    *,
    columns: Mapping[str, Sequence[Any]],
    images: Sequence[tuple[str, Mapping[str, Any]]],
    aggregate: Mapping[str, Any],
    text_columns: tuple[str, ...] = ("image",),
) -> Path:
    """Write ``summary.h5`` (the layout above); returns its path.

    Parameters
    ----------
    columns : mapping of sequences, each of length n_rows
        The feature table, one row per feature; holds ``{nonraster,atom,raster}_error_px``.
        ``text_columns`` are written as strings, the others as float64.
    images : sequence of (name, attributes)
        One group per image under ``/summary/images``, its attributes in this order.
    aggregate : mapping
        ``/summary/aggregate``'s attributes.
    """
    out = Path(path)
    with atomic_h5(out, True, "the batch summary") as f:
        nexus_root(f, "summary")
        e = f.create_group("summary")
        e.attrs["NX_class"] = "NXentry"
        t = e.create_group("features")
        t.attrs["NX_class"] = "NXcollection"
        n = 0
        for col, vals in columns.items():
            data = (
                np.array(vals, dtype=h5py.string_dtype())
                if col in text_columns
                else np.array(vals, float)
            )
            n = len(data)
            set_units(t.create_dataset(col, data=data), col)
        if n:  # the default plot: each method's error in pixels (images of every scale)
            write_default_nxdata(
                e,
                "errors",
                {
                    **{k: t[k] for k in ("nonraster_error_px", "atom_error_px", "raster_error_px")},
                    "row": np.arange(1, n + 1, dtype=np.int64),
                },
                signal="nonraster_error_px",
                auxiliary=("atom_error_px", "raster_error_px"),
                axis="row",
                title="localisation error per feature (rows of features), px: climb (signal), "
                "atom tracking, raster",
            )
        per = e.create_group("images")
        per.attrs["NX_class"] = "NXcollection"
        for name, attrs in images:
            g = per.create_group(name)
            g.attrs["NX_class"] = "NXcollection"
            for k, v in attrs.items():
                g.attrs[k] = v
        a = e.create_group("aggregate")
        a.attrs["NX_class"] = "NXcollection"
        for k, v in aggregate.items():
            a.attrs[k] = v
    return out


# -- reading back (inspect, plot) -------------------------------------------------------------


def is_group(f: h5py.File, name: str) -> bool:
    """Whether ``f[name]`` exists and is a group."""
    return isinstance(f.get(name), h5py.Group)


def is_dataset(f: h5py.File, name: str) -> bool:
    """Whether ``f[name]`` exists and is a dataset."""
    return isinstance(f.get(name), h5py.Dataset)


def is_scan_record(f: h5py.File) -> bool:
    """Whether ``f`` is a scan record (``/entry/samples`` with ``n_committed``)."""
    g = f.get("entry/samples")
    return isinstance(g, h5py.Group) and "n_committed" in g


def record_planner(f: h5py.File) -> str:
    """The planner that wrote a scan record (``/entry/controller/planner``), or ``""``."""
    ds = f.get("entry/controller/planner")
    if not isinstance(ds, h5py.Dataset):
        return ""
    try:
        d = json.loads(_decode(ds[()]))
    except (ValueError, TypeError):
        return ""
    return str(d.get("planner", "")) if isinstance(d, dict) else ""


def _columns(g: h5py.Group) -> dict[str, np.ndarray]:
    """A table's columns: 1-D datasets of one length (ValueError naming the first that is not,
    in an edited or damaged file)."""
    cols = {k: np.asarray(ds[()]) for k, ds in g.items() if isinstance(ds, h5py.Dataset)}
    lengths = Counter(v.shape[0] for v in cols.values() if v.ndim == 1)
    rows = lengths.most_common(1)[0][0] if lengths else 0  # the odd one out is the damaged
    for k, v in cols.items():
        if v.shape != (rows,):
            raise ValueError(f"{g.name}/{k}: expected a column of {rows} rows, got shape {v.shape}")
    return cols


def read_summary_tables(p: Path, *groups: str) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """The column groups ``/summary/<group>`` of a report or summary and
    ``/summary/aggregate``'s attributes (with ``source``, the sample's, when it has one).

    ``images`` (a summary's) is read as each image's attributes.  Raises RecordingError (one
    line naming the file) when it cannot be read.
    """
    f, _ = open_record(p, "the file")
    try:
        with f:
            s = f["summary"]
            tables: dict[str, dict[str, Any]] = {
                g: _columns(s[g]) if isinstance(s.get(g), h5py.Group) else {} for g in groups
            }
            agg = {k: v for k, v in s["aggregate"].attrs.items() if k != "NX_class"}
            if "images" in groups and isinstance(s.get("images"), h5py.Group):
                tables["images"] = {
                    name: {k: v for k, v in g.attrs.items() if k != "NX_class"}
                    for name, g in s["images"].items()
                }
            source = s.get("sample/source")
            if isinstance(source, h5py.Dataset):
                agg["source"] = _decode(source[()])
    except H5_ERRORS as exc:
        raise RecordingError(f"{p}: cannot read the file: {exc}") from None
    return tables, agg
