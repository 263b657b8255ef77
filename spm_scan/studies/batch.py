"""``spm-scan batch``: the comparison on many images, in parallel, resumable.

Each input (a path, a glob or a registry name) is one *job*: ``compare`` on that image,
written to ``OUT/<name>/`` (``report.h5``, figures, ``result.json``).  ``result.json`` is
written last and atomically (temporary file + rename): its presence with the same
configuration hash is what ``--resume`` trusts, so an interrupted batch continues where it
stopped and a finished image is never redone.  A failing image is recorded (its error in
``result.json`` and in the summary) and does not stop the others.

Execution: in-process (``jobs=1``), a local process pool (``jobs=N``; BLAS pinned to one
thread per worker), or a dask.distributed cluster (``scheduler="tcp://host:port"``, extra
``distributed``).  The same jobs give the same results whichever runs them: every job is
seeded from the configuration only.

The dataset summary: ``summary.csv`` (one row per feature), ``summary.h5`` (the same table,
per-image aggregates, the overall aggregate, failures) and ``summary.png`` (not with
``--no-figures``).
"""

from __future__ import annotations

import glob
import hashlib
import json
import logging
import os
import time
import traceback
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from spm_scan.base.errors import ConfigError, SpmScanError
from spm_scan.base.files import Input, Output, atomic_path, check_paths
from spm_scan.base.serial import json_default_or_str, parse_json, read_text, sha256_file
from spm_scan.jobs.compare import CompareConfig, config_dict
from spm_scan.records.report import has_summary
from spm_scan.reports.summary import SUMMARY_NAMES, summary_names, write_summary
from spm_scan.sample.levelling import Preprocessing

__all__ = [
    "BatchJob",
    "BatchResult",
    "expand_inputs",
    "folder_name",
    "run_batch",
    "run_image_job",
    "summary_names",
]

log = logging.getLogger(__name__)

THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")

IMAGE_FILES = ("report.h5", "result.json")
"""What every image's folder holds besides its figures."""


def folder_name(stem: str) -> str:
    """A per-image folder name of its own: never empty, ``.``, ``..``, hidden or holding a
    separator (an input named ``...gsf`` has the stem ``..``, whose report landed in the
    parent of ``--out``).  A leading dot and separators become ``_``."""
    name = stem.replace("/", "_").replace("\\", "_").replace("\0", "_")
    if name.startswith("."):
        name = "_" + name[1:]
    return name or "_"


@dataclass(frozen=True, kw_only=True)
class BatchJob:
    """One image of a batch.

    Attributes
    ----------
    name : str
        Output folder name (unique in the batch).
    path : str
        Image file.
    channel : str or None
        Channel of a multi-channel file.
    pixel_size_nm : float or None
        For files that store none.
    preprocessing : Preprocessing
        As for ``scan``.
    compare : CompareConfig
        The comparison.
    figures : bool
        Write the per-image figures.
    """

    name: str
    path: str
    channel: str | None = None
    pixel_size_nm: float | None = None
    preprocessing: Preprocessing = field(default_factory=Preprocessing)
    compare: CompareConfig = field(default_factory=CompareConfig)
    figures: bool = True

    def config_hash(self) -> str:
        """Hash of everything that determines the job's result (and the input file's bytes)."""
        d = {
            "path": self.path,
            "channel": self.channel,
            "pixel_size_nm": self.pixel_size_nm,
            "preprocessing": asdict(self.preprocessing),
            "compare": config_dict(self.compare),
            "figures": self.figures,
            "input_sha256": _input_sha256(self.path),
        }
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()


def _input_sha256(path: str) -> str:
    """The input's digest, "" when it cannot be read (the job then fails and says why)."""
    try:
        return sha256_file(path)
    except OSError:
        return ""


