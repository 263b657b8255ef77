"""Security properties: no code from data, records readable by h5py alone, contained dataset
paths, a hub that listens on loopback unless told otherwise.

* The package sources (``spm_scan``, ``instruments``, ``reconstruction``) import no pickle-like
  module, call no ``eval``/``exec``/``compile`` on data (one audited exception below), pass
  ``allow_pickle=False`` to every ``np.load`` and never ``shell=True``.
* Scan records, maps and reports hold only numeric and string datasets and attributes (no
  opaque, object-reference or pickled payloads) and open with plain h5py.
* Dataset names cannot reach outside ``datasets/``.
* ``CanHub`` and ``spm-scan can-hub`` bind 127.0.0.1 by default and refuse a non-loopback
  address without ``allow_remote``.
"""

from __future__ import annotations

import ast
import socket
from pathlib import Path

import h5py
import numpy as np
import pytest

from instruments.hub import CanHub
from spm_scan.base.errors import ConfigError, SpmScanError
from spm_scan.cli import build_parser, main
from spm_scan.sample.registry import dataset_dir, dataset_path, get_dataset, resolve_sample

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("spm_scan", "instruments", "reconstruction")
SOURCES = sorted(p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py"))
PICKLE_LIKE = {"pickle", "cPickle", "_pickle", "dill", "shelve", "marshal", "joblib", "cloudpickle"}

AUDITED_EXEC = {("instruments/protocol.py", "exec")}
"""``instruments/protocol.py`` compiles its CAN codec from the bundled DBC once at import: the
generated source interpolates only the namedtuple field names the code itself declares (the
DBC's signal names must equal them, checked before) and integers; no input reaches it."""


def _rel(p: Path) -> str:
    return p.relative_to(REPO).as_posix()


def _calls(tree: ast.AST) -> list[tuple[str, ast.Call]]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = (
                f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            )
            out.append((name, node))
    return out


def test_the_source_walk_sees_the_packages() -> None:
    names = {_rel(p) for p in SOURCES}
    assert {
        "spm_scan/records/scan.py",
        "instruments/hub.py",
        "reconstruction/grid/__init__.py",
    } <= names


@pytest.mark.parametrize("path", SOURCES, ids=_rel)
def test_no_pickle_eval_exec_or_shell(path: Path) -> None:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    problems = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            problems += [a.name for a in node.names if a.name.split(".")[0] in PICKLE_LIKE]
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.module.split(".")[0] in PICKLE_LIKE:
                problems.append(node.module)
    for name, call in _calls(tree):
        kw = {k.arg: k.value for k in call.keywords}
        if name in ("eval", "exec") and (_rel(path), name) not in AUDITED_EXEC:
            problems.append(f"{name}() at line {call.lineno}")
        if name == "read_pickle":
            problems.append(f"read_pickle at line {call.lineno}")
        allow = kw.get("allow_pickle")
        if isinstance(allow, ast.Constant) and allow.value is True:
            problems.append(f"allow_pickle=True at line {call.lineno}")
        if name == "load" and isinstance(call.func, ast.Attribute):
            base = call.func.value
            if isinstance(base, ast.Name) and base.id in ("np", "numpy"):
                if not (isinstance(allow, ast.Constant) and allow.value is False):
                    problems.append(f"np.load without allow_pickle=False at line {call.lineno}")
        shell = kw.get("shell")
        if isinstance(shell, ast.Constant) and shell.value is True:
            problems.append(f"shell=True at line {call.lineno}")
    assert not problems, f"{_rel(path)}: {problems}"


def test_the_audited_exec_is_the_only_one() -> None:
    """If the codec stops using exec (or another file starts), this list must change."""
    found = set()
    for path in SOURCES:
        for name, _ in _calls(ast.parse(path.read_text(encoding="utf-8"))):
            if name in ("eval", "exec"):
                found.add((_rel(path), name))
    assert found == AUDITED_EXEC


# -- files: plain HDF5, numbers and strings only --------------------------------------------------


def _assert_plain_hdf5(path: Path) -> int:
    """Every dataset and attribute is numeric or string; returns how many objects were seen."""
    seen = 0

    def check_dtype(dt: np.dtype, where: str) -> None:
        assert h5py.check_dtype(ref=dt) is None, f"{where}: object reference"
        if dt.kind == "O":
            assert h5py.check_string_dtype(dt) is not None, f"{where}: object dtype {dt}"
        else:
            assert dt.kind in "biufSU", f"{where}: dtype {dt} (opaque or compound)"

    def check_attrs(obj: h5py.HLObject, where: str) -> None:
        for key, value in obj.attrs.items():
            arr = np.asarray(value)
            if arr.dtype.kind == "O":
                assert all(isinstance(v, (str, bytes)) for v in arr.ravel()), f"{where}@{key}"
            else:
                assert arr.dtype.kind in "biufSU", f"{where}@{key}: {arr.dtype}"
            raw = value if isinstance(value, bytes) else b""
            assert not raw.startswith(b"\x80"), f"{where}@{key}: looks pickled"

    with h5py.File(path, "r") as f:  # plain open: no SWMR, no custom reader needed
        check_attrs(f, "/")

        def visit(name: str, obj: h5py.HLObject) -> None:
            nonlocal seen
            seen += 1
            check_attrs(obj, name)
            if isinstance(obj, h5py.Dataset):
                check_dtype(obj.dtype, name)
                if obj.dtype.kind in "SO" and obj.size:
                    first = obj[()] if obj.shape == () else obj[0]
                    if isinstance(first, bytes):
                        assert not first.startswith(b"\x80\x04"), f"{name}: looks pickled"

        f.visititems(visit)
    return seen


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("files")
    scan, map_ = d / "scan.h5", d / "map.h5"
    assert main(["scan", "pto-particles", "--start", "9674", "4132", "--out", str(scan)]) == 0
    assert main(["reconstruct", str(scan), "--method", "nearest", "--out", str(map_)]) == 0
    return {"scan": scan, "map": map_}


@pytest.mark.parametrize("kind", ["scan", "map"])
def test_written_files_are_plain_hdf5(written: dict[str, Path], kind: str) -> None:
    assert _assert_plain_hdf5(written[kind]) > 5


def test_a_report_file_is_plain_hdf5(tmp_path: Path) -> None:
    from spm_scan.records.atomic import atomic_h5

    out = tmp_path / "report.h5"
    with atomic_h5(out, False, "report") as f:
        f.create_dataset("x", data=np.arange(3.0))
        f.attrs["what"] = "test"
    assert _assert_plain_hdf5(out) == 1


@pytest.mark.slow
def test_a_compare_report_is_plain_hdf5(tmp_path: Path) -> None:
    out = tmp_path / "report.h5"
    assert main(["compare", "pto-particles", "--features", "1", "--out", str(out)]) == 0
    assert _assert_plain_hdf5(out) > 50


def test_the_plain_file_checker_can_fail(tmp_path: Path) -> None:
    p = tmp_path / "opaque.h5"
    with h5py.File(p, "w") as f:
        f["blob"] = np.void(b"\x80\x04pickled")
    with pytest.raises(AssertionError, match="opaque"):
        _assert_plain_hdf5(p)


# -- dataset paths --------------------------------------------------------------------------------

HOSTILE = [
    "../README.md",
    "../../etc/passwd",
    "pyspm/../../README.md",
    "/etc/passwd",
    "~root/.ssh/id_rsa",
    "pyspm\\..\\..\\README.md",
    "pyspm/test.sxm\0.gsf",
    "",
    "C:/Windows/win.ini",
]


@pytest.mark.parametrize("name", HOSTILE)
def test_dataset_names_cannot_leave_the_folder(name: str) -> None:
    with pytest.raises(ConfigError):
        dataset_path(name)
    with pytest.raises(SpmScanError):
        get_dataset(name)


def test_every_registered_file_is_inside_the_folder() -> None:
    from spm_scan.sample.registry import list_datasets

    root = dataset_dir().resolve()
    entries = list_datasets()
    assert entries
    for e in entries:
        p = e.path.resolve()
        assert root in p.parents, (e.name, p)
        path, _, _ = resolve_sample(e.name)
        assert root in path.resolve().parents


# -- the hub listens on loopback -----------------------------------------------------------------


def test_hub_binds_loopback_by_default() -> None:
    hub = CanHub()
    try:
        host, port = hub.start()
        assert host == "127.0.0.1" and port > 0
    finally:
        hub.stop()


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "8.8.8.8"])
def test_hub_refuses_a_remote_address_without_allow_remote(host: str) -> None:
    with pytest.raises(ConfigError, match="allow"):
        CanHub(host=host)


def test_cli_hub_defaults_to_loopback() -> None:
    a = build_parser().parse_args(["can-hub"])
    assert a.host == "127.0.0.1" and not a.allow_remote
    assert socket.inet_aton(a.host)  # a literal address, not a name to resolve
