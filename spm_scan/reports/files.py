"""Every kind of file spm-scan writes, told apart by its content: what ``inspect`` says of it
and what ``plot`` draws.

:data:`KINDS` lists them, one :class:`FileKind` each, in the order they are tried: a new kind
of file is one more entry (how to recognise it, what it holds in a line and as JSON, its
figure, whether it is streamed).  :func:`identify` opens a file (bounded:
:func:`spm_scan.records.opening.open_record`) and names its kind, or says in one line that it
is none of them.

============== ==================== ==========================================================
kind           recognised by        figure
============== ==================== ==========================================================
sweep          ``/entry/sweep``     lock rate, error, path over the grid (heat maps or lines)
track          a scan record whose  the path and the tracked centres over the sample; the
               planner is ``track`` measured drift against time
contour        planner ``contour``  the path, the reported contour over the sample; the level
               or ``feature``       error along the path
raster         planner ``raster``,  the image the raster measured (bins of its line spacing);
               serpentine, spiral   the height against time
explore        planner ``explore``  the survey's map, the path by segment, the route, the
                                    features found and the candidates dropped
scan           ``/entry/samples``   the path, seed and lock over the sample; the height
               (any other planner)  under the tip against time
map            ``/entry/map``       the map, uncovered pixels "no data" (grey, hatched)
batch summary  ``/summary/images``  non-raster against raster error, path ratios
report         ``/summary/features``  each method's error per feature; error against path
============== ==================== ==========================================================

Scan records and sweeps are streamed while they are written: ``plot --follow`` redraws them
(records through :class:`spm_scan.records.tail.RecordTail`, reading only the new rows).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from spm_scan.base.errors import ConfigError, RecordingError, SpmScanError
from spm_scan.records.nexus import _decode
from spm_scan.records.opening import H5_ERRORS, open_record
from spm_scan.records.report import (
    H5File,
    is_dataset,
    is_group,
    is_scan_record,
    read_summary_tables,
    record_planner,
)
from spm_scan.reports import style

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from spm_scan.reports.plots import RecordView
    from spm_scan.sample.topography import Topography

__all__ = [
    "KINDS",
    "FileKind",
    "identify",
    "record_sample",
    "record_view",
]


@dataclass(frozen=True)
class FileKind:
    """One kind of file spm-scan writes.

    Attributes
    ----------
    name : str
        As ``inspect --json`` names it (``"kind"``).
    title : str
        As a sentence names it (``"scan record"``).
    detect : callable
        ``detect(f) -> bool`` on the open file.
    describe : callable
        ``describe(path) -> dict``: what ``inspect --json`` prints.
    lines : callable
        ``lines(d) -> list[str]``: what ``inspect`` prints, from ``describe``'s dict.
    figure : callable
        ``figure(path) -> Figure``: what ``plot`` draws.
    record : bool
        A scan record (rows in ``/entry/samples``): followed row by row.
    streamed : bool
        Written while it grows (``plot --follow`` redraws it).
    """

    name: str
    title: str
    detect: Callable[[H5File], bool]
    describe: Callable[[Path], dict[str, Any]]
    lines: Callable[[dict[str, Any]], list[str]]
    figure: Callable[[Path], Figure]
    record: bool = False
    streamed: bool = False


# -- recognising ------------------------------------------------------------------------------


def _record_of(*planners: str) -> Callable[[H5File], bool]:
    def detect(f: H5File) -> bool:
        return is_scan_record(f) and record_planner(f).startswith(planners)

    return detect


def identify(path: str | os.PathLike[str]) -> FileKind:
    """The kind of a file spm-scan wrote.

    Raises
    ------
    RecordingError
        Missing, not HDF5, corrupt (bounded), or an HDF5 file of none of the :data:`KINDS`
        (one line naming the file and listing them).
    """
    p = Path(path)
    f, _ = open_record(p, "the file")
    try:
        with f:
            for kind in KINDS:
                try:
                    if kind.detect(f):
                        return kind
                except H5_ERRORS:
                    continue
    except H5_ERRORS as exc:
        raise RecordingError(f"{p}: cannot read the file: {exc}") from None
    names = ", ".join(k.title for k in KINDS)
    raise RecordingError(f"{p}: not a file spm-scan writes (it writes: {names})")


# -- scan records -----------------------------------------------------------------------------


def _describe_record(kind: str) -> Callable[[Path], dict[str, Any]]:
    def describe(p: Path) -> dict[str, Any]:
        from spm_scan.records.scan import read_scan

        rec = read_scan(p)
        w = rec.writer
        return {
            "file": str(p),
            "kind": kind,
            "state": "complete" if rec.complete else "incomplete",
            "exit_status": rec.exit_status,
            "reason": rec.reason,
            "rows_committed": rec.n_committed,
            "rows_on_disk": rec.n_rows_on_disk,
            "start_time": rec.start_time,
            "end_time": rec.end_time,
            "lock": rec.lock,
            "writer": w.state,
            "writer_pid": w.pid,
            "writer_host": w.host,
            "writer_says": w.describe(),
        }

    return describe


def _record_lines(d: dict[str, Any]) -> list[str]:
    if d["state"] == "complete":
        why = f", exit_status {d['exit_status']}: {d['reason']}"
    elif d["writer"] == "live":
        why = f" (no exit status yet: still being written ({d['writer_says']}))"
    elif d["writer"] == "gone":
        why = " (no exit status: the writer is gone, killed or crashed)"
    else:
        why = " (no exit status: running or crashed)"
    out = [
        f"{d['file']}: {d['kind']} record, {d['state']}, {d['rows_committed']} rows committed{why}"
    ]
    lk = d["lock"]
    if lk:  # a field a damaged record lacks is nan, as in the figure (a partial lock reads so)
        x, y, u, r, path = (
            lk.get(k, math.nan)
            for k in ("x_nm", "y_nm", "uncertainty_nm", "orbit_radius_nm", "path_to_lock_nm")
        )
        out.append(
            f"lock at ({x:.6g}, {y:.6g}) nm +- {u:.3g} nm, "
            f"orbit {r:.4g} nm, after {path:.6g} nm of path"
        )
    return out


def record_sample(config: dict[str, Any], sample: dict[str, Any]) -> tuple[Topography | None, str]:
    """The sample a record was scanned on (prepared as it was), or None and why not: the job's
    ``sample`` in ``config``, checked against the sha256 the record holds (``sample``)."""
    from spm_scan.sample.levelling import Preprocessing
    from spm_scan.sample.spec import SampleSpec, load_sample

    job = config.get("job", {}) if isinstance(config, dict) else {}
    spec = job.get("sample") if isinstance(job, dict) else None
    if not isinstance(spec, dict) or not spec.get("path"):
        return None, "the sample is not in the record (an external stage node carries it)"
    try:
        topo, _ = load_sample(
            SampleSpec(
                path=str(spec["path"]),
                pixel_size_nm=spec.get("pixel_size_nm"),
                channel=spec.get("channel"),
                preprocessing=Preprocessing(**(spec.get("preprocessing") or {})),
            )
        )
    except (SpmScanError, TypeError, ValueError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return None, f"sample not drawn: {first}"
    want = sample.get("sha256")
    want = "" if want is None else want
    if not isinstance(want, str):  # an edited record: the sample cannot be checked
        return None, "sample not drawn: the record's /entry/sample/sha256 is not a digest"
    if want and topo.metadata.get("sha256") != want:
        return None, f"sample not drawn: {spec['path']} is no longer the file that was scanned"
    return topo, ""


def record_view(kind: str, p: Path, config: dict[str, Any], sample: dict[str, Any]) -> RecordView:
    """An empty :class:`~spm_scan.reports.plots.RecordView` for a record of ``kind``."""
    from spm_scan.jobs.reconstruct import recorded_pixel_nm
    from spm_scan.reports.plots import RecordView

    job = config.get("job", {}) if isinstance(config, dict) else {}
    px = recorded_pixel_nm(str(p), sample.get("pixel_size_nm"))
    raster = None
    if kind == "raster" and isinstance(job, dict) and job.get("region_nm") and job.get("lines"):
        raster = (tuple(float(v) for v in job["region_nm"]), int(job["lines"]))
    level = job.get("level_nm") if kind == "contour" and isinstance(job, dict) else None
    return RecordView(
        kind,
        title=p.name,
        pixel_size_nm=px,
        level_nm=float(level) if level is not None else None,
        raster=raster,  # type: ignore[arg-type]
    )


def _record_figure(kind: str) -> Callable[[Path], Figure]:
    def figure(p: Path) -> Figure:
        from spm_scan.records.tail import RecordTail

        with RecordTail(p) as tail:
            view = record_view(kind, p, tail.config, tail.sample)
            blocks, state = tail.poll()
            while blocks:
                for b in blocks:
                    view.add(b)
                blocks, state = tail.poll()
            topo, note = record_sample(tail.config, tail.sample)
        fig = style.new_figure(11.5, 5.0)
        view.draw(fig, state, sample=topo, note=note)
        return fig

    return figure


def _record_kind(name: str, detect: Callable[[H5File], bool]) -> FileKind:
    return FileKind(
        name=name,
        title=f"{name} record",
        detect=detect,
        describe=_describe_record(name),
        lines=_record_lines,
        figure=_record_figure(name),
        record=True,
        streamed=True,
    )


# -- explore records ---------------------------------------------------------------------------


def _describe_explore(p: Path) -> dict[str, Any]:
    """A scan record's description, and what ``explore`` found: the features (committed as
    they were found), candidates, climbs dropped, the drift and the path.  A field of
    ``/entry/explore`` that a damaged record lacks or holds in another shape reads as nan."""
    from spm_scan.records.scan import read_scan
    from spm_scan.reports.explore import recorded_column, recorded_group

    d = _describe_record("explore")(p)
    rec = read_scan(p)
    ex = recorded_group(rec.extras, "explore")
    feats, climbs = recorded_group(rec.extras, "features"), recorded_group(ex, "climbs")
    outcome = [str(_decode(o)) for o in np.atleast_1d(climbs.get("outcome", []))]
    drift, design = recorded_group(ex, "drift"), recorded_group(ex, "design")
    sizes = recorded_column(design.get("feature_size_nm"))
    n = sizes.size
    spacing = recorded_column(design.get("spacing_nm"), n)
    width = recorded_column(design.get("width_measured_nm"), n)
    h = recorded_column(design.get("min_prominence_nm"))
    d.update(
        features=int(np.size(feats.get("x_nm", []))),
        candidates=int(np.size(recorded_group(ex, "candidates").get("x_nm", []))),
        climbs=len(outcome),
        dropped=outcome.count("dropped"),
        min_prominence_nm=float(h[0]) if h.size else None,
        survey=[
            {
                "feature_size_nm": float(sizes[k]),
                "spacing_nm": float(spacing[k]),
                "width_measured_nm": float(width[k]),
            }
            for k in range(n)
        ],
        drift={k: _plain(v) for k, v in drift.items()} if drift else None,
        path_nm=float(np.nansum(recorded_column(recorded_group(ex, "segments").get("path_nm")))),
    )
    return d


def _explore_lines(d: dict[str, Any]) -> list[str]:
    from spm_scan.reports.explore import recorded_number

    out = _record_lines(d)
    h = d["min_prominence_nm"]
    asked = f" (prominence >= {h:.4g} nm)" if h is not None and math.isfinite(h) else ""
    out.append(
        f"{d['features']} features in /entry/features{asked}, {d['candidates']} candidates, "
        f"{d['climbs']} climbs ({d['dropped']} dropped), {d['path_nm']:.6g} nm of path"
    )
    for k, sv in enumerate(d.get("survey", [])):
        w = sv["width_measured_nm"]
        measured = (
            f"; its line profiles measured features {w:.4g} nm wide"
            if w is not None and math.isfinite(w)
            else ""
        )
        out.append(
            f"survey pass {k}{' (in-fill)' if k else ''}: features of {sv['feature_size_nm']:.4g} nm, "
            f"lines {sv['spacing_nm']:.4g} nm apart{measured}"
        )
    dr = d["drift"]
    locks = recorded_number(dr.get("reference_locks")) if dr else math.nan
    if dr and locks >= 2:
        vx, sx, vy, sy = (
            recorded_number(dr.get(k)) for k in ("vx_nm_s", "vx_se_nm_s", "vy_nm_s", "vy_se_nm_s")
        )
        out.append(
            f"drift ({vx:.4g} +- {sx:.2g}, {vy:.4g} +- {sy:.2g}) nm/s from {int(locks)} locks; "
            + (
                "positions at t = 0"
                if recorded_number(dr.get("corrected")) == 1
                else "not told from zero: positions as locked"
            )
        )
    return out


def _explore_figure(p: Path) -> Figure:
    from spm_scan.records.scan import read_scan
    from spm_scan.reports.explore import explore_figure

    rec = read_scan(p)
    n = int(np.size(rec.extras.get("features", {}).get("x_nm", [])))
    status = rec.exit_status or "no exit status"
    return explore_figure(rec, title=f"{p.name}: explore, {n} features, {status}")


# -- sweeps ----------------------------------------------------------------------------------


def _describe_sweep(p: Path) -> dict[str, Any]:
    from spm_scan.records.sweep import read_sweep

    st = read_sweep(p, climbs=False)["state"]
    return {
        "file": str(p),
        "kind": "sweep",
        "state": "complete" if st.complete else "incomplete",
        "exit_status": st.exit_status,
        "reason": st.reason,
        "points_committed": st.points_committed,
        "points_planned": st.points_planned,
        "climbs_committed": st.climbs_committed,
        "climbs_planned": st.climbs_planned,
        "climbs_on_disk": st.climbs_on_disk,
        "resumed": st.resumed,
        "start_time": st.start_time,
        "end_time": st.end_time,
        "writer": st.writer.state,
        "writer_pid": st.writer.pid,
        "writer_host": st.writer.host,
        "writer_says": st.writer.describe(),
        "closed": st.closed,
    }


def _sweep_lines(d: dict[str, Any]) -> list[str]:
    """``FILE: sweep, complete|incomplete, P of N points and C of M climbs committed (why)``."""
    counts = (
        f"{d['points_committed']} of {d['points_planned']} points and "
        f"{d['climbs_committed']} of {d['climbs_planned']} climbs committed"
    )
    resume = "; `spm-scan sweep ... --resume` continues it"
    if d["state"] == "complete":
        why = ", exit_status success"
    elif d["closed"]:
        why = f", closed with exit_status {d['exit_status']}" + (
            f" ({d['reason']})" if d["reason"] else ""
        )
        why += resume
    elif d["writer"] == "live":
        why = f" (no exit status yet: still being written ({d['writer_says']}))"
    elif d["writer"] == "gone":
        why = " (no exit status: the writer is gone, killed or crashed)" + resume
    else:
        why = " (no exit status: running or crashed)"
    return [f"{d['file']}: sweep, {d['state']}, {counts}{why}"]


def _sweep_figure(p: Path) -> Figure:
    from spm_scan.records.sweep import read_sweep
    from spm_scan.reports.sweep import sweep_plot

    data = read_sweep(p, climbs=True)
    st = data["state"]
    title = (
        f"{p.name}: {st.points_committed}/{st.points_planned} points, "
        f"{st.climbs_committed}/{st.climbs_planned} climbs"
        + ("" if st.complete else " (incomplete)")
    )
    fig = sweep_plot(data, title=title)
    if fig is None:
        raise ConfigError(f"{p}: more than 6 combinations of the third and further parameters")
    return fig


# -- maps -------------------------------------------------------------------------------------


def _describe_map(p: Path) -> dict[str, Any]:
    from spm_scan.records.maps import read_map

    m = read_map(p)
    meta = m["metadata"]
    ny, nx = m["image_nm"].shape
    return {
        "file": str(p),
        "kind": "map",
        "shape": [ny, nx],
        "pixel_size_nm": m["pixel_size_nm"],
        "coverage": float(m["valid"].mean()) if m["valid"].size else 0.0,
        "method": meta.get("method"),
        "scan": meta.get("scan"),
        "samples": meta.get("samples"),
        "x_nm": [float(m["x_nm"][0]), float(m["x_nm"][-1])],
        "y_nm": [float(m["y_nm"][0]), float(m["y_nm"][-1])],
    }


def _map_lines(d: dict[str, Any]) -> list[str]:
    ny, nx = d["shape"]
    return [
        f"{d['file']}: map, {ny}x{nx} px of {d['pixel_size_nm']:.4g} nm, "
        f"{100 * d['coverage']:.1f}% valid ({d['method']} of {d['samples']} samples of "
        f"{d['scan']})"
    ]


def _map_figure(p: Path) -> Figure:
    from spm_scan.records.maps import read_map
    from spm_scan.reports.plots import map_figure

    m = read_map(p)
    meta = m["metadata"]
    px = m["pixel_size_nm"]
    h = 0.5 * px
    x, y = m["x_nm"], m["y_nm"]
    ny, nx = m["image_nm"].shape
    cov = 100 * float(m["valid"].mean()) if m["valid"].size else 0.0
    return map_figure(
        m["image_nm"],
        m["valid"],
        (x[0] - h, x[-1] + h, y[0] - h, y[-1] + h),
        title=f"{p.name}: {meta.get('method', '?')}, {ny}x{nx} px of {px:.3g} nm, {cov:.0f}% "
        f"within reach of a sample\nfrom {Path(str(meta.get('scan', '?'))).name}",
    )


# -- comparison reports and batch summaries -----------------------------------------------------


def _describe_report(p: Path) -> dict[str, Any]:
    _, agg = read_summary_tables(p)
    return {"file": str(p), "kind": "report", **{k: _plain(v) for k, v in agg.items()}}


def _plain(v: Any) -> Any:
    v = _decode(v)
    return float(v) if isinstance(v, (np.floating, float)) else v


def _report_lines(d: dict[str, Any]) -> list[str]:
    n = int(d.get("features", 0))
    src = Path(str(d.get("source", "?"))).name

    def px(k: str) -> str:
        return f"{d.get(k, math.nan):.3g} px"

    return [
        f"{d['file']}: comparison report, {n} feature{'s' * (n != 1)} of {src}: climb "
        f"{px('nonraster_error_px_median')} ({int(d.get('locked', 0))}/{n} locked), atom tracking "
        f"{px('atom_error_px_median')}, raster at the climb's path {px('raster_error_px_median')} "
        f"(medians); raster path for the climb's error "
        f"{d.get('path_ratio_at_equal_error_median', math.nan):.3g}x the climb's"
    ]


_METHODS = (
    ("nonraster", "climb", "*", "tab:cyan"),
    ("atom", "atom tracking", "^", "tab:orange"),
    ("raster", "raster, same path", "s", "0.35"),
)


def _report_figure(p: Path) -> Figure:
    from spm_scan.reports.explore import recorded_column

    tables, agg = read_summary_tables(p, "features", "sweep")
    t, sw = tables["features"], tables["sweep"]
    fig = style.new_figure(12.0, 4.8)
    left, right = fig.subplots(1, 2)
    n = int(agg.get("features", 0))
    rows = len(next(iter(t.values()))) if t else n
    if rows != n:
        raise RecordingError(f"{p}: {n} features in /summary/aggregate, {rows} rows in /features")

    def column(name: str) -> np.ndarray:  # a column a damaged file lacks is nan
        return recorded_column(t.get(name), n)

    k = np.arange(1, n + 1)
    for key, label, marker, colour in _METHODS:
        err = column(f"{key}_error_nm")
        left.plot(k, np.maximum(err, 1e-3), marker, color=colour, ms=8, mec="k", label=label)
    left.set_yscale("log")
    left.set_xlabel("feature")
    left.set_ylabel("localisation error (nm)")
    left.set_xticks(k)
    left.grid(True, which="both", alpha=0.3)
    left.legend(fontsize=style.FONT_SMALL)
    left.set_title("error per feature, each method", fontsize=style.FONT_TITLE)
    colours = [f"C{i % 10}" for i in range(max(n, 1))]
    features = np.asarray(sw.get("feature", []), int)
    for i in range(n):
        sel = features == i + 1
        if sel.any() and "path_nm" in sw and "error_nm" in sw:
            path, err = np.asarray(sw["path_nm"])[sel], np.asarray(sw["error_nm"])[sel]
            order = np.argsort(path)
            right.plot(path[order], np.maximum(err[order], 1e-3), "-o", color=colours[i], ms=3,
                       lw=1, label=f"#{i + 1} raster sweep")  # fmt: skip
        for key, _, marker, _ in _METHODS[:2]:
            right.plot(column(f"{key}_path_nm")[i], max(column(f"{key}_error_nm")[i], 1e-3), marker,
                       color=colours[i], ms=11 if marker == "*" else 7, mec="k")  # fmt: skip
    right.set_xscale("log")
    right.set_yscale("log")
    right.set_xlabel("path length (nm) = time x tip speed")
    right.set_ylabel("localisation error (nm)")
    right.grid(True, which="both", alpha=0.3)
    right.set_title("error against path: raster sweeps (lines), climbs (*), atom tracking (^)",
                    fontsize=style.FONT_TITLE)  # fmt: skip
    if n <= 12:
        right.legend(fontsize=style.FONT_SMALL)
    fig.suptitle(f"{p.name}: {n} features of {Path(str(agg.get('source', '?'))).name}",
                 fontsize=style.FONT_TITLE)  # fmt: skip
    return fig


def _describe_batch(p: Path) -> dict[str, Any]:
    tables, agg = read_summary_tables(p, "images")
    images = tables.get("images", {})
    return {
        "file": str(p),
        "kind": "batch summary",
        **{k: _plain(v) for k, v in agg.items()},
        "image_status": {name: str(_decode(a.get("status", ""))) for name, a in images.items()},
    }


def _batch_lines(d: dict[str, Any]) -> list[str]:
    images = d["image_status"]
    failed = [n for n, s in images.items() if s != "done"]
    return [
        f"{d['file']}: batch summary, {len(images)} images ({len(failed)} failed"
        + (f": {', '.join(failed)}" if failed else "")
        + f"), {int(d.get('features', 0))} features: climb median error "
        f"{d.get('nonraster_error_px_median', math.nan):.3g} px, raster "
        f"{d.get('raster_error_px_median', math.nan):.3g} px, raster path for equal error "
        f"{d.get('path_ratio_median', math.nan):.3g}x (median)"
    ]


def _batch_figure(p: Path) -> Figure:
    from spm_scan.reports.summary import summary_plot

    tables, _ = read_summary_tables(p, "features", "images")
    t = tables["features"]
    n = len(next(iter(t.values()))) if t else 0
    rows = [
        {k: (_decode(v[i]) if k == "image" else float(v[i])) for k, v in t.items()}
        for i in range(n)
    ]
    results = tuple(
        {"name": name, "status": str(_decode(a.get("status", "")))}
        for name, a in tables.get("images", {}).items()
    )
    fig = summary_plot(rows, results)
    fig.suptitle(p.name, fontsize=style.FONT_TITLE)
    return fig


def _sweep_detect(f: H5File) -> bool:
    return is_group(f, "entry/sweep")


KINDS: tuple[FileKind, ...] = (
    FileKind(
        name="sweep",
        title="sweep",
        detect=_sweep_detect,
        describe=_describe_sweep,
        lines=_sweep_lines,
        figure=_sweep_figure,
        streamed=True,
    ),
    _record_kind("track", _record_of("track")),
    _record_kind("contour", _record_of("contour", "feature")),
    _record_kind("raster", _record_of("raster", "serpentine", "spiral")),
    FileKind(
        name="explore",
        title="explore record",
        detect=_record_of("explore"),
        describe=_describe_explore,
        lines=_explore_lines,
        figure=_explore_figure,
        record=True,
        streamed=True,
    ),
    _record_kind("scan", is_scan_record),
    FileKind(
        name="map",
        title="map",
        detect=lambda f: is_dataset(f, "entry/map/image_nm"),
        describe=_describe_map,
        lines=_map_lines,
        figure=_map_figure,
    ),
    FileKind(
        name="batch summary",
        title="batch summary",
        detect=lambda f: is_group(f, "summary/images"),
        describe=_describe_batch,
        lines=_batch_lines,
        figure=_batch_figure,
    ),
    FileKind(
        name="report",
        title="comparison report",
        detect=lambda f: is_group(f, "summary/features") and is_group(f, "summary/aggregate"),
        describe=_describe_report,
        lines=_report_lines,
        figure=_report_figure,
    ),
)
"""Every kind of file, tried in this order (the first whose ``detect`` says yes)."""