def expand_inputs(inputs: Iterable[str]) -> list[tuple[str, str, str | None, float | None]]:
    """Paths, globs and registry names -> ``(name, path, channel, pixel_size_nm)``, in order, unique."""
    from spm_scan.sample import registry as registry

    out: list[tuple[str, str, str | None, float | None]] = []
    seen: set[str] = set()
    for item in inputs:
        matches = sorted(glob.glob(item)) if any(c in item for c in "*?[") else []
        if matches:
            entries = [(Path(m).stem, m, None, None) for m in matches if Path(m).is_file()]
        elif Path(item).is_file():
            entries = [(Path(item).stem, item, None, None)]
        else:
            if os.path.lexists(item):  # a folder, a FIFO, a link loop: the one check says which
                check_paths([], [Input(item, "batch input")])
            resolve = getattr(registry, "resolve_sample", None)
            if resolve is None:
                raise ConfigError(f"batch input {item!r}: no such file or glob match")
            path, channel, px = resolve(item)
            if not Path(path).is_file():
                raise ConfigError(
                    f"batch input {item!r}: no such file, glob match or registry name"
                )
            entries = [(item if str(path) != item else Path(item).stem, str(path), channel, px)]
        for name, path, channel, px in entries:
            key = str(Path(path).resolve()) + f"#{channel}"
            if key in seen:
                continue
            seen.add(key)
            name = folder_name(name)
            base, k = name, 2
            # the summary's own names are taken (images named summary.csv.gsf)
            while name in SUMMARY_NAMES or any(n == name for n, *_ in out):
                name = f"{base}-{k}"
                k += 1
            out.append((name, str(path), channel, px))
    if not out:
        raise ConfigError("batch: no input images (paths, globs or registry names)")
    return out


def run_image_job(job: BatchJob, out_dir: str) -> dict[str, Any]:
    """Run one image's comparison into ``out_dir/job.name``; return its ``result.json`` content.

    Never raises for a bad image: the error is recorded in the result.
    """
    from spm_scan.jobs.compare import compare_sample
    from spm_scan.reports.compare import write_figures, write_report
    from spm_scan.sample.spec import SampleSpec

    folder = Path(out_dir) / job.name
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    result: dict[str, Any] = {"name": job.name, "path": job.path, "config_hash": job.config_hash()}
    try:
        spec = SampleSpec(
            path=job.path,
            pixel_size_nm=job.pixel_size_nm,
            channel=job.channel,
            preprocessing=job.preprocessing,
        )
        cmp = compare_sample(spec, job.compare)
        write_report(cmp, folder / "report.h5", overwrite=True)
        if job.figures:
            write_figures(cmp, folder)
        result.update(status="done", pixel_size_nm=cmp.pixel_size_nm, **cmp.to_json())
    except SpmScanError as exc:
        result.update(status="failed", error=f"{type(exc).__name__}: {exc}".splitlines()[0])
    except Exception as exc:  # a bug or a library failure on one image must not stop the batch
        log.error("batch image %s failed:\n%s", job.name, traceback.format_exc())
        result.update(status="failed", error=f"{type(exc).__name__}: {exc}".splitlines()[0])
    result["seconds"] = time.perf_counter() - t0
    with atomic_path(folder / "result.json", what="the image's result") as tmp:
        tmp.write_text(json.dumps(result, default=json_default_or_str))
    return result


def _check_folders(jobs: list[BatchJob], out: Path, *, figures: bool) -> None:
    """Before any work: every image's folder is a name of its own inside ``out`` (not the
    summary's), and every file the batch writes can be written
    (:func:`~spm_scan.base.files.check_paths`)."""
    from spm_scan.reports.compare import FIGURE_NAMES

    names = [j.name for j in jobs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"batch: two images share the folder name {dup[0]!r}")
    outputs = [Output(out, "--out", folder=True)]
    outputs += [
        Output(out / n, f"--out's {n}", replace=True) for n in summary_names(figures=figures)
    ]
    root = os.path.realpath(out)
    for j in jobs:
        folder = out / j.name
        if (
            j.name != folder_name(j.name)
            or j.name in SUMMARY_NAMES
            or os.path.dirname(os.path.realpath(folder)) != root
        ):
            raise ConfigError(
                f"batch image {j.name!r}: its folder {folder} would not be a folder of its own "
                f"inside --out {out}"
            )
        outputs.append(Output(folder, f"image {j.name}'s folder", folder=True))
        written = IMAGE_FILES + (FIGURE_NAMES if j.figures else ())
        outputs += [Output(folder / n, f"image {j.name}'s {n}", replace=True) for n in written]
    check_paths(outputs, [Input(j.path, f"batch input {j.name}") for j in jobs])


RESULT_FIELDS: dict[str, type | tuple[type, ...]] = {
    "name": str,
    "path": str,
    "config_hash": str,
    "status": str,
    "features": list,
    "aggregate": dict,
    "seconds": (int, float),
}
"""The fields of a ``result.json`` that ``--resume`` reads, and their JSON types."""


