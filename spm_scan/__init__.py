"""spm-scan: non-raster scanning-probe microscopy with the Baronov-Baillieul reactive law.

The Python API (:mod:`spm_scan.api`, docs/python_api.md)::

    import spm_scan

    sample = spm_scan.load_sample("pto-particles")
    run = spm_scan.scan(sample, (9674, 4132), out="climb.h5", noise_nm=0.2)
    run          # Scan(climb.h5: climb success, lock (9556.74, 4131.82) nm +- 0.6 nm, ...)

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
        Contour,
        Design,
        Exploration,
        Map,
        Report,
        Sample,
        Scan,
        Sweep,
        Track,
        compare,
        contour,
        datasets,
        explore,
        gains,
        inspect,
        load_sample,
        plot,
        raster,
        read_scan,
        read_sweep,
        reconstruct,
        recover,
        replay,
        scan,
        sweep,
        track,
    )

__all__ = [
    "Contour",
    "Design",
    "Exploration",
    "Map",
    "Report",
    "Sample",
    "Scan",
    "Sweep",
    "Track",
    "__version__",
    "compare",
    "contour",
    "datasets",
    "explore",
    "gains",
    "inspect",
    "load_sample",
    "plot",
    "raster",
    "read_scan",
    "read_sweep",
    "reconstruct",
    "recover",
    "replay",
    "scan",
    "sweep",
    "track",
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
