"""The README is what the code does: its two quick-start commands are the ones CI runs, its
command synopsis is the parser's (generated), every ``spm-scan`` command in its code blocks
parses with the real parser, and every relative link of the README, the CHANGELOG and
docs/results.md names a file that exists."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

from spm_scan.cli import synopsis
from spm_scan.cli.app import build_parser

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
#: the files whose code blocks and links are checked (the README's and what it sends users to)
CHECKED = (README, ROOT / "CHANGELOG.md", ROOT / "docs" / "results.md")
REGENERATE = "python -m spm_scan.cli.synopsis --write README.md"

_FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)
_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _section(text: str, title: str) -> str:
    return text.split(f"\n## {title}", 1)[1].split("\n## ", 1)[0]


def _shell_blocks(text: str) -> list[str]:
    """The code blocks a user types (``bash``, ``sh``, ``console`` or unnamed)."""
    return [body for lang, body in _FENCE.findall(text) if lang in ("", "bash", "sh", "console")]


def _readme_commands() -> list[str]:
    """The quick start's commands, one per line, comments left out."""
    quick = _section(README.read_text(), "Quick start")
    return [
        line.strip()
        for block in _shell_blocks(quick)
        for line in block.splitlines()
        if line.strip() and not line.strip().startswith("#")
    ]


def _spm_scan_commands(text: str) -> list[list[str]]:
    """Every ``spm-scan ...`` (or ``python -m spm_scan ...``) command of ``text``'s shell code
    blocks, as its arguments after the program: continuation lines joined, comments dropped,
    commands split at ``&&``, ``;``, ``|`` and a trailing ``&``, ``VAR=value`` prefixes skipped."""
    found = []
    for block in _shell_blocks(text):
        for line in block.replace("\\\n", " ").splitlines():
            lex = shlex.shlex(line, posix=True, punctuation_chars=True)
            lex.whitespace_split = True
            command: list[str] = []
            for word in [*lex, ";"]:
                if word and set(word) <= set("&|;"):
                    while command and re.fullmatch(r"[A-Za-z_]\w*=.*", command[0]):
                        command.pop(0)
                    if command[:1] == ["spm-scan"]:
                        found.append(command[1:])
                    elif command[:3] == ["python", "-m", "spm_scan"]:
                        found.append(command[3:])
                    command = []
                else:
                    command.append(word)
    return found


README_COMMANDS = _spm_scan_commands(README.read_text())


def test_ci_runs_exactly_the_readme_test_command() -> None:
    ci = [
        ln
        for ln in (ROOT / ".ci" / "run").read_text().splitlines()
        if ln and not ln.startswith(("#", "set ", "cd "))
    ]
    commands = _readme_commands()
    assert len(commands) == 2, commands
    assert commands[1] == ci[-1], (commands[1], ci[-1])


def test_readme_demo_command_runs_the_demo() -> None:
    demo = _readme_commands()[0]
    assert "pip install" in demo and demo.endswith("spm-scan demo")


def test_the_synopsis_is_the_parsers() -> None:
    """The block between the README's synopsis markers is what the generator prints now."""
    text = README.read_text()
    assert synopsis.START in text and synopsis.END in text, "README.md has no synopsis block"
    shown = synopsis.START + text.split(synopsis.START, 1)[1].split(synopsis.END, 1)[0]
    assert shown + synopsis.END == synopsis.block(), (
        f"README.md's command synopsis is not the parser's: run `{REGENERATE}`"
    )


def test_the_synopsis_names_every_subcommand() -> None:
    """The generator's commands are those the real parser's ``--help`` lists (the generator
    reads the registry ``build_parser`` reads)."""
    parser = build_parser()
    listed = [line.split()[1] for line in synopsis.synopsis()[1:] if line.startswith("spm-scan ")]
    assert len(listed) >= 15
    real = re.findall(r"^    (\S+)", parser.format_help().split("positional arguments:")[1], re.M)
    assert set(listed) == set(real)


def test_the_synopsis_has_the_options_the_old_one_lacked() -> None:
    """Options the hand-written synopsis had left out (issue 23) are there."""
    text = "\n".join(synopsis.synopsis())
    for flag in ("--refine", "--precision-nm", "--prominence-nm", "--survey-spacing-px"):
        assert flag in text, flag


@pytest.mark.parametrize("argv", README_COMMANDS, ids=[" ".join(a)[:60] for a in README_COMMANDS])
def test_every_readme_command_parses(argv: list[str], parser: argparse.ArgumentParser) -> None:
    """Parsed by the real parser, not run: an option the parser does not take, a missing
    argument or a bad value fails here (the argparse error says which)."""
    try:
        parser.parse_args(argv)
    except SystemExit as exc:
        pytest.fail(f"`spm-scan {shlex.join(argv)}` does not parse (exit {exc.code}), see above")


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    return build_parser()


def test_the_readme_has_its_commands() -> None:
    """The commands the parse test checks are there: the quick start's demo, the walkthrough
    of one's own image (inspect, scan, plot, reconstruct), and a CAN host's."""
    commands = {a[0] for a in README_COMMANDS}
    assert {"demo", "datasets", "scan", "plot", "reconstruct", "stage-sim", "can-hub"} <= commands
    own = _spm_scan_commands(_section(README.read_text(), "Your own image"))
    assert [a[0] for a in own][:4] == ["datasets", "scan", "plot", "reconstruct"], own


def test_no_bundled_file_path_in_a_readme_command() -> None:
    """Commands that work where a user stands: bundled images by their registry name."""
    bad = [a for a in README_COMMANDS if any(w.startswith("datasets/") for w in a)]
    assert bad == []


@pytest.mark.parametrize("path", CHECKED, ids=[p.name for p in CHECKED])
def test_relative_links_resolve(path: Path) -> None:
    """Every relative link (``[text](target)``, fragment dropped) names a file or folder."""
    text = path.read_text()
    targets = [t for t in _LINK.findall(text) if not re.match(r"^(https?:|mailto:|#)", t)]
    assert targets or path.name == "CHANGELOG.md", f"{path.name}: no link found"
    missing = [t for t in targets if not (path.parent / t.split("#")[0]).exists()]
    assert missing == [], f"{path.relative_to(ROOT)}: links to missing files: {missing}"
