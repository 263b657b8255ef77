"""Packaging metadata (pyproject.toml): what the build needs, what the wheel ships, what the
extras pull in, and the numba range the compiled loops are known to work on."""

from __future__ import annotations

import importlib.metadata
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("spm_scan", "instruments", "reconstruction")


@pytest.fixture(scope="module")
def pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _requirements(lines: list[str]) -> dict[str, Requirement]:
    reqs = [Requirement(s) for s in lines]
    return {r.name.lower(): r for r in reqs}


def test_build_backend_reads_pep639_license(pyproject: dict) -> None:
    """``license = "SPDX"`` with ``license-files`` is PEP 639, which setuptools reads from 77 on;
    ``wheel`` is not a build requirement of setuptools' PEP 517 backend."""
    assert isinstance(pyproject["project"]["license"], str)
    assert pyproject["project"]["license-files"]
    build = _requirements(pyproject["build-system"]["requires"])
    assert "wheel" not in build
    spec = build["setuptools"].specifier
    assert not spec.contains("76.1") and spec.contains("77")


def test_py_typed_shipped(pyproject: dict) -> None:
    data = pyproject["tool"]["setuptools"]["package-data"]
    for pkg in PACKAGES:
        assert (ROOT / pkg / "py.typed").is_file(), pkg
        assert "py.typed" in data.get(pkg, []), pkg


def test_project_urls(pyproject: dict) -> None:
    urls = pyproject["project"]["urls"]
    assert {"Homepage", "Documentation", "Issues"} <= set(urls)
    assert all(u.startswith("https://") for u in urls.values())


def test_numba_capped_and_installed_one_inside(pyproject: dict) -> None:
    """numba's private ``_nrt`` option (spm_scan/base/compiled.py) has no stability promise:
    the dependency is capped, and the numba installed here is inside the range and still
    takes the option (a function compiled with it runs)."""
    import numba
    import numpy as np

    from spm_scan.base.compiled import NO_REFCOUNTS

    req = _requirements(pyproject["project"]["dependencies"])["numba"]
    uppers = [s for s in req.specifier if s.operator in ("<", "<=")]
    assert uppers, f"numba has no upper bound: {req}"
    installed = Version(importlib.metadata.version("numba"))
    assert req.specifier.contains(installed), f"numba {installed} outside {req.specifier}"

    @numba.njit(**NO_REFCOUNTS)
    def total(a: np.ndarray) -> float:
        s = 0.0
        for v in a:
            s += v
        return s

    assert total(np.arange(5.0)) == 10.0


def test_afmreader_in_its_own_extra(pyproject: dict) -> None:
    extras = pyproject["project"]["optional-dependencies"]
    assert "afmreader" not in _requirements(extras["formats"])
    assert "afmreader" in _requirements(extras["afmreader"])
    dev = _requirements(extras["dev"])["spm-scan"]
    assert {"formats", "afmreader"} <= dev.extras  # the tests still exercise every reader


@pytest.mark.slow
def test_wheel_ships_py_typed_and_license(tmp_path: Path) -> None:
    """Build the wheel (PEP 517, isolated: fetches setuptools>=77) and look inside."""
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
        check=True,
        timeout=600,
    )
    (wheel,) = tmp_path.glob("spm_scan-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
        text = z.read(meta).decode()
    for pkg in PACKAGES:
        assert f"{pkg}/py.typed" in names
    assert "License-Expression: BSD-3-Clause" in text
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert "Project-URL: Homepage" in text
    assert "Provides-Extra: afmreader" in text


def _package_files(site: Path) -> set[str]:
    return {str(p.relative_to(site)) for p in site.rglob("*") if p.is_file()}


def test_a_run_writes_nothing_into_the_installed_packages(tmp_path: Path) -> None:
    """The compiled-kernel cache goes to the user's cache folder, never beside the modules.

    Files numba wrote into ``site-packages/spm_scan/**/__pycache__`` outlived ``pip uninstall``
    and, as bare folders, shadowed a later ``pip install -e`` (issue 23).  The packages are laid
    out as a wheel install lays them out, a scan runs from an unrelated folder (cold cache), and
    afterwards the only new files beside the modules (if any) are Python's own bytecode.
    """
    import shutil

    site = tmp_path / "site-packages"
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, site / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    before = _package_files(site)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env |= {"PYTHONPATH": str(site), "XDG_CACHE_HOME": str(tmp_path / "cache")}
    sample = ROOT / "datasets" / "pto_110_virgin.gsf"
    code = (
        "import sys, spm_scan, instruments, reconstruction\n"
        f"assert all(m.__file__.startswith({str(site)!r}) for m in "
        "(spm_scan, instruments, reconstruction)), 'not the copy'\n"
        "from spm_scan.cli import main\n"
        "sys.exit(main(sys.argv[1:]))"
    )
    argv = ["scan", str(sample), "--start", "9674", "4132", "--max-path-nm", "600"]
    r = subprocess.run(
        [sys.executable, "-c", code, *argv, "--out", str(elsewhere / "c.h5"), "-q"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=elsewhere,
        env=env,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    new = _package_files(site) - before
    foreign = sorted(n for n in new if not n.endswith(".pyc"))
    assert foreign == [], f"a run wrote into the installed packages: {foreign[:5]}"
    cached = list((tmp_path / "cache" / "spm-scan" / "numba").rglob("*.nbi"))
    assert cached, "no compiled kernel went to the user cache folder"


def test_a_numba_cache_dir_the_user_set_is_kept(tmp_path: Path) -> None:
    code = "import os, spm_scan; print(os.environ['NUMBA_CACHE_DIR'])"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "mine")}
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(tmp_path / "mine")


@pytest.mark.slow
def test_the_readme_commands_in_order_leave_a_working_install(tmp_path: Path) -> None:
    """The quick start as a newcomer runs it, in a fresh venv: ``pip install . && spm-scan demo``,
    then ``pip install -e ".[dev]" && python -m pytest`` (a few test files: the whole suite is
    the CI's own run), then the console script from an unrelated folder.  Needs the package
    index (the venv starts empty)."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = str(venv / "bin" / "python")
    script = str(venv / "bin" / "spm-scan")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH")}
    env |= {"XDG_CACHE_HOME": str(tmp_path / "cache")}

    def run(args: list[str], cwd: Path) -> None:
        r = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=1800)
        assert r.returncode == 0, f"{args}: {r.stderr[-3000:]}"

    run([py, "-m", "pip", "install", "-q", "."], ROOT)
    run([script, "demo", "--out", str(elsewhere / "demo1")], elsewhere)
    run([py, "-m", "pip", "install", "-q", "-e", ".[dev]"], ROOT)
    run([py, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_architecture.py"], ROOT)
    run([script, "datasets", "list"], elsewhere)
    run([script, "demo", "--out", str(elsewhere / "demo2")], elsewhere)
