"""Where the bundled datasets live, and the table of named samples.

``datasets/`` is data only (no Python package: the import name ``datasets`` belongs to
another widely installed library).  In a source checkout or an editable install it sits next
to the ``spm_scan`` package; a regular install copies it to ``<prefix>/share/spm-scan/datasets``;
``SPM_SCAN_DATASETS`` overrides both.

The table is data too: ``datasets/registry.json`` lists one entry per named sample (see
:class:`DatasetEntry`).  A *sample* argument anywhere (command line, job files) may be a
registry name such as ``pto-particles`` or a path; :func:`resolve_sample` tells them apart
and supplies the channel and pixel size the entry records.  Paths from the registry are
relative to the datasets folder and can never leave it (no absolute paths, no ``..``, no
symbolic link that points outside).
"""

from __future__ import annotations

import difflib
import json
import math
import os
import re
import site
import sys
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any

import numpy as np

from spm_scan.base.errors import ConfigError
from spm_scan.base.serial import sha256_file

__all__ = [
    "FEATURES",
    "REGISTRY_FILE",
    "DatasetEntry",
    "DatasetError",
    "close_dataset",
    "dataset_candidates",
    "dataset_dir",
    "dataset_path",
    "describe",
    "get_dataset",
    "list_datasets",
    "load_dataset",
    "resolve_sample",
    "verify",
]

if TYPE_CHECKING:
    from spm_scan.sample.topography import Topography

#: File name of the registry table inside the datasets folder.
REGISTRY_FILE = "registry.json"
#: Kinds of feature an entry may advertise (what a climb can target on it).
FEATURES = ("maxima", "minima", "ridges", "steps")
_NAME_RE = re.compile(r"^[a-z0-9][a-z0-9-]{0,63}$")
_SHA_RE = re.compile(r"^[0-9a-f]{64}$")


class DatasetError(ConfigError):
    """A registry entry is unknown, malformed, unsafe, or its file fails its checksum."""


#: a source checkout's datasets folder (spm_scan/sample/../../datasets)
SOURCE_DATASETS = Path(__file__).resolve().parents[2] / "datasets"
#: where a wheel puts the datasets, under an installation scheme's data directory
_SHARE = Path("share", "spm-scan", "datasets")


def dataset_candidates() -> list[Path]:
    """Where :func:`dataset_dir` looks, in order: ``$SPM_SCAN_DATASETS``, a source checkout,
    the environment's ``sys.prefix/share/spm-scan/datasets`` (``pip install``, a virtual
    environment) and the user base's (``pip install --user``: ``site.getuserbase()``, e.g.
    ``~/.local/share/spm-scan/datasets``)."""
    env = os.environ.get("SPM_SCAN_DATASETS")
    candidates = [Path(env)] if env else []
    candidates += [SOURCE_DATASETS, Path(sys.prefix) / _SHARE]
    try:
        user_base = site.getuserbase()
    except Exception:  # pragma: no cover - an interpreter without a user base
        user_base = None
    if user_base:
        candidates.append(Path(user_base) / _SHARE)
    return candidates


def dataset_dir() -> Path:
    """The folder holding the bundled datasets (the first of :func:`dataset_candidates` that
    holds a ``PROVENANCE.md``)."""
    candidates = dataset_candidates()
    for c in candidates:
        if (c / "PROVENANCE.md").is_file():
            return c
    raise ConfigError(
        "datasets: the bundled datasets folder was not found (looked in "
        + ", ".join(str(c) for c in candidates)
        + "); set SPM_SCAN_DATASETS to a copy of the repository's datasets/ folder"
    )


def _safe_relative(rel: str, *, what: str) -> PurePosixPath:
    """Check that ``rel`` is a plain relative path inside the folder (no ``..``, not absolute)."""
    if not isinstance(rel, str) or not rel.strip():
        raise DatasetError(f"{what}: expected a relative file path, got {rel!r}")
    if "\\" in rel or "\0" in rel:
        raise DatasetError(f"{what}: {rel!r}: use '/' separators and no NUL characters")
    p = PurePosixPath(rel)
    if p.is_absolute() or re.match(r"^[A-Za-z]:", rel):
        raise DatasetError(f"{what}: {rel!r} is absolute; registry paths are relative")
    if any(part in ("..", "") for part in p.parts) or rel.startswith("~"):
        raise DatasetError(f"{what}: {rel!r} leaves the datasets folder ('..' is not allowed)")
    return p


