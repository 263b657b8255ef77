"""The transport as one object: ``--stage-config FILE`` (issue 19, item 6).

* Every key of the stage config file (:data:`spm_scan.cli.transport.SETTINGS`) refuses a value
  of the wrong kind, and every bounded one a value out of its bounds: one line naming the file,
  the key, what was expected and what was given.
* Every scan command takes the same transport options; the fault flags only ``stage-sim`` and
  ``can-hub`` (where faults are injected); an option that moved is one error line saying where
  it went, on every command that had it.
* The file's settings reach the stage and the record, each with where it came from; the
  shortcuts override the file; a scan reads its sample once.
* No argparse private attribute is used by the package.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from spm_scan.base.errors import ConfigError
from spm_scan.cli import build_parser, main
from spm_scan.cli.transport import (
    MOVED_BUS,
    MOVED_DRIVER,
    MOVED_FAULTS,
    SETTINGS,
    read_stage_file,
)
from spm_scan.records.scan import read_scan
from tests.spm_scan.cli.helpers import PTO, SHORT, START, one_error_line, stage_file

ROOT = Path(__file__).resolve().parents[3]

#: each scan command, with the arguments that make a short run of it
COMMANDS: dict[str, list[str]] = {
    "scan": ["scan", PTO, "--start", *START, *SHORT],
    "track": ["track", PTO, "--start", *START, "--duration-s", "0.05"],
    "contour": ["contour", PTO, "--start", "9549", "3900", "--fraction", "0.5"],  # the README's
    "raster": ["raster", PTO, "--region", "9500", "4000", "9800", "4300", "--lines", "4"],
    "gains": ["gains", PTO, "--start", *START],
    "explore": ["explore", PTO, "--region", "9300", "3900", "9800", "4400", "--no-figure"],
}
#: what each command writes (gains writes nothing)
WRITES = {c: c != "gains" for c in COMMANDS}


def _run(command: str, folder: Path, *more: str) -> list[str]:
    args = [*COMMANDS[command], *more]
    return [*args, "--out", str(folder / "out.h5")] if WRITES[command] else args


# -- the file's keys ------------------------------------------------------------------------------
WRONG_KIND = {
    "number": "true",
    "integer": '"3"',
    "string": "3",
    "boolean": '"yes"',
    "channel": "1.5",
    "table": "3",
}


def _toml(key: str, value: str) -> str:
    section, _, name = key.rpartition(".")
    return f"{key} = {value}\n" if not section else f"[{section}]\n{name} = {value}\n"


@pytest.mark.parametrize("setting", SETTINGS, ids=[s.key for s in SETTINGS])
def test_every_key_refuses_a_value_of_the_wrong_kind(setting: Any, tmp_path: Path) -> None:
    path = stage_file(tmp_path, _toml(setting.key, WRONG_KIND[setting.kind]))
    with pytest.raises(ConfigError) as info:
        read_stage_file(str(path))
    message = str(info.value)
    assert message.startswith(f"{path}: {setting.key}: expected "), message
    assert "\n" not in message


NUMBERS = [s for s in SETTINGS if s.kind in ("number", "integer") and s.check is not None]
TOO_BIG = {"number": "1e400", "integer": "100000000000000000000"}


@pytest.mark.parametrize("setting", NUMBERS, ids=[s.key for s in NUMBERS])
def test_every_number_refuses_nan_infinities_and_values_out_of_bounds(
    setting: Any, tmp_path: Path
) -> None:
    """TOML has ``nan`` and ``inf``; an integer key also refuses 1.5, -1 and 10^20: the
    bounds of the command line's option of the same setting (:mod:`spm_scan.cli.argtypes`)."""
    bad = ["nan", "inf", "-inf", TOO_BIG[setting.kind]]
    if setting.kind == "integer":
        bad += ["1.5", "-1"]
    for value in bad:
        path = stage_file(tmp_path, _toml(setting.key, value))
        with pytest.raises(ConfigError) as info:
            read_stage_file(str(path))
        assert str(info.value).startswith(f"{path}: {setting.key}: expected "), (value, info)


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("[bus]\nbitrat = 5\n", "bus.bitrat: not a setting of [bus] (expected one of interface"),
        ("speed = 5\n", "speed: not a setting of the stage config file"),
        ("bus = 5\n", "bus: expected a section [bus], got 5"),
        ("[bus]\ntiming = {brq = 5}\n", "bus.timing.brq: unknown bit-timing key"),
        ("[node\nid = 1\n", "not TOML"),
        ('stage = "nosuch"\n', "stage: "),
        ('stage = ""\n', "stage: expected a non-empty string"),
        ('[node]\nmode = "fast"\n', 'node.mode: expected one of lockstep, realtime, got "fast"'),
        ("[node]\nid = 0\n", "node.id: expected an integer in [1, 127], got 0"),
        ("[faults]\ndrop_p = 1.5\n", "faults.drop_p: expected a probability in [0, 1], got 1.5"),
    ],
)
def test_a_bad_file_is_one_line_naming_it(
    text: str, says: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = stage_file(tmp_path, text)
    args = _run("scan", tmp_path, "--stage", "can", "--stage-config", str(cfg))
    assert main(args) == 2
    line = one_error_line(capsys, "scan")
    assert f"{cfg}: {says}" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stage.toml"]


def test_a_missing_or_unreadable_file_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for path in (tmp_path / "none.toml", tmp_path):
        assert main(_run("scan", tmp_path, "--stage-config", str(path))) == 2
        assert "--stage-config" in one_error_line(capsys, "scan")
    assert not (tmp_path / "out.h5").exists()


def test_settings_of_the_other_stage_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A file whose stage is direct (its own, or the default) with the can stage's sections is
    a mistake said, not a setting silently dropped."""
    for text, says in (
        ("[node]\nid = 3\n", "node.id: a setting of the can stage, and the stage is direct (the default"),
        ('stage = "direct"\n[driver]\nretries = 5\n', "driver.retries: a setting of the can stage"),
        ('stage = "can"\n[options]\nx = "1"\n', "options: a plug-in stage's setting, and the stage is can"),
    ):  # fmt: skip
        cfg = stage_file(tmp_path, text)
        assert main(_run("scan", tmp_path, "--stage-config", str(cfg))) == 2
        assert f"{cfg}: {says}" in one_error_line(capsys, "scan")
    # the direct stage has no bus: a bus shortcut with it is said too
    assert main(_run("scan", tmp_path, "--can-channel", "vcan0")) == 2
    assert "--can-channel: the direct stage has no CAN bus" in one_error_line(capsys, "scan")


# -- one transport on every scan command; faults only where they are injected -------------------
TRANSPORT = ("--stage-config", "--stage", "--stage-option", "--can-interface", "--can-channel",
             "--can-config", "--can-log")  # fmt: skip
FAULT_FLAGS = tuple(MOVED_FAULTS)


def _options_in_help(capsys: pytest.CaptureFixture[str], *command: str) -> set[str]:
    """The options ``spm-scan COMMAND --help`` lists."""
    with pytest.raises(SystemExit):
        build_parser().parse_args([*command, "--help"])
    text = capsys.readouterr().out
    return set(re.findall(r"^ {2}(?:-\w, )?(--[a-z0-9-]+)", text, re.MULTILINE))


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_scan_command_has_the_same_transport_and_no_fault_flags(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    shown = _options_in_help(capsys, command)
    assert set(TRANSPORT) <= shown, set(TRANSPORT) - shown
    moved = {*MOVED_BUS, *MOVED_DRIVER, *FAULT_FLAGS, "--gains"}
    assert not (shown & moved), shown & moved


def test_scan_help_is_short(capsys: pytest.CaptureFixture[str]) -> None:
    """``scan --help`` listed 65 options (30 of them the transport); now 41, 7 the transport."""
    shown = _options_in_help(capsys, "scan")
    assert len(shown) <= 42, sorted(shown)


@pytest.mark.parametrize(("command", "node"), [("stage-sim", True), ("can-hub", False)])
def test_the_fault_flags_are_where_faults_are_injected(
    command: str, node: bool, capsys: pytest.CaptureFixture[str]
) -> None:
    shown = _options_in_help(capsys, command)
    expected = set(FAULT_FLAGS) - (set() if node else {"--restart-after-frames"})
    assert expected <= shown, expected - shown
    assert node == ("--restart-after-frames" in shown)


MOVED = [
    (command, flag, to)
    for command in COMMANDS
    for flag, to in {**MOVED_BUS, **MOVED_DRIVER, **MOVED_FAULTS}.items()
] + [("stage-sim", flag, to) for flag, to in MOVED_BUS.items()]


@pytest.mark.parametrize(("command", "flag", "to"), MOVED, ids=[f"{c} {f}" for c, f, _ in MOVED])
def test_a_moved_option_is_one_line_saying_where_it_went(
    command: str, flag: str, to: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = _run(command, tmp_path) if command in COMMANDS else ["stage-sim", PTO]
    for value in ([], ["1"], ["x", "y"]):  # given as it was: a flag, with one value, with two
        with pytest.raises(SystemExit) as info:
            main([*args, flag, *value])
        assert info.value.code == 2
        line = one_error_line(capsys, command)
        assert f"error: {flag}: {to}" in line, line
        assert "stage config file" in to or "stage-sim" in to
    assert not (tmp_path / "out.h5").exists()


def test_gains_auto_is_gone_saying_what_to_do(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main([*COMMANDS["scan"], "--gains", "auto", "--out", "x.h5"])
    assert info.value.code == 2
    assert "--gains: gone: the gains are designed from the probe" in one_error_line(capsys, "scan")


# -- the file's settings reach the stage and the record -------------------------------------------
LAB = """\
# a can stage described in one file
stage = "can"

[bus]
interface = "virtual"
channel = "lab-bus"
bitrate = 500000

[node]
id = 7

[driver]
timeout_s = 2.0
retries = 5
retry_s = 0.05
can_log = "{log}"

[faults]
duplicate_p = 0.01
seed = 4
"""


def test_the_file_describes_the_transport_and_the_record_says_where_each_came_from(
    tmp_path: Path,
) -> None:
    log = tmp_path / "traffic.asc"
    cfg = stage_file(tmp_path, LAB.format(log=log))
    out = tmp_path / "out.h5"
    args = [*COMMANDS["scan"], "--stage-config", str(cfg), "--can-channel", "cli-bus"]
    assert main([*args, "--out", str(out)]) == 0
    rec = read_scan(out)
    stage = json.loads(rec.instrument["stage_config"])
    assert stage["kind"] == "can" and stage["interface"] == "virtual"
    assert stage["channel"] == "cli-bus"  # the shortcut over the file
    assert stage["bus_config"] == {"bitrate": 500000}
    assert (stage["node_id"], stage["timeout_s"], stage["retries"], stage["retry_s"]) == (
        7,
        2.0,
        5,
        0.05,
    )
    assert stage["node_faults"]["duplicate_p"] == 0.01 and stage["node_faults"]["seed"] == 4
    src = stage["sources"]
    assert src["kind"] == f"{cfg}: stage" and src["channel"] == "--can-channel"
    assert src["interface"] == f"{cfg}: bus.interface"
    assert src["bus_config.bitrate"] == f"{cfg}: bus.bitrate"
    assert src["node_id"] == f"{cfg}: node.id" and src["mode"] == "default"
    assert src["can_log"] == f"{cfg}: driver.can_log"
    assert src["node_faults"] == f"{cfg}: faults"
    assert log.stat().st_size > 0  # the file's CAN log, written
    assert rec.n_rows > 0


def test_a_can_log_the_file_names_is_not_replaced_without_overwrite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "traffic.asc"
    log.write_text("keep")
    cfg = stage_file(tmp_path, f'stage = "can"\n[driver]\ncan_log = "{log}"\n')
    assert main(_run("scan", tmp_path, "--stage-config", str(cfg))) == 2
    assert "driver.can_log" in one_error_line(capsys, "scan")
    assert log.read_text() == "keep" and not (tmp_path / "out.h5").exists()


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_scan_command_takes_the_file(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The same file on each scan command: a CAN stage on node 9 (its log shows the ids)."""
    log = tmp_path / "traffic.log"
    cfg = stage_file(tmp_path, f'stage = "can"\n[node]\nid = 9\n[driver]\ncan_log = "{log}"\n')
    assert main(_run(command, tmp_path, "--stage-config", str(cfg))) == 0, capsys.readouterr().err
    import can

    ids = {m.arbitration_id for m in can.LogReader(str(log)) if not m.is_error_frame}
    assert ids and all(i & 0x7F == 9 for i in ids), sorted(map(hex, ids))


# -- the sample is read once ----------------------------------------------------------------------
@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_scan_command_reads_its_sample_once(
    command: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from spm_scan.sample import spec

    reads: list[str] = []
    read = spec.read_sample

    def counted(s: Any) -> Any:
        reads.append(str(s.path))
        return read(s)

    monkeypatch.setattr(spec, "read_sample", counted)
    assert main(_run(command, tmp_path)) == 0
    assert reads == [PTO], reads


def test_a_replay_reads_its_sample_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from spm_scan.sample import spec

    first = tmp_path / "first.h5"
    assert main([*COMMANDS["scan"], "--out", str(first)]) == 0
    reads: list[str] = []
    read = spec.read_sample
    monkeypatch.setattr(spec, "read_sample", lambda s: reads.append(str(s.path)) or read(s))
    assert main(["scan", "--config", str(first), "--out", str(tmp_path / "again.h5")]) == 0
    assert len(reads) == 1, reads


# -- no argparse internals ------------------------------------------------------------------------
PRIVATE = re.compile(
    r"\._actions\b|_option_string_actions|_SubParsersAction|_action_groups|_group_actions"
    r"|_negative_number_matcher|_get_optional_actions|\.__class__\s*="
)


def test_the_package_uses_no_argparse_private_attribute() -> None:
    found = [
        f"{path.relative_to(ROOT)}:{n}: {line.strip()}"
        for path in sorted((ROOT / "spm_scan").rglob("*.py"))
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if PRIVATE.search(line)
    ]
    assert not found, "\n".join(found)


# -- the Python API's stage= takes the same description -----------------------------------------
def test_the_api_takes_the_stage_config_file_and_its_mapping(tmp_path: Path) -> None:
    import tomllib

    import numpy as np

    import spm_scan

    text = LAB.replace('can_log = "{log}"\n', "")
    cfg = stage_file(tmp_path, text)
    cli = tmp_path / "cli.h5"
    assert main([*COMMANDS["scan"], "--stage-config", str(cfg), "--out", str(cli)]) == 0
    start = (float(START[0]), float(START[1]))
    by_file = spm_scan.scan(PTO, start, out=tmp_path / "file.h5", max_path_nm=300, stage=cfg)
    by_map = spm_scan.scan(
        PTO, start, out=tmp_path / "map.h5", max_path_nm=300, stage=tomllib.loads(text)
    )
    stages = [json.loads(read_scan(p).instrument["stage_config"]) for p in (cli, by_file.path)]
    assert stages[0] == stages[1]  # the same settings, from the same places
    mapped = json.loads(by_map.record.instrument["stage_config"])
    assert mapped.pop("sources")["node_id"] == "stage: node.id"
    assert (
        mapped.pop("bus_source") == "interface: stage: bus.interface; channel: stage: bus.channel"
    )
    where = ("sources", "bus_source")
    assert {k: v for k, v in stages[0].items() if k not in where} == mapped
    rows = read_scan(cli).columns
    for run in (by_file, by_map):
        for k, v in rows.items():
            np.testing.assert_array_equal(run.columns[k], v, err_msg=k)
    with pytest.raises(ConfigError, match=r"^stage: node.id: expected an integer in \[1, 127\]"):
        spm_scan.scan(
            PTO, start, out=tmp_path / "bad.h5", stage={"stage": "can", "node": {"id": 0}}
        )
