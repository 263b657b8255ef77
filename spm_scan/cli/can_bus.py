"""The CAN processes: ``stage-sim`` (a simulated stage node) and ``can-hub`` (a socketcand hub).

Their command lines live here, and only here: :mod:`instruments.node` and
:mod:`instruments.hub` are libraries (no argument parsing, no printing).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from typing import TYPE_CHECKING

from spm_scan.base.errors import SpmScanError
from spm_scan.cli.options import (
    Subparsers,
    add_can_args,
    add_drift_args,
    add_fault_args,
    add_plant_args,
    add_sample_args,
    bus_faults,
    declare_paths,
    finite,
    int_in,
    positive,
    prepared_sample,
    stage_config,
)

if TYPE_CHECKING:
    from instruments.hub import CanHub

log = logging.getLogger("spm_scan")


def _cmd_stage_sim(a: argparse.Namespace) -> int:
    from instruments.bus import open_bus
    from instruments.factory import fit_travel
    from instruments.node import serve

    # the node this process serves: the stage config file's [bus], [node] and [faults], the
    # bus shortcuts and the fault flags over them, the plant for the sample (read once)
    cfg = stage_config(a)
    ps = prepared_sample(a)
    topo, surface = ps.topography, ps.surface
    x0, x1, y0, y1 = topo.extent_nm
    start = (a.start[0], a.start[1]) if a.start is not None else (0.5 * (x0 + x1), 0.5 * (y0 + y1))
    channel = cfg.resolved_channel()
    bus = open_bus(cfg.interface, channel, cfg.bus_config)
    try:
        stats = serve(
            bus,
            surface,
            on_ready=lambda node: print(
                f"node {cfg.node_id} ready on {cfg.interface}:{channel} ({cfg.mode}, plant {a.plant})",
                flush=True,
            ),
            node_id=cfg.node_id,
            dt_s=a.dt_s,
            plant=fit_travel(cfg.plant, surface.bounds_nm),
            seed=a.seed,
            mode=cfg.mode,
            start_nm=start,
            faults=cfg.node_faults,
        )
    finally:
        bus.shutdown()
    log.info("stage-sim stopped: %s", stats)
    by = stats.get("stopped_by")
    why = f"stopped by {by}" if by else "stopped"
    print(
        f"spm-scan stage-sim: {why} (node {cfg.node_id}, {stats['tick']} periods, "
        f"{stats['stats']['setpoints']} set-points)",
        file=sys.stderr,
    )
    # the clean stop a signal asked for, with the shell's codes (128 + the signal)
    return 128 + int(signal.Signals[by]) if by else 0


def add_stage_sim(sub: Subparsers) -> None:
    """Register ``spm-scan stage-sim`` on ``sub``."""
    p = sub.add_parser(
        "stage-sim",
        help="run a simulated stage node on a CAN bus (a separate process)",
        description="Serve a simulated piezo stage with SAMPLE under its probe on a python-can bus until "
        "Ctrl-C or SIGTERM (a clean stop, one line on stderr, exit 130 or 143). Prints 'node N ready on "
        "INTERFACE:CHANNEL' first. A bus that fails (the hub stopped) ends it with one line "
        "'lost the bus: ...' and exit 2.",
    )
    add_sample_args(p)
    add_plant_args(p)
    add_drift_args(p)
    add_can_args(p)
    p.add_argument(
        "--start",
        nargs=2,
        type=finite,
        metavar=("X_NM", "Y_NM"),
        default=None,
        help="initial stage position (default: the image centre)",
    )
    add_fault_args(p, who="the node sends")
    declare_paths(p, inputs=("sample", "drift_profile"))
    p.set_defaults(func=_cmd_stage_sim)


def _cmd_can_hub(a: argparse.Namespace) -> int:
    """Serve a hub until SIGTERM or SIGINT; print ``listening on HOST:PORT`` first."""
    from instruments.hub import HANDSHAKE_TIMEOUT_S, CanHub

    faults = bus_faults(a)
    handshake_s = (
        a.handshake_timeout_s if a.handshake_timeout_s is not None else HANDSHAKE_TIMEOUT_S
    )
    try:
        hub = CanHub(
            a.host,
            a.port,
            max_clients=a.max_clients,
            allow_remote=a.allow_remote,
            max_frames_per_s=a.max_frames_per_s,
            faults=faults,
            handshake_timeout_s=handshake_s,
        )
    except SpmScanError as exc:
        print(f"spm-scan can-hub: {exc}", file=sys.stderr)
        return 2
    return _run_hub(hub, prog="spm-scan can-hub")


def _run_hub(hub: CanHub, *, prog: str) -> int:
    """Bind ``hub``, print ``listening on HOST:PORT`` (stdout, flushed), serve until SIGTERM or
    SIGINT (:func:`~instruments.hub.serve_until_signal`), then print one line on stderr saying so.

    Returns
    -------
    int
        143 after SIGTERM, 130 after Ctrl-C (the clean stop the signal asked for, with the
        shell's codes), 0 after another stop, 2 when the hub cannot bind (one line on stderr,
        ``prog: ...``).
    """
    from instruments.hub import serve_until_signal

    try:
        try:
            host, port = hub.start()
        except SpmScanError as exc:
            print(f"{prog}: {exc}", file=sys.stderr)
            return 2
        shown = f"[{host}]" if ":" in host else host
        print(f"listening on {shown}:{port}", flush=True)
        sig = serve_until_signal(hub)
    finally:
        hub.stop()
    st = hub.stats
    why = f"stopped by {sig.name}" if sig is not None else "stopped"
    print(
        f"{prog}: {why} ({st.clients_total} clients served, {st.frames_relayed} frames relayed)",
        file=sys.stderr,
    )
    return 128 + int(sig) if sig is not None else 0


def add_can_hub(sub: Subparsers) -> None:
    """Register ``spm-scan can-hub`` on ``sub``."""
    p = sub.add_parser(
        "can-hub",
        help="run the socketcand hub on 127.0.0.1 (CAN between processes without kernel CAN)",
        description="A socketcand-protocol relay: python-can's socketcand clients on the same bus name "
        "exchange frames, like CAN_RAW. Prints 'listening on HOST:PORT' first; serves until Ctrl-C "
        "or SIGTERM (a clean stop, one line on stderr, exit 130 or 143).",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to bind (loopback by default)")
    p.add_argument("--port", type=int_in(0, 65535), default=0, help="TCP port (0: any free port)")
    p.add_argument(
        "--max-clients", type=int_in(1, 4096), default=64, help="connected clients at most"
    )
    p.add_argument(
        "--allow-remote", action="store_true", help="allow binding a non-loopback address"
    )
    p.add_argument(
        "--max-frames-per-s",
        type=positive,
        default=50_000.0,
        help="frames per second a client may send (excess discarded; default 50000)",
    )
    p.add_argument(
        "--handshake-timeout-s",
        type=positive,
        default=None,
        metavar="S",
        help="a client that has not opened a bus and entered raw mode within S seconds of "
        "connecting is disconnected, so idle connections cannot hold the slots (default 5)",
    )
    add_fault_args(p, who="the hub relays", node=False)
    p.set_defaults(func=_cmd_can_hub)
