"""train_log.csv, the run's one append-only file: one fsynced row per iteration.

A kill, a node failure or a full disk during an append leaves a last row without its line end;
the validated read (:mod:`m3l.files`) drops it with a warning, and a resume drops every row after
the checkpoint it resumes from, since those steps are redone. A row the disk refuses is named as
:class:`m3l.atomic.WriteFailed` (path, fault, free space), and the file keeps its whole rows.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from m3l.atomic import WriteFailed, atomic_write_text, write_error
from m3l.files import read_csv_rows

LOG_FIX = ("delete or repair that row: the trainer only appends whole rows (deleting train_log.csv "
           "loses the curve up to the checkpoint a rerun resumes from)")


def truncate(path: Path, max_step: int, columns: Sequence[str]) -> None:
    """Rewrite ``path`` with only the rows up to ``max_step`` env steps, under ``columns``'s header
    (a column an older log lacks is left empty)."""
    if not path.exists():
        return
    rows = [r for r in read_csv_rows(path, {"env_steps": "int"}, append_only=True, fix=LOG_FIX)
            if int(float(r["env_steps"])) <= max_step]
    out = io.StringIO()
    writer = csv.DictWriter(out, columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows({c: r.get(c, "") for c in columns} for r in rows)
    atomic_write_text(path, out.getvalue())


def column_totals(path: Path, columns: Sequence[str]) -> dict[str, float]:
    """The sum of each of ``columns`` over ``path``'s rows (0 without the file); empty and NaN
    cells count 0, so a log written before a column existed sums over the rows that have it."""
    if not path.exists():
        return dict.fromkeys(columns, 0.0)
    rows = read_csv_rows(path, {"env_steps": "int"}, append_only=True, fix=LOG_FIX)
    cells = [[float(r[c]) for r in rows if r.get(c) not in (None, "")] for c in columns]
    return {c: math.fsum(v for v in values if not math.isnan(v)) for c, values in zip(columns, cells, strict=True)}


@contextlib.contextmanager
def appender(path: Path, resumed_at: int, columns: Sequence[str]) -> Iterator[Callable[[dict[str, Any]], None]]:
    """``path`` open for appending, as a function that writes one row and fsyncs it.

    Rows after ``resumed_at`` (the step resumed from, 0 for a fresh start: no row has 0 env
    steps) are dropped first, since those steps are redone; the header is written once."""
    truncate(path, resumed_at, columns)
    new = not path.exists()
    try:
        log_file = open(path, "a", newline="")  # noqa: SIM115 (held open across the run's rows)
    except OSError as err:
        _raise_diagnosed(path, err)
    try:
        writer = csv.DictWriter(log_file, columns)

        def write(row: dict[str, Any]) -> None:
            try:
                writer.writerow(row)
                log_file.flush()
                os.fsync(log_file.fileno())
            except OSError as err:
                _raise_diagnosed(path, err)

        if new:
            try:
                writer.writeheader()
            except OSError as err:
                _raise_diagnosed(path, err)
        yield write
    finally:
        with contextlib.suppress(OSError):  # a row the disk refused must not fail the close again
            log_file.close()


def _raise_diagnosed(path: Path, err: OSError) -> None:
    if write_error(err) is None:
        raise err
    raise WriteFailed(path, err) from None
