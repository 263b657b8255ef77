"""Where numba keeps the compiled kernels: a user cache folder, never inside the installed package.

numba's default (``cache=True`` without ``NUMBA_CACHE_DIR``) writes its cache files into each
source file's ``__pycache__``.  For a wheel install that is ``site-packages/spm_scan/**``, and
``pip uninstall`` (which ``pip install -e`` runs first) removes only the files it installed:
the ``__pycache__`` folders full of numba files stay behind as bare directories that shadow
the editable install (``spm_scan.sample`` becomes a namespace package and every command fails
with ``No module named 'spm_scan.sample.registry'``).  So the cache goes to the user's cache
folder (platformdirs: ``~/.cache/spm-scan/numba`` on Linux), shared by every run of every
install (numba keys each entry by the source file's full path and time stamp, so a wheel and a
checkout never read each other's kernels).

:func:`configure` must run before numba is imported: the three top-level packages
(``spm_scan``, ``instruments``, ``reconstruction``) call it in their ``__init__``, which Python
runs before any of their modules.  A ``NUMBA_CACHE_DIR`` the user set is kept.
"""

from __future__ import annotations

import os
import sys
import tempfile

__all__ = ["ENV", "configure", "kernel_cache_dir"]

ENV = "NUMBA_CACHE_DIR"


def kernel_cache_dir() -> str:
    """The folder for the compiled kernels: the user cache, else a per-user temporary folder."""
    import platformdirs

    candidates = [
        os.path.join(platformdirs.user_cache_dir("spm-scan", appauthor=False), "numba"),
        os.path.join(tempfile.gettempdir(), f"spm-scan-{_user()}", "numba"),
    ]
    for path in candidates:
        try:
            os.makedirs(path, exist_ok=True)
        except OSError:
            continue
        if os.access(path, os.W_OK | os.X_OK):
            return path
    return candidates[-1]  # numba then falls back to compiling without a cache; never the package


def _user() -> str:
    try:
        return str(os.getuid())
    except AttributeError:  # Windows
        return os.environ.get("USERNAME", "user")


def configure() -> str:
    """Point numba's cache at :func:`kernel_cache_dir` unless ``NUMBA_CACHE_DIR`` is set; return it.

    Idempotent and cheap after the first call.  If numba was imported before (by the caller's
    own code), its already-read configuration is updated too.
    """
    path = os.environ.get(ENV, "")
    if not path:
        path = kernel_cache_dir()
        os.environ[ENV] = path
    config = sys.modules.get("numba.core.config")
    if config is not None and getattr(config, "CACHE_DIR", path) != path:
        config.CACHE_DIR = path  # type: ignore[attr-defined]
    return path
