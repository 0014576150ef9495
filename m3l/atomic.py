"""Atomic file writes: a reader, a resumed job or Snakemake never sees a half-written file.

Write to a temp sibling, fsync, ``os.replace`` (atomic on POSIX), fsync the directory. Every
artefact of the harness goes through here: checkpoints, logs, configs, tables and figures.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, write: Any) -> None:
    """Run ``write(file)`` into a temp sibling of ``path`` and move it into place atomically."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    _fsync_dir(path.parent)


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
