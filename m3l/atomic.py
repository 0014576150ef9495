"""Atomic file writes: a reader, a resumed job or Snakemake never sees a half-written file.

Write to a temp sibling, fsync, ``os.replace`` (atomic on POSIX), fsync the directory. Every
file the harness writes whole goes through here: checkpoints, configs, eval rows, tables, claims,
figures and videos. The training log is the exception by design: it grows by appended, fsynced
rows (m3l.runs.trainlog), and TensorBoard's event files are sb3's.

A write that the file system refuses (a full disk or quota, a read-only mount, permission
denied) raises :class:`WriteFailed`: one line with the path, the fault, the free space there and
the size needed where it is known, and what to do, instead of the chain a library leaves (torch's
zip writer reports a full disk as ``unexpected pos``, with the ``OSError`` in the middle). The temp
file is removed, so the previous version of the file, if any, is what stays.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

# The faults a rerun cannot fix by itself; anything else propagates as it is.
SPACE_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
ACCESS_ERRNOS = (errno.EACCES, errno.EPERM, errno.EROFS)


class WriteFailed(OSError):
    """The file system refused a write; ``str()`` is the one line that says where, what and the fix."""

    def __init__(self, path: str | os.PathLike[str], cause: OSError, needed: int | None = None) -> None:
        super().__init__(cause.errno, describe_write_error(path, cause, needed))
        self.path, self.needed = Path(path), needed

    def __str__(self) -> str:
        return str(self.strerror)


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if abs(n) < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    raise AssertionError


def _free(path: Path) -> str:
    for parent in (path, *path.parents):  # the nearest folder that exists
        if parent.is_dir():
            try:
                return f"{_size(shutil.disk_usage(parent).free)} free on {parent}"
            except OSError:
                break
    return "free space unknown"


def describe_write_error(path: str | os.PathLike[str], err: OSError, needed: int | None = None) -> str:
    """One line for an ``OSError`` of a write: the path, the fault and the fix (for a full disk,
    also the free space and the size needed when known)."""
    path = Path(path)
    fault = f"{os.strerror(err.errno)} (errno {errno.errorcode.get(err.errno, err.errno)})" if err.errno \
        else str(err)
    if err.errno in SPACE_ERRNOS:
        need = f", {_size(needed)} needed" if needed is not None else ""
        return (f"cannot write {path}: {fault}; {_free(path)}{need}. Free space there (or write to "
                "a larger file system), then rerun the same command: what it finished is kept (a "
                "training run resumes from its newest checkpoint)")
    if err.errno in ACCESS_ERRNOS:
        return (f"cannot write {path}: {fault}. Make {path.parent} writable by this user (uid "
                f"{os.getuid()}) or choose another results_root, then rerun the same command")
    return f"cannot write {path}: {fault}"


def write_error(err: BaseException) -> OSError | None:
    """The file system's refusal in ``err`` or its chain (a library's error raised while handling
    one), if there is one: a space or permission fault, which no retry fixes."""
    seen: set[int] = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        if isinstance(err, OSError) and err.errno in (*SPACE_ERRNOS, *ACCESS_ERRNOS):
            return err
        err = err.__cause__ or err.__context__
    return None


def as_write_failed(err: OSError, path: str | os.PathLike[str] | None = None) -> WriteFailed | None:
    """``err`` as the one-line :class:`WriteFailed` when it is a space or permission fault (for
    the commands' last line of defence: writes that do not go through here, such as mkdir)."""
    if isinstance(err, WriteFailed):
        return err
    refused = write_error(err)
    if refused is None:
        return None
    return WriteFailed(path or refused.filename or "?", refused)


def make_dirs(path: str | os.PathLike[str]) -> Path:
    """``mkdir -p``, with a refusal named as :class:`WriteFailed`."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        failed = as_write_failed(err, path)
        if failed is None:
            raise
        raise failed from None
    return path


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove_dead_writers_leftovers(path: Path) -> None:
    """Temp siblings of ``path`` whose writer died (a SIGKILL, a node failure or the OOM killer
    during its write) are garbage once ``path`` is whole again: without this each kill would leave
    one behind for good, hidden beside the file. A writer still alive on this host keeps its own;
    a writer of the same file on another node at the same moment is what the run lock and
    Snakemake's directory lock exclude."""
    for stale in path.parent.glob(f".{path.name}.tmp.*"):
        pid = stale.name.removeprefix(f".{path.name}.tmp.").split(".")[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            with contextlib.suppress(OSError):
                stale.unlink()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        pass
    return True


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = "", size: int | None = None) -> Iterator[Path]:
    """A temp sibling of ``path`` to write by name (for writers that want a file name, such as
    ffmpeg); it is moved into place when the block ends without an error, and removed if not.
    ``suffix`` keeps an extension that the writer reads the format from; ``size`` (bytes, when the
    caller knows it) is named if the disk fills. It is not checked against the free space first:
    statvfs's figure is not what root may use, nor what a quota allows."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.{os.getpid()}{suffix}")
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
        _remove_dead_writers_leftovers(path)
    except Exception as err:
        refused = write_error(err)
        if refused is None or isinstance(err, WriteFailed):
            raise
        raise WriteFailed(path, refused, size) from None
    finally:
        with contextlib.suppress(OSError):  # a folder we may not write: nothing was made there
            tmp.unlink(missing_ok=True)


def atomic_write_bytes(path: str | Path, write: Any, size: int | None = None) -> None:
    """Run ``write(file)`` into a temp sibling of ``path`` and move it into place atomically."""
    with atomic_path(path, size=size) as tmp, open(tmp, "wb") as f:
        write(f)


def atomic_write_text(path: str | Path, text: str) -> None:
    data = text.encode()
    atomic_write_bytes(path, lambda f: f.write(data), size=len(data))


def atomic_write_json(path: str | Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def atomic_save_figure(fig: Any, path: str | Path, **savefig: Any) -> None:
    """``fig.savefig(**savefig)`` (a matplotlib figure) into ``path``; the format is the suffix's
    unless ``format`` is given, since a file object carries no name to infer it from."""
    path = Path(path)
    savefig.setdefault("format", path.suffix.lstrip("."))
    atomic_write_bytes(path, lambda f: fig.savefig(f, **savefig))
