"""``spm-scan``: the parser (one module per command group adds its subcommands) and ``main``.

Before a command runs, every path it reads and writes is checked (its declared
:class:`~spm_scan.cli.options.Paths`, :func:`spm_scan.base.files.check_paths`).  Project
errors become one line on stderr and exit code 2; Ctrl-C exits with 130, SIGTERM with 143
(:mod:`spm_scan.base.signals`, taken by :func:`spm_scan.cli.main` first).  An argparse
error (a bad value, a missing option) is one line too, ``spm-scan CMD: error: ...`` ending with
where the full usage is (``see `spm-scan CMD --help```), exit 2.  ``-v``/``-q`` are accepted
before or after the subcommand; negative numbers in scientific notation (``-1e9``) and
``-inf``/``-nan`` parse as values, not as options (the validators then judge them).  No
traceback reaches the user for a bad input: every reader raises the project's error naming
the file and what is wrong (:class:`~spm_scan.base.errors.SpmScanError`), and an
:class:`OSError` (a file the system refuses) is one line too.  Any other exception is a bug:
one line saying so, exit 1, and the traceback with ``-v``.
"""

from __future__ import annotations

import argparse
import logging
import re
import sys
import traceback
import warnings
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from spm_scan.base import signals
from spm_scan.base.errors import SpmScanError
from spm_scan.cli import can_bus, datasets, dbc, explore, plot, records, scans, studies
from spm_scan.cli.options import Subparsers, check_paths_of

__all__ = ["build_parser", "main"]

EXAMPLES = """\
examples:
  spm-scan demo --out demo-out
  spm-scan datasets list                  # the bundled images, by name
  spm-scan scan pto-particles --start 9674 4132 --out climb.h5 --json
  spm-scan gains pto-particles --region 9160 3740 9950 4520
  spm-scan track pto-particles --start 9674 4132 --drift-nm-s 0.5 -0.3 --out drift.h5
  spm-scan reproduce-paper --out paper-figures
"""

SUBCOMMANDS: tuple[Callable[[Subparsers], None], ...] = (
    scans.add_scan,
    explore.add_explore,
    scans.add_contour,
    scans.add_track,
    can_bus.add_stage_sim,
    can_bus.add_can_hub,
    dbc.add_dbc,
    scans.add_gains,
    studies.add_reproduce_paper,
    scans.add_raster,
    records.add_reconstruct,
    studies.add_compare,
    studies.add_sweep,
    studies.add_batch,
    datasets.add_datasets,
    records.add_inspect,
    plot.add_plot,
    records.add_recover,
    studies.add_demo,
)
"""The subcommands in the order ``spm-scan --help`` lists them."""


NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)
"""A negative number, of every notation (``-1e9``, ``-inf``): a value, not an option."""
ARGPARSE_NUMBER = re.compile(r"^-\d+$|^-\d*\.\d+$")
"""The negative numbers argparse itself takes for values: its own matcher misses ``-1e9``
(``--region -1e9 0 1 1`` was "expected 4 arguments") and ``-inf``."""


def as_values(words: Sequence[str]) -> list[str]:
    """The command line with the negative numbers argparse misses made values: a space
    appended (argparse takes an argument with a space for a value, and the argument types
    read numbers with surrounding white space ignored, :mod:`spm_scan.cli.argtypes`)."""
    return [w + " " if NUMBER.match(w) and not ARGPARSE_NUMBER.match(w) else w for w in words]


class Parser(argparse.ArgumentParser):
    """``spm-scan``'s parser: negative numbers of every notation are values
    (:func:`as_values`), and an error is one line naming where the usage is instead of
    printing it."""

    def parse_known_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        words = as_values(sys.argv[1:] if args is None else args)
        return super().parse_known_args(words, namespace)

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


class CommandParser(Parser):
    """A subcommand's parser (``add_subparsers(parser_class=...)``, nested ones too): ``-v`` and
    ``-q`` after the subcommand as well, and itself as the namespace's ``command_parser`` (the
    innermost command's parser wins: its defaults are copied last)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        _add_output_options(self, after=True)
        self.set_defaults(command_parser=self)


class _Version(argparse.Action):
    """``--version``: read only when asked (importlib.metadata costs ~25 ms)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        kwargs.setdefault("help", "print the version and exit")
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *_: Any) -> NoReturn:
        from spm_scan._version import version

        print(f"spm-scan {version()}")
        parser.exit(0)


