"""Whole-or-absent files, names that fit, and the one check of a command's paths.

:func:`atomic_path` is the one atomic writer (the HDF5 records and maps, the reports' CSV,
JSON and PNG files build on it); :func:`publish` is its last step, also used alone by a
writer that creates its file under another name first (the scan record).  A crash leaves
the old file or the new one, and at most an orphan ``.NAME.PID.HEX.partial`` beside it.
:func:`sibling` gives every such temporary name, shortened (with a digest of the whole name)
where the file system's name limit would refuse it.

:func:`check_paths` is the one check every command runs on its paths before it touches any
output: each input is a regular file (a FIFO would block the reader), each output is
writable, not an input (same path or same inode, through symlinks), not another output of
the same command, not a device, FIFO or folder (even with ``--overwrite``), and not held by
another process (a scan still recording it).  :func:`publish` checks the last two again at
the moment it replaces a file.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import stat
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from spm_scan.base.errors import ConfigError, RecordingError, SpmScanError

__all__ = [
    "Input",
    "Output",
    "atomic_path",
    "check_paths",
    "held_elsewhere",
    "publish",
    "refuse_to_replace",
    "sibling",
]

NAME_MAX = 255
"""Bytes in a file name where the file system does not say (``pathconf`` ``PC_NAME_MAX``)."""


def _name_max(folder: Path) -> int:
    try:
        return int(os.pathconf(folder, "PC_NAME_MAX"))
    except (OSError, ValueError):
        return NAME_MAX


def sibling(path: str | os.PathLike[str], *, prefix: str = "", suffix: str) -> Path:
    """``prefix + NAME + suffix`` beside ``path`` (``NAME`` its name), shortened to fit.

    Where that name is longer than the folder's name limit (255 bytes on most file systems:
    a legal 253-byte ``--out`` plus ``.<run_uid>.creating`` is not), ``NAME`` is cut at a
    character boundary and followed by ``~`` and 12 hex digits of its SHA-256, so distinct
    names stay distinct.
    """
    p = Path(path)
    name = p.name
    limit = _name_max(p.parent if str(p.parent) else Path("."))
    fixed = len(os.fsencode(prefix + suffix))
    whole = os.fsencode(name)
    if fixed + len(whole) <= limit:
        return p.with_name(prefix + name + suffix)
    tag = "~" + hashlib.sha256(whole).hexdigest()[:12]
    room = max(limit - fixed - len(tag), 0)
    cut = whole[:room].decode("utf-8", errors="ignore") if room else ""
    return p.with_name(prefix + cut + tag + suffix)


def held_elsewhere(path: str | os.PathLike[str]) -> bool:
    """Whether another open file description holds a lock on ``path``: the exclusive
    ``flock`` is refused (a scan record's live writer holds a shared one; HDF5 readers too).

    False where the file cannot be opened or the file system has no locks."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        with contextlib.suppress(OSError):
            os.close(fd)  # releases the lock if it was granted
    return False


def _kind(mode: int) -> str:
    """What a non-regular file is, for a message."""
    for test, what in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return what
    return "not a regular file"


def refuse_to_replace(path: Path, error: type[SpmScanError], label: str = "") -> None:
    """Raise ``error`` when the existing ``path`` must not be replaced: it is not a regular
    file (a device, a FIFO, a folder: replacing /dev/null would be a disaster), or another
    process holds it (a scan still recording it)."""
    head = f"{label} {path}" if label else f"{path}"
    try:
        st = os.stat(path)  # through a symlink: what it points at
    except FileNotFoundError:
        return
    except OSError as exc:
        raise error(f"{head}: cannot look at it ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{head}: is {_kind(st.st_mode)}; not replaced (even with --overwrite)")
    if held_elsewhere(path):
        raise error(
            f"{head}: open in another process (a scan still recording it, or a reader); "
            "not replaced (even with --overwrite)"
        )


def publish(
    done: Path,
    path: Path,
    overwrite: bool,
    *,
    what: str = "the file",
    error: type[SpmScanError] = RecordingError,
) -> None:
    """Move the complete file ``done`` to ``path``.

    With ``overwrite`` an existing ``path`` is replaced (``os.replace``), unless it is not a
    regular file or another process holds it (a live writer's lock); without, ``path`` is
    created only if it does not exist (a hard link, atomic and exclusive, where the file
    system has them; a check, then a rename, where it has not).

    Raises
    ------
    error
        ``path`` exists and not ``overwrite``, must not be replaced, or the rename fails.
    """
    try:
        if overwrite:
            refuse_to_replace(path, error)
            os.replace(done, path)
            return
        try:
            os.link(done, path)  # atomic and exclusive
        except FileExistsError:
            raise error(f"{path}: exists; pass --overwrite to replace it") from None
        except OSError:  # no hard links on this file system: check, then rename
            if os.path.lexists(path):
                raise error(f"{path}: exists; pass --overwrite to replace it") from None
            os.replace(done, path)
            return
        done.unlink()
    except SpmScanError:
        raise
    except OSError as exc:
        raise error(f"{path}: cannot create {what}: {exc}") from exc


@contextmanager
def atomic_path(
    path: str | os.PathLike[str],
    *,
    overwrite: bool = True,
    what: str = "the file",
    error: type[SpmScanError] = RecordingError,
) -> Iterator[Path]:
    """A fresh, empty temporary file beside ``path``, which becomes ``path`` when the block ends.

    Write the content to the yielded path (opening it truncates it).  On a clean exit the
    file is published as ``path`` (:func:`publish`); on an exception it is removed and
    ``path`` is left as it was.  The temporary name is unique and created exclusively, so
    it is never another process's file or a planted link.

    Parameters
    ----------
    path : str or path-like
        The file to create or replace.
    overwrite : bool
        Replace an existing ``path``; without it an existing ``path`` is an error, checked
        before anything is written and again, exclusively, when publishing.
    what : str
        What the file holds, for error messages ("the map").
    error : type of SpmScanError
        The error raised (default :class:`RecordingError`).

    Raises
    ------
    error
        ``path`` exists (without ``overwrite``), must not be replaced (not a regular file,
        held by another process), its folder does not exist, or writing fails with an
        ``OSError``.  Project errors raised inside the block pass through unchanged.
    """
    out = Path(path)
    if not overwrite and os.path.lexists(out):
        raise error(f"{out}: exists; pass --overwrite to replace it")
    if overwrite:
        refuse_to_replace(out, error)
    if not out.parent.is_dir():
        raise error(f"{out}: folder {out.parent} does not exist")
    tmp = sibling(out, prefix=".", suffix=f".{os.getpid()}.{uuid.uuid4().hex[:12]}.partial")
    try:
        tmp.open("xb").close()
        yield tmp
        publish(tmp, out, overwrite, what=what, error=error)
    except SpmScanError:
        raise
    except OSError as exc:
        raise error(f"{out}: cannot write {what} ({exc})") from exc
    finally:
        tmp.unlink(missing_ok=True)


# -- the one check of a command's paths --------------------------------------------------------


@dataclass(frozen=True)
class Input:
    """A file a command reads.

    Attributes
    ----------
    path : str or path-like
        The file (a registry name already resolved to its file).
    label : str
        How the command line names it (``--seeds``, ``SAMPLE``), for messages.
    """

    path: str | os.PathLike[str]
    label: str


@dataclass(frozen=True)
class Output:
    """A file or folder a command writes.

    Attributes
    ----------
    path : str or path-like
        Where.
    label : str
        How the command line names it (``--out``, ``--gsf's mask``), for messages.
    replace : bool
        An existing regular file may be replaced (``--overwrite`` given, or a file the command
        always rewrites inside its own output folder).
    folder : bool
        A folder the command creates (if missing) and writes into.
    hint : str
        Added to the "exists" message (``" (or --resume to continue it)"``).
    """

    path: str | os.PathLike[str]
    label: str
    replace: bool = False
    folder: bool = False
    hint: str = ""


def _utf8(path: str | os.PathLike[str], label: str) -> None:
    raw = os.fsencode(path)
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError:
        shown = raw.decode("utf-8", errors="backslashreplace")
        raise ConfigError(
            f"{label} {shown}: the name is not valid UTF-8 (records store names as UTF-8); "
            "rename the file"
        ) from None


def _identity(path: Path) -> tuple[str, tuple[int, int] | None]:
    """The real path (symlinks resolved, even of a file still to come) and the inode."""
    try:
        st = os.stat(path)
        inode: tuple[int, int] | None = (st.st_dev, st.st_ino)
    except OSError:
        inode = None
    return os.path.realpath(path), inode


def _check_input(inp: Input) -> None:
    _utf8(inp.path, inp.label)
    try:
        st = os.stat(inp.path)
    except FileNotFoundError:
        return  # missing (a registry name, a dangling link): the reader says so, naming it
    except OSError as exc:  # a symlink loop, a file as a folder: "no such file" would mislead
        raise ConfigError(
            f"{inp.label} {os.fspath(inp.path)}: cannot look at it ({exc.strerror or exc})"
        ) from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(
            f"{inp.label} {os.fspath(inp.path)}: is {_kind(st.st_mode)}; expected a regular file"
        )


def _nearest_folder(p: Path) -> Path:
    q = p
    while not q.exists() and q.parent != q:
        q = q.parent
    return q


def _check_output(out: Output, folders: set[str]) -> None:
    """One output (``folders``: the real paths of the folders the command creates)."""
    p = Path(out.path)
    head = f"{out.label} {p}"
    _utf8(p, out.label)
    if len(os.fsencode(p.name)) > _name_max(_nearest_folder(p.parent)):
        raise ConfigError(f"{head}: the name is longer than the file system allows")
    parent = p.parent
    if out.folder or (not parent.is_dir() and os.path.realpath(parent) in folders):
        at = p if out.folder else parent
        if out.folder and os.path.lexists(p) and not p.is_dir():
            raise ConfigError(f"{head}: exists and is not a folder")
        near = _nearest_folder(at)
        if not near.is_dir():
            raise ConfigError(f"{head}: {near} is not a folder")
        if not os.access(near, os.W_OK | os.X_OK):
            raise ConfigError(f"{head}: cannot create files in {near} (not writable)")
        return
    if p.is_dir():
        raise ConfigError(f"{head}: is a folder; expected a file name")
    if not parent.is_dir():
        raise ConfigError(f"{head}: folder {parent} does not exist")
    if os.path.lexists(p):
        refuse_to_replace(p, ConfigError, out.label)
        if not out.replace:
            raise ConfigError(f"{head}: exists; pass --overwrite to replace it{out.hint}")
        if not os.access(p, os.W_OK) and not os.access(parent, os.W_OK):
            raise ConfigError(f"{head}: not writable")
        return
    probe = sibling(p, prefix=".", suffix=f".{os.getpid()}.probe")
    try:  # catches /proc, /sys, read-only mounts and missing permissions alike
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(
            f"{head}: cannot create a file in {parent} ({exc.strerror or exc})"
        ) from None


def check_paths(outputs: Sequence[Output], inputs: Sequence[Input] = ()) -> None:
    """Refuse, before any work, paths a command must not use (one :class:`ConfigError` line).

    * every input: a regular file where it exists (a FIFO, a device or a folder would block
      or fail the reader), its name valid UTF-8;
    * every output, all of them before any is created: its folder exists and takes a new
      file; an existing one needs ``replace`` and must be a regular file that no other
      process holds (a device node, a FIFO or a folder is never replaced, not even with
      ``--overwrite``; nor is a record a scan is still writing); a folder output is a folder
      or can be created;
    * no output is an input (the same path, or the same inode: a hard link, a symlink), and
      no two outputs are the same file.

    Raises
    ------
    ConfigError
        Naming the option and the path.
    """
    for inp in inputs:
        _check_input(inp)
    seen: list[tuple[str, tuple[int, int] | None, str]] = []
    ins = [(*_identity(Path(i.path)), f"{i.label} {os.fspath(i.path)}") for i in inputs]
    for out in outputs:
        real, inode = _identity(Path(out.path))
        for r, ino, what in ins:
            if real == r or (inode is not None and inode == ino):
                raise ConfigError(
                    f"{out.label} {os.fspath(out.path)}: is the input {what}; writing it would "
                    "destroy what is being read (choose another name)"
                )
        for r, ino, what in seen:
            if real == r or (inode is not None and inode == ino):
                raise ConfigError(
                    f"{out.label} {os.fspath(out.path)}: is also {what}; one command's outputs "
                    "must be different files"
                )
        seen.append((real, inode, f"{out.label} {os.fspath(out.path)}"))
    folders = {os.path.realpath(o.path) for o in outputs if o.folder}
    for out in outputs:
        _check_output(out, folders)
