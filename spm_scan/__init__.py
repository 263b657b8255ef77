"""spm-scan: non-raster scanning-probe microscopy with the Baronov-Baillieul reactive law.

The Python API (:mod:`spm_scan.api`, docs/python_api.md)::

    import spm_scan

    sample = spm_scan.load_sample("pto-particles")
    run = spm_scan.scan(sample, start_nm=(5100, 4500), out="climb.h5")
    print(run.lock, run.path)

``import spm_scan`` loads nothing else: the names below are imported on first use (a module
``__getattr__``), so the command line and ``__version__`` do not pay for numba, h5py or
matplotlib.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from spm_scan.base import kernel_cache

kernel_cache.configure()  # before anything imports numba: its cache never goes into the package

if TYPE_CHECKING:
    from spm_scan.api import (
        Exploration,
        Map,
        Report,
        Sample,
        Scan,
        compare,
        explore,
        load_sample,
        read_scan,
        reconstruct,
        scan,
    )

__all__ = [
    "Exploration",
    "Map",
    "Report",
    "Sample",
    "Scan",
    "__version__",
    "compare",
    "explore",
    "load_sample",
    "read_scan",
    "reconstruct",
    "scan",
]

_API = frozenset(__all__) - {"__version__"}


def __getattr__(name: str) -> Any:
    if name == "__version__":
        from spm_scan._version import version

        return version()
    if name in _API:
        from spm_scan import api

        value = getattr(api, name)
        globals()[name] = value  # the next access is a plain attribute
        return value
    raise AttributeError(f"module 'spm_scan' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
