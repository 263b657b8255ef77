"""The README's two commands are the ones CI and users run."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    quick = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"^    (.+)$|^```(?:bash|sh)?\n(.+?)\n```", quick, flags=re.M) and [
        line.strip()
        for block in re.findall(r"```(?:bash|sh)?\n(.*?)```", quick, flags=re.S)
        for line in block.splitlines()
        if line.strip() and not line.strip().startswith("#")
    ]


def test_ci_runs_exactly_the_readme_test_command():
    ci = [
        ln
        for ln in (ROOT / ".ci" / "run").read_text().splitlines()
        if ln and not ln.startswith(("#", "set ", "cd "))
    ]
    commands = _readme_commands()
    assert len(commands) == 2, commands
    assert commands[1] == ci[-1], (commands[1], ci[-1])


def test_readme_demo_command_runs_the_demo():
    demo = _readme_commands()[0]
    assert "pip install" in demo and demo.endswith("spm-scan demo")
