"""The HDF5 scan record's layout: its paths, reserved names and standard fields.

One scan is one HDF5 file.  Its paths are an external contract (outside tools read them)::

    /                       NX_class=NXroot, default="entry", creator="spm-scan"
    /entry                  NXentry, default="samples", writer_pid (int), writer_host (str):
                            the process that recorded it (for ``recover``'s live-writer test)
        run_uid             str, uuid4 hex
        start_time          str, ISO 8601 UTC
        end_time            str[0|1]   ISO 8601 UTC, length 0 until the run closes
        exit_status         str[0|1]   "success" | "abort" | "fail", length 0 = absent
        reason              str[0|1]   one line, length 0 until the run closes
        config_json         str, the full run configuration as JSON
        program_name        str "spm-scan", attr version
        samples/            NXdata, signal="z_nm", axes=["x_nm", "y_nm"]
            t_s x_set_nm y_set_nm x_nm y_nm z_nm heading_rad dsdt_nm_s
                            float64[n], chunked, gzip 4 + shuffle, attrs units, long_name
            n_committed     int64 scalar: rows ``< n_committed`` are safely on disk
        instrument/         NXinstrument   } one dataset per key of the caller's mapping;
        sample/             NXsample       } nested mappings / odd values as JSON strings
        controller/         NXcollection   } (attr encoding="json")
        lock/               NXcollection, present int8 (0 | 1),
                            x_nm y_nm orbit_radius_nm uncertainty_nm t_lock_s
                            path_to_lock_nm: float64[0|1] (length 0 = not written);
                            further lock fields: float64 scalars
        <extra>/            groups added by :meth:`ScanWriter.set_extra` (e.g. track, contour)
        <table>/            appendable tables the planner fills row by row (``tables=``, e.g.
                            explore's features: :mod:`spm_scan.records.tables`), committed as
                            each row comes

Written by :class:`spm_scan.records.scan.ScanWriter`, read by
:func:`spm_scan.records.scan_reader.read_scan`.
"""

from __future__ import annotations

__all__ = ["EXIT_STATUSES", "LOCK_FIELDS"]

EXIT_STATUSES: tuple[str, ...] = ("success", "abort", "fail")
"""Allowed values of ``/entry/exit_status``."""

LOCK_FIELDS: tuple[str, ...] = (
    "x_nm",
    "y_nm",
    "uncertainty_nm",
    "two_radius_used",
    "orbit_radius_nm",
    "t_lock_s",
    "path_to_lock_nm",
    "loops",
    "orbit_x_nm",
    "orbit_y_nm",
    "two_radius_x_nm",
    "two_radius_y_nm",
    "quadratic_x_nm",
    "quadratic_y_nm",
    "curvature_per_nm",
    "curvature_z",
    "noise_nm",
)
"""Standard fields of ``/entry/lock``, pre-created so they can be written under SWMR."""

_RESERVED = frozenset({"samples", "instrument", "sample", "controller", "lock"})
_TOP_LEVEL = frozenset(
    {"run_uid", "start_time", "end_time", "exit_status", "reason", "config_json", "program_name"}
)
_META_GROUPS = {"instrument": "NXinstrument", "sample": "NXsample", "controller": "NXcollection"}
#: fixed lengths (bytes, UTF-8) of the string datasets ``exit_status``, the times, ``reason``
_STATUS_BYTES = 16
_TIME_BYTES = 64
_REASON_BYTES = 4096
