"""The instrument: plant, CAN protocol, driver, simulated node, hub (see the README's architecture)."""

from spm_scan.base import kernel_cache

kernel_cache.configure()  # before any module here imports numba (spm_scan/base/kernel_cache.py)
