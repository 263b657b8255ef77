"""Every call of the Python API writes the file its ``spm-scan`` subcommand writes: the same
job configuration (``/entry/config_json`` but for the output's name), the same stage, the same
rows bit for bit; and it returns what is on disk."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import spm_scan
from spm_scan.cli import main
from spm_scan.records.scan import read_scan

SEED = (9674.0, 4132.0)
REGION = (9300.0, 3900.0, 9800.0, 4400.0)


def _text(d: Any) -> str:
    """JSON text of a record's group (arrays as lists, NaN as NaN: equal when equal)."""
    return json.dumps(d, sort_keys=True, default=lambda v: np.asarray(v).tolist())


def _without_out(config: dict[str, Any]) -> str:
    """The configuration but for the output's name and where the stage's settings came from
    (the command line's flags and files; a call gives them in code)."""
    job = {k: v for k, v in config.get("job", {}).items() if k != "out"}
    if isinstance(job.get("stage"), dict):
        job["stage"] = {k: v for k, v in job["stage"].items() if k not in ("sources", "bus_source")}
    return _text({**config, "job": job})


def _same_record(cli: Path, api: Path) -> None:
    a, b = read_scan(cli), read_scan(api)
    assert _without_out(a.config) == _without_out(b.config)
    # the same stage; where each setting came from is the command line's own (the flags, a
    # stage config file's keys), the API's call gives it in code
    stage_a, stage_b = (json.loads(r.instrument["stage_config"]) for r in (a, b))
    sources = stage_a.pop("sources")
    assert stage_b.pop("sources") == {} and all(isinstance(v, str) for v in sources.values())
    assert (stage_a.pop("bus_source", None) is None) == (stage_b.pop("bus_source", None) is None)
    assert stage_a == stage_b
    assert _text(a.sample) == _text(b.sample) and _text(a.lock) == _text(b.lock)
    assert a.exit_status == b.exit_status
    assert set(a.columns) == set(b.columns) and a.n_committed == b.n_committed > 0
    for k in a.columns:
        np.testing.assert_array_equal(a.columns[k], b.columns[k], err_msg=k)
    assert set(a.extras) == set(b.extras)


CASES = [
    (
        "scan with the noise, speed and precision of the command line",
        ["scan", "pto-particles", "--start", "9674", "4132", "--noise-nm", "0.2",
         "--speed-nm-s", "800", "--precision-nm", "0.5", "--seed", "3"],
        lambda out: spm_scan.scan("pto-particles", SEED, out=out, noise_nm=0.2, speed_nm_s=800,
                                  precision_nm=0.5, seed=3),
    ),
    (
        "scan with given gains and a path budget",
        ["scan", "pto-particles", "--start", "9674", "4132", "--k1", "30", "--k2", "0.05",
         "--max-path-nm", "3000", "--no-stop-on-lock", "--plant", "flexure-10um"],
        lambda out: spm_scan.scan("pto-particles", SEED, out=out, k1_rad_s=30, k2_s_nm=0.05,
                                  max_path_nm=3000, stop_on_lock=False, plant="flexure-10um"),
    ),
    (
        "scan over a CAN bus (virtual, the node here)",
        ["scan", "pto-particles", "--start", "9674", "4132", "--stage-config", "NODE4",
         "--max-path-nm", "800", "--can-interface", "virtual", "--can-channel", "api-vs-cli"],
        lambda out: spm_scan.scan("pto-particles", SEED, out=out, max_path_nm=800,
                                  stage={"kind": "can", "node_id": 4, "interface": "virtual",
                                         "channel": "api-vs-cli"}),
    ),
    (
        "raster (serpentine)",
        ["raster", "pto-particles", "--region", *map(str, REGION), "--lines", "6",
         "--pattern", "serpentine", "--noise-nm", "0.5"],
        lambda out: spm_scan.raster("pto-particles", region_nm=REGION, lines=6, out=out,
                                    pattern="serpentine", noise_nm=0.5),
    ),
    (
        "track of a drifting sample",
        ["track", "pto-particles", "--start", "9674", "4132", "--drift-nm-s", "0.5", "-0.3",
         "--drift-turn-rad-s", "0.01", "--duration-s", "4", "--window-loops", "8"],
        lambda out: spm_scan.track("pto-particles", SEED, out=out, drift_nm_s=(0.5, -0.3),
                                   drift_turn_rad_s=0.01, duration_s=4, window_loops=8),
    ),
    (
        "contour at half the particle's measured height",
        ["contour", "pto-particles", "--start", "9674", "4132", "--fraction", "0.5",
         "--higher-side", "left"],
        lambda out: spm_scan.contour("pto-particles", SEED, out=out, fraction=0.5, side=1),
    ),
]  # fmt: skip


