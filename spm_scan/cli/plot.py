"""``spm-scan plot FILE.h5``: the figure of any file spm-scan writes; ``--follow`` redraws a
record (or a sweep) while it is written.

The kind of file decides the figure (:data:`spm_scan.reports.files.KINDS`).  The figure goes
to ``--out FIG.png``; without it, to a window when there is a display, else to ``FILE.png``
beside the file.  ``--follow`` redraws every ``--interval-s`` seconds: a scan record through
:class:`spm_scan.records.tail.RecordTail`, reading only the rows added since the last frame,
into summaries of bounded size (:class:`spm_scan.reports.plots.RecordView`), so a frame costs
the same after 10^3 rows as after 10^7; the PNG is replaced whole (written aside, renamed),
so a viewer never reads half a file.  It ends when the writer closes the record (its exit
status printed), when the writer is gone (killed), or on Ctrl-C or SIGTERM (the last frame
kept, exit 130 or 143).  Figures use matplotlib's object API; a window is a Tk canvas made for the figure, and
nothing switches matplotlib's global backend.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from spm_scan.cli.options import Subparsers, at_most, declare_paths, positive

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["MAX_INTERVAL_S", "add_plot"]

MAX_INTERVAL_S = 3600.0
"""``--interval-s`` at most (10^300 overflowed the clock: exit 1)."""
MAX_WAIT_S = 86400.0
"""``--wait-s`` at most: a day."""

EPILOG = """\
examples:
  spm-scan plot climb.h5                  # a window, or climb.png without a display
  spm-scan plot map.h5 --out map.png
  spm-scan plot climb.h5 --follow         # while `spm-scan scan ... --out climb.h5` runs
"""


def _has_display() -> bool:
    """Whether a window can be opened here (an X11 or Wayland display, or not Linux)."""
    if sys.platform.startswith("linux") or "bsd" in sys.platform:
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


class _Window:
    """A Tk window showing one figure, made for it (no global backend switch)."""

    def __init__(self, fig: Figure, title: str) -> None:
        from matplotlib.backends.backend_tkagg import FigureCanvasTkAgg

        self.manager: Any = cast(Any, FigureCanvasTkAgg.new_manager(fig, 1))
        self.manager.set_window_title(title)
        self.closed = False
        self.manager.show()
        self.manager.window.protocol("WM_DELETE_WINDOW", self._close)

    def _close(self) -> None:
        self.closed = True
        self.manager.window.destroy()

    def update(self) -> None:
        """Draw the figure again and handle the window's events."""
        if self.closed:
            return
        self.manager.canvas.draw_idle()
        self.wait(0.0)

    def wait(self, seconds: float) -> None:
        """Keep the window responsive for ``seconds`` (0: handle pending events)."""
        import tkinter

        end = time.monotonic() + seconds
        while not self.closed:
            try:
                self.manager.window.update()
            except tkinter.TclError:
                self.closed = True
                return
            if time.monotonic() >= end:
                return
            time.sleep(min(0.05, max(0.0, end - time.monotonic())))

    def block(self) -> None:
        """Until the window is closed."""
        while not self.closed:
            self.wait(0.2)


def _save(fig: Figure, out: Path) -> None:
    from spm_scan.base.files import atomic_path

    with atomic_path(out, overwrite=True, what="the figure") as tmp:
        fig.savefig(tmp, format="png")


def _stopped(exc: KeyboardInterrupt) -> tuple[str, int]:
    """The signal that stopped ``--follow``, in words, and its exit code (130, 143)."""
    from spm_scan.base.errors import Terminated
    from spm_scan.cli import signal_code

    return ("SIGTERM" if isinstance(exc, Terminated) else "Ctrl-C"), signal_code(exc)


def _figure_output(a: argparse.Namespace) -> list[Any]:
    """The PNG the command writes (none for a window), for the path check: never the file
    it draws, never a FIFO or a device; replaced when it exists (every frame replaces it)."""
    from spm_scan.base.files import Output

    out, _ = _target(a, Path(a.file))
    return [] if out is None else [Output(out, "--out" if a.out else "the figure", replace=True)]


def _target(a: argparse.Namespace, path: Path) -> tuple[Path | None, bool]:
    """(PNG to write or None, whether to open a window)."""
    if a.out is not None:
        return Path(a.out), False
    if _has_display() and not a.no_window:
        return None, True
    return path.with_suffix(".png"), False


