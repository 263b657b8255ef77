"""Where the bundled datasets live.

``datasets/`` is data only (no Python package: the import name ``datasets`` belongs to
another widely installed library).  In a source checkout or an editable install it sits next
to the ``spm_scan`` package; a regular install copies it to ``<prefix>/share/spm-scan/datasets``;
``SPM_SCAN_DATASETS`` overrides both.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from spm_scan.errors import ConfigError

__all__ = ["dataset_dir", "dataset_path"]


def dataset_dir() -> Path:
    """The folder holding the bundled datasets."""
    env = os.environ.get("SPM_SCAN_DATASETS")
    candidates = [Path(env)] if env else []
    candidates += [
        Path(__file__).resolve().parent.parent / "datasets",
        Path(sys.prefix) / "share" / "spm-scan" / "datasets",
    ]
    for c in candidates:
        if (c / "PROVENANCE.md").is_file():
            return c
    raise ConfigError(
        "datasets: the bundled datasets folder was not found (looked in "
        + ", ".join(str(c) for c in candidates)
        + "); set SPM_SCAN_DATASETS to a copy of the repository's datasets/ folder"
    )


def dataset_path(name: str) -> Path:
    """Path of a bundled file by its name; it cannot escape the datasets folder."""
    root = dataset_dir().resolve()
    p = (root / name).resolve()
    if root not in p.parents or not p.is_file():
        raise ConfigError(f"datasets: no bundled file named {name!r} in {root}")
    return p
