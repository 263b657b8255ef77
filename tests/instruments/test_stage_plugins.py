"""Stage plug-ins: ``--stage NAME`` for a stage an installed package registers under the
entry-point group ``spm_scan.stages``, held to the published contract (:mod:`spm_scan.testing`).

The plug-in is the toy of ``tests/instruments/toy_plugin`` (a package with its own
``pyproject.toml``), and docs/own_stage.md shows exactly these files and commands.  It is
"installed" the way pip installs it for the entry point's sake: a ``*.dist-info`` folder with
``METADATA`` and ``entry_points.txt`` on ``sys.path`` (a temporary folder here; the slow test
runs ``pip install --target`` for real).
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

from instruments.factory import (
    ENTRY_POINT_GROUP,
    StageConfig,
    StageRequest,
    load_stage_plugin,
    open_stage,
    stage_plugins,
)
from spm_scan.base.errors import ConfigError
from spm_scan.cli import main
from spm_scan.records.scan import read_scan
from spm_scan.sample.registry import dataset_path
from spm_scan.testing import SURFACE, StageContract, check_stage

ROOT = Path(__file__).resolve().parents[2]
TOY = Path(__file__).resolve().parent / "toy_plugin"
DOC = ROOT / "docs" / "own_stage.md"
#: the scan of docs/own_stage.md (a bundled dataset by name: it runs from any folder)
TOY_SCAN = [
    "scan",
    "pto-particles",
    "--start",
    "9674",
    "4132",
    "--stage",
    "toy",
    "--stage-option",
    "noise_nm=0.02",
    "--out",
    "toy.h5",
]


def register(where: Path, entry_point: str = "toy_stage:open_toy_stage") -> Path:
    """What ``pip install`` leaves for importlib.metadata: a dist-info with the entry point."""
    info = where / "spm_scan_toy_stage-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: spm-scan-toy-stage\nVersion: 0.1.0\n"
    )
    (info / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\ntoy = {entry_point}\n")
    return where


def _toy_module() -> ModuleType:
    """The toy's package, imported from its file (not from sys.path)."""
    spec = importlib.util.spec_from_file_location("toy_stage", TOY / "toy_stage" / "__init__.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def installed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """The toy registered in this process: its dist-info and its package on sys.path."""
    site = register(tmp_path / "site")
    monkeypatch.syspath_prepend(str(TOY))
    monkeypatch.syspath_prepend(str(site))
    importlib.invalidate_caches()
    yield site
    sys.modules.pop("toy_stage", None)


# -- discovery and loading ------------------------------------------------------------------------
def test_an_installed_plugin_is_found_and_loaded_lazily(installed: Path) -> None:
    sys.modules.pop("toy_stage", None)
    assert "toy" in stage_plugins()
    assert "toy_stage" not in sys.modules  # listed by name, not imported
    opener = load_stage_plugin("toy")
    assert opener.__module__ == "toy_stage" and opener.__name__ == "open_toy_stage"
    assert StageConfig(kind="toy").kind == "toy"


def test_without_the_plugin_the_name_is_refused_listing_what_is_there(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert "toy" not in stage_plugins()
    with pytest.raises(ConfigError, match=r"expected one of direct, can .*spm_scan\.stages"):
        StageConfig(kind="toy")
    with pytest.raises(SystemExit) as info:
        main(["scan", "x.gsf", "--start", "0", "0", "--stage", "toy", "--out", "x.h5"])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--stage" in err[0] and "spm_scan.stages" in err[0], err


def test_a_broken_plugin_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    site = register(tmp_path / "site", entry_point="no_such_module:open_stage")
    monkeypatch.syspath_prepend(str(site))
    importlib.invalidate_caches()
    with pytest.raises(
        ConfigError, match="cannot load its entry point 'no_such_module:open_stage'"
    ):
        load_stage_plugin("toy")
    out = tmp_path / "broken.h5"
    pto = str(dataset_path("pto_110_virgin.gsf"))
    assert main(["scan", pto, "--start", "5100", "4500", "--stage", "toy", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ModuleNotFoundError" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize(
    ("body", "said"),
    [
        ("raise RuntimeError('no controller on /dev/ttyUSB0')", "cannot open (RuntimeError: no"),
        ("return object()", "gave object, not a Stage"),
    ],
    ids=["raises", "not-a-stage"],
)
def test_a_plugin_that_cannot_open_is_one_line(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    body: str,
    said: str,
) -> None:
    """Hardware that is not there (or a plug-in that returns no stage): one line naming the
    stage, exit 2 -- not an "internal error", and no record."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "failing_stage.py").write_text(f"def open_stage(request):\n    {body}\n")
    site = register(tmp_path / "site", entry_point="failing_stage:open_stage")
    monkeypatch.syspath_prepend(str(pkg))
    monkeypatch.syspath_prepend(str(site))
    importlib.invalidate_caches()
    out = tmp_path / "none.h5"
    pto = str(dataset_path("pto_110_virgin.gsf"))
    assert main(["scan", pto, "--start", "5100", "4500", "--stage", "toy", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stage 'toy'" in err[0] and said in err[0], err
    assert not out.exists()
    sys.modules.pop("failing_stage", None)


def test_the_plugin_opens_through_open_stage_with_its_options(installed: Path) -> None:
    cfg = StageConfig(kind="toy", stage_options={"gain": "1", "noise_nm": "0"})
    with open_stage(cfg, surface=SURFACE, dt_s=1e-3, seed=0, start_nm=(0.0, 0.0)) as stage:
        r = stage.step(10.0, 0.0)
        assert (r.t_s, r.x_nm, r.on_sample) == (1e-3, 10.0, True)
        assert stage.describe()["gain"] == 1.0
    assert stage.parked  # a plain stage is parked after the run


def test_direct_and_can_take_no_stage_options(capsys: pytest.CaptureFixture[str]) -> None:
    pto = str(dataset_path("pto_110_virgin.gsf"))
    rc = main(["scan", pto, "--start", "1", "1", "--stage-option", "a=b", "--out", "x.h5"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--stage-option" in err[0], err


# -- what docs/own_stage.md shows -------------------------------------------------------------------
def test_the_toy_passes_the_published_contract(installed: Path) -> None:
    """``check_stage`` on the entry point the CLI loads (as docs/own_stage.md runs it)."""
    report = check_stage(load_stage_plugin("toy"))
    assert report == {
        "is_a_stage": "passed",
        "readings_are_finite": "passed",
        "follows_setpoints": "passed",
        "off_sample_reading_is_nan": "passed",
        "same_readings_as_direct_stage": "skipped: the stage does not simulate spm-scan's "
        "plant (same_as_direct=False)",
        "park_is_idempotent": "passed",
        "describe_is_json": "passed",
    }


def _open_toy(request: StageRequest) -> object:
    return _toy_module().open_toy_stage(request)


class TestToyStageContract(StageContract):
    """The pytest form of the contract (docs/own_stage.md), one test per check."""

    opener = staticmethod(_open_toy)


def test_the_toy_scans_from_the_command_line(tmp_path: Path) -> None:
    """``spm-scan scan ... --stage toy`` in its own process, the toy registered by a dist-info
    on PYTHONPATH: the climb locks on the toy and the record says which stage it was."""
    site = register(tmp_path / "site")
    (tmp_path / "datasets").symlink_to(ROOT / "datasets")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        filter(None, [str(site), str(TOY), str(ROOT), env.get("PYTHONPATH")])
    )
    proc = subprocess.run(
        [sys.executable, "-m", "spm_scan.cli", *TOY_SCAN, "--json"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["exit_status"] == "success" and result["lock"] is not None, result
    rec = read_scan(tmp_path / "toy.h5")
    assert rec.instrument["stage"] == "toy" and rec.instrument["noise_nm"] == 0.02
    cfg = json.loads(rec.instrument["stage_config"])
    assert cfg["kind"] == "toy" and cfg["stage_options"] == {"noise_nm": "0.02"}


def test_the_doc_shows_the_toy_and_the_commands_as_tested() -> None:
    doc = DOC.read_text()
    blocks = re.findall(r"```[a-z]*\n(.*?)```", doc, flags=re.S)
    for path in (TOY / "pyproject.toml", TOY / "toy_stage" / "__init__.py"):
        assert path.read_text() in blocks, f"docs/own_stage.md must show {path.name} verbatim"
    commands = [ln.strip() for b in blocks for ln in b.splitlines()]
    assert "spm-scan " + " ".join(TOY_SCAN) in commands
    assert "pip install ./toy_plugin" in commands
    assert 'report = check_stage(load_stage_plugin("toy"))' in commands
    assert "opener = staticmethod(open_toy_stage)" in commands


def _can_build_wheels_offline() -> str | None:
    """Why this environment's setuptools cannot build a wheel without the network, or None
    (``bdist_wheel`` is built into setuptools >= 70.1, else the ``wheel`` package has it)."""
    import setuptools

    major, minor = (int(p) for p in setuptools.__version__.split(".")[:2])
    if (major, minor) >= (70, 1) or importlib.util.find_spec("wheel") is not None:
        return None
    return (
        f"setuptools {setuptools.__version__} without the wheel package cannot build the toy "
        "offline (pip install --no-build-isolation needs bdist_wheel)"
    )


@pytest.mark.slow
def test_pip_installs_the_toy_and_the_cli_finds_it(tmp_path: Path) -> None:
    """For real: ``pip install --no-deps --no-build-isolation --no-index --target`` of the toy's
    folder (this environment's setuptools builds it, offline), then ``--stage toy`` from the
    installed copy."""
    why = _can_build_wheels_offline()
    if why is not None:
        pytest.skip(why)
    target = tmp_path / "target"
    pip = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "--target",
            str(target),
            str(TOY),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert pip.returncode == 0, pip.stdout + pip.stderr
    entry = (next(target.glob("spm_scan_toy_stage-*.dist-info")) / "entry_points.txt").read_text()
    assert "toy = toy_stage:open_toy_stage" in entry
    (tmp_path / "datasets").symlink_to(ROOT / "datasets")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(target), str(ROOT)]))
    proc = subprocess.run(
        [sys.executable, "-m", "spm_scan.cli", *TOY_SCAN],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    assert read_scan(tmp_path / "toy.h5").instrument["stage"] == "toy"
