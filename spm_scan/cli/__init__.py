"""The command line: ``spm-scan`` (one subcommand = one pipeline call).

One module per command group, each adding its subcommands to the parser :mod:`.app` builds:
:mod:`.scans` (scan, raster, gains, track, contour), :mod:`.studies` (compare, sweep, batch,
reproduce-paper, demo), :mod:`.records` (reconstruct, inspect, recover), :mod:`.datasets`
and :mod:`.can_bus` (stage-sim, can-hub); :mod:`.options` holds the argument types and the
option groups they share.

Room's rule (``.importlinter``): the top floor, imported by nothing; may import every room.
Argument parsing, printing and exit codes live here and only here (a bad input is one line on
stderr and exit 2); the rooms below log and raise.
"""

from spm_scan.cli.app import build_parser, main

__all__ = ["build_parser", "main"]
