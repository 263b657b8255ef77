"""NeXus/HDF5 helpers shared by every file the project writes: items as datasets with their
units (:func:`set_units`, from the table in :mod:`spm_scan.records.units`), columns and images
as NXdata, strings of bounded size, the program's name and version, UTC times, and the hint
for a full disk.

Every file is a NeXus tree a generic reader can plot without spm-scan: the root is ``NXroot``
with ``default`` naming an ``NXentry``, whose ``default`` names an ``NXdata`` group with
``signal``, ``axes`` and ``AXISNAME_indices`` (:func:`nexus_root`, :func:`write_image`,
:func:`write_default_nxdata`); ``silx.io.nxdata.get_default`` finds a plot in each (tested,
with nexusformat's validator: tests/spm_scan/records/test_nexus_files.py).  Scattered samples
(a trajectory) follow the scan record's layout: ``axes = [x_nm, y_nm]`` over the one sample
dimension (``x_nm_indices = y_nm_indices = 0``), which silx reads as a scatter plot; the NeXus
validator flags that ``axes`` is longer than the signal's rank (NeXus's own scatter form
leaves ``axes`` out, which silx does not plot as a scatter).

No application definition is claimed (no ``/entry/definition``): writing one asserts that the
entry holds every field the definition requires.  The SPM definitions (``NXspm``, ``NXstm``,
``NXafm``) are contributed, not ratified, and require what a simulated trajectory scan does
not have (``experiment_technique`` STM/STS/AFM, vendor hardware, a scan environment with
temperatures, a bias-spectroscopy environment, a PID z-controller); ``NXscan`` (ratified) is
a rotation-camera example requiring ``rotation_angle``, a detector and a monitor;
``NXsensor_scan`` (contributed) requires an ``NXuser`` the files cannot name.  The entries are
NXentry/NXdata/NXsample/NXinstrument base-class trees instead.
"""

from __future__ import annotations

import errno
import json
import os
from collections.abc import Mapping
from datetime import UTC, datetime
from typing import Any

import h5py
import numpy as np

from spm_scan.base.errors import ConfigError
from spm_scan.base.serial import json_default
from spm_scan.records.units import units_of

PROGRAM_NAME = "spm-scan"


def _program_version() -> str:
    """Version of spm-scan for ``/entry/program_name@version``."""
    from spm_scan._version import version

    return version()


def _utc_now() -> str:
    """Current time, ISO 8601 in UTC with an explicit offset."""
    return datetime.now(UTC).isoformat()


def _fit_utf8(text: str, limit: int) -> bytes:
    """Encode ``text`` as UTF-8, cut at a character boundary to at most ``limit`` bytes."""
    raw = text.encode("utf-8")
    if len(raw) <= limit:
        return raw
    ellipsis = "…".encode()
    cut = raw[: limit - len(ellipsis)].decode("utf-8", errors="ignore").encode("utf-8")
    return cut + ellipsis


def _one_line(text: str) -> str:
    """Collapse whitespace runs (newlines included) to single spaces."""
    return " ".join(str(text).split())


def _to_json(name: str, value: Any) -> str:
    """Serialise ``value`` as JSON; :class:`ConfigError` naming ``name`` if impossible."""
    try:
        return json.dumps(value, sort_keys=True, default=json_default, allow_nan=True)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name}: expected a JSON-serialisable value, got {value!r}") from exc


def _check_name(field: str, name: Any) -> str:
    """Validate an HDF5 link name given by a caller."""
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise ConfigError(f"{field}: expected a non-empty name without '/', got {name!r}")
    return name


def set_units(ds: h5py.Dataset, name: str | None = None) -> None:
    """Give the numeric dataset ``ds`` the ``units`` attribute of its name (or ``name``) from
    the table (:func:`spm_scan.records.units.units_of`); none when the table does not know it
    (nor for strings)."""
    if ds.dtype.kind not in "biuf":
        return
    units = units_of(name if name is not None else ds.name.rsplit("/", 1)[-1])
    if units is not None:
        ds.attrs["units"] = units


