"""The house keeps its shape: the import contracts of ``.importlinter`` hold (layers, the
controller sees only readings, CAN only in instruments, HDF5 only in records), and
the library draws with matplotlib's object API, never touching the global backend."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("spm_scan", "instruments", "reconstruction")


def test_import_contracts_hold() -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "broken" not in proc.stdout.lower().replace("0 broken", "")


def _global_matplotlib(tree: ast.AST) -> list[tuple[int, str]]:
    """Lines that import pyplot (or pylab) or switch matplotlib's backend."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            names = [mod] + [f"{mod}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Attribute):
            names = ["matplotlib.pyplot"] if node.attr == "pyplot" else []
            if node.attr in ("use", "switch_backend") and isinstance(node.value, ast.Name):
                names = [f"{node.value.id}.{node.attr}"]
        else:
            continue
        for name in names:
            if name.startswith(("matplotlib.pyplot", "pylab", "matplotlib.pylab")) or name in (
                "matplotlib.use",
                "mpl.use",
                "matplotlib.switch_backend",
            ):
                found.append((node.lineno, name))
    return found


def test_the_detector_sees_pyplot_and_the_backend_switch() -> None:
    for code in (
        "import matplotlib.pyplot as plt",
        "from matplotlib import pyplot",
        "from matplotlib.pyplot import subplots",
        "import matplotlib\nmatplotlib.use('Agg')",
        "import matplotlib as mpl\nmpl.use('Agg')",
        "from matplotlib import use",
        "import matplotlib\nfig = matplotlib.pyplot.figure()",
        "import pylab",
    ):
        assert _global_matplotlib(ast.parse(code)), code
    ok = "from matplotlib.figure import Figure\nfrom matplotlib import colormaps\nimport matplotlib.tri"
    assert not _global_matplotlib(ast.parse(ok))


@pytest.mark.parametrize("package", LIBRARY)
def test_the_library_never_uses_pyplot_or_sets_the_backend(package: str) -> None:
    """``matplotlib.use`` in a library function switches a notebook user's backend off; pyplot
    keeps global figure state.  Figures are ``matplotlib.figure.Figure`` objects, saved with
    ``fig.savefig`` (see spm_scan/reports/contour.py)."""
    files = sorted((ROOT / package).rglob("*.py"))
    assert files
    bad = [
        f"{path.relative_to(ROOT)}:{line}: {name}"
        for path in files
        for line, name in _global_matplotlib(ast.parse(path.read_text(), str(path)))
    ]
    assert not bad, "\n".join(bad)
