"""What every scan job shares: the default tip speed, the start check, the sample's provenance
for ``/entry/sample``, and :func:`record_run` (open the stage, settle an external node at the
start, create the record, run the planner, close both however the run ends).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from instruments.factory import StageConfig, open_stage
from instruments.sim import PlantConfig
from spm_scan.base.errors import ConfigError
from spm_scan.base.serial import jsonable
from spm_scan.engine.planners import Planner
from spm_scan.engine.runner import MemorySink, ScanResult, Sink, StopRules, run_scan
from spm_scan.records.scan import ScanWriter
from spm_scan.sample.surface import Surface
from spm_scan.sample.topography import Topography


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

    def append(self, block: np.ndarray) -> None:
        self.writer.append(block)

    def set_lock(self, lock: dict[str, Any]) -> None:
        self.writer.set_lock(lock)

    def set_extra(self, group: str, items: dict[str, Any]) -> None:
        self.writer.set_extra(group, items)

    def close(self, exit_status: str, reason: str = "") -> None:
        try:
            self.writer.set_extra(self.group, self.items(reason))
        finally:
            self.writer.close(exit_status, reason)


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
    tables: dict[str, Any] | None = None,
    wrap: Callable[[ScanWriter], Sink] | None = None,
) -> tuple[ScanResult, MemorySink | None]:
    """Open the stage, create the scan record and run the planner: what every scan job shares.

    ``final_group = (name, items)`` writes ``/entry/<name>`` from ``items(reason)`` when the
    run ends, however it ends (the job's own results: track, contour); ``keep_rows`` also keeps
    every row in memory (figures); ``tables`` are the record's appendable tables
    (:class:`~spm_scan.records.scan.ScanWriter`) and ``wrap(writer)`` the sink that writes
    the record in the writer's place (explore: the rows, and its events into the tables).
    """
    sample_info = (
        sample_record(topo)
        if topo is not None
        else {"source": "carried by the external stage node"}
    )
    with open_stage(stage_cfg, surface=surface, dt_s=dt_s, seed=seed, start_nm=start_nm) as stage:
        settle = getattr(stage, "settle", None)
        if settle is not None and not stage_cfg.embedded:
            # an external node is where its last run left it: to the start, at rest there,
            # before the first recorded row (instruments.stage); 5 sigma of the sensor noise
            tol = max(step_nm, 5.0 * stage_cfg.plant.sensor_noise_nm)
            settle(*start_nm, tolerance_nm=tol)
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
            tables=tables,
        )
        first: Sink = writer if final_group is None else GroupAtCloseSink(writer, *final_group)
        sinks: list[Sink] = [wrap(writer) if wrap is not None else first]
        memory = MemorySink() if keep_rows else None
        if memory is not None:
            sinks.append(memory)
        result = run_scan(planner, stage, rules, step_nm=step_nm, sinks=tuple(sinks))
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
