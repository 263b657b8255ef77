"""What every scan job shares: the sample read and prepared once (:class:`PreparedSample`),
the default tip speed, the start check, the sample's provenance for ``/entry/sample``, and
:func:`record_run` (open the stage, settle an external node at the start, create the record,
run the planner, close both however the run ends).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from instruments.factory import StageConfig, open_stage
from instruments.sim import PlantConfig
from instruments.stage import Settles
from spm_scan.base.errors import ConfigError
from spm_scan.base.serial import jsonable
from spm_scan.engine.events import HasTables
from spm_scan.engine.planners import Planner
from spm_scan.engine.runner import MemorySink, ScanResult, Sink, StopRules, run_scan
from spm_scan.records.scan import ScanWriter
from spm_scan.sample.spec import SampleSpec, load_sample
from spm_scan.sample.surface import Surface
from spm_scan.sample.topography import Topography


@dataclass(frozen=True)
class PreparedSample:
    """A sample read and prepared once: what a job scans.

    Attributes
    ----------
    spec : SampleSpec
        Where it came from and how it was prepared: what the job records (``/entry/sample``,
        its ``sha256``) and what a replay reads again.
    topography : Topography
        The prepared heights.
    surface : Surface
        Its continuous surface (the simulated stage's sample).
    """

    spec: SampleSpec
    topography: Topography
    surface: Surface


def prepare_sample(spec: SampleSpec) -> PreparedSample:
    """Read and prepare a sample (:func:`spm_scan.sample.spec.load_sample`), once."""
    topo, surface = load_sample(spec)
    return PreparedSample(spec=spec, topography=topo, surface=surface)


def job_sample(spec: SampleSpec | None, prepared: PreparedSample | None) -> PreparedSample | None:
    """A job's sample: ``prepared`` where the caller has it (it must be the job's, the same
    spec), else read and prepared here; None when an external node carries the sample."""
    if prepared is None:
        return prepare_sample(spec) if spec is not None else None
    if prepared.spec != spec:
        raise ConfigError(
            f"sample: the prepared sample {prepared.spec.path!r} is not the job's "
            f"({spec.path if spec is not None else 'carried by the external node'!r})"
        )
    return prepared


def check_start(surface: Surface, start_nm: tuple[float, float]) -> None:
    """``--start`` must lie on the sample's surface (a ConfigError naming its span otherwise)."""
    if not surface.contains(*start_nm):
        b = surface.bounds_nm
        raise ConfigError(
            f"--start: ({start_nm[0]:g}, {start_nm[1]:g}) nm is outside the sample, whose surface "
            f"spans x {b[0]:g}..{b[1]:g} nm, y {b[2]:g}..{b[3]:g} nm"
        )


def sample_record(topo: Topography) -> dict[str, Any]:
    """What ``/entry/sample`` holds: provenance and geometry."""
    md = dict(topo.metadata)
    return {
        "source": str(md.get("source", "")),
        "sha256": str(md.get("sha256", "")),
        "format": str(md.get("format", "")),
        "channel": str(md.get("channel", "")),
        "pixel_size_nm": float(topo.pixel_size_nm),
        "shape": list(topo.height_nm.shape),
        "origin_nm": list(topo.origin_nm),
        "processing": json.dumps(list(md.get("processing", [])), default=str),
    }


#: default tip speed, image pixels per second (1000 nm/s on the bundled 39 nm-pixel image)
DEFAULT_SPEED_PX_S = 25.0


def default_speed_nm_s(speed_nm_s: float | None, topo: Topography | None) -> float:
    """The given tip speed, or ``DEFAULT_SPEED_PX_S`` pixels per second (1000 nm/s without an image)."""
    if speed_nm_s is not None:
        return speed_nm_s
    return DEFAULT_SPEED_PX_S * float(topo.pixel_size_nm) if topo is not None else 1000.0


def with_height_noise(stage: StageConfig, noise_nm: float | None) -> StageConfig:
    """The stage with the probe's RMS height noise overridden (None or 0: the plant's own)."""
    if not noise_nm:
        return stage
    return replace(stage, plant=replace(stage.plant, height_noise_nm=noise_nm))