def _cmd_plot(a: argparse.Namespace) -> int:
    from spm_scan.reports.files import identify

    path = Path(a.file)
    if a.follow and not path.exists():
        _wait_for(path, a)
    kind = identify(path)
    out, window = _target(a, path)
    if out is not None and out.parent and not out.parent.is_dir():
        from spm_scan.base.errors import ConfigError

        raise ConfigError(f"--out: folder {out.parent} does not exist")
    if a.follow and kind.record:
        return _follow_record(a, path, kind.name, out, window)
    if a.follow and kind.streamed:
        return _follow_redrawn(a, path, kind, out, window)
    if a.follow:
        print(f"{path}: a {kind.title} is written whole, not as it grows: drawn once")
    fig = kind.figure(path)
    return _show_once(fig, out, window, path)


def _show_once(fig: Figure, out: Path | None, window: bool, path: Path) -> int:
    if window:
        print(f"{path}: figure in a window (close it to end)")
        _Window(fig, path.name).block()
        return 0
    assert out is not None
    _save(fig, out)
    print(f"{path} -> {out}")
    return 0


def _wait_for(path: Path, a: argparse.Namespace) -> None:
    """Until ``path`` exists, at most ``--wait-s`` (a scan that failed to start never makes it:
    an unbounded wait was a hang)."""
    from spm_scan.base.errors import ConfigError

    print(
        f"{path}: waiting for the file to appear (at most {a.wait_s:g} s; Ctrl-C to stop)",
        flush=True,
    )
    deadline = time.monotonic() + a.wait_s
    while not path.exists():
        if time.monotonic() >= deadline:
            raise ConfigError(f"{path}: no such file after waiting {a.wait_s:g} s (--wait-s)")
        time.sleep(min(a.interval_s, 0.5, max(deadline - time.monotonic(), 0.01)))


class _Pace:
    """Frames at a steady rate: the k-th at ``start + k * interval`` (late ones skip ahead)."""

    def __init__(self, interval_s: float) -> None:
        self.interval = interval_s
        self.next = time.monotonic()

    def wait(self, window: _Window | None) -> None:
        self.next += self.interval
        now = time.monotonic()
        if self.next < now:  # a frame took longer than the interval: do not pile up
            self.next = now
        if window is not None:
            window.wait(self.next - now)
        else:
            time.sleep(self.next - now)


def _emit(a: argparse.Namespace, d: dict[str, Any]) -> None:
    if a.json:
        from spm_scan.base.serial import json_text

        print(json_text(d), flush=True)


def _follow_record(
    a: argparse.Namespace, path: Path, kind: str, out: Path | None, window: bool
) -> int:
    """Redraw a scan record as it grows, reading only its new rows; Ctrl-C at any moment
    keeps the last frame written (the PNG is only ever replaced whole) and exits 130."""
    rows = [0]
    try:
        return _follow_rows(a, path, kind, out, window, rows)
    except KeyboardInterrupt as exc:  # Terminated too
        why, code = _stopped(exc)
        print(f"{path}: stopped following at {rows[0]:,} rows ({why})", file=sys.stderr)
        return code


def _follow_rows(
    a: argparse.Namespace,
    path: Path,
    kind: str,
    out: Path | None,
    window: bool,
    rows: list[int],
) -> int:
    from spm_scan.records.tail import RecordTail
    from spm_scan.reports import style
    from spm_scan.reports.files import record_sample, record_view

    fig = style.new_figure(11.5, 5.0)
    win = _Window(fig, path.name) if window else None
    pace = _Pace(a.interval_s)
    frame = 0
    with RecordTail(path) as tail:
        view = record_view(kind, path, tail.config, tail.sample)
        while True:
            t0 = time.perf_counter()
            blocks, state = tail.poll()
            new = sum(b.shape[0] for b in blocks)
            for b in blocks:
                view.add(b)
            rows[0] = view.rows
            if state.done:
                break
            drawn = view.draw(fig, state, live=True)
            if win is not None:
                win.update()
                if win.closed:
                    print(f"{path}: window closed at {view.rows:,} rows", flush=True)
                    return 0
            if out is not None:
                _save(fig, out)
            _emit(a, {"frame": frame, "rows": view.rows, "new_rows": new,
                      "points": drawn.points, "seconds": time.perf_counter() - t0,
                      "writer": state.writer})  # fmt: skip
            frame += 1
            pace.wait(win)
        topo, note = record_sample(tail.config, tail.sample)
    drawn = view.draw(fig, state, sample=topo, note=note)
    if out is not None:
        _save(fig, out)
    _emit(a, {"frame": frame, "rows": view.rows, "new_rows": new, "points": drawn.points,
              "seconds": time.perf_counter() - t0, "writer": state.writer,
              "exit_status": state.exit_status})  # fmt: skip
    if state.exit_status is not None:
        end = f"closed with exit_status {state.exit_status}" + (
            f": {state.reason}" if state.reason else ""
        )
    else:
        end = "the writer is gone (killed or crashed) without an exit status"
    print(f"{path}: {end}; {view.rows:,} rows" + (f" -> {out}" if out else ""), flush=True)
    if win is not None and not win.closed:
        win.update()
        win.block()  # the final figure stays up until its window is closed
    return 0


