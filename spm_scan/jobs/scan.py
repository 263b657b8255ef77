"""The ``spm-scan scan`` job: one climb to an extremum, from the seed to the estimate, recorded
to HDF5 (the probe, the design, the lock tests and the lock included)."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import types
import typing
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from instruments.factory import StageConfig
from spm_scan.base.errors import ConfigError, RecordingError, check_positive, check_seed
from spm_scan.base.serial import jsonable, parse_json, read_text
from spm_scan.engine.planners import ReactivePlanner
from spm_scan.engine.runner import MemorySink, ScanResult, StopRules
from spm_scan.jobs.climb import ClimbSettings, climb_config
from spm_scan.jobs.common import (
    PreparedSample,
    _flat,
    check_start,
    job_sample,
    known_plant,
    prepare_sample,
    record_run,
    with_height_noise,
)
from spm_scan.jobs.gains import resolve_gains
from spm_scan.sample.registry import resolve_sample
from spm_scan.sample.spec import SampleSpec
from spm_scan.sample.surface import Surface
from spm_scan.sample.topography import Topography

__all__ = [
    "MAX_TICKS",
    "ScanJob",
    "check_ticks",
    "replay_scan_job",
    "run_scan_job",
    "scan_job_from_config",
]

log = logging.getLogger(__name__)

MAX_TICKS = 10**8
"""The most control periods one scan-like job may run (``scan``: path / (V dt) and time / dt;
``track``: duration / dt): 27.8 h of simulated time at the default 1 ms period, 6.4 GB of rows
before compression (a climb's record measured 33 B per row, 3.3 GB), about 25 minutes on the
direct stage (70,000 periods/s measured on the loaded 2-core test machine).  A larger budget
is refused before any work: a typo such as ``--duration-s 1e12`` would otherwise run until
killed, writing all the while."""


def check_ticks(ticks: float, what: str) -> None:
    """Refuse a budget of more than :data:`MAX_TICKS` control periods (``what`` says which
    options make it, for the one-line error)."""
    if not ticks <= MAX_TICKS:  # also NaN
        raise ConfigError(
            f"{what} is {ticks:.3g} control periods, above the limit of {MAX_TICKS:.0e} "
            f"({MAX_TICKS * 1e-3 / 3600:.3g} h of simulated time at 1 ms); give a smaller budget"
        )


@dataclass(frozen=True, kw_only=True)
class ScanJob:
    """One climb to an extremum, recorded.

    Attributes
    ----------
    sample : SampleSpec or None
        The image the simulated stage carries (None: an external CAN node carries it).
    start_nm : (float, float)
        Seed position.
    heading_rad : float
        Initial heading.
    climb : ClimbSettings
        Law, speed, period, orbit, gains (given or designed from the probe), estimator, the
        lock's refinement and the precision asked (:mod:`spm_scan.jobs.climb`).
    max_path_nm, max_time_s : float or None
        Budgets (default: 400 circumferences of the climbing orbit plus twice the image's
        size, if neither is given).
    stop_on_lock : bool
        Stop when the estimate is complete.
    noise_nm : float
        RMS height noise of the simulated probe (0: the plant's own).
    seed : int
        Noise generator seed.
    stage : StageConfig
        Which stage (direct or CAN, transport, node) and its physics.
    out : str
        HDF5 file to write.
    overwrite : bool
        Replace an existing file.
    """

    sample: SampleSpec | None
    start_nm: tuple[float, float]
    heading_rad: float = 0.0
    climb: ClimbSettings = field(default_factory=ClimbSettings)
    max_path_nm: float | None = None
    max_time_s: float | None = None
    stop_on_lock: bool = True
    noise_nm: float = 0.0
    seed: int = 0
    stage: StageConfig = field(default_factory=StageConfig)
    out: str = "scan.h5"
    overwrite: bool = False

    def __post_init__(self) -> None:
        check_seed("seed", self.seed)
        check_positive("noise_nm", self.noise_nm, allow_zero=True)
        if self.max_path_nm is not None:
            check_positive("max_path_nm", self.max_path_nm)
        if self.max_time_s is not None:
            check_positive("max_time_s", self.max_time_s)


def run_scan_job(
    job: ScanJob, *, keep_rows: bool = False, prepared: PreparedSample | None = None
) -> tuple[ScanResult, MemorySink | None]:
    """The ``spm-scan scan`` job: load, connect, probe, design, climb, lock, record.

    Parameters
    ----------
    job : ScanJob
        What to do.
    keep_rows : bool
        Also keep every row in memory (for figures) and return that sink.
    prepared : PreparedSample, optional
        ``job.sample`` already read and prepared (not read again).
    """
    topo: Topography | None = None
    surface: Surface | None = None
    ps = job_sample(job.sample, prepared)
    if ps is not None:
        topo, surface = ps.topography, ps.surface
        check_start(surface, job.start_nm)
    stage = with_height_noise(job.stage, job.noise_nm)
    plant = known_plant(stage)
    cfg = climb_config(
        job.climb,
        start_nm=job.start_nm,
        heading_rad=job.heading_rad,
        pixel_size_nm=float(topo.pixel_size_nm) if topo is not None else None,
        plant=plant,
    )
    c = cfg.controller
    max_path = job.max_path_nm
    if max_path is None and job.max_time_s is None:
        extra = 2.0 * max(topo.size_nm) if topo is not None else 0.0
        max_path = 400.0 * 2.0 * math.pi * c.orbit_radius_nm + extra
    rules = StopRules(
        max_path_nm=max_path, max_time_s=job.max_time_s, stop_on_lock=job.stop_on_lock
    )
    step_nm = c.speed_nm_s * c.dt_s
    check_ticks(rules.max_ticks(step_nm, c.dt_s), _budget_words(rules, step_nm, c.dt_s))
    gains_info: dict[str, Any] = {"gains": "designed from the probe (docs/climb.md)"}
    given = job.climb.given_gains
    if given is not None:
        gains_info = {"gains": "given"}
        if topo is not None and surface is not None and job.climb.law != "known-gradient":
            _, gains_info = resolve_gains(
                topo,
                surface,
                job.start_nm,
                speed_nm_s=c.speed_nm_s,
                law=job.climb.law,
                given=given,
                strict=job.climb.strict,
            )
    planner = ReactivePlanner(cfg)
    config = {"job": jsonable(asdict(job)), "rules": asdict(rules), "gains_design": gains_info}
    if job.sample is not None and topo is not None:
        # where the file was, absolute, beside its hash: a replay from another directory
        # finds it (the job keeps the path as given)
        config["sample_file"] = {
            "path": os.path.abspath(resolve_sample(job.sample.path)[0]),
            "sha256": str(topo.metadata.get("sha256") or ""),
        }
    return record_run(
        planner,
        stage,
        rules,
        out=job.out,
        overwrite=job.overwrite,
        surface=surface,
        topo=topo,
        dt_s=c.dt_s,
        seed=job.seed,
        start_nm=job.start_nm,
        step_nm=step_nm,
        config=config,
        controller={
            "law": c.law,
            **_flat(c.to_dict()),
            "planner": json.dumps(planner.describe()),
        },
        keep_rows=keep_rows,
    )


def _budget_words(rules: StopRules, step_nm: float, dt_s: float) -> str:
    """What makes a scan's tick budget, for :func:`check_ticks`'s message."""
    parts = []
    if rules.max_path_nm is not None:
        parts.append(
            f"path {rules.max_path_nm:g} nm at {step_nm:.4g} nm per control period "
            "(--max-path-nm, --speed-nm-s, --dt-s)"
        )
    if rules.max_time_s is not None:
        parts.append(f"time {rules.max_time_s:g} s at --dt-s {dt_s:g} s (--max-time-s)")
    return "the budget, " + " and ".join(parts) + ","


# --------------------------------------------------------------------------------------
# replay of a recorded job: `spm-scan scan --config FILE.h5|FILE.json`
# --------------------------------------------------------------------------------------
def _from_json(tp: Any, value: Any, where: str) -> Any:
    """``value`` (plain JSON, as :func:`~spm_scan.base.serial.jsonable` wrote it) as an
    instance of the annotation ``tp``: dataclasses field by field, tuples back from lists.
    A value that does not fit is a ConfigError naming its place (``where``)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        failed: ConfigError | None = None
        for inner in [a for a in args if a is not type(None)]:  # the first that fits
            try:
                return _from_json(inner, value, where)
            except ConfigError as exc:
                failed = exc
        raise failed or ConfigError(f"{where}: expected a value, got {value!r}")
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected an object, got {value!r}")
        hints = typing.get_type_hints(tp)
        names = {f.name for f in dataclasses.fields(tp) if f.init}
        unknown = sorted(set(value) - names)
        if unknown:
            raise ConfigError(f"{where}: unknown field {unknown[0]!r} (not a {tp.__name__})")
        kwargs = {
            name: _from_json(hints[name], value[name], f"{where}.{name}")
            for name in names
            if name in value
        }
        try:
            return tp(**kwargs)
        except TypeError as exc:  # a field without a default is missing
            raise ConfigError(f"{where}: {exc}") from None
    if origin is tuple:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_from_json(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(
            _from_json(a, v, f"{where}[{i}]")
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected an object, got {value!r}")
        return dict(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is int or tp is bool or tp is str:
        if type(value) is not tp:
            raise ConfigError(f"{where}: expected {tp.__name__}, got {value!r}")
        return value
    return value  # Any


def scan_job_from_config(config: Mapping[str, Any], *, source: str) -> ScanJob:
    """The :class:`ScanJob` a scan record's ``/entry/config_json`` holds (its ``job``; a bare
    job object is taken too).  ConfigError, naming ``source``, when it is not a scan's job
    (a track, raster or contour record, another version's fields) or a value is invalid."""
    job = config.get("job", config)
    if not isinstance(job, Mapping):
        raise ConfigError(f"{source}: the configuration's job is not an object")
    try:
        built: ScanJob = _from_json(ScanJob, job, "job")
    except ConfigError as exc:
        raise ConfigError(
            f"{source}: not the configuration of a `spm-scan scan` job that can be replayed: {exc}"
        ) from None
    return built


def _read_config(path: Path) -> tuple[dict[str, Any], str]:
    """The configuration (and the sample's recorded sha256, "" if unknown) of a scan record
    (``.h5``) or of a JSON file holding the same object as its ``config_json`` (its
    ``sample_file``)."""
    if path.suffix.lower() == ".json":
        config = parse_json(read_text(path, what=str(path), limit=1 << 20), what=str(path))
        if not isinstance(config, dict):
            raise ConfigError(f"{path}: expected a JSON object (a scan's config_json)")
        return config, str(_sample_file(config).get("sha256") or "")
    from spm_scan.records.scan import read_scan

    rec = read_scan(path)
    sha = rec.sample.get("sha256")
    if sha is not None and not isinstance(sha, str):  # an edited record
        raise RecordingError(
            f"{path}: /entry/sample/sha256 is not a digest; the sample cannot be checked"
        )
    return dict(rec.config), sha or ""


def _loopback(host: Any) -> bool:
    """``localhost`` or a loopback address (no name is looked up)."""
    import ipaddress

    if not isinstance(host, str):
        return False
    if host.lower().rstrip(".") == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _sample_file(config: Mapping[str, Any]) -> dict[str, Any]:
    """The recorded ``sample_file`` (absolute path, sha256), ``{}`` if absent or malformed."""
    d = config.get("sample_file")
    return {k: v for k, v in d.items() if isinstance(v, str)} if isinstance(d, Mapping) else {}


def _recorded_sample(job: ScanJob, config: Mapping[str, Any]) -> ScanJob:
    """``job`` with its sample file found where it was recorded: a relative path was relative
    to the directory the scan ran in (a bundled dataset's name stays a name: the registry
    gives its channel and pixel size)."""
    if job.sample is None:
        return job
    given = job.sample.path
    recorded = _sample_file(config).get("path")
    if not recorded or Path(given).is_absolute() or not Path(recorded).is_file():
        return job
    if Path(resolve_sample(given)[0]) != Path(given):  # a registry name
        return job
    return replace(job, sample=replace(job.sample, path=recorded))


def replay_scan_job(
    path: str | Path,
    *,
    out: str,
    overwrite: bool = False,
    allow_remote_bus: bool = False,
    **overrides: Any,
) -> tuple[ScanJob, PreparedSample]:
    """The job recorded in ``path`` (a scan record, or its ``config_json`` as a JSON file),
    and its sample read and prepared once (its sha256 checked on it), to be run again with
    ``run_scan_job(job, prepared=...)``: the same sample, seed, stage and settings give the
    same rows, bit for bit.

    A recorded bus that connects to another machine (a ``host`` in its ``bus_config`` that is
    not loopback: a file can say anything) is refused unless ``allow_remote_bus``
    (``--allow-remote-bus`` on the command line).

    Only the outputs change: ``out``, ``overwrite``; a CAN log is not written again.
    ``overrides`` replace top-level fields of the job (``seed``, ``max_path_nm``,
    ``max_time_s``, ``stop_on_lock``): the run is then no longer the recorded one.

    Raises ConfigError (one line naming the file) when the job cannot be replayed: a scan on
    an external CAN node (the node carries the sample, its drift and its clock; none of them
    is in the record), a sample file whose bytes are no longer the recorded ones, a record of
    another job (track, raster, contour).
    """
    p = Path(path)
    config, recorded_sha = _read_config(p)
    job = _recorded_sample(scan_job_from_config(config, source=str(p)), config)
    if job.sample is None or (job.stage.kind == "can" and not job.stage.embedded):
        raise ConfigError(
            f"{p}: cannot be replayed: the scan ran on an external CAN node, which carries the "
            "sample, its drift and its clock (none of them is in the record)"
        )
    if job.stage.kind not in ("direct", "can"):
        raise ConfigError(
            f"{p}: cannot be replayed: the scan ran on the plug-in stage {job.stage.kind!r}, "
            "whose state is not in the record"
        )
    host = job.stage.bus_config.get("host") if job.stage.kind == "can" else None
    if host is not None and not allow_remote_bus and not _loopback(host):
        raise ConfigError(
            f"{p}: the recorded bus connects to {host!r}, not this machine; pass "
            "--allow-remote-bus to replay it there"
        )
    if job.stage.kind == "can" and job.stage.mode == "realtime":
        log.warning(
            "%s: the node ran on its own clock (node.mode = realtime): the replay's rows will not be "
            "bit-identical",
            p,
        )
    unknown = sorted(set(overrides) - {"seed", "max_path_nm", "max_time_s", "stop_on_lock"})
    if unknown:
        raise ConfigError(f"replay: cannot override {unknown[0]!r}")
    prepared = prepare_sample(job.sample)
    if recorded_sha:
        now = str(prepared.topography.metadata.get("sha256") or "")
        if now and now != recorded_sha:
            raise ConfigError(
                f"{p}: cannot be replayed exactly: the sample {job.sample.path} is no longer the "
                f"recorded file (sha256 {now[:12]}..., recorded {recorded_sha[:12]}...)"
            )
    again = replace(
        job, out=out, overwrite=overwrite, stage=replace(job.stage, can_log=None), **overrides
    )
    return again, prepared
