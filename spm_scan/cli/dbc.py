"""``spm-scan dbc --node-id N --out FILE.dbc``: the stage protocol's database for one node.

``instruments/spm_stage.dbc`` holds the base ids; on the bus node N's frames carry base + N,
which a bus analyser (cantools, SavvyCAN, CANalyzer) matches only against a database with
those very ids: this writes it (:func:`instruments.protocol.concrete_dbc`).
"""

from __future__ import annotations

import argparse

from spm_scan.cli.options import Subparsers, declare_paths, int_in

__all__ = ["add_dbc"]


def _cmd_dbc(a: argparse.Namespace) -> int:
    from instruments.protocol import concrete_dbc
    from spm_scan.base.errors import ConfigError
    from spm_scan.base.files import atomic_path

    text = concrete_dbc(a.node_id)
    try:
        with atomic_path(
            a.out, overwrite=a.overwrite, what="the DBC file", error=ConfigError
        ) as tmp:
            tmp.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"--out: cannot write {a.out} ({exc.strerror or exc})") from None
    print(f"node {a.node_id}: frame ids base + {a.node_id} -> {a.out}")
    return 0


def add_dbc(sub: Subparsers) -> None:
    """Register ``spm-scan dbc`` on ``sub``."""
    p = sub.add_parser(
        "dbc",
        help="write the CAN database of one stage node (its concrete frame ids) for cantools, "
        "SavvyCAN, CANalyzer",
        description="Writes the stage protocol's DBC with node N's frame ids (base id + N), "
        "which bus analysers decode that node's traffic with; instruments/spm_stage.dbc holds "
        "the base ids (docs/can_protocol.md).",
        epilog="example:\n  spm-scan dbc --node-id 3 --out node3.dbc && "
        "candump -L vcan0 | cantools decode node3.dbc",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--node-id", type=int_in(1, 127), default=1, help="stage node id, 1..127 (default 1)"
    )
    p.add_argument("--out", required=True, metavar="FILE.dbc")
    p.add_argument("--overwrite", action="store_true")
    declare_paths(p, outputs=("out",))
    p.set_defaults(func=_cmd_dbc)