def _contained(root: Path, rel: str, *, what: str) -> Path:
    """``root / rel`` resolved (symbolic links followed), which must stay inside ``root``."""
    p_rel = _safe_relative(rel, what=what)
    root_r = root.resolve()
    p = (root_r / Path(*p_rel.parts)).resolve()
    if root_r not in p.parents:
        raise DatasetError(
            f"{what}: {rel!r} resolves to {p}, outside the datasets folder {root_r} "
            "(a symbolic link out of the folder?)"
        )
    return p


def dataset_path(name: str) -> Path:
    """Path of a bundled file by its relative name; it cannot escape the datasets folder.

    Parameters
    ----------
    name : str
        Path relative to the datasets folder, ``/``-separated (``"pyspm/test.sxm"``).

    Raises
    ------
    ConfigError
        The name is absolute, contains ``..``, resolves outside the folder, or no such file.
    """
    root = dataset_dir()
    try:
        p = _contained(root, name, what="datasets")
    except DatasetError as exc:
        raise ConfigError(f"datasets: no bundled file named {name!r} in {root} ({exc})") from None
    if not p.is_file():
        raise ConfigError(f"datasets: no bundled file named {name!r} in {root.resolve()}")
    return p


# --------------------------------------------------------------------------------------
# the registry table
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class DatasetEntry:
    """One named sample of the registry (``datasets/registry.json``).

    Attributes
    ----------
    name : str
        Short name, lower case, digits and ``-`` (``"pto-particles"``).
    file : str
        Path relative to the datasets folder, ``/``-separated.
    sha256 : str
        SHA-256 of the file's bytes (64 lower-case hex digits).
    channel : str or None
        Channel to read (``None``: the reader's default).
    pixel_size_nm : float or None
        Pixel size in nm for files that store none (``None``: the file's own).
    description : str
        What the image shows, instrument, size.
    features : tuple of str
        What a climb can target: some of ``maxima``, ``minima``, ``ridges``, ``steps``.
    licence : str
        SPDX identifier of the source's licence.
    licence_file : str
        The licence text, relative to the datasets folder.
    source : str
        Where the file comes from.
    """

    name: str
    file: str
    sha256: str
    channel: str | None
    pixel_size_nm: float | None
    description: str
    features: tuple[str, ...]
    licence: str
    licence_file: str
    source: str

    @property
    def path(self) -> Path:
        """Absolute path of the file (inside the datasets folder; not checked to exist)."""
        return _contained(dataset_dir(), self.file, what=f"dataset {self.name!r}: file")

    def to_dict(self) -> dict[str, Any]:
        """The entry as plain JSON types."""
        return {
            "name": self.name,
            "file": self.file,
            "sha256": self.sha256,
            "channel": self.channel,
            "pixel_size_nm": self.pixel_size_nm,
            "description": self.description,
            "features": list(self.features),
            "licence": self.licence,
            "licence_file": self.licence_file,
            "source": self.source,
        }


def _entry(raw: Any, index: int, where: str) -> DatasetEntry:
    """Validate one registry record; errors name the entry, field, expected and given."""
    if not isinstance(raw, dict):
        raise DatasetError(f"{where}: datasets[{index}]: expected an object, got {raw!r}")
    label = f"{where}: datasets[{index}]"
    name = raw.get("name")
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise DatasetError(
            f"{label}: name: expected lower-case letters, digits and '-', got {name!r}"
        )
    label = f"{where}: dataset {name!r}"
    required = ("file", "sha256", "description", "features", "licence", "licence_file", "source")
    missing = [k for k in required if k not in raw]
    if missing:
        raise DatasetError(f"{label}: missing field(s) {', '.join(missing)}")
    unknown = sorted(set(raw) - {"name", "channel", "pixel_size_nm", *required})
    if unknown:
        raise DatasetError(f"{label}: unknown field(s) {', '.join(unknown)}")
    for key in ("file", "licence_file"):
        _safe_relative(raw[key], what=f"{label}: {key}")
    sha = raw["sha256"]
    if not isinstance(sha, str) or not _SHA_RE.match(sha):
        raise DatasetError(f"{label}: sha256: expected 64 lower-case hex digits, got {sha!r}")
    channel = raw.get("channel")
    if channel is not None and (not isinstance(channel, str) or not channel.strip()):
        raise DatasetError(
            f"{label}: channel: expected a non-empty string or null, got {channel!r}"
        )
    px = raw.get("pixel_size_nm")
    if px is not None:
        ok = isinstance(px, int | float) and not isinstance(px, bool)
        if not ok or not math.isfinite(px) or px <= 0:
            raise DatasetError(
                f"{label}: pixel_size_nm: expected a finite number > 0 or null, got {px!r}"
            )
        px = float(px)
    feats = raw["features"]
    if (
        not isinstance(feats, list)
        or not feats
        or not all(isinstance(f, str) and f in FEATURES for f in feats)
    ):
        raise DatasetError(
            f"{label}: features: expected a non-empty list of {', '.join(FEATURES)}, got {feats!r}"
        )
    for key in ("description", "licence", "source"):
        if not isinstance(raw[key], str) or not raw[key].strip():
            raise DatasetError(f"{label}: {key}: expected a non-empty string, got {raw[key]!r}")
    return DatasetEntry(
        name=name,
        file=raw["file"],
        sha256=sha,
        channel=channel,
        pixel_size_nm=px,
        description=raw["description"],
        features=tuple(feats),
        licence=raw["licence"],
        licence_file=raw["licence_file"],
        source=raw["source"],
    )


