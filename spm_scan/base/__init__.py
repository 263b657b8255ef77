"""The ground floor: what every other room stands on.

Errors (one base class, :class:`~spm_scan.base.errors.SpmScanError`, and the field checks that
name what was wrong), units and pixel geometry, row layouts, JSON and file digests, small
statistics, atomic files, the compiled-kernel options and numba's cache folder.

Room's rule: imports nothing of spm-scan (only the standard library, numpy and platformdirs);
every other room may import it.  Pure functions and constants: no I/O beyond files, no
instrument, no sample.
"""
