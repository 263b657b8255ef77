"""Examples that work where a user stands: every ``--help`` epilog's command and the docs'
commands name their samples so that they are found from any folder (a bundled dataset by
name, not ``datasets/...`` of the checkout), and a missing file whose name is close to a
bundled dataset says which one it probably meant."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

import spm_scan
from spm_scan.base.errors import TopographyError
from spm_scan.cli import main
from spm_scan.cli.app import build_parser
from spm_scan.sample.registry import close_dataset, resolve_sample
from tests.spm_scan.cli.helpers import one_error_line

ROOT = Path(__file__).resolve().parents[2]
DOCS = ("own_stage.md", "socketcan.md", "python_api.md")
"""The docs whose commands must run from any folder (the others run from the checkout, as
their text says)."""


def _parsers(p: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    out = [p]
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out += _parsers(sub)
    return out


def _epilog_commands() -> list[str]:
    parser = build_parser()  # every option is there when it is built
    lines = [ln for p in _parsers(parser) for ln in (p.epilog or "").splitlines()]
    return [ln.split("#")[0].strip() for ln in lines if ln.strip().startswith("spm-scan ")]


def _doc_commands() -> list[str]:
    out = []
    for name in DOCS:
        text = (ROOT / "docs" / name).read_text()
        for lang, block in re.findall(r"^```(\w*)\n(.*?)^```", text, flags=re.S | re.M):
            if lang not in ("", "bash", "sh", "console"):
                continue
            lines = block.replace("\\\n", " ").splitlines()
            out += [ln.strip().rstrip("&").strip() for ln in lines if ln.startswith("spm-scan ")]
    return out


def _samples(command: str) -> list[str]:
    """The SAMPLE a command names (parsed by spm-scan's own parser), if it takes one."""
    argv = shlex.split(command.split("&&")[0])[1:]
    a = build_parser().parse_args(argv)
    return [a.sample] if isinstance(getattr(a, "sample", None), str) else []


def test_the_examples_name_samples_found_from_any_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each example parses (its options exist; docs/own_stage.md's toy stage installed) and its
    sample is a file from an unrelated folder: a bundled dataset's name (``pto-particles``),
    not the checkout's ``datasets/``."""
    import importlib

    from tests.instruments.test_stage_plugins import register

    monkeypatch.syspath_prepend(str(register(tmp_path / "site")))
    importlib.invalidate_caches()
    commands = _epilog_commands() + _doc_commands()
    assert any(c.startswith("spm-scan scan ") for c in commands), commands
    monkeypatch.chdir(tmp_path)
    samples = [(c, s) for c in commands for s in _samples(c)]
    assert samples
    for command, sample in samples:
        assert resolve_sample(sample)[0].is_file(), f"not found from another folder: {command}"


@pytest.mark.parametrize(
    ("given", "meant"),
    [
        ("pto.gsf", "pto-particles"),
        ("datasets/pto_110_virgin.gsf", "pto-particles"),
        ("somewhere/pto_110_virgin.gsf", "pto-particles"),
        ("pto.gwy", "pto-particles-gwy"),
        ("chip.gsf", "chip"),
        ("grating.gwy", "bipm-grating"),
        ("pto-particle", "pto-particles"),
        ("mine.gsf", None),
        ("x.gsf", None),
        ("results/scan_0001.sxm", None),
    ],
)
def test_a_missing_file_names_the_dataset_it_is_close_to(given: str, meant: str | None) -> None:
    assert close_dataset(given) == meant


def test_the_suggestion_is_one_line_from_the_command_line_and_python(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    rc = main(["scan", "pto.gsf", "--start", "1", "1", "--out", "x.h5"])
    line = one_error_line(capsys, "scan")
    assert rc == 2
    assert line.endswith(
        "no such file: pto.gsf; did you mean the bundled dataset 'pto-particles'?"
    ), line
    assert main(["gains", "pto-particle", "--start", "1", "1"]) == 2
    assert "did you mean 'pto-particles'?" in one_error_line(capsys, "gains")
    assert main(["gains", "mine.gsf", "--start", "1", "1"]) == 2
    assert one_error_line(capsys, "gains").endswith("mine.gsf: file not found")
    with pytest.raises(TopographyError, match=r"^no such file: datasets/pto_110_virgin\.gsf; did"):
        spm_scan.load_sample("datasets/pto_110_virgin.gsf")
    assert not (tmp_path / "x.h5").exists()