def _numeric_array(value: Any) -> np.ndarray | None:
    """``value`` as a numeric numpy array, or ``None`` if it is not plainly numeric.

    Arrays of bool, int or float (empty ones too) qualify; so do non-empty lists and tuples
    of numbers (bools excluded: they round-trip better as JSON).
    """
    if isinstance(value, np.ndarray):
        return value if value.dtype.kind in "biuf" else None
    if isinstance(value, (list, tuple)) and value:
        if all(
            isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            for v in value
        ):
            return np.asarray(value)
    return None


def _check_items(items: Mapping[str, Any], where: str) -> None:
    """Validate a mapping for :func:`_write_items` without writing it (fail early)."""
    if not isinstance(items, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(items).__name__}")
    for key, value in items.items():
        _check_name(f"{where} key", key)
        plain = isinstance(value, (str, bool, int, float, np.generic, os.PathLike))
        if not plain and _numeric_array(value) is None:
            _to_json(f"{where}.{key}", value)


def _write_items(group: h5py.Group, items: Mapping[str, Any], where: str) -> None:
    """Write a flat mapping into ``group``: one dataset per key.

    Strings, numbers and booleans become scalar datasets, numeric sequences and arrays become
    array datasets, anything else (nested mappings, ``None``, mixed lists) becomes a JSON
    string dataset with attribute ``encoding="json"``.  Numeric datasets get the ``units`` of
    their key from the table (:func:`set_units`).
    """
    if not isinstance(items, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(items).__name__}")
    for key, value in items.items():
        _check_name(f"{where} key", key)
        field = f"{where}.{key}"
        if key in group:
            del group[key]
        if isinstance(value, os.PathLike):
            value = os.fspath(value)
        if isinstance(value, np.generic):
            value = value.item()
        arr = _numeric_array(value)
        if isinstance(value, str):
            ds = group.create_dataset(key, data=value, dtype=h5py.string_dtype("utf-8"))
        elif isinstance(value, (bool, int, float)):
            if isinstance(value, int) and not isinstance(value, bool):
                if not -(2**63) <= value < 2**63:
                    ds = group.create_dataset(
                        key, data=_to_json(field, value), dtype=h5py.string_dtype("utf-8")
                    )
                    ds.attrs["encoding"] = "json"
                    continue
            ds = group.create_dataset(key, data=value)
        elif arr is not None:
            big = arr.size > CHUNK_ROWS
            ds = group.create_dataset(
                key,
                data=arr,
                compression="gzip" if big else None,
                compression_opts=4 if big else None,
                shuffle=big,
            )
        else:
            ds = group.create_dataset(
                key, data=_to_json(field, value), dtype=h5py.string_dtype("utf-8")
            )
            ds.attrs["encoding"] = "json"
        set_units(ds, key)


def _decode(value: Any) -> Any:
    """HDF5 value -> plain Python value (str, int, float, bool) or numpy array."""
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "SO":
            return np.array([_decode(v) for v in value.ravel()], dtype=object).reshape(value.shape)
        return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def _read_dataset(ds: h5py.Dataset) -> Any:
    """Read one metadata dataset back to the value :func:`_write_items` was given."""
    value = _decode(ds[()])
    if ds.attrs.get("encoding") == "json":
        return json.loads(value)
    return value


def _read_items(group: h5py.Group) -> dict[str, Any]:
    """Read a group written by :func:`_write_items` (subgroups become nested dicts; an
    appendable table, :mod:`spm_scan.records.tables`, its first ``n_rows`` rows)."""
    out: dict[str, Any] = {}
    rows = None
    if group.attrs.get("table") == "rows" and isinstance(group.get("n_rows"), h5py.Dataset):
        group["n_rows"].refresh()
        rows = max(int(group["n_rows"][()]), 0)  # read before the columns: never longer
    for key, obj in group.items():
        if isinstance(obj, h5py.Group):
            out[key] = _read_items(obj)
        elif isinstance(obj, h5py.Dataset):
            if rows is not None and key != "n_rows" and obj.ndim == 1:
                obj.refresh()
                out[key] = _decode(obj[: min(rows, obj.shape[0])])
            else:
                out[key] = _read_dataset(obj)
    return out


def _read_optional_string(entry: h5py.Group, name: str) -> str | None:
    """Read a 0-or-1 long string dataset: ``None`` when absent or empty-length."""
    ds = entry.get(name)
    if not isinstance(ds, h5py.Dataset):
        return None
    if ds.shape == ():
        return str(_decode(ds[()]))
    if ds.shape[0] == 0:
        return None
    return str(_decode(ds[0]))