def _follow_redrawn(
    a: argparse.Namespace, path: Path, kind: Any, out: Path | None, window: bool
) -> int:
    """Redraw a streamed file that is not a scan record (a sweep: its grid points) as it
    grows, reading it again every frame (its size is the grid's, not the climbs')."""
    from spm_scan.reports.files import identify

    win: _Window | None = None
    pace = _Pace(a.interval_s)
    frame = 0
    try:
        while True:
            t0 = time.perf_counter()
            d = kind.describe(path)
            fig = kind.figure(path)
            if window:
                if win is None:
                    win = _Window(fig, path.name)
                else:
                    win.manager.canvas.figure = fig
                    fig.set_canvas(win.manager.canvas)
                win.update()
                if win.closed:
                    return 0
            if out is not None:
                _save(fig, out)
            live = d.get("writer") == "live" and d.get("state") != "complete"
            _emit(a, {"frame": frame, "seconds": time.perf_counter() - t0, "writer": d["writer"]})
            frame += 1
            if not live:
                break
            pace.wait(win)
            identify(path)  # still the same kind of file (a resumed sweep reopens it)
    except KeyboardInterrupt as exc:  # Terminated too
        why, code = _stopped(exc)
        print(f"{path}: stopped following ({why})", file=sys.stderr)
        return code
    print("; ".join(kind.lines(d)) + (f" -> {out}" if out else ""), flush=True)
    if win is not None and not win.closed:
        win.block()
    return 0


def add_plot(sub: Subparsers) -> None:
    """Register ``spm-scan plot`` on ``sub``."""
    p = sub.add_parser(
        "plot",
        help="the figure of any file spm-scan writes; --follow: live, while it is written",
        description="Draws the right figure for the file: a scan, track, contour or raster "
        "record (the path over its sample, the height or drift or level error), a map, a "
        "comparison report, a sweep or a batch summary.  Images are drawn as Gwyddion shows "
        "them (row 0 at the top, y down).  --follow redraws a record or a sweep while it is "
        "written, at a steady rate, reading only what was added since the last frame; it ends "
        "when the writer finishes (its exit status printed) or on Ctrl-C.  Exit 0, 2 for a "
        "file that is not one spm-scan writes, 130 on Ctrl-C, 143 on SIGTERM.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", metavar="FILE.h5")
    p.add_argument(
        "--out",
        metavar="FIG.png",
        help="write the figure here (PNG; --follow replaces it at every frame); default: a "
        "window when there is a display, else FILE.png beside FILE.h5",
    )
    p.add_argument("--follow", action="store_true", help="redraw while the file is written")
    p.add_argument(
        "--interval-s",
        type=at_most(positive, MAX_INTERVAL_S),
        default=1.0,
        metavar="S",
        help="seconds between frames of --follow (default 1)",
    )
    p.add_argument(
        "--wait-s",
        type=at_most(positive, MAX_WAIT_S),
        default=120.0,
        metavar="S",
        help="with --follow, how long to wait for a FILE that does not exist yet (the scan "
        "about to start) before giving up with exit 2 (default 120)",
    )
    p.add_argument("--no-window", action="store_true", help="never open a window")
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object per frame of --follow (rows, new rows, points drawn, seconds)",
    )
    declare_paths(p, inputs=("file",), more=_figure_output)
    p.set_defaults(func=_cmd_plot)
