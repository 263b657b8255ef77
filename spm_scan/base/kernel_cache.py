"""Where numba keeps the compiled kernels: a user cache folder, never inside the installed package.

numba's default (``cache=True`` without ``NUMBA_CACHE_DIR``) writes its cache files into each
source file's ``__pycache__``.  For a wheel install that is ``site-packages/spm_scan/**``, and
``pip uninstall`` (which ``pip install -e`` runs first) removes only the files it installed:
the ``__pycache__`` folders full of numba files stay behind as bare directories that shadow
the editable install (``spm_scan.sample`` becomes a namespace package and every command fails
with ``No module named 'spm_scan.sample.registry'``).  So the cache goes to the user's cache
folder (platformdirs: ``~/.cache/spm-scan/numba`` on Linux), shared by every run.

numba invalidates a cached kernel only when *its own* source file changes: a kernel that calls a
compiled function from another file keeps the old callee's code after that file is edited or
upgraded (numba's documented limitation, numba issue #1833; measured here: the batch engine's
``climb_probe_tick`` in engine/swarm.py kept running an edited ``climb_step`` of engine/ticks.py).
So the cache folder is keyed by a fingerprint of every source file of the three packages (path,
size, modification time): any change to any of them starts a fresh folder, and the newest
``KEEP`` folders are kept (older ones, unused for a day, are removed).  A wheel install's
fingerprint never changes; an edited checkout recompiles once per edit.

:func:`configure` must run before numba is imported: the three top-level packages
(``spm_scan``, ``instruments``, ``reconstruction``) call it in their ``__init__``, which Python
runs before any of their modules.  A ``NUMBA_CACHE_DIR`` the user set is kept.
"""

from __future__ import annotations

import os
import sys
import zlib

__all__ = ["ENV", "configure", "kernel_cache_dir", "source_fingerprint"]

ENV = "NUMBA_CACHE_DIR"
#: the packages whose compiled kernels share the cache (siblings of spm_scan in an install)
PACKAGES = ("spm_scan", "instruments", "reconstruction")
#: fingerprint folders kept besides the one in use
KEEP = 4
#: a folder not used for this long may be removed, s
STALE_S = 86400.0


def source_fingerprint(root: str | None = None) -> str:
    """A short hash of every ``.py`` file of :data:`PACKAGES` under ``root`` (relative path,
    size, modification time in ns): it changes whenever any source file does.  (CRC-32 of the
    listing, twice with different seeds: a cache key, not a security boundary; ~1 ms.)"""
    base = root if root is not None else os.path.dirname(os.path.dirname(os.path.dirname(__file__)))
    parts: list[str] = []
    stack = [pkg for pkg in PACKAGES]
    while stack:
        rel = stack.pop()
        try:
            entries = sorted(os.scandir(os.path.join(base, rel)), key=lambda e: e.name)
        except OSError:
            continue
        for e in entries:
            if e.is_dir(follow_symlinks=False):
                if e.name != "__pycache__":
                    stack.append(os.path.join(rel, e.name))
            elif e.name.endswith(".py"):
                try:
                    st = e.stat()
                except OSError:
                    continue
                parts.append(f"{rel}/{e.name}\0{st.st_size}\0{st.st_mtime_ns}")
    listing = "\n".join(sorted(parts)).encode()
    return f"{zlib.crc32(listing):08x}{zlib.crc32(listing, 0x9E3779B9):08x}"


def _prune(parent: str, current: str) -> None:
    """Remove fingerprint folders beyond the newest :data:`KEEP` that nobody used for a day."""
    import shutil
    import time

    try:
        entries = [e for e in os.scandir(parent) if e.is_dir() and e.name != current]
    except OSError:
        return
    entries.sort(key=lambda e: e.stat().st_mtime, reverse=True)
    now = time.time()
    for e in entries[KEEP:]:
        try:
            if now - e.stat().st_mtime > STALE_S:
                shutil.rmtree(e.path, ignore_errors=True)
        except OSError:
            continue


def kernel_cache_dir() -> str:
    """The folder for the compiled kernels of these sources: ``<user cache>/numba/<fingerprint>``,
    else the same under a per-user temporary folder."""
    import platformdirs

    fp = source_fingerprint()
    user = os.path.join(platformdirs.user_cache_dir("spm-scan", appauthor=False), "numba")
    for parent in (user, None):
        if parent is None:  # no writable user cache: a per-user temporary folder
            import tempfile

            parent = os.path.join(tempfile.gettempdir(), f"spm-scan-{_user()}", "numba")
        path = os.path.join(parent, fp)
        try:
            new = not os.path.isdir(path)
            os.makedirs(path, exist_ok=True)
            os.utime(path)  # marks it in use, for the pruning of other fingerprints
        except OSError:
            continue
        if os.access(path, os.W_OK | os.X_OK):
            if new:
                _prune(parent, fp)
            return path
    return path  # numba then compiles without a cache (it cannot write there); never the package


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
