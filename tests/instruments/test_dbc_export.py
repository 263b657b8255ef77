"""``spm-scan dbc --node-id N``: the database a bus analyser decodes node N's traffic with
(frame ids base + N); checked on the frames of a real run over python-can's virtual bus, with
cantools' API and its ``cantools decode`` command."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest

from instruments.protocol import BASE_IDS, DATABASE, Protocol, concrete_dbc
from spm_scan.cli import main

NODE = 5


@pytest.mark.parametrize("node", [1, NODE, 127])
def test_the_concrete_database_is_the_base_one_at_the_node_ids(node):
    db = cantools.database.load_string(concrete_dbc(node), database_format="dbc", strict=True)
    assert {m.name for m in db.messages} == {m.name for m in DATABASE.messages}
    for base in DATABASE.messages:
        m = db.get_message_by_name(base.name)
        assert m.frame_id == base.frame_id + node and m.length == base.length
        assert not m.is_extended_frame and m.senders == base.senders
        for s in base.signals:
            t = m.get_signal_by_name(s.name)
            same = ("start", "length", "byte_order", "is_signed", "scale", "offset", "minimum",
                    "maximum", "unit")  # fmt: skip
            assert all(getattr(t, k) == getattr(s, k) for k in same), s.name
            assert t.choices == s.choices
        assert m.dbc.attributes["CANopenPDO"].value == base.dbc.attributes["CANopenPDO"].value
    assert f"node {node}'s" in db.buses[0].comment and "BASE ids" not in db.buses[0].comment


@pytest.fixture(scope="module")
def traffic(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """node 5's DBC as the CLI writes it, and every frame of a short climb over the CAN
    driver and the simulated node on python-can's virtual bus (python-can's own logger)."""
    d = tmp_path_factory.mktemp("dbc")
    dbc, log = d / "node5.dbc", d / "traffic.log"
    assert main(["dbc", "--node-id", str(NODE), "--out", str(dbc)]) == 0
    stage = d / "node5.toml"  # the scan's node id: the stage config file's [node] id
    stage.write_text(f'stage = "can"\n[node]\nid = {NODE}\n')
    scan = ["scan", "pto-particles", "--start", "9674", "4132", "--max-path-nm", "300",
            "--stage-config", str(stage), "--can-log", str(log), "--out",
            str(d / "climb.h5")]  # fmt: skip
    assert main(scan) == 0
    return dbc, log


def test_cantools_decodes_every_frame_of_the_node_with_the_written_file(traffic):
    dbc, log = traffic
    db = cantools.database.load_file(dbc, strict=True)
    protocol = Protocol(NODE)
    frames = [m for m in can.LogReader(str(log)) if not m.is_error_frame]
    assert len(frames) > 600
    seen: dict[str, int] = {}
    for msg in frames:
        decoded = db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
        name = db.get_message_by_frame_id(msg.arbitration_id).name
        seen[name] = seen.get(name, 0) + 1
        ours = protocol.decode(msg)._asdict()  # the project's own codec, the same frame
        assert ours.keys() == decoded.keys()
        assert all(math.isclose(ours[k], decoded[k], abs_tol=1e-9) for k in ours), (name, msg)
    assert set(seen) >= {"Command", "SetPoint", "PositionReadback", "HeightReadback", "Status"}
    assert seen["SetPoint"] == seen["PositionReadback"] == seen["HeightReadback"] > 300
    # the base database cannot: no frame of node 5 has a base id
    with pytest.raises(KeyError):
        DATABASE.decode_message(frames[0].arbitration_id, frames[0].data)
    assert not {m.arbitration_id for m in frames} & set(BASE_IDS.values())


def test_the_cantools_decode_command_reads_the_log(traffic):
    dbc, log = traffic
    run = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc)],
        input=log.read_text(),
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    lines = run.stdout.splitlines()
    assert len(lines) == len(log.read_text().splitlines())
    assert not [x for x in lines if "Unknown frame id" in x], lines[:3]
    assert sum(" SetPoint(" in x for x in lines) > 300


def test_dbc_refuses_an_existing_file_and_a_bad_node(tmp_path, capsys):
    out = tmp_path / "n.dbc"
    assert main(["dbc", "--node-id", "2", "--out", str(out)]) == 0
    assert "frame ids base + 2" in capsys.readouterr().out
    assert main(["dbc", "--node-id", "2", "--out", str(out)]) == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err
    assert main(["dbc", "--node-id", "3", "--out", str(out), "--overwrite"]) == 0
    assert "SetPoint: 8 Controller" in out.read_text() and "BO_ 771 SetPoint" in out.read_text()
    for bad in ("0", "128", "x"):
        with pytest.raises(SystemExit) as exc:
            main(["dbc", "--node-id", bad, "--out", str(out)])
        assert exc.value.code == 2
