"""``explore`` over CAN with an external node: the node (``spm-scan stage-sim``, another process,
through the socketcand hub ``spm-scan can-hub``) carries the sample; the controller has no image,
only the stage's readings, and finds the same features as the direct stage."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from instruments.factory import StageConfig
from spm_scan.jobs.climb import ClimbSettings
from spm_scan.jobs.explore import ExploreJob, run_explore_job
from spm_scan.records.scan import read_scan
from spm_scan.sample.spec import SampleSpec
from tests.children import first_line, stop
from tests.instruments.test_cross_process import READY_S, _spawn, hub  # noqa: F401
from tests.spm_scan.jobs.explore_fields import field, plant_for, write_field

TWO = ((16.4, 30.2, 5.0, 2.4), (33.1, 17.6, 6.0, 2.5))


def test_explore_over_the_hub_finds_what_the_direct_stage_finds(hub, tmp_path: Path) -> None:  # noqa: F811
    topo = field(TWO, n_px=48)
    sample = write_field(tmp_path / "two.gsf", topo)
    plant = plant_for(topo)
    region = (0.75, 0.75, 47.25, 47.25)  # the surface spans the pixel centres, 0.5 .. 47.5
    common = {"region_nm": region, "relocks": 0, "seed": 3}
    direct = run_explore_job(
        ExploreJob(
            sample=SampleSpec(path=sample),
            stage=StageConfig(kind="direct", plant=plant),
            out=str(tmp_path / "direct.h5"),
            **common,
        )
    )
    node = _spawn(
        ["stage-sim", sample, "--can-interface", "socketcand", "--can-config", json.dumps(hub),
         "--noise-nm", str(plant.height_noise_nm), "--seed", "3", "--start", "2", "1"]
    )  # fmt: skip
    try:
        assert first_line(node, READY_S).startswith("node 1 ready on socketcand:vcan0")
        can = run_explore_job(
            ExploreJob(
                sample=None,  # the node carries it: the controller has the readings only
                climb=ClimbSettings(orbit_radius_nm=1.0, speed_nm_s=25.0),
                stage=StageConfig(
                    kind="can",
                    interface="socketcand",
                    bus_config=dict(hub),
                    embedded_node=False,
                    timeout_s=2.0,
                    plant=plant,
                ),
                out=str(tmp_path / "can.h5"),
                **common,
            )
        )
    finally:
        stop(node)
    assert direct.exit_status == can.exit_status == "success"
    assert len(direct.features) == len(can.features) == 2
    a = np.array([(f["x_nm"], f["y_nm"]) for f in direct.features])
    b = np.array([(f["x_nm"], f["y_nm"]) for f in can.features])
    for p in a:  # the same features, to a few hundredths of a pixel (different noise draws)
        assert np.hypot(*(b - p).T).min() < 0.05 * topo.pixel_size_nm
    rec = read_scan(tmp_path / "can.h5")
    assert rec.sample["source"] == "carried by the external stage node"
    assert rec.instrument["settle"]["periods"] > 0  # the node was settled at the probe's start
    assert rec.extras["features"]["x_nm"].size == 2
