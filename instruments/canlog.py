"""A python-can log file of every frame a driver sends and receives (``--can-log FILE``).

The suffix picks python-can's format (``.asc``, ``.blf``, ``.log``, ...).  A log never stops the
stage: a write that fails (a full disk) is logged once and ends the logging, a close that fails
is logged.
"""

from __future__ import annotations

import copy
import logging
import struct
from pathlib import Path

import can
import can.util

from spm_scan.base.errors import ConfigError, SpmScanError

__all__ = ["FrameLog"]

log = logging.getLogger(__name__)

#: channel numbers a log writer can hold (BLF: 16 bits; python-can adds 1 to the name's digits)
_LOG_CHANNEL_MAX = 0xFFFF


class FrameLog:
    """An open python-can log writer at ``path``.

    Parameters
    ----------
    path : str or Path
        The log file; its suffix picks the format.

    Raises
    ------
    ConfigError
        python-can cannot write a log there (an unknown suffix, an unwritable folder).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._writer: can.io.generic.MessageWriter | None = can.Logger(self.path)
        except (ValueError, OSError) as exc:
            raise ConfigError(
                f"can_log: cannot write a CAN log to {str(self.path)!r} ({exc}); "
                "use a python-can suffix such as .asc, .blf or .log"
            ) from exc

    def write(self, msg: can.Message) -> None:
        """Log one frame (nothing once the log is closed or a write has failed)."""
        w = self._writer
        if w is None:
            return
        ch = msg.channel
        if isinstance(ch, str) and (can.util.channel2int(ch) or 0) >= _LOG_CHANNEL_MAX:
            # python-can's writers number a channel by the digits its name ends with, and
            # BLF holds 16 bits: a virtual bus named "...-87278" would fail every write; such
            # a frame is logged on the writer's own channel
            msg = copy.copy(msg)
            msg.channel = None
        try:
            w.on_message_received(msg)
        except (OSError, ValueError, struct.error) as exc:  # a full disk must not stop the stage
            log.error("CAN log %s: write failed (%s); logging stops", self.path, exc)
            self.close()

    def close(self) -> None:
        """Close the writer (idempotent; a failure is logged, not raised)."""
        w, self._writer = self._writer, None
        if w is not None:
            try:
                w.stop()
            except (OSError, ValueError, SpmScanError) as exc:
                log.warning("CAN log %s: close failed: %s", self.path, exc)