class GroupAtCloseSink:
    """The scan record, plus one ``/entry/<group>`` written from ``items(reason)`` as it closes."""

    def __init__(
        self, writer: ScanWriter, group: str, items: Callable[[str], dict[str, Any]]
    ) -> None:
        self.writer = writer
        self.group = group
        self.items = items

    def start(self, document: Mapping[str, Any]) -> None:
        self.writer.start(document)

    def append(self, block: np.ndarray) -> None:
        self.writer.append(block)

    def event(self, name: str, document: Mapping[str, Any]) -> None:
        self.writer.event(name, document)

    def close(self, exit_status: str, reason: str = "") -> None:
        try:
            self.writer.set_extra(self.group, self.items(reason))
        finally:
            self.writer.close(exit_status, reason)


class ReasonAtCloseSink:
    """The scan record, closed with the job's own words for the runner's reason
    (``words(reason)``: explore counts its path segment by segment)."""

    def __init__(self, sink: Sink, words: Callable[[str], str]) -> None:
        self.sink = sink
        self.words = words

    def start(self, document: Mapping[str, Any]) -> None:
        self.sink.start(document)

    def append(self, block: np.ndarray) -> None:
        self.sink.append(block)

    def event(self, name: str, document: Mapping[str, Any]) -> None:
        self.sink.event(name, document)

    def close(self, exit_status: str, reason: str = "") -> None:
        self.sink.close(exit_status, self.words(reason))


def record_run(
    planner: Planner,
    stage_cfg: StageConfig,
    rules: StopRules,
    *,
    out: str | Path,
    overwrite: bool,
    surface: Surface | None,
    topo: Topography | None,
    dt_s: float,
    seed: int,
    start_nm: tuple[float, float],
    step_nm: float,
    config: dict[str, Any],
    controller: dict[str, Any],
    final_group: tuple[str, Callable[[str], dict[str, Any]]] | None = None,
    keep_rows: bool = False,
    sinks: tuple[Sink, ...] = (),
    close_reason: Callable[[str], str] | None = None,
) -> tuple[ScanResult, MemorySink | None]:
    """Open the stage, create the scan record and run the planner: what every scan job shares.

    ``final_group = (name, items)`` writes ``/entry/<name>`` from ``items(reason)`` when the
    run ends, however it ends (the job's own results: track, contour); ``keep_rows`` also keeps
    every row in memory (figures); ``sinks`` receive the run's documents too (a progress
    report: :class:`~spm_scan.engine.events.ProgressSink`); ``close_reason(reason)`` is the
    record's reason for the runner's.  A planner's tables (:class:`~spm_scan.engine.events.
    HasTables`) are created with the record's layout.
    """
    sample_info = (
        sample_record(topo)
        if topo is not None
        else {"source": "carried by the external stage node"}
    )
    with open_stage(stage_cfg, surface=surface, dt_s=dt_s, seed=seed, start_nm=start_nm) as stage:
        if isinstance(stage, Settles) and not stage_cfg.embedded:
            # an external node is where its last run left it: to the start, at rest there,
            # before the first recorded row (instruments.stage); 5 sigma of the sensor noise
            tol = max(step_nm, 5.0 * stage_cfg.plant.sensor_noise_nm)
            stage.settle(*start_nm, tolerance_nm=tol)
        instrument = {
            **stage.describe(),
            "transport": {"direct": "in-process", "can": stage_cfg.interface}.get(
                stage_cfg.kind, f"plugin {stage_cfg.kind}"
            ),
            "embedded_node": stage_cfg.embedded,
            "stage_config": json.dumps(jsonable(asdict(stage_cfg))),
        }
        writer = ScanWriter(
            Path(out),
            config=config,
            instrument=instrument,
            sample=sample_info,
            controller=controller,
            overwrite=overwrite,
            tables=planner.tables if isinstance(planner, HasTables) else None,
        )
        record: list[Sink] = [
            writer if final_group is None else GroupAtCloseSink(writer, *final_group)
        ]
        if close_reason is not None:
            record[0] = ReasonAtCloseSink(record[0], close_reason)
        memory = MemorySink() if keep_rows else None
        if memory is not None:
            record.append(memory)
        result = run_scan(planner, stage, rules, step_nm=step_nm, sinks=(*record, *sinks))
    return result, memory


def _flat(d: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                out[f"{kk}"] = vv
        else:
            out[k] = v
    return out


def known_plant(stage: StageConfig) -> PlantConfig | None:
    """The stage physics the controller may rely on (its DAC, resonance, z bandwidth): the
    plant of the in-process stage or of the node this process starts; None for an external
    node (it describes itself only over the bus)."""
    if stage.kind == "direct" or stage.embedded:
        return stage.plant
    return None
