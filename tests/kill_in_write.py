"""A harness command (``run`` or ``report``) that SIGKILLs itself inside one write, for the fault table.

    M3L_KILL_IN_WRITE=NAME:MOMENT python tests/kill_in_write.py run|evaluate|report ARGS...

NAME is a file name (``step_96.pt``, ``eval.csv``...), ``train_log.csv@STEP`` (the row of that
step) or ``events.out.tfevents@STEP`` (TensorBoard's first append to its event file once the row
of that step is logged); MOMENT is ``mid`` (half of the bytes of the write are out) or ``before_rename`` (the temp
file is whole and fsynced, the rename has not happened). What a node failure or the OOM killer
leaves at that instant is then on disk, exactly, rather than planted by hand.
"""

import builtins
import io
import os
import signal
import sys
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from fakes import register_fake_tasks  # noqa: E402

register_fake_tasks()

from m3l import atomic  # noqa: E402
from m3l.runs import trainlog  # noqa: E402

NAME, MOMENT = os.environ["M3L_KILL_IN_WRITE"].split(":")


def die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


class HalfThenDie(io.FileIO):
    """Writes what it is given until ``armed`` says a write is the one: half of it, then death."""

    def __init__(self, path, mode, armed) -> None:
        super().__init__(path, mode)
        self.armed = armed

    def write(self, data) -> int:
        if self.armed(bytes(data)):
            super().write(bytes(data[: max(len(data) // 2, 1)]))
            os.fsync(self.fileno())
            die()
        return super().write(data)


def opener(real_open=builtins.open):
    def fake_open(path, mode="r", *args, **kwargs):
        name = Path(path).name
        if "w" in mode and MOMENT == "mid" and name.startswith(f".{NAME}.tmp."):
            armed = lambda data: True  # noqa: E731 (the first write of this temp file)
        elif "a" in mode and NAME.startswith(name + "@"):
            step = NAME.split("@")[1]
            armed = lambda data: data.startswith(f"{step},".encode())  # noqa: E731
        else:
            return real_open(path, mode, *args, **kwargs)
        raw = io.BufferedWriter(HalfThenDie(path, "a" if "a" in mode else "w", armed))
        return raw if "b" in mode else io.TextIOWrapper(raw, newline=kwargs.get("newline"))

    return fake_open


atomic.open = trainlog.open = opener()
if NAME.startswith("events.out.tfevents@"):
    import types

    from tensorboard.compat.tensorflow_stub.io import gfile

    after_row = NAME.split("@")[1] + ","

    def logged(folder: str) -> bool:
        log = os.path.join(folder, "train_log.csv")
        with open(log) as f:
            return any(line.startswith(after_row) for line in f)

    def events_open(path, mode="r", *args, **kwargs):
        path = os.fsdecode(path)
        if os.path.basename(path).startswith("events.out.tfevents") and mode == "ab" \
                and logged(os.path.dirname(path)):  # the first append once that step's row is out
            return io.BufferedWriter(HalfThenDie(path, "a", lambda data: True))
        return io.open(path, mode, *args, **kwargs)

    gfile.io = types.SimpleNamespace(open=events_open)  # TensorBoard's own file access only
if MOMENT == "before_rename":
    real_replace = os.replace

    def replace(src, dst, *args, **kwargs):
        if Path(dst).name == NAME:
            die()
        return real_replace(src, dst, *args, **kwargs)

    atomic.os.replace = replace  # atomic.os is the os module: this process only

if __name__ == "__main__":
    if sys.argv[1] == "run":
        from m3l.run import main
    elif sys.argv[1] == "evaluate":
        from m3l.evaluation.evaluate import main
    else:
        from m3l.figures.report import main
    sys.exit(main(sys.argv[2:]))
