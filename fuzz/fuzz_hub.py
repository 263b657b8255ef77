"""atheris (libFuzzer) harness for the hub's socketcand line parser.

Run (``pip install -e ".[fuzz]"``)::

    python fuzz/fuzz_hub.py -max_total_time=120 -timeout=5 -rss_limit_mb=2048

The input is split into chunks (a 0x00 byte ends a chunk: chunk boundaries are TCP segment
boundaries) and fed by a client on a bus with a listener (first byte odd) or by a client that
has not opened a bus.  Any exception of the hub, or a broken property of
``fuzz/hub_driver.py`` (``AssertionError``), is a crash; libFuzzer's ``-timeout`` catches hangs.
"""

from __future__ import annotations

import sys
from pathlib import Path

import atheris

sys.path.insert(0, str(Path(__file__).resolve().parent))

with atheris.instrument_imports(include=["instruments"]):
    import hub_driver

import logging

logging.disable(logging.CRITICAL)  # the hub logs every bad line


def test_one_input(data: bytes) -> None:
    """libFuzzer entry point."""
    if not data:
        return
    hub_driver.feed(data[1:].split(b"\x00"), joined=bool(data[0] & 1))


def main() -> None:
    """Seed corpus: nothing; libFuzzer's mutations find the grammar from the replies' paths."""
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
