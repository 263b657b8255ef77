"""The CAN bus the way python-can users configure it (issue 15).

The command line's bus shortcuts (``--can-interface``, ``--can-channel``, ``--can-config``)
over the ``[bus]`` of a stage config file (``--stage-config FILE``: ``bitrate``, ``fd``,
``data_bitrate``, ``timing``, ``kwargs``), then python-can's environment (``CAN_INTERFACE``,
``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG``) and its configuration file (``~/.canrc``)
choose the bus; with none of them it is a fresh ``virtual`` bus, as before.  The scan records
the interface and channel it ran on and where they came from.

Frames stay on loopback: python-can's ``virtual`` bus (in-process) and our socketcand hub on
127.0.0.1.  Every test isolates python-can's configuration: ``HOME`` is a temporary folder,
the ``CAN_*`` variables are cleared, and the files python-can reads are only those under it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import can.util
import pytest

from instruments.busconfig import DEFAULT_INTERFACE, python_can_config, resolve_bus
from instruments.can import open_bus
from instruments.hub import CanHub
from spm_scan.base.errors import ConfigError
from spm_scan.cli import main
from spm_scan.cli.app import build_parser
from spm_scan.cli.options import bus_settings
from spm_scan.records.scan import read_scan
from spm_scan.sample.registry import dataset_path

ROOT = Path(__file__).resolve().parents[2]
PTO = str(dataset_path("pto_110_virgin.gsf"))
#: a short climb on the bundled image (the README's seed), stopped by its path budget
SCAN = ["scan", PTO, "--start", "5100", "4500", "--max-path-nm", "150"]
CAN_VARS = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")


@pytest.fixture
def home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A HOME of its own with no python-can configuration, the CAN_* variables cleared, and
    python-can's configuration files only those under it (no /etc/can.conf)."""
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    for var in CAN_VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(
        can.util, "CONFIG_FILES", [p for p in can.util.CONFIG_FILES if p.startswith("~")]
    )
    return home


def _stage_file(folder: Path, text: str) -> str:
    """A stage config file (``--stage-config``) holding ``text`` (TOML) in ``folder``."""
    path = folder / "stage.toml"
    path.write_text(text)
    return str(path)


def _stage_config(path: Path) -> dict[str, Any]:
    rec = read_scan(path)
    return json.loads(rec.instrument["stage_config"])


def _clean_env(home: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in CAN_VARS}
    # this tree's code, whatever an editable install points at
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env["HOME"] = str(home)
    env.update(extra)
    return env


