"""The command line: ``spm-scan`` (one subcommand = one pipeline call).

One module per command group, each adding its subcommands to the parser :mod:`.app` builds:
:mod:`.scans` (scan, raster, gains, track, contour), :mod:`.studies` (compare, sweep, batch,
reproduce-paper, demo), :mod:`.records` (reconstruct, inspect, recover), :mod:`.datasets`
and :mod:`.can_bus` (stage-sim, can-hub); :mod:`.options` holds the argument types and the
option groups they share.

Room's rule (``.importlinter``): the top floor, imported by nothing; may import every room.
Argument parsing, printing and exit codes live here and only here (a bad input is one line on
stderr and exit 2); the rooms below log and raise.

:func:`main` takes Ctrl-C and SIGTERM (:func:`spm_scan.base.signals.installed`) before it
imports anything else, so a signal at any moment of a run ends it with 130 or 143.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from spm_scan.cli.app import build_parser

__all__ = ["build_parser", "main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``spm-scan`` console script (:func:`spm_scan.cli.app.main` under
    the signal latch, installed first)."""
    from spm_scan.base import signals

    with signals.installed():
        try:
            from spm_scan.cli import app

            return app.main(argv)
        except KeyboardInterrupt as exc:  # before the command runs (its imports, parsing)
            return interrupted(_prog(argv), exc)
        except Exception:  # an import a signal cut short, failing again later
            if (lost := signals.pending()) is None:
                raise
            return interrupted(_prog(argv), lost)


def interrupted(prog: str, exc: KeyboardInterrupt) -> int:
    """Say that a signal ended the run (one line) and give its exit code
    (:func:`signal_code`)."""
    import sys

    from spm_scan.base import signals
    from spm_scan.base.errors import Terminated

    signals.ending()
    if isinstance(exc, Terminated):
        print(f"{prog}: terminated (SIGTERM)", file=sys.stderr)
    else:
        print(f"{prog}: interrupted", file=sys.stderr)
    return signal_code(exc)


def signal_code(exc: KeyboardInterrupt) -> int:
    """The exit code of a run a signal ended: 143 for SIGTERM, 130 for Ctrl-C."""
    from spm_scan.base.errors import Terminated

    return 143 if isinstance(exc, Terminated) else 130


def _prog(argv: Sequence[str] | None) -> str:
    """``spm-scan COMMAND`` of the command line (its first word that is not an option)."""
    import sys

    words = [w for w in (sys.argv[1:] if argv is None else argv) if not w.startswith("-")]
    return f"spm-scan {words[0]}" if words else "spm-scan"


def __getattr__(name: str) -> Any:
    if name == "build_parser":
        from spm_scan.cli.app import build_parser

        return build_parser
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
