"""Atomic file writes: a reader, a resumed job or Snakemake never sees a half-written file.

Write to a temp sibling, fsync, ``os.replace`` (atomic on POSIX), fsync the directory. Every
file the harness writes whole goes through here: checkpoints, configs, eval rows, tables, claims,
figures and videos. The training log is the exception by design: it grows by appended, fsynced
rows (m3l.runs.train), and TensorBoard's event files are sb3's.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """A temp sibling of ``path`` to write by name (for writers that want a file name, such as
    ffmpeg); it is moved into place when the block ends without an error, and removed if not.
    ``suffix`` keeps an extension that the writer reads the format from."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.{os.getpid()}{suffix}")
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    _fsync_dir(path.parent)


def atomic_write_bytes(path: str | Path, write: Any) -> None:
    """Run ``write(file)`` into a temp sibling of ``path`` and move it into place atomically."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        write(f)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, lambda f: f.write(text.encode()))


def atomic_write_json(path: str | Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def atomic_save_figure(fig: Any, path: str | Path, **savefig: Any) -> None:
    """``fig.savefig(**savefig)`` (a matplotlib figure) into ``path``; the format is the suffix's
    unless ``format`` is given, since a file object carries no name to infer it from."""
    path = Path(path)
    savefig.setdefault("format", path.suffix.lstrip("."))
    atomic_write_bytes(path, lambda f: fig.savefig(f, **savefig))
