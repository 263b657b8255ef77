"""The ``spm-scan track`` job: drift tracking with law (28) on a drifting simulated sample; the
record gets ``/entry/track``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from instruments.factory import StageConfig
from instruments.sim import PlantConfig, drift_max_speed_nm_s, load_drift_profile
from spm_scan.base.errors import check_positive
from spm_scan.control.design import check_drift_admissible, default_vmax_nm_s
from spm_scan.control.laws import Gains
from spm_scan.engine.runner import MemorySink, ProgressSink, ScanResult, StopRules
from spm_scan.engine.tracking import TrackConfig, TrackingPlanner
from spm_scan.jobs.common import PreparedSample
from spm_scan.jobs.scan import check_ticks

__all__ = [
    "TrackJob",
    "TrackResult",
    "run_track_job",
]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------
# the job behind `spm-scan track`
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class TrackJob:
    """One tracking run on a (simulated) drifting sample.

    Attributes
    ----------
    sample : SampleSpec or None
        The image the simulated stage carries (None: an external CAN node carries it, and
        its own drift).
    start_nm, heading_rad
        Seed position (nm) and heading (rad).
    drift_nm_s, drift_turn_rad_s, drift_profile
        The sample's drift applied in the simulated plant (velocity nm/s, turn rate rad/s,
        profile file CSV/JSON); also the expected drift that sets the default Vmax.
    vmax_nm_s : float or None
        Proposition 1's Vmax (default :func:`spm_scan.control.design.default_vmax_nm_s`).
    k1_rad_s, k2_s_nm : float or None
        Theorem 1 gains; None: designed from the sample around the seed.
    orbit_radius_nm, speed_nm_s, dt_s, estimator_tau_s
        As for ``scan``.
    duration_s : float
        Tracking time, s.
    window_loops : int
        Loops of the sliding drift fit.
    noise_nm, seed, stage, out, overwrite, strict
        As for ``scan``.
    """

    sample: Any
    start_nm: tuple[float, float]
    heading_rad: float = 0.0
    drift_nm_s: tuple[float, float] = (0.0, 0.0)
    drift_turn_rad_s: float = 0.0
    drift_profile: str | None = None
    vmax_nm_s: float | None = None
    k1_rad_s: float | None = None
    k2_s_nm: float | None = None
    orbit_radius_nm: float | None = None
    speed_nm_s: float | None = None
    dt_s: float = 1e-3
    estimator_tau_s: float = 0.0
    duration_s: float = 60.0
    window_loops: int = 16
    strict: bool = False
    noise_nm: float = 0.0
    seed: int = 0
    stage: StageConfig = field(default_factory=StageConfig)
    out: str = "track.h5"
    overwrite: bool = False

    def __post_init__(self) -> None:
        check_positive("duration_s", self.duration_s)
        check_positive("dt_s", self.dt_s)
        check_ticks(
            self.duration_s / self.dt_s,
            f"--duration-s {self.duration_s:g} s at --dt-s {self.dt_s:g} s",
        )
        if self.vmax_nm_s is not None:
            check_positive("vmax_nm_s", self.vmax_nm_s)

    def drifting_plant(self) -> PlantConfig:
        """The stage's plant with this job's drift applied."""
        prof = load_drift_profile(self.drift_profile) if self.drift_profile else ()
        return replace(
            self.stage.plant,
            drift_nm_s=self.drift_nm_s,
            drift_turn_rad_s=self.drift_turn_rad_s,
            drift_profile=prof,
        )


@dataclass(frozen=True, kw_only=True)
class TrackResult:
    """How a track ended: the scan's result and the track summary."""

    scan: ScanResult
    track: dict[str, Any]
    vmax_nm_s: float
    out: str

    def to_dict(self) -> dict[str, Any]:
        return {
            **self.scan.to_dict(),
            "track": self.track,
            "vmax_nm_s": self.vmax_nm_s,
            "out": self.out,
        }