def _add_output_options(p: argparse.ArgumentParser, *, after: bool) -> None:
    """``-v``/``-q``; after the subcommand they count into separate names (argparse gives each
    subcommand a namespace of its own, copied over the main one), which :func:`main` adds to
    those given before it."""
    options: tuple[tuple[str, str, str, str], ...] = (
        ("-v", "--verbose", "count", "more log output (-vv: debug); before or after COMMAND"),
        (
            "-q",
            "--quiet",
            "store_true",
            "warnings off, progress bars off (errors still print); before or after COMMAND",
        ),
    )
    for short, long, action, help_ in options:
        dest = long[2:]
        default: Any = argparse.SUPPRESS if after else 0 if action == "count" else False
        p.add_argument(
            short,
            long,
            action=action,
            dest=dest + "_after" if after else dest,
            default=default,
            help=help_,
        )


def build_parser() -> argparse.ArgumentParser:
    """The ``spm-scan`` parser with every subcommand."""
    parser = Parser(
        prog="spm-scan",
        description="Non-raster scanning-probe microscopy: steer the tip with the Baronov-Baillieul "
        "reactive law, omega = K1 (1 - K2 dS/dt), lock onto surface extrema, record to HDF5.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action=_Version)
    _add_output_options(parser, after=False)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=CommandParser)
    sub.required = True
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def _setup_logging(verbosity: int) -> None:
    level = logging.WARNING if verbosity == 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(
        level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``spm-scan`` console script."""
    parser = build_parser()
    words = list(sys.argv[1:] if argv is None else argv)
    a, unknown = parser.parse_known_args(words)
    if unknown:  # said by the subcommand's parser: its --help is the one to read
        a.command_parser.error(f"unrecognized arguments: {' '.join(w.strip() for w in unknown)}")
    a.argv = words  # what the command was given (options.given_options)
    a.verbose = (a.verbose or 0) + getattr(a, "verbose_after", 0)
    a.quiet = bool(a.quiet or getattr(a, "quiet_after", False))
    if a.quiet and a.verbose:
        parser.error("-q/--quiet and -v/--verbose exclude each other")
    _setup_logging(a.verbose)
    with warnings.catch_warnings():  # -q's filter ends with the command (main runs in tests too)
        if a.quiet:
            warnings.simplefilter("ignore")
        disabled = logging.root.manager.disable
        if a.quiet:
            logging.disable(logging.WARNING)
        try:
            return _run(a)
        finally:
            logging.disable(disabled)


def _run(a: argparse.Namespace) -> int:
    """Run the command: Ctrl-C and SIGTERM (:mod:`spm_scan.base.signals`; the stage parked,
    the record closed ``abort``) end it with one line and 130 or 143, also when a library
    swallowed the exception they raised.  A command that took the signal itself and ended
    with its code (``plot --follow``: the last frame kept) has said so in its own line."""
    from spm_scan.cli import signal_code

    func: Callable[[argparse.Namespace], int] = a.func
    try:
        check_paths_of(a)  # every input and output, before any is touched
        code = func(a)
        if (lost := signals.pending()) is not None:
            if code == signal_code(lost):
                signals.ending()
                return code
            raise lost
        return code
    except KeyboardInterrupt as exc:  # Terminated too
        return _interrupted(a, exc)
    except Exception as exc:
        if (lost := signals.pending()) is not None:  # what failed, failed because of it
            return _interrupted(a, lost)
        return _failed(a, exc)


def _failed(a: argparse.Namespace, exc: Exception) -> int:
    """A project error or a file the system refused: one line, 2; anything else is a bug."""
    if isinstance(exc, (SpmScanError, OSError)):
        print(f"spm-scan {a.command}: error: {_first_line(exc)}", file=sys.stderr)
        return 2
    if a.verbose:  # a bug: say so, the traceback under -v
        traceback.print_exception(exc, file=sys.stderr)
    print(
        f"spm-scan {a.command}: internal error (a bug, please report it): "
        f"{type(exc).__name__}: {_first_line(exc)}"
        + ("" if a.verbose else "; run with -v for the traceback"),
        file=sys.stderr,
    )
    return 1


def _interrupted(a: argparse.Namespace, exc: KeyboardInterrupt) -> int:
    from spm_scan.cli import interrupted

    return interrupted(f"spm-scan {a.command}", exc)


def _first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__