@pytest.mark.parametrize(("what", "argv", "call"), CASES, ids=[c[0] for c in CASES])
def test_the_call_writes_what_the_subcommand_writes(
    what: str, argv: list[str], call: Any, tmp_path: Path
) -> None:
    if "NODE4" in argv:  # a stage config file: the can stage on node 4
        node4 = tmp_path / "node4.toml"
        node4.write_text('stage = "can"\n[node]\nid = 4\n')
        argv = [str(node4) if w == "NODE4" else w for w in argv]
    assert main([*argv, "--out", str(tmp_path / "cli.h5")]) == 0
    got = call(tmp_path / "api.h5")
    _same_record(tmp_path / "cli.h5", tmp_path / "api.h5")
    disk = read_scan(tmp_path / "api.h5")  # and what it returned is what is on disk
    for k, v in disk.columns.items():
        np.testing.assert_array_equal(got.columns[k], v)
    assert got.record.extras.keys() == disk.extras.keys()


def test_reconstruct_writes_what_the_subcommand_writes(tmp_path: Path) -> None:
    from spm_scan.records.maps import read_map

    run = spm_scan.scan("pto-particles", SEED, out=tmp_path / "s.h5")
    argv = ["reconstruct", str(run.path), "--method", "cubic", "--max-gap-nm", "30"]
    assert main([*argv, "--out", str(tmp_path / "cli.h5")]) == 0
    m = spm_scan.reconstruct(run, out=tmp_path / "api.h5", method="cubic", max_gap_nm=30)
    cli = read_map(tmp_path / "cli.h5")
    for k in ("image_nm", "valid", "x_nm", "y_nm"):
        np.testing.assert_array_equal(cli[k], getattr(m, k), err_msg=k)
    assert {k: v for k, v in cli["metadata"].items() if k != "out"} == {
        k: v for k, v in m.metadata.items() if k != "out"
    }


def test_sweep_writes_what_the_subcommand_writes(tmp_path: Path) -> None:
    from spm_scan.records.sweep import read_sweep

    argv = ["sweep", "pto-particles", "--param", "k2_scale=0.5,2", "--seeds", "3",
            "--features", "2", "--noise-nm", "0.3", "--tau-s", "0.01"]  # fmt: skip
    assert main([*argv, "--out", str(tmp_path / "cli.h5")]) == 0
    sw = spm_scan.sweep("pto-particles", out=tmp_path / "api.h5", grid={"k2_scale": [0.5, 2]},
                        seeds_per_point=3, features=2, noise_nm=0.3, estimator_tau_s=0.01)  # fmt: skip
    cli = read_sweep(tmp_path / "cli.h5")
    assert json.loads(cli["config_json"]) == sw.config
    assert sw.params == ["k2_scale"] and sw.state.complete
    for k, v in cli["points"].items():
        np.testing.assert_array_equal(v, sw.points[k], err_msg=k)
    for k, v in cli["climbs"].items():
        np.testing.assert_array_equal(v, sw.climbs()[k], err_msg=k)


def test_gains_is_what_the_subcommand_prints(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for argv, call in [
        (["--start", "9674", "4132", "--noise-nm", "0.3"], lambda: spm_scan.gains(
            "pto-particles", SEED, noise_nm=0.3)),
        (["--region", *map(str, REGION), "--k1", "40", "--k2", "0.02"], lambda: spm_scan.gains(
            "pto-particles", region_nm=REGION, k1_rad_s=40, k2_s_nm=0.02)),
    ]:  # fmt: skip
        capsys.readouterr()
        assert main(["gains", "pto-particles", *argv, "--json"]) == 0
        printed = json.loads(capsys.readouterr().out)
        assert json.loads(json.dumps(call().to_dict(), default=str)) == printed


def test_replay_is_scan_config(tmp_path: Path) -> None:
    """``replay(record)`` is ``scan --config record``: the recorded run, bit for bit."""
    run = spm_scan.scan("pto-particles", SEED, out=tmp_path / "s.h5", noise_nm=0.3, seed=7)
    assert main(["scan", "--config", str(run.path), "--out", str(tmp_path / "cli.h5")]) == 0
    again = spm_scan.replay(run.path, out=tmp_path / "api.h5")
    _same_record(tmp_path / "cli.h5", again.path)
    np.testing.assert_array_equal(again.columns["z_nm"], run.columns["z_nm"])
    other = spm_scan.replay(run.path, out=tmp_path / "o.h5", seed=8, max_path_nm=500)
    assert other.record.config["job"]["seed"] == 8 and other.path_nm < 600
    with pytest.raises(spm_scan.api.ConfigError, match="unknown option 'noise_nm'"):
        spm_scan.replay(run.path, out=tmp_path / "n.h5", noise_nm=1.0)


@pytest.mark.slow
def test_compare_writes_what_the_subcommand_writes(tmp_path: Path) -> None:
    """The comparison's table (every feature's errors and paths for the climb, atom tracking
    and the raster) is the command line's, number for number."""
    from spm_scan.reports.files import identify

    argv = ["compare", "pto-particles", "--features", "1", "--noise-nm", "0.3", "--seed", "2"]
    assert main([*argv, "--out", str(tmp_path / "cli.h5")]) == 0
    rep = spm_scan.compare(
        "pto-particles", out=tmp_path / "api.h5", features=1, noise_nm=0.3, seed=2
    )
    cli = identify(tmp_path / "cli.h5").describe(tmp_path / "cli.h5")
    api = identify(rep.path).describe(rep.path)
    assert _text({k: v for k, v in cli.items() if k != "file"}) == _text(
        {k: v for k, v in api.items() if k != "file"}
    )
    assert rep.aggregate["features"] == 1
