"""Start-up of every Python that scripts/slurm_faults.py starts: it puts this folder first on
PYTHONPATH, where Python's ``site`` imports this file before anything else runs.

The test-only fake tasks are registered, so that the submitter (``m3l.run --launcher slurm``)
and the SLURM job it submits can run a spec of them. Inside a SLURM job, the fault that
``M3L_FAULT`` names is armed, once: ``M3L_FAULT_MARK`` (a file) records that it was, so a requeued
job, which keeps its environment, runs without it.

* ``M3L_FAULT=enospc:DIR``: every write under DIR finds the disk full (fault_table.disk_full:
  512 B free, ENOSPC where the harness opens files);
* ``M3L_FAULT=stall:NAME``: the write of checkpoint NAME stops half-way and hangs, the mark
  saying so, for the test to kill the job in the middle of that write.
"""

import os
import sys
import time
from pathlib import Path

TESTS = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(TESTS))

from fakes import register_fake_tasks  # noqa: E402

register_fake_tasks()


class _Stalling:
    """A file whose first write puts half its bytes on disk (fsynced), marks, and hangs: a job
    killed there leaves a temp file with a part of the checkpoint in it (which is serialised in
    memory and written in one call)."""

    def __init__(self, f, mark: Path) -> None:
        self._f, self._mark = f, mark

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        self._f.write(view[: len(view) // 2])
        self._f.flush()
        os.fsync(self._f.fileno())
        self._mark.touch()
        time.sleep(3600)
        raise AssertionError("not killed in the middle of the write")

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self._f.close()


def _arm(fault: str, mark: Path) -> None:
    kind, _, target = fault.partition(":")
    if kind == "enospc":
        mark.touch()
        sys.path.insert(0, str(TESTS.parent / "scripts"))
        import fault_table  # noqa: PLC0415

        global _FULL  # held: a context manager collected unexited would undo the fault
        _FULL = fault_table.disk_full(under=Path(target))
        _FULL.__enter__()  # for the rest of this process
    elif kind == "stall":
        from m3l import atomic  # noqa: PLC0415

        def stalling_open(path, mode="r", *args, **kwargs):
            f = open(path, mode, *args, **kwargs)  # noqa: SIM115
            return _Stalling(f, mark) if "w" in mode and Path(path).name.startswith(f".{target}.tmp.") else f

        atomic.open = stalling_open
    else:
        raise ValueError(f"M3L_FAULT={fault!r}: not enospc:DIR or stall:NAME")


if os.environ.get("SLURM_JOB_ID") and os.environ.get("M3L_FAULT"):
    _mark = Path(os.environ["M3L_FAULT_MARK"])
    if not _mark.exists():
        _arm(os.environ["M3L_FAULT"], _mark)