def _optional_string_dataset(group: h5py.Group, name: str, nbytes: int) -> h5py.Dataset:
    """Create a fixed-length UTF-8 string dataset of shape (0,), unlimited, chunk (1,)."""
    return group.create_dataset(
        name,
        shape=(0,),
        maxshape=(None,),
        chunks=(1,),
        dtype=h5py.string_dtype("utf-8", length=nbytes),
    )


_NO_SPACE = {errno.ENOSPC: "ENOSPC", errno.EFBIG: "EFBIG", errno.EDQUOT: "EDQUOT"}


def _space_hint(exc: BaseException) -> str:
    """`` (disk full ...)`` when ``exc`` says the disk, the quota or the file-size limit is full."""
    text = str(exc)
    for code, name in _NO_SPACE.items():
        if getattr(exc, "errno", None) == code or f"errno = {code}," in text:
            return f" (disk full or file-size limit reached: {name})"
    return ""


def _set_one(ds: h5py.Dataset, value: Any) -> None:
    """Resize a 0-or-1 dataset to one element and store ``value`` (SWMR-safe)."""
    if ds.shape[0] != 1:
        ds.resize((1,))
    ds[0] = value


CHUNK_ROWS = 4096


def write_columns(group: h5py.Group, cols: dict[str, np.ndarray]) -> None:
    """One dataset per column, each with its units (:func:`set_units`)."""
    for k, v in cols.items():
        set_units(group.create_dataset(k, data=v), k)


def nexus_root(f: h5py.File, default: str) -> None:
    """Mark ``f`` as a NeXus file whose default entry is ``default``."""
    f.attrs["NX_class"] = "NXroot"
    f.attrs["default"] = default
    f.attrs["creator"] = PROGRAM_NAME
    f.attrs["HDF5_Version"] = h5py.version.hdf5_version
    f.attrs["h5py_version"] = h5py.version.version


def write_default_nxdata(
    parent: h5py.Group,
    name: str,
    columns: Mapping[str, h5py.Dataset | np.ndarray],
    *,
    signal: str,
    axis: str,
    auxiliary: tuple[str, ...] = (),
    title: str | None = None,
) -> h5py.Group:
    """A 1-D NXdata group ``parent/name`` made ``parent``'s default plot: ``signal`` (and the
    ``auxiliary`` signals, drawn with it) over ``axis``.

    ``columns`` holds each of them: an existing dataset is hard-linked (no copy; it keeps its
    units), an array is written (with its units, :func:`set_units`).
    """
    g = parent.create_group(name)
    g.attrs["NX_class"] = "NXdata"
    g.attrs["signal"] = signal
    g.attrs["axes"] = [axis]
    g.attrs[f"{axis}_indices"] = 0
    if auxiliary:
        g.attrs["auxiliary_signals"] = list(auxiliary)
    for key in (signal, *auxiliary, axis):
        value = columns[key]
        if isinstance(value, h5py.Dataset):
            g[key] = value
        else:
            set_units(g.create_dataset(key, data=np.asarray(value)), key)
    if title is not None:
        g.create_dataset("title", data=title, dtype=h5py.string_dtype("utf-8"))
    parent.attrs["default"] = name
    return g


def write_image(
    group: h5py.Group,
    name: str,
    img: np.ndarray,
    x0: float,
    y0: float,
    px: float,
    **extra: np.ndarray,
) -> None:
    g = group.create_group(name)
    g.attrs["NX_class"] = "NXdata"
    g.attrs["signal"] = "image_nm"
    g.attrs["axes"] = ["y_nm", "x_nm"]
    g.attrs["y_nm_indices"] = 0
    g.attrs["x_nm_indices"] = 1
    ny, nx = img.shape
    set_units(g.create_dataset("image_nm", data=img, compression="gzip", shuffle=True))
    set_units(g.create_dataset("x_nm", data=x0 + (np.arange(nx) + 0.5) * px))
    set_units(g.create_dataset("y_nm", data=y0 + (np.arange(ny) + 0.5) * px))
    for k, v in extra.items():
        set_units(g.create_dataset(k, data=v, compression="gzip"), k)
