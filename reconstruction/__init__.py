"""Reconstruction: arrays in, arrays out (scattered samples -> grid, extremum fits, bounds, metrics)."""

from spm_scan.base import kernel_cache

kernel_cache.configure()  # before any module here imports numba (spm_scan/base/kernel_cache.py)
