"""The README's command synopsis, generated from the parser.

``python -m spm_scan.cli.synopsis`` prints it; ``python -m spm_scan.cli.synopsis --write
README.md`` puts it between the README's ``<!-- synopsis:start -->`` and ``<!-- synopsis:end
-->`` markers (``tests/test_readme.py`` fails when the two differ).

One entry per subcommand: its usage as argparse formats it (never a usage string written by
hand), without ``[-h]``; an option group that several subcommands share whole (the same options
under the same ``--help`` title) is named once, ``[SAMPLE PREPARATION]``, and its options are
listed after the commands.  Only argparse's public interface is used: the subcommands' parsers
are made by the registry :data:`spm_scan.cli.app.SUBCOMMANDS` on a parser of a class that keeps
them, their options are read from ``format_usage()`` and their groups from ``format_help()``.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

from spm_scan.cli.app import SUBCOMMANDS, Parser, build_parser

__all__ = ["END", "START", "block", "replace_block", "synopsis"]

START = "<!-- synopsis:start -->"
END = "<!-- synopsis:end -->"
WIDTH = 100
"""Characters per line of the synopsis."""

_TITLE = re.compile(r"^(\S.*):$")
_OPTION = re.compile(r"^  (-[^\s,]+)")


class _Kept(Parser):
    """``spm-scan``'s parser class, keeping every parser made of it in order (argparse makes a
    subcommand's parser of its parent's class); ``leaf`` is False for one with subcommands."""

    made: ClassVar[list[_Kept]] = []

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.leaf = True
        _Kept.made.append(self)

    def add_subparsers(self, **kwargs: Any) -> Any:
        self.leaf = False
        return super().add_subparsers(**kwargs)


def _commands() -> list[argparse.ArgumentParser]:
    """The parser of every subcommand (nested ones, not their parents), in ``--help``'s order."""
    _Kept.made = []
    root = _Kept(prog="spm-scan")
    sub = root.add_subparsers(dest="command", metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(sub)
    return [p for p in _Kept.made[1:] if p.leaf]


def _tokens(usage: str, prog: str) -> list[str]:
    """``usage`` (argparse's, any wrapping) split into its parts: ``[--a A]``, ``--b B`` as
    ``--b``, ``B``, ``(--c | --d)``, ``SAMPLE``; without ``usage:``, ``prog`` and ``[-h]``."""
    text = " ".join(usage.split()).removeprefix("usage:").strip().removeprefix(prog).strip()
    parts: list[str] = []
    depth, word = 0, ""
    for ch in text:
        depth += (ch in "[({") - (ch in "])}")
        if ch == " " and depth == 0:
            parts.append(word)
            word = ""
        else:
            word += ch
    parts.append(word)
    return [p for p in parts if p and p != "[-h]"]


def _groups(parser: argparse.ArgumentParser) -> tuple[dict[str, str], set[str]]:
    """Option string -> the title of its group in ``parser``'s ``--help`` (what precedes
    `` (`` in it, upper case; argparse's own ``options`` group left out), and the names of the
    positional arguments."""
    found: dict[str, str] = {}
    positional: set[str] = set()
    title = ""
    for line in parser.format_help().splitlines():
        if m := _TITLE.match(line):
            title = m.group(1).split(" (")[0].upper()
        elif title == "POSITIONAL ARGUMENTS" and (m := re.match(r"^  (\S+)", line)):
            positional.add(m.group(1))
        elif (m := _OPTION.match(line)) and title != "OPTIONS":
            found[m.group(1)] = title
    return found, positional


def _option(token: str) -> str:
    """The first option string of a usage part (``[--a A | --b]`` -> ``--a``)."""
    return token.lstrip("[(").split()[0].rstrip("])")


def synopsis() -> list[str]:
    """The synopsis, one string per line (no trailing spaces)."""
    parsed = []
    for p in _commands():
        groups, positional = _groups(p)
        tokens = _tokens(_generated_usage(p), p.prog)
        n = len(tokens)  # argparse writes the positionals last; here they come first
        while n and tokens[n - 1].strip("[]").split()[0] in positional:
            n -= 1
        tokens = tokens[n:] + tokens[:n]
        by_group: dict[str, list[str]] = {}
        for t in tokens:
            if t.startswith("[") and (g := groups.get(_option(t))):
                by_group.setdefault(g, []).append(t)
        parsed.append((p.prog, tokens, {g: tuple(ts) for g, ts in by_group.items()}))
    # a group is named when the same options under the same title recur; its most common form
    counts = Counter((g, ts) for _, _, gs in parsed for g, ts in gs.items())
    common: dict[str, tuple[str, ...]] = {}
    for (g, ts), n in counts.most_common():
        if n >= 2 and g not in common:
            common[g] = ts
    order = [g for _, _, gs in parsed for g in gs if g in common]  # as the commands show them
    named = {g: common[g] for g in dict.fromkeys(order)}
    lines = [_wrap(_tokens(build_parser().format_usage(), "spm-scan"), "spm-scan")]
    for prog, tokens, gs in parsed:
        shown: list[str] = []
        for t in tokens:
            g = next((g for g, ts in gs.items() if t in ts and named.get(g) == ts), None)
            if g is None:
                shown.append(t)
            elif f"[{g}]" not in shown:
                shown.append(f"[{g}]")
        lines.append(_wrap(shown, prog))
    for g, ts in named.items():
        lines.append(_wrap(list(ts), f"{g}:"))
    return "\n".join(lines).splitlines()


def _generated_usage(p: argparse.ArgumentParser) -> str:
    """argparse's usage of ``p``, also where a usage was written by hand (it says ``[options]``)."""
    usage, p.usage = p.usage, None
    try:
        return p.format_usage()
    finally:
        p.usage = usage


def _wrap(tokens: list[str], head: str) -> str:
    """``head`` and ``tokens`` in lines of at most :data:`WIDTH` characters (a longer part on
    its own line), the continuation lines indented under the first part; a bare option stays on
    the line of what follows it (``--out FILE.h5``)."""
    words: list[str] = []
    for t in tokens:
        if words and words[-1].split()[-1].startswith("-") and not words[-1].startswith("["):
            words[-1] += " " + t
        else:
            words.append(t)
    indent = " " * (len(head) + 1)
    lines, line = [], head
    for w in words:
        if len(line) + 1 + len(w) > WIDTH and line.strip():
            lines.append(line)
            line = indent + w
        else:
            line += " " + w
    lines.append(line)
    return "\n".join(lines)


def block() -> str:
    """The README's block: the markers around a ``text`` code block of :func:`synopsis`."""
    return "\n".join([START, "```text", *synopsis(), "```", END])


def replace_block(text: str) -> str:
    """``text`` (a README) with the block between its markers replaced by :func:`block`."""
    head, start, rest = text.partition(START)
    _, end, tail = rest.partition(END)
    if not start or not end:
        raise ValueError(f"no {START} ... {END} block")
    return head + block() + tail


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m spm_scan.cli.synopsis", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--write", metavar="README.md", type=Path, help="replace its block")
    a = parser.parse_args(argv)
    if a.write is None:
        print(block())
        return 0
    try:
        new = replace_block(a.write.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        print(f"{parser.prog}: error: {a.write}: {exc}", file=sys.stderr)
        return 2
    a.write.write_text(new, encoding="utf-8")
    print(f"{a.write}: synopsis written")
    return 0


if __name__ == "__main__":
    sys.exit(main())
