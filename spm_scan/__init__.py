"""spm-scan: non-raster scanning-probe microscopy with the Baronov-Baillieul reactive law."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("spm-scan")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.1.0+source"