def _finished(job: BatchJob, out_dir: str) -> dict[str, Any] | None:
    """The image's earlier result, if it finished with the same configuration (and its report
    opens); None to compare it (again).  A ``result.json`` that is not one this program
    wrote (not JSON, not an object, fields of the wrong type) is a ConfigError naming it:
    it is not replaced without being asked."""
    p = Path(out_dir) / job.name / "result.json"
    if not p.exists():
        return None
    what = f"{p}: not a batch result"
    try:
        d = parse_json(read_text(p, what=str(p)), what=what, nan=True)  # its NaN medians
    except ConfigError as exc:
        raise ConfigError(f"{exc}; delete it to compare the image again") from None
    if not isinstance(d, dict):
        raise ConfigError(
            f"{what} (a JSON {type(d).__name__}); delete it to compare the image again"
        )
    for key, kind in RESULT_FIELDS.items():
        if key in d and (isinstance(d[key], bool) or not isinstance(d[key], kind)):
            raise ConfigError(f"{what} ({key}: {d[key]!r}); delete it to compare the image again")
    if d.get("config_hash") != job.config_hash() or d.get("status") != "done":
        return None
    report = p.parent / "report.h5"
    ok = has_summary(report)  # the report must be there and open, not only its result.json
    if not ok:
        log.warning("%s: report.h5 missing or unreadable: comparing the image again", job.name)
    return d if ok else None


@dataclass(frozen=True, kw_only=True)
class BatchResult:
    """What a batch did."""

    results: tuple[dict[str, Any], ...]
    skipped: tuple[str, ...]
    seconds: float
    summary_files: tuple[str, ...]

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.results if r.get("status") != "done"]


def _pool_env() -> dict[str, str | None]:
    old = {k: os.environ.get(k) for k in THREAD_ENV}
    for k in THREAD_ENV:
        os.environ[k] = "1"
    return old


def _restore_env(old: dict[str, str | None]) -> None:
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def run_batch(
    jobs: list[BatchJob],
    out_dir: str,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    resume: bool = False,
    progress: Callable[[dict[str, Any]], None] | None = None,
    figures: bool = True,
) -> BatchResult:
    """Run every job (skipping finished ones with ``resume``), then write the summary.

    ``figures`` False: no ``summary.png`` (the per-image figures are each job's ``figures``).
    """
    if not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"--jobs: expected an integer >= 1, got {workers!r}")
    out = Path(out_dir)
    _check_folders(jobs, out, figures=figures)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    todo, results, skipped = [], {}, []
    for j in jobs:
        done = _finished(j, out_dir) if resume else None
        if done is not None:
            results[j.name] = done
            skipped.append(j.name)
        else:
            todo.append(j)
    if scheduler:
        for r in _run_dask(todo, out_dir, scheduler):
            results[r["name"]] = r
            if progress:
                progress(r)
    elif workers == 1 or len(todo) <= 1:
        for j in todo:
            r = run_image_job(j, out_dir)
            results[r["name"]] = r
            if progress:
                progress(r)
    else:
        import multiprocessing as mp

        old = _pool_env()
        try:
            with ProcessPoolExecutor(
                max_workers=workers, mp_context=mp.get_context("spawn")
            ) as pool:
                futures = [pool.submit(run_image_job, j, out_dir) for j in todo]
                try:
                    for fut in as_completed(futures):
                        r = fut.result()
                        results[r["name"]] = r
                        if progress:
                            progress(r)
                except KeyboardInterrupt:  # Ctrl-C, SIGTERM (spm_scan.base.errors.Terminated)
                    # stop now, not after the running images: their reports are written whole
                    # or not at all, so --resume redoes exactly the unfinished ones
                    pool.shutdown(wait=False, cancel_futures=True)
                    for proc in list((getattr(pool, "_processes", None) or {}).values()):
                        proc.terminate()
                    raise
        finally:
            _restore_env(old)
    ordered = tuple(results[j.name] for j in jobs if j.name in results)
    files = write_summary(ordered, out, figures=figures)
    return BatchResult(
        results=ordered,
        skipped=tuple(skipped),
        seconds=time.perf_counter() - t0,
        summary_files=tuple(str(p) for p in files),
    )


def _run_dask(todo: list[BatchJob], out_dir: str, scheduler: str) -> Iterable[dict[str, Any]]:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise ConfigError(
            "--scheduler needs dask.distributed: pip install spm-scan[distributed]"
        ) from None
    try:
        client = Client(scheduler, timeout=10)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        what = " ".join(str(exc).split()) or type(exc).__name__
        raise ConfigError(
            f"--scheduler {scheduler}: cannot connect to a dask scheduler there ({what}); "
            "expected a running scheduler's address, e.g. tcp://HOST:8786"
        ) from None
    try:
        futures = client.map(run_image_job, todo, out_dir=out_dir, pure=False)
        for fut in dask_completed(futures):
            yield fut.result()
    finally:
        client.close()