def _load_table(root: Path | None = None) -> list[DatasetEntry]:
    root = dataset_dir() if root is None else root
    table = root / REGISTRY_FILE
    try:
        doc = json.loads(table.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DatasetError(f"{table}: the dataset registry is missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{table}: cannot read the dataset registry: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("datasets"), list):
        raise DatasetError(f"{table}: expected an object with a 'datasets' list")
    if doc.get("version") != 1:
        raise DatasetError(f"{table}: version: expected 1, got {doc.get('version')!r}")
    entries = [_entry(raw, i, str(table)) for i, raw in enumerate(doc["datasets"])]
    seen: set[str] = set()
    for e in entries:
        if e.name in seen:
            raise DatasetError(f"{table}: dataset name {e.name!r} appears twice")
        seen.add(e.name)
    return entries


def list_datasets() -> list[DatasetEntry]:
    """Every entry of the registry, in table order.

    Raises
    ------
    ConfigError
        The datasets folder or its registry is missing or malformed (message names the field).
    """
    return _load_table()


def get_dataset(name: str) -> DatasetEntry:
    """The registry entry called ``name``.

    Raises
    ------
    ConfigError
        No such entry (the message lists the known names).
    """
    entries = _load_table()
    for e in entries:
        if e.name == name:
            return e
    raise DatasetError(
        f"dataset {name!r}: no such dataset; known: {', '.join(e.name for e in entries)}"
    )


def verify(entry: DatasetEntry) -> Path:
    """Check an entry's file: inside the folder, present, and matching its sha256.

    Returns
    -------
    Path
        The verified file.

    Raises
    ------
    ConfigError
        The path is unsafe, the file is missing, or its checksum differs (both digests given).
    """
    p = entry.path
    if not p.is_file():
        raise DatasetError(f"dataset {entry.name!r}: file {entry.file!r} is missing ({p})")
    digest = sha256_file(p)
    if digest != entry.sha256:
        raise DatasetError(
            f"dataset {entry.name!r}: {p}: sha256 mismatch: the registry says {entry.sha256}, "
            f"the file has {digest} (modified or damaged copy?)"
        )
    return p


def _looks_like_name(s: str) -> bool:
    return bool(_NAME_RE.match(s)) and "/" not in s and os.sep not in s and "." not in s


def resolve_sample(name_or_path: str | os.PathLike[str]) -> tuple[Path, str | None, float | None]:
    """Turn a *sample* argument into ``(path, channel, pixel_size_nm)``.

    A string that looks like a registry name (lower case, digits, ``-``; no ``/`` and no
    suffix) and is one is looked up in the registry and gives the entry's file, channel and
    pixel size; anything else is a path and gives ``(path, None, None)`` (whether it exists
    is :func:`~spm_scan.sample.readers.load_topography`'s business).  An existing file named like
    a registry entry still counts as the entry: write ``./chip`` for the file.

    Raises
    ------
    ConfigError
        A name-like argument that is neither a registry name nor an existing file (the message
        lists the known names), or an unsafe registry path.
    """
    s = os.fspath(name_or_path)
    if isinstance(name_or_path, str) and _looks_like_name(s):
        entries = _load_table()
        for e in entries:
            if e.name == s:
                return e.path, e.channel, e.pixel_size_nm
        if not os.path.lexists(s):  # a link, even looping or dangling, is a path
            hint = close_dataset(s)
            raise DatasetError(
                f"sample {s!r}: neither a bundled dataset nor an existing file; "
                + (f"did you mean {hint!r}? " if hint else "")
                + f"datasets: {', '.join(e.name for e in entries)}"
            )
    return Path(s), None, None


#: how alike (difflib's ratio) a missing file's name and a dataset's name must be
_CLOSE_RATIO = 0.6


def close_dataset(name_or_path: str | os.PathLike[str]) -> str | None:
    """The bundled dataset a missing sample's name most likely meant, or None.

    A dataset is close when the file's name is the dataset's file name (``pto_110_virgin.gsf``,
    wherever it was looked for), when the name without its suffix is (the start of) the
    dataset's name or of one of its words (``pto.gsf``: ``pto-particles``), or when the two are
    alike (:class:`difflib.SequenceMatcher` ratio at least 0.6, ``pto-particle``).  Among
    several, the most alike wins (one of the same format first).  None without a registry.
    """
    try:
        entries = _load_table()
    except ConfigError:
        return None
    base = PurePosixPath(os.fspath(name_or_path).replace("\\", "/")).name.lower()
    stem, _, suffix = base.partition(".")
    best: tuple[float, str] | None = None
    for e in entries:
        file = PurePosixPath(e.file).name.lower()
        if base == file:
            return e.name
        words = [e.name, *re.split(r"[-_]", e.name), *re.split(r"[-_.]", file)]
        prefix = len(stem) >= 3 and any(w.startswith(stem) for w in words)
        ratio = max(difflib.SequenceMatcher(None, stem, k).ratio() for k in (e.name, file))
        if not (prefix or ratio >= _CLOSE_RATIO):
            continue
        score = ratio + (0.1 if suffix and file.endswith("." + suffix) else 0.0)
        if best is None or score > best[0]:
            best = (score, e.name)
    return best[1] if best is not None else None


def load_dataset(name: str, *, verify_checksum: bool = True) -> Topography:
    """Load a registry entry with its channel and pixel size (checksum verified first).

    Returns
    -------
    Topography
    """
    from spm_scan.sample.readers import load_topography

    entry = get_dataset(name)
    p = verify(entry) if verify_checksum else entry.path
    return load_topography(p, channel=entry.channel, pixel_size_nm=entry.pixel_size_nm)


# --------------------------------------------------------------------------------------
# describe
# --------------------------------------------------------------------------------------
def describe(topo: Topography) -> dict[str, Any]:
    """A JSON-ready summary of a topography (``spm-scan datasets show --json``).

    Parameters
    ----------
    topo : Topography

    Returns
    -------
    dict
        ``shape`` ([ny, nx]), ``pixel_size_nm``, ``z_min_nm``, ``z_max_nm`` (in ``z_units``
        when ``height_is_length`` is false), ``channel``, ``z_units`` (``"nm"`` or the
        file's non-length unit), ``height_is_length``, ``z_units_in_file``,
        ``xy_units_in_file``, ``origin_nm``, ``size_nm``, ``orientation``, ``format``,
        ``source``, ``sha256``, ``pixel_size_source``, ``processing`` (number of steps).
    """
    md = topo.metadata
    h = np.asarray(topo.height_nm)
    is_length = bool(md.get("height_is_length", True))
    orientation = md.get("orientation") or {
        "frame": "Gwyddion (row 0 at the top of Gwyddion's view, y increasing downward)",
        "row0": "smallest y",
        "x": "increases with column",
        "flipped_rows": False,
        "flipped_cols": False,
        "note": "row 0 first in the file",
    }
    return {
        "shape": [int(n) for n in h.shape],
        "pixel_size_nm": float(topo.pixel_size_nm),
        "z_min_nm": float(h.min()),
        "z_max_nm": float(h.max()),
        "channel": md.get("channel"),
        "z_units": "nm" if is_length else md.get("z_units_in_file"),
        "height_is_length": is_length,
        "z_units_in_file": md.get("z_units_in_file"),
        "xy_units_in_file": md.get("xy_units_in_file"),
        "origin_nm": [float(v) for v in topo.origin_nm],
        "size_nm": [float(v) for v in topo.size_nm],
        "orientation": dict(orientation),
        "format": md.get("format"),
        "source": md.get("source"),
        "sha256": md.get("sha256"),
        "pixel_size_source": md.get("pixel_size_source"),
        "processing": len(md.get("processing", [])),
    }
