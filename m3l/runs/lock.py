"""One trainer per run directory: an exclusive ``flock`` that dies with its holder.

A requeued, preempted or double-spawned job (docs/pitfalls.md#double-spawned-jobs) would
otherwise append a second copy of every log row to the same run; the kernel drops the lock when
its holder dies, so a killed job never leaves a stale one.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from collections.abc import Iterator
from pathlib import Path

from m3l.runs.rundir import RunDir


def slurm_job_id() -> str:
    """The id users see (``123_4`` for array task 4), or "-" outside SLURM."""
    env = os.environ
    if env.get("SLURM_ARRAY_JOB_ID") and env.get("SLURM_ARRAY_TASK_ID"):
        return f"{env['SLURM_ARRAY_JOB_ID']}_{env['SLURM_ARRAY_TASK_ID']}"
    return env.get("SLURM_JOB_ID", "-")


class RunLockedError(RuntimeError):
    """Another live process holds this run's lock (a double spawn); see :func:`run_lock`."""


@contextlib.contextmanager
def run_lock(run_dir: str | Path, wait_s: float = 0.0, poll_s: float = 2.0) -> Iterator[None]:
    """Exclusive ``flock`` on ``<run_dir>/.train.lock`` for the lifetime of a trainer.

    The kernel drops the lock when its holder dies, so a killed job never leaves a stale lock; a
    duplicate job waits up to ``wait_s`` and then raises :class:`RunLockedError` rather than
    training the same run twice into the same files.
    """
    path = RunDir(run_dir).lock
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    holder = Path(path).read_text().strip() or "unknown"
                    raise RunLockedError(f"{run_dir} is being trained by another process ({holder})") from None
                time.sleep(poll_s)
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()} on {os.uname().nodename} job {slurm_job_id()}\n".encode())
        yield
    finally:
        os.close(fd)  # releases the lock