def run_track_job(
    job: TrackJob,
    *,
    keep_rows: bool = False,
    progress: Callable[[float], None] | None = None,
    prepared: PreparedSample | None = None,
) -> tuple[TrackResult, MemorySink | None]:
    """The ``spm-scan track`` job: load, design (Theorem 1 + Proposition 1), connect, track, record.

    ``progress(t_s)`` is called after every block of control periods with the simulated time
    reached, s (the run ends at ``job.duration_s``); ``prepared``: ``job.sample`` already read
    and prepared.
    """
    from spm_scan.base.serial import jsonable
    from spm_scan.control.probe import ProbeConfig
    from spm_scan.jobs.climb import DEFAULT_ORBIT_PX, PIXEL_WITHOUT_IMAGE_NM
    from spm_scan.jobs.common import (
        check_start,
        default_speed_nm_s,
        job_sample,
        known_plant,
        record_run,
        with_height_noise,
    )
    from spm_scan.jobs.gains import resolve_gains

    plant = job.drifting_plant()
    topo = surface = None
    ps = job_sample(job.sample, prepared)
    if ps is not None:
        topo, surface = ps.topography, ps.surface
        check_start(surface, job.start_nm)
    speed = default_speed_nm_s(job.speed_nm_s, topo)
    vt = drift_max_speed_nm_s(plant)
    vmax = job.vmax_nm_s if job.vmax_nm_s is not None else default_vmax_nm_s(vt, speed)
    check_drift_admissible(vt, vmax, speed)
    given = (
        Gains(k1_rad_s=job.k1_rad_s, k2_s_nm=job.k2_s_nm)
        if job.k1_rad_s is not None and job.k2_s_nm is not None
        else None
    )
    px = float(topo.pixel_size_nm) if topo is not None else PIXEL_WITHOUT_IMAGE_NM
    r0 = job.orbit_radius_nm if job.orbit_radius_nm is not None else DEFAULT_ORBIT_PX * px
    probe = None
    if given is not None:
        gains, gains_info = given, {"gains": "given"}
        if topo is not None and surface is not None:
            gains, gains_info = resolve_gains(
                topo, surface, job.start_nm, speed_nm_s=speed, given=given, strict=job.strict
            )
    else:  # K1 from the orbit, K2 and the estimator designed from the probe at the seed
        gains, gains_info = (
            Gains(k1_rad_s=speed / r0, k2_s_nm=1.0),
            {"gains": "designed from the probe (docs/climb.md), then Theta1, Theta2 (39, 40)"},
        )
        # the test loop starts at the seed (not centred on it, as the climb's is): on a
        # drifting feature the centred start let the track acquire before its orbit had
        # converged, and the constant-drift fit over every good loop since carried it
        # (pto-particles, 0.5 nm/s: 0.484 +- 0.007 nm/s against 0.505 +- 0.003)
        probe = ProbeConfig(loop_radius_nm=r0, centred=False)
    known = known_plant(with_height_noise(replace(job.stage, plant=plant), job.noise_nm))
    cfg = TrackConfig(
        start_nm=job.start_nm,
        heading_rad=job.heading_rad,
        gains=gains,
        speed_nm_s=speed,
        dt_s=job.dt_s,
        estimator_tau_s=job.estimator_tau_s,
        vmax_nm_s=vmax,
        window_loops=job.window_loops,
        probe=probe,
        design=probe is not None,
        dac_lsb_nm=known.dac_lsb_nm if known is not None else 0.0,
        dac_zero_nm=known.travel_min_nm if known is not None else 0.0,
    )
    planner = TrackingPlanner(cfg)
    rules = StopRules(max_time_s=job.duration_s, stop_on_lock=False)
    stage_cfg = with_height_noise(replace(job.stage, plant=plant), job.noise_nm)
    if stage_cfg.kind == "can" and not stage_cfg.embedded and plant.drifts:
        log.warning(
            "track: the external node carries its own drift (stage-sim --drift-nm-s); "
            "--drift-nm-s here only sets the expected drift for Vmax"
        )
    config = {
        "job": jsonable(asdict(job)),
        "rules": asdict(rules),
        "gains_design": gains_info,
        "proposition1": {"drift_speed_nm_s": vt, "vmax_nm_s": vmax, "speed_nm_s": speed},
    }
    res, memory = record_run(
        planner,
        stage_cfg,
        rules,
        out=job.out,
        overwrite=job.overwrite,
        surface=surface,
        topo=topo,
        dt_s=job.dt_s,
        seed=job.seed,
        start_nm=job.start_nm,
        step_nm=speed * job.dt_s,
        config=config,
        controller={
            "law": "track",
            **{k: v for k, v in cfg.controller.to_dict().items() if not isinstance(v, dict)},
            **{f"gain_{k}": v for k, v in asdict(cfg.controller.gains).items()},
            "vmax_nm_s": vmax,
            "planner": json.dumps(planner.describe()),
        },
        final_group=("track", lambda reason: planner.record()),
        keep_rows=keep_rows,
        sinks=() if progress is None else (ProgressSink(progress),),
    )
    return TrackResult(scan=res, track=planner.summary(), vmax_nm_s=vmax, out=job.out), memory
