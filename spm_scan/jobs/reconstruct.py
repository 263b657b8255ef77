"""The ``spm-scan reconstruct`` job: grid the samples of a scan record into a map (NeXus HDF5,
optionally Gwyddion GSF with its validity mask).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.sample.topography import Topography

__all__ = [
    "MAX_DEFAULT_PIXELS",
    "ReconstructJob",
    "mask_path",
    "recorded_pixel_nm",
    "run_reconstruct_job",
    "samples_spacing_nm",
]

MAX_DEFAULT_PIXELS = 2048 * 2048
"""The default pixel is never so small that the map has more pixels than this."""


def samples_spacing_nm(
    x_nm: np.ndarray, y_nm: np.ndarray, box_nm: tuple[float, float, float, float]
) -> tuple[float, str]:
    """The samples' spacing: the pixel of a map with one pixel per sample over ``box_nm``.

    Parameters
    ----------
    x_nm, y_nm : ndarray, shape (n,)
        The samples' positions, nm (those inside the box).
    box_nm : (x0, y0, x1, y1)
        The map's region, nm.

    Returns
    -------
    (float, str)
        ``sqrt(area / n)``, never below the median step between consecutive samples (the
        path's own sampling; the only spacing of samples on a line) and never so small that
        the map exceeds :data:`MAX_DEFAULT_PIXELS`, nm; and how it was chosen, in words.
    """
    x0, y0, x1, y1 = box_nm
    w, h = float(x1 - x0), float(y1 - y0)
    n = int(np.size(x_nm))
    steps = np.hypot(np.diff(x_nm), np.diff(y_nm))
    steps = steps[steps > 0]
    step = float(np.median(steps)) if steps.size else 0.0
    uniform = math.sqrt(w * h / n) if n and w * h > 0 else 0.0
    px, why = uniform, f"one pixel per sample over their {w:.4g} x {h:.4g} nm box"
    if step > px:
        px, why = step, "the median step between consecutive samples"
    cap = math.sqrt(w * h / MAX_DEFAULT_PIXELS) if w * h > 0 else 0.0
    if cap > px:
        px, why = cap, f"at most {MAX_DEFAULT_PIXELS:,} pixels"
    if not (math.isfinite(px) and px > 0):
        raise ConfigError("the samples are all at one point: give --pixel-size-nm")
    return px, why


def mask_path(gsf: str | Path) -> Path:
    """The Gwyddion mask written beside ``MAP.gsf``: ``MAP.mask.gsf``."""
    p = Path(gsf)
    return p.with_name(p.stem + ".mask.gsf")


@dataclass(frozen=True, kw_only=True)
class ReconstructJob:
    """Grid the samples of a scan record.

    Attributes
    ----------
    scan : str
        Scan record (``spm-scan scan`` / ``raster``).
    method : str
        One of ``reconstruction.grid.METHODS``.
    pixel_size_nm : float or None
        Output pixel (default: the samples' spacing, :func:`samples_spacing_nm`; the image's
        pixel is no guide to a map of a path: a climb spans a few of them).
    region_nm : (x0, y0, x1, y1) or None
        Output region (default: the samples' bounding box).
    max_gap_nm : float or None
        Pixels farther than this from every sample are invalid (default: 3 pixels).
    out : str
        Map file (NeXus HDF5).
    gsf : str or None
        Also export for Gwyddion: the map (invalid pixels set to the lowest valid height) and
        ``<stem>.mask.gsf``, a unitless 0/1 field titled "Mask" (1 = valid) on the map's
        grid (:func:`~spm_scan.sample.readers.gsf.write_gsf_mask`).
    overwrite : bool
        Replace existing outputs.
    """

    scan: str
    method: str = "linear"
    pixel_size_nm: float | None = None
    region_nm: tuple[float, float, float, float] | None = None
    max_gap_nm: float | None = None
    out: str = "map.h5"
    gsf: str | None = None
    overwrite: bool = False


HULL_METHODS = ("nearest", "linear", "cubic")
"""The methods whose maps are valid only inside the samples' convex hull."""


def _any_pixel_near(x: np.ndarray, y: np.ndarray, grid: Any, gap_nm: float) -> bool:
    """Whether a pixel centre of ``grid`` is within ``gap_nm`` of a sample."""
    from scipy.spatial import cKDTree

    cx = grid.x0_nm + (np.arange(grid.nx) + 0.5) * grid.pixel_size_nm
    cy = grid.y0_nm + (np.arange(grid.ny) + 0.5) * grid.pixel_size_nm
    gx, gy = np.meshgrid(cx, cy)
    d, _ = cKDTree(np.column_stack([x, y])).query(np.column_stack([gx.ravel(), gy.ravel()]))
    return bool((d <= gap_nm).any())


def recorded_pixel_nm(scan: str, recorded: Any) -> float | None:
    """The sample image's pixel the record names (``/entry/sample/pixel_size_nm``), nm; None
    when it names none.  ConfigError for a value that is not one positive number (a string,
    a bool, an array: a record someone edited)."""
    if recorded is None:
        return None
    value = np.asarray(recorded)
    if value.size != 1 or value.dtype.kind not in "iuf":
        got = repr(recorded) if value.ndim == 0 else f"an array of shape {value.shape}"
        raise ConfigError(
            f"{scan}: /entry/sample/pixel_size_nm: expected a number in nm, got {got}"
        )
    return check_positive(f"{scan}: /entry/sample/pixel_size_nm", value.item())


def run_reconstruct_job(
    job: ReconstructJob, *, progress: Callable[[str, int, int], None] | None = None
) -> dict[str, Any]:
    """The ``spm-scan reconstruct`` job; returns a summary (pixels, the pixel size and where
    it came from, the image's pixel, coverage, files).

    ``progress(stage, k, n)`` is called as stage ``k`` of ``n`` starts: ``read``, then
    ``grid`` (kriging: ``fit`` the covariance, then ``predict``), then ``write``.

    Nothing is written when the map would hold no data: a ``region_nm`` with no sample inside
    it, or no pixel within ``max_gap_nm`` of a sample (ConfigError naming the record).
    """
    from reconstruction.grid import METHODS, GridSpec, fit_kriging, reconstruct
    from spm_scan.records.maps import write_map
    from spm_scan.records.scan import read_scan
    from spm_scan.sample.readers.gsf import write_gsf, write_gsf_mask

    if job.method not in METHODS:
        raise ConfigError(f"--method: expected one of {', '.join(METHODS)}, got {job.method!r}")
    stages = ["read", *(("fit", "predict") if job.method == "kriging" else ("grid",)), "write"]

    def stage(name: str) -> None:
        if progress is not None:
            progress(name, stages.index(name), len(stages))

    if job.region_nm is not None:
        rx0, ry0, rx1, ry1 = job.region_nm
        if not (rx0 < rx1 and ry0 < ry1):
            raise ConfigError(
                f"--region: expected X0 < X1 and Y0 < Y1, got ({rx0:g}, {ry0:g}) - ({rx1:g}, {ry1:g}) nm"
            )
    stage("read")
    rec = read_scan(job.scan)
    if rec.n_committed < 3:
        raise ConfigError(
            f"{job.scan}: {rec.n_committed} committed samples; a map needs at least 3"
        )
    x, y, z = rec.columns["x_nm"], rec.columns["y_nm"], rec.columns["z_nm"]
    bad = ~(np.isfinite(x) & np.isfinite(y) & np.isfinite(z))
    if bad.any():  # a record someone edited, or a broken writer: say which rows
        raise ConfigError(
            f"{job.scan}: {int(bad.sum())} of {rec.n_committed} committed samples have a "
            f"non-finite x_nm, y_nm or z_nm (first at row {int(np.argmax(bad))}); a map needs "
            "finite samples"
        )
    image_px = recorded_pixel_nm(job.scan, rec.sample.get("pixel_size_nm"))
    if job.region_nm is not None:
        x0, y0, x1, y1 = job.region_nm
        inside = int(np.count_nonzero((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)))
        if inside == 0:
            raise ConfigError(
                f"{job.scan}: no sample inside --region ({x0:g}, {y0:g}) - ({x1:g}, {y1:g}) nm; "
                f"the {rec.n_committed} samples span x {np.nanmin(x):.6g}..{np.nanmax(x):.6g} nm, "
                f"y {np.nanmin(y):.6g}..{np.nanmax(y):.6g} nm"
            )
    else:
        x0, y0, x1, y1 = x.min(), y.min(), x.max(), y.max()
    if job.pixel_size_nm is not None:
        px, pixel_from = check_positive("pixel_size_nm", job.pixel_size_nm), "given"
    else:
        near = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        try:
            px, why = samples_spacing_nm(x[near], y[near], (x0, y0, x1, y1))
        except ConfigError as exc:
            raise ConfigError(f"{job.scan}: {exc}") from None
        pixel_from = f"the samples' spacing: {why}"
    nx, ny = max(1, math.ceil((x1 - x0) / px)), max(1, math.ceil((y1 - y0) / px))
    if nx * ny > 2**24:
        raise ConfigError(
            f"--pixel-size-nm: {px:g} nm gives a {ny}x{nx} map; choose a larger pixel"
        )
    grid = GridSpec(x0_nm=float(x0), y0_nm=float(y0), pixel_size_nm=px, nx=nx, ny=ny)
    opts: dict[str, Any] = {"max_gap_nm": job.max_gap_nm} if job.max_gap_nm is not None else {}
    if job.method == "kriging":
        stage("fit")  # the same fit reconstruct_kriging makes (same samples, same seed)
        params = fit_kriging(x, y, z)
        stage("predict")
        img, valid = reconstruct(x, y, z, grid, job.method, params=params, **opts)
    else:
        stage("grid")
        img, valid = reconstruct(x, y, z, grid, job.method, **opts)
    if not valid.any():
        gap_nm = job.max_gap_nm if job.max_gap_nm is not None else 3.0 * px
        gap = f"--max-gap-nm {job.max_gap_nm:g} nm" if job.max_gap_nm is not None else "3 pixels"
        if job.method in HULL_METHODS and _any_pixel_near(x, y, grid, gap_nm):
            raise ConfigError(
                f"{job.scan}: no pixel centre of the {ny}x{nx} map lies inside the samples' "
                f"convex hull ({job.method} maps only inside it, within {gap} of a sample); "
                "give a smaller --pixel-size-nm, or use rbf, kriging or biharmonic; nothing "
                "written"
            )
        raise ConfigError(
            f"{job.scan}: no pixel of the {ny}x{nx} map is within {gap} of a sample "
            f"({job.method}); nothing written"
        )
    stage("write")
    meta = {
        "scan": str(job.scan),
        "scan_run_uid": rec.run_uid,
        "method": job.method,
        "pixel_size_nm": px,
        "pixel_size_from": pixel_from,
        "samples": rec.n_committed,
        "sample": rec.sample,
        **opts,
    }
    gsf = Path(job.gsf) if job.gsf is not None else None
    mask = mask_path(gsf) if gsf is not None else None
    for p in (gsf, mask):
        if p is not None and p.exists() and not job.overwrite:
            raise ConfigError(f"{p}: exists; pass --overwrite to replace it")
    write_map(
        job.out,
        img,
        valid,
        x0_nm=float(x0),
        y0_nm=float(y0),
        pixel_size_nm=px,
        metadata=meta,
        overwrite=job.overwrite,
    )
    files = [job.out]
    if gsf is not None and mask is not None:
        filled = np.where(valid, img, np.nanmin(img[valid]))
        md = {
            "source": str(job.scan),
            "processing": [{"step": "reconstruct", "method": job.method}],
        }
        write_gsf(
            gsf,
            Topography(
                height_nm=filled, pixel_size_nm=px, origin_nm=(float(x0), float(y0)), metadata=md
            ),
        )
        write_gsf_mask(mask, valid, pixel_size_nm=px, origin_nm=(float(x0), float(y0)), metadata=md)
        files += [str(gsf), str(mask)]
    return {
        "shape": [ny, nx],
        "pixel_size_nm": px,
        "pixel_size_from": pixel_from,
        "image_pixel_size_nm": image_px,
        "coverage": float(valid.mean()),
        "files": files,
        "method": job.method,
    }