# -- what the issue asks to show -------------------------------------------------------------------
def test_environment_chooses_the_bus_and_the_record_says_so(home: Path, tmp_path: Path) -> None:
    """``CAN_INTERFACE=virtual CAN_CHANNEL=bench1 spm-scan scan ... --stage can``, no bus flag:
    the scan runs on virtual:bench1 and its record holds interface, channel, bitrate and where
    they came from (before: a fresh virtual channel, the variables never read)."""
    out = tmp_path / "env.h5"
    proc = subprocess.run(
        [sys.executable, "-m", "spm_scan.cli", *SCAN, "--stage", "can", "--out", str(out)],
        env=_clean_env(home, CAN_INTERFACE="virtual", CAN_CHANNEL="bench1", CAN_BITRATE="500000"),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    cfg = _stage_config(out)
    assert (cfg["kind"], cfg["interface"], cfg["channel"]) == ("can", "virtual", "bench1")
    assert cfg["bus_config"] == {"bitrate": 500000}
    assert cfg["bus_source"] == "interface: CAN_INTERFACE; channel: CAN_CHANNEL"
    bus = read_scan(out).instrument["bus"]
    assert bus["channel_info"] == "Virtual bus channel bench1"
    assert bus["can_protocol"] == "CAN_20"


def test_canrc_chooses_the_bus_and_the_record_says_so(
    home: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """python-can's ``~/.canrc`` (``[default]`` section), HOME pointing at a temporary folder:
    the same, the source ``~/.canrc``."""
    (home / ".canrc").write_text(
        "[default]\ninterface = virtual\nchannel = bench2\nbitrate = 250000\n"
    )
    out = tmp_path / "canrc.h5"
    assert main([*SCAN, "--stage", "can", "--out", str(out)]) == 0, capsys.readouterr().err
    cfg = _stage_config(out)
    assert (cfg["interface"], cfg["channel"], cfg["bus_config"]) == (
        "virtual",
        "bench2",
        {"bitrate": 250000},
    )
    assert cfg["bus_source"] == "interface: ~/.canrc; channel: ~/.canrc"
    assert read_scan(out).instrument["bus"]["channel_info"] == "Virtual bus channel bench2"


def test_nothing_configured_is_a_fresh_virtual_bus(home: Path, tmp_path: Path) -> None:
    choice = resolve_bus()
    assert (choice.interface, choice.channel, choice.config) == (DEFAULT_INTERFACE, None, {})
    assert choice.source == "interface: default; channel: default"
    out = tmp_path / "default.h5"
    assert main([*SCAN, "--stage", "can", "--out", str(out)]) == 0
    cfg = _stage_config(out)
    assert (cfg["interface"], cfg["channel"]) == ("virtual", None)
    assert (
        read_scan(out).instrument["bus"]["channel_info"].startswith("Virtual bus channel spm-scan-")
    )


# -- the order of the sources ------------------------------------------------------------------------
def test_command_line_beats_environment_beats_file(
    home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (home / ".canrc").write_text(
        "[default]\ninterface = virtual\nchannel = file\nbitrate = 125000\n"
    )
    assert resolve_bus().channel == "file"
    monkeypatch.setenv("CAN_CHANNEL", "env")
    choice = resolve_bus()
    assert (choice.channel, choice.config["bitrate"]) == ("env", 125000)
    assert choice.sources == {
        "interface": "~/.canrc",
        "channel": "CAN_CHANNEL",
        "bitrate": "~/.canrc",
    }
    choice = resolve_bus({"channel": "cli", "bitrate": 1_000_000})
    assert (choice.channel, choice.config["bitrate"]) == ("cli", 1_000_000)
    assert choice.source == "interface: ~/.canrc; channel: command line"
    # the same through the parser: the bus shortcuts, unset unless given
    a = build_parser().parse_args([*SCAN, "--stage", "can", "--can-channel", "cli", "--out", "x"])
    assert bus_settings(a)["channel"] == "cli"
    a = build_parser().parse_args([*SCAN, "--stage", "can", "--out", "x"])
    assert bus_settings(a)["channel"] == "env"


def test_configuration_of_another_interface_is_not_used(
    home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--can-interface socketcand`` while python-can's configuration describes a virtual bus
    (a stand-in for an adapter's ``pcan`` / ``PCAN_USBBUS1``): none of it is used."""
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "bench1")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    choice = resolve_bus({"interface": "socketcand"}, {"host": "127.0.0.1", "port": 1})
    assert (choice.interface, choice.channel) == ("socketcand", None)
    assert choice.config == {"host": "127.0.0.1", "port": 1}
    # the same interface named: its configuration applies
    assert resolve_bus({"interface": "virtual"}).channel == "bench1"


def test_can_config_env_json_and_bus_kwargs(home: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_CONFIG", '{"receive_own_messages": false, "rx_queue_size": 64}')
    values, sources = python_can_config()
    assert values == {"receive_own_messages": False, "rx_queue_size": 64}
    assert sources == {"receive_own_messages": "CAN_CONFIG", "rx_queue_size": "CAN_CONFIG"}
    # the stage config file's [bus] kwargs over CAN_CONFIG, --can-config over both
    cfg = _stage_file(home, "[bus]\nkwargs = {rx_queue_size = 128}\n")
    args = [*SCAN, "--stage", "can", "--stage-config", cfg, "--out", "x"]
    a = build_parser().parse_args(args)
    assert bus_settings(a)["bus_config"] == {"receive_own_messages": False, "rx_queue_size": 128}
    a = build_parser().parse_args([*args, "--can-config", '{"rx_queue_size": 256}'])
    assert bus_settings(a)["bus_config"] == {"receive_own_messages": False, "rx_queue_size": 256}


@pytest.mark.parametrize(
    ("where", "value", "named"),
    [
        ("env", {"CAN_INTERFACE": "no-such-bus"}, "CAN_INTERFACE: unknown python-can interface"),
        ("env", {"CAN_BITRATE": "fast"}, "CAN_BITRATE: expected a bitrate"),
        ("env", {"CAN_CONFIG": "{not json"}, "CAN_CONFIG: expected a JSON object"),
        ("file", "interface = no-such-bus\n", "~/.canrc: unknown python-can interface"),
        ("file", "interface = virtual\nbitrate = -5\n", "~/.canrc: expected a bitrate"),
    ],
)
def test_bad_configuration_is_one_line_naming_its_source(
    home: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    where: str,
    value: Any,
    named: str,
) -> None:
    if where == "env":
        for k, v in value.items():
            monkeypatch.setenv(k, v)
    else:
        (home / ".canrc").write_text("[default]\n" + value)
    with pytest.raises(ConfigError, match=named.split(":")[0]):
        resolve_bus()
    out = tmp_path / "bad.h5"
    assert main([*SCAN, "--stage", "can", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and named in err[0], err
    assert not out.exists()
    # the direct stage does not read the CAN configuration at all
    assert main([*SCAN, "--out", str(tmp_path / "direct.h5")]) == 0


# -- CAN FD, bitrate ------------------------------------------------------------------------------
def test_can_fd_on_an_interface_that_has_it_is_recorded(home: Path, tmp_path: Path) -> None:
    out = tmp_path / "fd.h5"
    cfg = _stage_file(tmp_path, "[bus]\nfd = true\ndata_bitrate = 4000000\nbitrate = 1000000\n")
    assert main([*SCAN, "--stage", "can", "--stage-config", cfg, "--out", str(out)]) == 0
    cfg = _stage_config(out)
    assert cfg["bus_config"] == {"fd": True, "data_bitrate": 4_000_000, "bitrate": 1_000_000}
    assert read_scan(out).instrument["bus"]["can_protocol"] == "CAN_FD"


def test_can_fd_on_an_interface_without_it_is_one_line(
    home: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Our socketcand hub (and python-can's socketcand client) carry classic frames only."""
    with CanHub() as hub:
        host, port = hub.address
        with pytest.raises(ConfigError, match="has no CAN FD"):
            open_bus("socketcand", "vcan0", {"host": host, "port": port, "fd": True})
        out = tmp_path / "fd.h5"
        rc = main(
            [
                *SCAN,
                "--stage",
                "can",
                "--can-interface",
                "socketcand",
                "--can-config",
                json.dumps({"host": host, "port": port}),
                "--stage-config",
                _stage_file(tmp_path, "[bus]\nfd = true\n"),
                "--out",
                str(out),
            ]
        )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "has no CAN FD" in err[0], err
    assert not out.exists()


def test_bitrates_are_bounded_integers(
    home: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The stage config file's ``bitrate`` and ``data_bitrate`` (``--can-bitrate`` and
    ``--can-data-bitrate`` before): one line naming the file and the key, exit 2, nothing
    written."""
    out = tmp_path / "x.h5"
    for key in ("bitrate", "data_bitrate"):
        for bad in ("-1", "0", "1e6", "100000000000000000000"):
            cfg = _stage_file(tmp_path, f"[bus]\n{key} = {bad}\n")
            assert main([*SCAN, "--stage", "can", "--stage-config", cfg, "--out", str(out)]) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and f"{cfg}: bus.{key}: expected an integer" in err[0], err
            assert not out.exists()


def test_stage_sim_takes_its_bus_the_same_way(home: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "vcan7")
    a = build_parser().parse_args(["stage-sim", PTO])
    assert bus_settings(a) == {
        "interface": "socketcan",
        "channel": "vcan7",
        "bus_config": {},
        "bus_source": "interface: CAN_INTERFACE; channel: CAN_CHANNEL",
    }


# -- --can-log without --stage can -----------------------------------------------------------------
def test_can_log_without_the_can_stage_is_one_line_exit_2(
    home: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """It used to be ignored: the scan ran, no log was written, nothing said so."""
    out, log = tmp_path / "direct.h5", tmp_path / "traffic.asc"
    assert main([*SCAN, "--can-log", str(log), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--can-log" in err[0] and "--stage can" in err[0], err
    assert not out.exists() and not log.exists()
