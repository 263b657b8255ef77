"""Where the compiled kernels are cached (spm_scan/base/kernel_cache.py): a user cache folder
keyed by the sources, so an edited or upgraded module never runs a stale compiled callee."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from spm_scan.base import kernel_cache

ROOT = Path(__file__).resolve().parents[3]


def _copy_packages(dest: Path) -> Path:
    for pkg in kernel_cache.PACKAGES:
        shutil.copytree(ROOT / pkg, dest / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def _cache_dir_of(site: Path, cache_home: Path) -> str:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env |= {"PYTHONPATH": str(site), "XDG_CACHE_HOME": str(cache_home)}
    code = "import os, spm_scan; print(os.environ['NUMBA_CACHE_DIR'])"
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env, cwd=site
    )
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_the_fingerprint_follows_every_source_file(tmp_path: Path) -> None:
    site = _copy_packages(tmp_path / "site")
    before = kernel_cache.source_fingerprint(str(site))
    assert before == kernel_cache.source_fingerprint(str(site))  # stable while nothing changes
    callee = site / "spm_scan" / "engine" / "ticks.py"  # called by engine/swarm.py's kernel
    callee.write_text(callee.read_text() + "\n# edited\n")
    assert kernel_cache.source_fingerprint(str(site)) != before
    other = site / "reconstruction" / "localisation.py"
    after_one = kernel_cache.source_fingerprint(str(site))
    os.utime(other, ns=(other.stat().st_atime_ns, other.stat().st_mtime_ns + 10**9))
    assert kernel_cache.source_fingerprint(str(site)) != after_one


def test_an_edit_moves_the_kernels_to_a_fresh_user_cache_folder(tmp_path: Path) -> None:
    """numba re-checks only a kernel's own file (numba issue #1833): a cached caller keeps an
    edited callee's old code.  A fresh folder per source state cannot serve stale kernels."""
    site = _copy_packages(tmp_path / "site")
    cache = tmp_path / "cache"
    first = _cache_dir_of(site, cache)
    assert Path(first).parent == cache / "spm-scan" / "numba"
    assert _cache_dir_of(site, cache) == first
    callee = site / "spm_scan" / "engine" / "ticks.py"
    callee.write_text(callee.read_text() + "\n# edited\n")
    second = _cache_dir_of(site, cache)
    assert second != first and Path(second).parent == Path(first).parent
    assert Path(first).is_dir() and Path(second).is_dir()  # the recent one is kept


def test_old_unused_folders_are_pruned(tmp_path: Path) -> None:
    parent = tmp_path / "numba"
    old = []
    for i in range(kernel_cache.KEEP + 3):
        d = parent / f"old{i}"
        d.mkdir(parents=True)
        t = 1_000_000 + i  # long ago, oldest first
        os.utime(d, (t, t))
        old.append(d)
    (parent / "current").mkdir()
    kernel_cache._prune(str(parent), "current")
    kept = sorted(p.name for p in parent.iterdir())
    assert "current" in kept
    assert len(kept) == kernel_cache.KEEP + 1
    assert {f"old{i}" for i in range(3, kernel_cache.KEEP + 3)} <= set(kept)  # the newest kept
