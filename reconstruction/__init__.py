"""Reconstruction: arrays in, arrays out (scattered samples -> grid, extremum fits, bounds, metrics).

:mod:`.grid` rebuilds a height map from scattered samples (six methods, one private module
each), :mod:`.localisation` fits extrema, :mod:`.bounds` and :mod:`.metrics` score them.

Room's rule (``.importlinter``): a sibling of the laws and the instrument; imports only
:mod:`spm_scan.base` of the project (never the instrument, the sample's files, the engine or
records) and takes numpy arrays in nanometres.  No HDF5.
"""

from spm_scan.base import kernel_cache

kernel_cache.configure()  # before any module here imports numba (spm_scan/base/kernel_cache.py)
