"""Every file the harness reads back, validated on read: damage is named, never turned into a number.

Two kinds of CSV are read. An *append-only log* (train_log.csv) grows by one fsynced row per
iteration, so a kill, a node failure or a full disk during an append leaves a last row without
its line end: that row is what a crash leaves, and it is dropped with a warning naming the file
and line (the steps it logged are redone on resume). A *whole file* (eval.csv, the tables) is
written atomically by :mod:`m3l.atomic`, so a crash cannot tear it: any damage there, a torn
last row included, was done by something else and is an error. In both, a row with the wrong
number of fields, or a required field empty or not a number, raises :class:`DamagedFileError`
naming the file, the line and the fix; it is never parsed into a NaN or a shorter number.

JSON and YAML files (done.json, eval.json, config.yaml) are read through :func:`read_json` and
:func:`read_yaml` with the same kind of error. Checkpoints validate themselves
(:mod:`m3l.runs.checkpoint`), calibration files likewise (:mod:`m3l.runs.calibration`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml

from m3l.atomic import as_write_failed

# How a required field must parse; "float" takes nan and inf (the logs write NaN for statistics
# a method does not compute), "bool" the spellings eval.csv has used.
_BOOL = {"true", "false", "1", "0", "1.0", "0.0"}


class DamagedFileError(ValueError):
    """A file the harness reads is damaged; the message is one line: file, line, fault, fix."""

    def __init__(self, path: str | os.PathLike[str], line: int | None, fault: str, fix: str) -> None:
        where = f"{path}, line {line}" if line else f"{path}"
        super().__init__(f"{where}: {fault}; {fix}")
        self.path, self.line, self.fault, self.fix = Path(path), line, fault, fix


class TornRowWarning(UserWarning):
    """The last row of an append-only log was cut short by a crash and was dropped."""


def _parses(value: str, kind: str) -> bool:
    value = value.strip()
    if not value:
        return False
    if kind == "str":
        return True
    if kind == "bool":
        return value.lower() in _BOOL
    try:
        number = float(value)
    except ValueError:
        return False
    if kind == "int":
        return math.isfinite(number) and number == int(number)
    return True


def _lines(path: Path, fix: str) -> list[str]:
    try:
        text = path.read_bytes().decode()
    except UnicodeDecodeError as err:
        raise DamagedFileError(path, _line_of(path, err.start), "not text (garbage bytes)", fix) from None
    return text.splitlines(keepends=True)


def _line_of(path: Path, offset: int) -> int:
    """The 1-based line of byte ``offset`` in ``path``."""
    return path.read_bytes()[:offset].count(b"\n") + 1


def validated_csv_text(path: str | os.PathLike[str], required: Mapping[str, str], *, append_only: bool,
                       fix: str) -> str:
    """The text of ``path`` with every row checked: the header has the ``required`` columns, every
    row has as many fields as the header and its required fields parse as their kind ("int",
    "float", "bool", "str"). An append-only log's torn last row (no line end) is dropped with a
    :class:`TornRowWarning`; any other damage raises :class:`DamagedFileError` with ``fix``."""
    path = Path(path)
    lines = _lines(path, fix)
    if lines and not lines[-1].endswith(("\n", "\r")):
        if not append_only:
            raise DamagedFileError(path, len(lines), "ends in the middle of a row (torn)", fix)
        warnings.warn(f"{path}, line {len(lines)}: dropped a torn last row (what a crash during an "
                      "append leaves; its steps are redone on resume)", TornRowWarning, stacklevel=3)
        lines = lines[:-1]
    if not lines:
        if append_only:  # killed before its header reached the disk: a log with no rows yet
            return ""
        raise DamagedFileError(path, None, "empty file (no header)", fix)
    header = next(csv.reader([lines[0]]))
    missing = [c for c in required if c not in header]
    if missing:
        raise DamagedFileError(path, 1, f"header lacks column(s) {', '.join(map(repr, missing))}", fix)
    index = {c: header.index(c) for c in required}
    for number, fields in enumerate(csv.reader(lines[1:]), start=2):
        if len(fields) != len(header):
            raise DamagedFileError(path, number, f"{len(fields)} fields where the header has {len(header)}", fix)
        for column, kind in required.items():
            value = fields[index[column]]
            if not _parses(value, kind):
                raise DamagedFileError(path, number, f"{column} = {value!r} is not {kind}", fix)
    return "".join(lines)


def read_csv_rows(path: str | os.PathLike[str], required: Mapping[str, str], *, append_only: bool,
                  fix: str) -> list[dict[str, str]]:
    """:func:`validated_csv_text`'s rows as dicts of strings (the header's columns)."""
    text = validated_csv_text(path, required, append_only=append_only, fix=fix)
    return list(csv.DictReader(io.StringIO(text))) if text else []


def read_json(path: str | os.PathLike[str], fix: str) -> dict[str, Any]:
    """A JSON object from ``path``; :class:`DamagedFileError` (with its line) if it is not one."""
    path = Path(path)
    text = "".join(_lines(path, fix))
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise DamagedFileError(path, err.lineno, f"not JSON ({err.msg})", fix) from None
    if not isinstance(data, dict):
        raise DamagedFileError(path, 1, f"a JSON {type(data).__name__}, not an object", fix)
    return data


def read_yaml(path: str | os.PathLike[str], fix: str) -> dict[str, Any]:
    """A YAML mapping from ``path`` (an empty file is an error: the harness never writes one)."""
    path = Path(path)
    text = "".join(_lines(path, fix))
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        problem = getattr(err, "problem", None) or "unparsable"
        raise DamagedFileError(path, mark.line + 1 if mark else None, f"not YAML ({problem})", fix) from None
    if not isinstance(data, dict):
        raise DamagedFileError(path, 1, "empty" if data is None else f"a YAML {type(data).__name__}, "
                               "not a mapping", fix)
    return data


# --- the commands' last line: a damaged file or a refused write is one line and an exit code ------

EXIT_DAMAGED = 4  # the code of "a run cannot be used as it stands" (m3l.runs.checkpoint.EXIT_UNUSABLE)
EXIT_WRITE = 6  # the file system refused a write: full disk or quota, read-only, permission denied


def fault_exit(err: BaseException) -> int | None:
    """Print ``err``'s one line and return the exit code when it is a damaged file or a refused
    write (a rerun after the fix named resumes); None for any other error, which propagates."""
    import sys  # noqa: PLC0415 (only the commands' error path needs it)

    if isinstance(err, DamagedFileError):
        print(f"error: {err}", file=sys.stderr)
        return EXIT_DAMAGED
    failed = as_write_failed(err) if isinstance(err, OSError) else None
    if failed is None:
        return None
    print(f"error: {failed}", file=sys.stderr)
    return EXIT_WRITE


def command(run: Callable[[list[str] | None], int]) -> Callable[[list[str] | None], int]:
    """A command's ``main``: ``run(argv)``, where a damaged file or a refused write ends it with
    :func:`fault_exit`'s one line and exit code instead of a traceback; any other error propagates."""

    def main(argv: list[str] | None = None) -> int:
        try:
            return run(argv)
        except (OSError, ValueError) as err:
            code = fault_exit(err)
            if code is None:
                raise
            return code

    main.__doc__ = run.__doc__
    return main
