"""Inject the faults a cluster run meets, at each stage, and write the table: docs/reliability.md.

``python scripts/fault_table.py [--out docs/reliability.md] [--only NAME ...]``

Every injection runs on a copy of one tiny, finished pipeline (the test-only fake task, in-process
envs: seconds per injection): trained, evaluated, aggregated, claims and figures written. Each
fault is injected, the stage's own command is run (``m3l.run``, ``m3l.evaluate``, ``m3l.report``,
in this process, stderr captured), the fault is undone (space freed, permission given back, the
damaged file deleted or repaired as the message says) and the command is run again. Outcomes:

* **survived**: the first run completes (exit 0) and its outputs are whole;
* **diagnosed**: it stops with a non-zero exit and exactly one ``error:`` line that names the
  file and the fault, with no traceback; the rerun after the fix named completes;
* **lost**: finished things missing at the end (train_log rows, checkpoints, eval rows, tables):
  must be 0 in every row.

tests/test_faults.py runs each injection as a test; this script also writes the table.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import fcntl
import functools
import io
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from collections import namedtuple
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from fakes import register_fake_tasks  # noqa: E402

register_fake_tasks()

sys.modules.setdefault("fault_table", sys.modules[__name__])  # one module when run as a script too

from m3l import atomic  # noqa: E402
from m3l.evaluation import evaluate as evaluate_command  # noqa: E402
from m3l.figures import report as report_command  # noqa: E402
from m3l.run import main as run_command  # noqa: E402
from m3l.runs import trainlog  # noqa: E402
from m3l.runs.rundir import RunDir  # noqa: E402

TINY_MODEL = {"dim": 16, "depth": 1, "heads": 2, "mlp_dim": 32, "decoder_dim": 16, "decoder_depth": 1,
              "decoder_heads": 2, "decoder_mlp_dim": 32, "policy_layers": 1, "net_arch": [16, 16]}
SPEC = {
    "experiment": "faults", "tasks": ["fake"], "methods": ["m3l"], "seeds": [0],
    "train": {"n_envs": 2, "rollout": 32, "batch_size": 16, "n_epochs": 1, "total_steps": 128,
              "checkpoint_every": 32, "torch_threads": 1},
    "model": TINY_MODEL, "env": {"vec_env": "dummy", "max_episode_steps": 12},
    "eval": {"checkpoints": 2, "episodes": 2},
    "report": {"env_figures": [], "bootstrap_reps": 20, "curve_bins": 4, "mae": {"samples": 2}},
}
STEPS = list(range(32, 129, 32))  # the log rows and checkpoints of the finished run
STAGES = ("train", "evaluate", "aggregate", "claims", "figures", "cost estimate", "SLURM", "DAG")


@dataclass
class Outcome:
    fault: str
    stage: str
    survived: bool
    diagnosed: bool
    lost: int
    said: str  # the warning or error line the command printed


@dataclass
class Tree:
    """A copy of the finished pipeline."""

    root: Path

    @property
    def spec(self) -> Path:
        return self.root / "spec.yaml"

    @property
    def results(self) -> Path:
        return self.root / "results"

    @property
    def run(self) -> RunDir:
        return RunDir(self.results / "faults" / "fake" / "m3l" / "seed0")

    @property
    def tables(self) -> Path:
        return self.results / "faults"

    def train(self) -> tuple[int, str]:
        return cli(run_command, [str(self.spec), "--results-root", str(self.results), "--no-progress"])

    def evaluate(self, *extra: str) -> tuple[int, str]:
        return cli(run_command, [str(self.spec), "--stage", "eval", "--results-root", str(self.results), *extra])

    def videos(self) -> tuple[int, str]:
        """One MP4 per evaluated checkpoint and condition (``m3l.evaluate --video 1``)."""
        return cli(evaluate_command.main, [str(self.spec), "--results-root", str(self.results), "--video", "1"])

    def report(self, stage: str) -> tuple[int, str]:
        return cli(report_command.main, [str(self.spec), "--results-root", str(self.results),
                                         "--figures-dir", str(self.root / "figures"), "--stage", stage])

    def unfinish(self, keep: int = 2) -> None:
        """Back to a run killed after its ``keep``-th checkpoint: the later ones, done.json and the
        rows after it gone (what a kill leaves)."""
        self.run.done.unlink()
        for path in self.run.checkpoint_files()[keep:]:
            path.unlink()
        lines = self.run.train_log.read_text().splitlines(keepends=True)
        self.run.train_log.write_text("".join(lines[: keep + 1]))


def build(where: Path, train_only: bool = False) -> Tree:
    """The finished pipeline every injection starts from (built once, copied per injection);
    ``train_only``: the trained run alone, all that the SLURM injections (training jobs) need."""
    tree = Tree(where)
    where.mkdir(parents=True, exist_ok=True)
    tree.spec.write_text(yaml.safe_dump(SPEC))
    for step in (tree.train,) if train_only else (tree.train, tree.evaluate, lambda: tree.report("all")):
        code, said = step()
        if code != 0:
            raise RuntimeError(f"the pipeline the injections start from failed: {said[-2000:]}")
    return tree


def cli(main: Callable[[list[str]], int], argv: list[str]) -> tuple[int, str]:
    """Run a command's ``main`` here; its exit code and what it printed on stderr (warnings too)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()), \
            warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = lambda m, c, f, n, *a, **k: print(f"warning: {m}", file=sys.stderr)
        try:
            code = main(argv)
        except Exception as exc:  # noqa: BLE001 (a traceback is an outcome: neither survived nor diagnosed)
            print(f"Traceback: {type(exc).__name__}: {exc}", file=sys.stderr)
            code = -1
    return code, err.getvalue()


# --- what is whole, what was lost --------------------------------------------------------------

def lost_training(tree: Tree) -> int:
    """Rows and checkpoints of the finished run that are missing or doubled, plus a missing done.json."""
    import csv  # noqa: PLC0415

    with open(tree.run.train_log, newline="") as f:
        steps = [int(r["env_steps"]) for r in csv.DictReader(f)]
    kept = [RunDir.step_of(p) for p in tree.run.checkpoint_files()]
    return (len(set(STEPS) ^ set(steps)) + len(steps) - len(set(steps)) + len(set(STEPS) ^ set(kept))
            + (not tree.run.is_done))


def lost_eval(tree: Tree) -> int:
    expected = 2 * 2 * 2  # checkpoints x conditions x episodes
    try:
        return abs(expected - len(pd.read_csv(tree.run.eval_csv)))
    except (OSError, ValueError):
        return expected


def lost_videos(tree: Tree) -> int:
    return abs(2 * 2 - len(list(tree.run.path.glob("videos/step_*/*.mp4"))))  # checkpoints x conditions


def lost_tables(tree: Tree) -> int:
    names = ("summary.csv", "robust.csv", "curves.csv", "auc.csv", "claims.md")
    return sum(not (tree.tables / n).is_file() for n in names)


def error_line(said: str, *needles: str) -> bool:
    """Exactly one ``error:`` line, naming every needle, and no traceback."""
    errors = [line for line in said.splitlines() if line.startswith("error:")]
    return "Traceback" not in said and len(errors) == 1 and all(n in errors[0] for n in needles)


def last_line(said: str) -> str:
    lines = [line for line in said.splitlines() if line.startswith(("error:", "warning:", "Traceback"))]
    return lines[-1] if lines else ""


# --- injected faults -----------------------------------------------------------------------------

Usage = namedtuple("Usage", "total used free")


class Filling(io.FileIO):
    """A file on a disk with ``room`` bytes left: a longer write puts what fits, then ENOSPC."""

    def __init__(self, path, mode: str, room: int) -> None:
        super().__init__(path, mode)
        self.room = room

    def write(self, data) -> int:
        if len(data) > self.room:
            super().write(bytes(data[: self.room]))
            self.room = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= len(data)
        return super().write(data)


def _opener(room: int) -> Callable[..., object]:
    real_open = open

    def fake_open(path, mode="r", *args, **kwargs):
        if "w" not in mode and "a" not in mode:
            return real_open(path, mode, *args, **kwargs)
        raw = io.BufferedWriter(Filling(path, "a" if "a" in mode else "w", room))
        return raw if "b" in mode else io.TextIOWrapper(raw, newline=kwargs.get("newline"))

    return fake_open


@contextlib.contextmanager
def disk_full(free: int = 512, sizes_known: bool = True, under: Path | None = None) -> Iterator[None]:
    """Every write (under ``under``) finds ``free`` bytes left: a write of known size is refused
    before it starts (``sizes_known``), any other fails once it has written what fits, with ENOSPC
    as the kernel says."""
    real_usage = shutil.disk_usage

    def full(path: object) -> bool:
        return under is None or Path(path).resolve().is_relative_to(under.resolve())

    if sizes_known:
        shutil.disk_usage = lambda p: Usage(10**9, 10**9 - free, free) if full(p) else real_usage(p)
    filling, real_open = _opener(free), open
    atomic.open = trainlog.open = lambda p, *a, **k: (filling if full(p) else real_open)(p, *a, **k)
    try:
        yield
    finally:
        shutil.disk_usage = real_usage
        del atomic.open, trainlog.open


@contextlib.contextmanager
def denied(under: Path) -> Iterator[None]:
    """Permission denied on every write under ``under`` (as for a user without the rights; chmod
    does not stop root, so the refusal is injected where the harness opens files)."""
    real_open = open

    def fake_open(path, mode="r", *args, **kwargs):
        if ("w" in mode or "a" in mode) and Path(path).resolve().is_relative_to(under.resolve()):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return real_open(path, mode, *args, **kwargs)

    atomic.open = trainlog.open = fake_open
    try:
        yield
    finally:
        del atomic.open, trainlog.open


def cut(path: Path, keep: float = 0.5, tail: bytes = b"") -> None:
    """``path`` cut to ``keep`` of its bytes (a torn copy), then ``tail`` appended."""
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)] + tail)


GARBAGE = b"\x00\xffPK\x03\x04garbage\x81\n\xfe"


def survives(tree: Tree, fault: str, stage: str, command: Callable[[], tuple[int, str]],
             whole: Callable[[Tree], int], must_say: str = "") -> Outcome:
    code, said = command()
    ok = code == 0 and "Traceback" not in said and must_say in said
    return Outcome(fault, stage, ok, False, whole(tree), last_line(said) if must_say else "")


def diagnosed(tree: Tree, fault: str, stage: str, command: Callable[[], tuple[int, str]],
              whole: Callable[[Tree], int], *needles: str, during: Callable[[], object] = contextlib.nullcontext,
              fix: Callable[[], object] = lambda: None) -> Outcome:
    """The command under the fault (``during``), then, after ``fix``, again without it."""
    with during():
        code, said = command()
    named = code not in (0, -1) and error_line(said, *needles)
    fix()
    again, _ = command()
    lost = whole(tree)
    return Outcome(fault, stage, False, named and again == 0, lost if again == 0 else max(lost, 1),
                   last_line(said))


# --- train ------------------------------------------------------------------------------------------

def train_sigkill(tree: Tree) -> Outcome:
    """A real SIGKILL of the trainer process at a random moment after its first checkpoint."""
    tree.run.done.unlink()
    for path in tree.run.checkpoint_files():
        path.unlink()
    tree.run.train_log.unlink()
    cmd = [sys.executable, str(REPO / "tests" / "run_with_fakes.py"), str(tree.spec), "--results-root",
           str(tree.results), "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while not tree.run.checkpoint_files() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    time.sleep(os.urandom(1)[0] / 255 * 0.5)  # somewhere in the next rollout, update or write
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return survives(tree, "SIGKILL at a random point", "train", tree.train, lost_training)


def train_kill_mid_checkpoint(tree: Tree) -> Outcome:
    tree.unfinish()
    (tree.run.checkpoints / f".step_96.pt.tmp.{2**22 + 7}").write_bytes(GARBAGE * 100)
    out = survives(tree, "SIGKILL mid-write", "train", tree.train, lost_training)
    out.survived &= not tree.run.partial_writes()
    return out


def train_torn_log(tree: Tree) -> Outcome:
    tree.unfinish()
    with open(tree.run.train_log, "a") as f:
        f.write("96,3,-4.1")  # the append of step 96 cut short
    return survives(tree, "torn file", "train", tree.train, lost_training, "dropped a torn last row")


def train_garbage_log(tree: Tree) -> Outcome:
    tree.unfinish()
    lines = tree.run.train_log.read_text().splitlines(keepends=True)
    good = "".join(lines)
    tree.run.train_log.write_text(lines[0] + "32,1,-3.\x00\x00,garbage\n" + "".join(lines[2:]))
    return diagnosed(tree, "garbage file", "train", tree.train, lost_training, "train_log.csv, line 2",
                     fix=lambda: tree.run.train_log.write_text(good))


def train_checkpoint(kind: str) -> Callable[[Tree], Outcome]:
    def inject(tree: Tree) -> Outcome:
        tree.unfinish(keep=3)
        newest = tree.run.checkpoint_files()[-1]
        {"torn": lambda: cut(newest), "empty": lambda: newest.write_bytes(b""),
         "garbage": lambda: newest.write_bytes(GARBAGE)}[kind]()
        return survives(tree, f"{kind} file", "train", tree.train, lost_training, "skipping invalid checkpoint")

    inject.__name__ = f"train_{kind}_checkpoint"
    return inject


def train_config(kind: str) -> Callable[[Tree], Outcome]:
    """config.yaml damaged: garbage and empty are named with the file; a torn one that still
    parses is another config, refused with the fields that differ."""
    def inject(tree: Tree) -> Outcome:
        tree.unfinish()
        good = tree.run.config.read_bytes()
        damage = {"garbage": lambda: tree.run.config.write_bytes(b"seed: 0\ntrain: {n_envs: [2\n" + GARBAGE),
                  "empty": lambda: tree.run.config.write_bytes(b""), "torn": lambda: cut(tree.run.config, 0.3)}
        damage[kind]()
        needles = {"garbage": ("config.yaml, line",), "empty": ("config.yaml", "empty"),
                   "torn": (str(tree.run.path),)}[kind]  # unparsable, or parsed as another config
        return diagnosed(tree, f"{kind} file", "train", tree.train, lost_training, *needles,
                         fix=lambda: tree.run.config.write_bytes(good))

    inject.__name__ = f"train_{kind}_config"
    return inject


def train_enospc(tree: Tree) -> Outcome:
    tree.unfinish()
    out = diagnosed(tree, "ENOSPC", "train", tree.train, lost_training, "step_96.pt", "No space left on device",
                    "free on", "needed", during=lambda: disk_full(under=tree.run.checkpoints))
    out.diagnosed &= not tree.run.partial_writes()
    return out


def train_enospc_log(tree: Tree) -> Outcome:
    """The disk fills in the middle of a train_log row (its size is not known beforehand)."""
    tree.unfinish()

    @contextlib.contextmanager
    def log_disk_full() -> Iterator[None]:
        trainlog.open = _opener(40)
        try:
            yield
        finally:
            del trainlog.open

    return diagnosed(tree, "ENOSPC", "train", tree.train, lost_training, "train_log.csv",
                     "No space left on device", during=log_disk_full)


def train_denied(tree: Tree) -> Outcome:
    tree.unfinish()
    return diagnosed(tree, "permission denied", "train", tree.train, lost_training, "Permission denied",
                     "checkpoints", "writable", during=lambda: denied(tree.run.checkpoints))


def train_stale_lock(host: str) -> Callable[[Tree], Outcome]:
    def inject(tree: Tree) -> Outcome:
        tree.unfinish()
        tree.run.lock.write_text(f"pid 4194301 on {host} job 8812_3\n")  # its holder is gone
        return survives(tree, f"stale lock ({'this' if host == socket.gethostname() else 'another'} host)",
                        "train", tree.train, lost_training)

    inject.__name__ = f"train_stale_lock_{'here' if host == socket.gethostname() else 'elsewhere'}"
    return inject


def train_second_trainer(tree: Tree) -> Outcome:
    """A live trainer holds the run (a double-spawned job): the second one must not touch it."""
    tree.unfinish()
    fd = os.open(tree.run.lock, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    os.write(fd, b"pid 1 on node-a job 5\n")
    try:
        code, said = tree.train()
    finally:
        os.close(fd)
    named = code == 4 and error_line(said, "being trained by another process")
    again, _ = tree.train()
    return Outcome("two processes at once", "train", False, named and again == 0, lost_training(tree),
                   last_line(said))


# --- evaluate -----------------------------------------------------------------------------------------

def eval_kill_mid_write(tree: Tree) -> Outcome:
    (tree.run.path / f".eval.csv.tmp.{2**22 + 9}").write_bytes(b"task,method\nfake,m3")  # a killed write
    tree.run.eval_csv.unlink()
    return survives(tree, "SIGKILL mid-write", "evaluate", tree.evaluate, lost_eval)


def eval_enospc(tree: Tree) -> Outcome:
    return diagnosed(tree, "ENOSPC", "evaluate", tree.evaluate, lost_eval, "eval.csv", "No space left on device",
                     "free on", "needed", during=disk_full)


def eval_denied(tree: Tree) -> Outcome:
    return diagnosed(tree, "permission denied", "evaluate", tree.evaluate, lost_eval, "eval.csv",
                     "Permission denied", during=lambda: denied(tree.run.path))


def eval_provenance(kind: str) -> Callable[[Tree], Outcome]:
    def inject(tree: Tree) -> Outcome:
        {"torn": lambda: cut(tree.run.eval_json), "garbage": lambda: tree.run.eval_json.write_bytes(GARBAGE),
         "empty": lambda: tree.run.eval_json.write_bytes(b"")}[kind]()
        return survives(tree, f"{kind} file", "evaluate", lambda: tree.evaluate("--skip-evaluated"), lost_eval,
                        "eval.json")

    inject.__name__ = f"eval_{kind}_eval_json"
    return inject


def eval_checkpoint(kind: str) -> Callable[[Tree], Outcome]:
    def inject(tree: Tree) -> Outcome:
        newest = tree.run.checkpoint_files()[-1]
        good = newest.read_bytes()
        {"torn": lambda: cut(newest), "garbage": lambda: newest.write_bytes(GARBAGE),
         "empty": lambda: newest.write_bytes(b"")}[kind]()
        return diagnosed(tree, f"{kind} file", "evaluate", tree.evaluate, lost_eval, newest.name,
                         "corrupt or not a checkpoint", fix=lambda: newest.write_bytes(good))

    inject.__name__ = f"eval_{kind}_checkpoint"
    return inject


# --- aggregate, claims, figures -------------------------------------------------------------------------

def _damage(path: Path, kind: str) -> None:
    if kind == "torn":
        text = path.read_text().rstrip("\n")
        path.write_text(text[: text.rindex(",") + 3])  # the last value cut short, no line end
    elif kind == "garbage":
        path.write_bytes(path.read_bytes()[:80] + GARBAGE)
    else:
        path.write_bytes(b"")


def aggregate_eval_csv(kind: str) -> Callable[[Tree], Outcome]:
    def inject(tree: Tree) -> Outcome:
        _damage(tree.run.eval_csv, kind)
        return diagnosed(tree, f"{kind} file", "aggregate", lambda: tree.report("aggregate"), lost_tables,
                         "eval.csv", "rerun the evaluation", fix=tree.evaluate)

    inject.__name__ = f"aggregate_{kind}_eval_csv"
    return inject


def aggregate_torn_log(tree: Tree) -> Outcome:
    with open(tree.run.train_log, "a") as f:
        f.write("160,5,-2.")  # a torn row left by a crash (a run trained on after its done.json is not)
    return survives(tree, "torn file", "aggregate", lambda: tree.report("aggregate"), lost_tables,
                    "dropped a torn last row")


def aggregate_enospc(tree: Tree) -> Outcome:
    return diagnosed(tree, "ENOSPC", "aggregate", lambda: tree.report("aggregate"), lost_tables,
                     "results/faults/", "No space left on device", "needed", during=disk_full)


def aggregate_denied(tree: Tree) -> Outcome:
    return diagnosed(tree, "permission denied", "aggregate", lambda: tree.report("aggregate"), lost_tables,
                     "summary.csv", "Permission denied", during=lambda: denied(tree.tables))


def table_read(stage: str, table: str, kind: str) -> Callable[[Tree], Outcome]:
    def inject(tree: Tree) -> Outcome:
        _damage(tree.tables / table, kind)
        return diagnosed(tree, f"{kind} file", stage, lambda: tree.report(stage), lost_tables, table,
                         "--stage aggregate", fix=lambda: tree.report("aggregate"))

    inject.__name__ = f"{stage}_{kind}_{table.split('.')[0]}"
    return inject


def figures_enospc(tree: Tree) -> Outcome:
    return diagnosed(tree, "ENOSPC", "figures", lambda: tree.report("figures"), lost_tables, "figures/faults/",
                     "No space left on device", "512 B free", during=disk_full)


def claims_denied(tree: Tree) -> Outcome:
    return diagnosed(tree, "permission denied", "claims", lambda: tree.report("claims"), lost_tables,
                     "claims.md", "Permission denied", during=lambda: denied(tree.tables))


def cost_calibration(kind: str) -> Callable[[Tree], Outcome]:
    def inject(tree: Tree) -> Outcome:
        path = tree.root / "calibration.json"
        path.write_bytes({"garbage": GARBAGE, "empty": b"", "torn": b'{"machine": {"cpu": "x"}, "consta'}[kind])
        def command() -> tuple[int, str]:  # after the fix (the file deleted): the built-in constants
            named = ["--calibration", str(path)] if path.exists() else []
            return cli(run_command, [str(tree.spec), "--dry-run", "--results-root", str(tree.results), *named])

        return diagnosed(tree, f"{kind} file", "cost estimate", command, lambda t: 0, "calibration.json",
                         "m3l.calibrate", fix=path.unlink)

    inject.__name__ = f"cost_{kind}_calibration"
    return inject


# --- the DAG --------------------------------------------------------------------------------------------

def snakemake_command() -> str | None:
    """The snakemake beside this python, else on PATH (None: the DAG injection cannot run)."""
    beside = Path(sys.executable).parent / "snakemake"
    return str(beside) if beside.is_file() else shutil.which("snakemake")


def dag_two_invocations(tree: Tree) -> Outcome:
    """Two ``snakemake`` invocations on one results tree at once (a user and a cron job, or a
    resubmitted driver): the second must refuse, the first complete."""
    snakemake = snakemake_command()
    fakes = REPO / "tests" / "with_fakes.py"
    cmd = [snakemake, "all", "-s", str(REPO / "Snakefile"), "--directory", str(tree.root), "--cores", "1",
           "--config", f"spec={tree.spec}", "results_root=results", "figures_dir=figures",
           f"launcher={sys.executable} {fakes}", f"preload={fakes}"]
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    tree.unfinish()  # work for the first invocation: training resumes, everything after it reruns
    for path in (tree.run.eval_csv, tree.run.eval_json, *tree.tables.glob("*.csv"), *tree.tables.glob("*.md")):
        path.unlink()
    shutil.rmtree(tree.root / "figures", ignore_errors=True)
    first = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    locks, deadline = tree.root / ".snakemake" / "locks", time.time() + 300
    while not (locks.is_dir() and any(locks.iterdir())) and first.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    said = (second.stdout + second.stderr).strip()
    first_out, _ = first.communicate(timeout=1200)
    # Snakemake refuses in one of two ways, by how far the first got: its lock, or (once the first
    # has started a job) the outputs that job marked incomplete. Either way nothing is touched.
    refusals = ("Directory cannot be locked", "Incomplete files")
    refused = second.returncode != 0 and any(r in said for r in refusals) and first.returncode == 0
    line = next((x for x in said.splitlines() if "cannot be locked" in x or "Incomplete files" in x), said[-200:])
    lost = lost_training(tree) + lost_eval(tree) + lost_tables(tree) if first.returncode == 0 else 1
    return Outcome("two processes at once", "DAG", False, refused, lost, line)


# --- one stage, by name (the real-disk and kill-inside-a-write rows) ----------------------------------

TABLE_STAGE = {"videos": "evaluate"}  # the column a row is counted in, where it differs from its stage


def stage_command(tree: Tree, stage: str) -> tuple[Callable[[], tuple[int, str]], Callable[[Tree], int], list[str]]:
    """A stage's command on ``tree`` (run in this process), what it must leave whole, and its
    arguments for another process (tests/kill_in_write.py's first argument names the command)."""
    spec = str(tree.spec)
    return {
        "train": (tree.train, lost_training, ["run", spec, "--no-progress"]),
        "evaluate": (tree.evaluate, lost_eval, ["run", spec, "--stage", "eval"]),
        "videos": (tree.videos, lost_videos, ["evaluate", spec, "--video", "1"]),
        "aggregate": (lambda: tree.report("aggregate"), lost_tables, ["report", spec, "--stage", "aggregate"]),
        "figures": (lambda: tree.report("figures"), lost_tables,
                    ["report", spec, "--stage", "figures", "--figures-dir", str(tree.root / "figures")]),
    }[stage]


def undo(tree: Tree, stage: str, table: str = "summary.csv") -> None:
    """Take back what ``stage`` made, so that its command has its writes to do again."""
    if stage == "train":
        tree.unfinish()
    elif stage == "evaluate":
        tree.run.eval_csv.unlink()
        tree.run.eval_json.unlink()
    elif stage == "aggregate":
        (tree.tables / table).unlink()


# --- a kill inside a write ----------------------------------------------------------------------------

def leftovers(tree: Tree) -> list[Path]:
    """Temp files of atomic writes still lying about (m3l.atomic's ``.NAME.tmp.PID`` names)."""
    return sorted(tree.root.rglob(".*.tmp.*"))


def tensorboard_steps(tree: Tree) -> list[int]:
    """The steps of the run's return curve as TensorBoard reads its event files (a torn record
    included), duplicates kept: a resume's purge marker must leave each step once."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: PLC0415

    accumulator = EventAccumulator(str(tree.run.path), size_guidance={"scalars": 0})  # the files in order
    accumulator.Reload()
    return sorted(e.step for e in accumulator.Scalars("time/iterations"))


def killed_in_write(stage: str, name: str, moment: str) -> Callable[[Tree], Outcome]:
    """The stage's command, in its own process, SIGKILLed inside one write of ``name``: with half
    of its bytes out (``mid``) or with the temp file whole before its rename (``before_rename``);
    then the same command again here. What the kill left must cost nothing and stay nowhere."""
    def inject(tree: Tree) -> Outcome:
        command, whole, argv = stage_command(tree, stage)
        undo(tree, stage, name)
        env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "M3L_KILL_IN_WRITE": f"{name}:{moment}"}
        first = subprocess.run([sys.executable, str(REPO / "tests" / "kill_in_write.py"), *argv,
                                "--results-root", str(tree.results)], env=env, capture_output=True, timeout=600)
        out = survives(tree, f"SIGKILL inside a write ({moment.replace('_', ' ')})",
                       TABLE_STAGE.get(stage, stage), command, whole)
        out.survived &= first.returncode == -signal.SIGKILL and not leftovers(tree)
        out.said = f"{name}: " + ("killed" if first.returncode == -signal.SIGKILL else f"exit {first.returncode}") \
            + (f"; left {[p.name for p in leftovers(tree)]}" if leftovers(tree) else "; nothing left behind")
        if name.startswith("events.out.tfevents"):  # the curve TensorBoard reads is whole, once
            steps = tensorboard_steps(tree)
            out.survived &= steps == STEPS
            if steps != STEPS:
                out.said += f"; TensorBoard reads steps {steps}"
        return out

    inject.__name__ = f"{stage}_killed_in_write_{name.replace('@', '_').replace('.', '_')}_{moment}"
    return inject


# --- a real full file system -----------------------------------------------------------------------

@functools.cache
def tmpfs_mountable() -> bool:
    """Whether this process may mount a tmpfs (root or CAP_SYS_ADMIN): the real-disk rows need one;
    elsewhere they are left out of the table and their tests skip."""
    with tempfile.TemporaryDirectory(prefix="m3l-tmpfs-") as where:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", where],
                                 capture_output=True).returncode == 0
        if mounted:
            subprocess.run(["umount", where], check=True)
    return mounted


@contextlib.contextmanager
def on_full_tmpfs(tree: Tree, leave: int) -> Iterator[tuple[Tree, Path]]:
    """A copy of ``tree`` on a tmpfs of its own, filled by one file until ``leave`` bytes are free
    (the kernel rounds to pages); yields the copy and the filler, whose removal is the fix."""
    mount = tree.root.with_name(tree.root.name + "-tmpfs")
    mount.mkdir()
    size = sum(p.stat().st_size for p in tree.root.rglob("*") if p.is_file()) + 16 * 2**20
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mount)], check=True)
    try:
        shutil.copytree(tree.root, mount / "tree")
        filler = mount / "filler"
        with open(filler, "wb") as f:
            f.write(bytes(max(shutil.disk_usage(mount).free - leave, 0)))
        yield Tree(mount / "tree"), filler
    finally:
        subprocess.run(["umount", "--lazy", str(mount)], check=False)
        mount.rmdir()


def real_disk_full(stage: str, leave: int, *needles: str) -> Callable[[Tree], Outcome]:
    """The stage's command on a file system that really is full (a tmpfs with ``leave`` bytes
    free): every write path, TensorBoard's event files included, meets the kernel's ENOSPC."""
    def inject(tree: Tree) -> Outcome:
        undo(tree, stage)
        with on_full_tmpfs(tree, leave) as (full, filler):
            command, whole, _ = stage_command(full, stage)
            out = diagnosed(full, "ENOSPC, a real full tmpfs", TABLE_STAGE.get(stage, stage), command, whole,
                            "No space left on device", *needles, fix=filler.unlink)
            out.said = out.said.replace(str(full.root), str(tree.root))
            return out

    inject.__name__ = f"{stage}_real_disk_full_{leave}"
    inject.needs_tmpfs = True  # type: ignore[attr-defined]
    return inject


INJECTIONS: list[Callable[[Tree], Outcome]] = [
    train_sigkill, train_kill_mid_checkpoint, train_torn_log, train_garbage_log,
    *(train_checkpoint(k) for k in ("torn", "empty", "garbage")),
    *(train_config(k) for k in ("torn", "empty", "garbage")),
    train_enospc, train_enospc_log, train_denied,
    train_stale_lock(socket.gethostname()), train_stale_lock("node-b17.cluster"), train_second_trainer,
    eval_kill_mid_write, eval_enospc, eval_denied,
    *(eval_provenance(k) for k in ("torn", "empty", "garbage")),
    *(eval_checkpoint(k) for k in ("torn", "empty", "garbage")),
    *(aggregate_eval_csv(k) for k in ("torn", "empty", "garbage")),
    aggregate_torn_log, aggregate_enospc, aggregate_denied,
    *(table_read("claims", "summary.csv", k) for k in ("torn", "empty", "garbage")),
    claims_denied,
    *(table_read("figures", "curves.csv", k) for k in ("torn", "empty", "garbage")),
    figures_enospc,
    *(cost_calibration(k) for k in ("torn", "empty", "garbage")),
    dag_two_invocations,
    real_disk_full("train", 0, "free on"), real_disk_full("train", 64 * 1024, "step_96.pt", "needed"),
    real_disk_full("evaluate", 0, "free on"), real_disk_full("aggregate", 0, "free on"),
    real_disk_full("figures", 0, "free on"), real_disk_full("videos", 0, "test_ep0.mp4", "free on"),
    killed_in_write("train", "train_log.csv@96", "mid"), killed_in_write("train", "events.out.tfevents@96", "mid"),
    *(killed_in_write("train", n, m) for n in ("step_96.pt", "done.json") for m in ("mid", "before_rename")),
    *(killed_in_write("evaluate", n, m) for n in ("eval.csv", "eval.json") for m in ("mid", "before_rename")),
    killed_in_write("videos", "test_ep0.mp4", "before_rename"),
    killed_in_write("aggregate", "summary.csv", "mid"), killed_in_write("figures", "learning_curves.pdf", "mid"),
]

NOT_COVERED = [
    "the DAG's own faults beyond two invocations at once: its jobs run the commands above, so the "
    "same files are read and written the same way, but no fault is injected through Snakemake's "
    "machinery. The SLURM column's jobs are the submitit launcher's (`--launcher slurm`); the "
    "Snakemake profile's SLURM jobs run `m3l.run --run ID`, the train column's command",
    "a SIGKILL inside an MP4 video's encoding other than at its rename (inside every other write path it is a row: a wrapper process SIGKILLs "
    "itself there, tests/kill_in_write.py; in a SLURM job, inside a checkpoint write made to hang "
    "half-way)",
    "a real full file system inside a SLURM job: there ENOSPC is injected as the OSError the "
    "kernel returns, by the job's own Python (tests/slurm/hook/sitecustomize.py); outside SLURM a "
    "real full tmpfs covers train_log.csv, checkpoints, TensorBoard's event files, eval rows, "
    "tables, figures and MP4 videos (its rows need a tmpfs mount, so root)",
    "stale locks across hosts rest on flock over the shared file system: NFS needs its lock "
    "manager for a lock to exclude a process on another node (the test cluster has one node and "
    "a local disk)",
]


def slurm_injections(names: list[str] | None, log: Callable[[str], None]) -> list[Callable]:
    """The SLURM column's injections (scripts/slurm_faults.py) that were asked for, or none where
    the SLURM daemons cannot run here (said why)."""
    import slurm_faults  # noqa: PLC0415 (it imports this module)
    from slurmcluster import install  # noqa: PLC0415

    chosen = [f for f in slurm_faults.INJECTIONS if not names or f.__name__ in names]
    reason = install() if chosen else None
    if reason is not None:
        log(f"no SLURM column: the SLURM daemons cannot run here: {reason}")
        return []
    return chosen


def run_all(names: list[str] | None = None, log: Callable[[str], None] = print) -> list[Outcome]:
    """Each injection on its own copy of the finished pipeline; the SLURM ones on one cluster."""
    chosen = [f for f in INJECTIONS if (not names or f.__name__ in names)
              and (f is not dag_two_invocations or snakemake_command())
              and (not getattr(f, "needs_tmpfs", False) or tmpfs_mountable())]
    in_jobs = slurm_injections(names, log)
    out = []
    with tempfile.TemporaryDirectory(prefix="m3l-faults-") as tmp, contextlib.ExitStack() as stack:
        base = build(Path(tmp) / "base")
        if in_jobs:
            from slurmcluster import started  # noqa: PLC0415

            cluster = stack.enter_context(started())
        for inject in chosen + in_jobs:
            copy = Path(tmp) / inject.__name__
            shutil.copytree(base.root, copy)
            outcome = inject(Tree(copy), cluster) if inject in in_jobs else inject(Tree(copy))
            outcome.said = outcome.said.replace(str(copy), "TREE")
            log(f"{inject.__name__}: {'survived' if outcome.survived else 'diagnosed' if outcome.diagnosed else 'FAILED'}"
                f", lost {outcome.lost}  {outcome.said}")
            out.append(outcome)
            shutil.rmtree(copy, ignore_errors=True)
    return out


FILE_NAME = re.compile(r"[\w.-]+\.(?:csv|json|yaml|pt|md|png|pdf|mp4)\b")


def table(outcomes: list[Outcome]) -> str:
    """docs/reliability.md's text: the faults x stages matrix, the totals, the lines printed."""
    faults = list(dict.fromkeys(o.fault for o in outcomes))
    stages = [s for s in STAGES if any(o.stage == s for o in outcomes)]
    cell = {}
    for o in outcomes:
        mark = "survived" if o.survived else "diagnosed" if o.diagnosed else "**FAILED**"
        named = FILE_NAME.search(o.said)
        what = "checkpoint" if named and named.group(0).endswith(".pt") else named.group(0) if named else ""
        cell.setdefault((o.fault, o.stage), []).append(
            mark + (f" ({what})" if what else "") + (f", **lost {o.lost}**" if o.lost else ""))
    rows = ["| fault | " + " | ".join(stages) + " |", "|---|" + "---|" * len(stages)]
    rows += [f"| {f} | " + " | ".join("<br>".join(cell.get((f, s), ["-"])) for s in stages) + " |" for f in faults]
    n, surv = len(outcomes), sum(o.survived for o in outcomes)
    diag, lost = sum(o.diagnosed for o in outcomes), sum(o.lost for o in outcomes)
    failed = n - surv - diag
    said = [f"* {o.stage}, {o.fault}: `{o.said}`" for o in outcomes if o.said]
    return "\n".join([
        "# Reliability: faults injected, survived, diagnosed, lost", "",
        "Written by `python scripts/fault_table.py` (each injection is also a test in "
        "`tests/test_faults.py`, the SLURM column's in `tests/test_slurm.py`); do not edit by hand. "
        "Each injection runs on a copy of a tiny finished pipeline (fake task, in-process envs): the "
        "fault is injected, the stage's command run, the fault undone as the message says, the "
        "command run again. In the SLURM column the run is trained by a job of a real one-node SLURM "
        "(slurmctld and slurmd, `m3l.run SPEC --launcher slurm`: submitit), its trainer killed there "
        "as by a failing node (a SIGKILL of slurmstepd's child, at a random moment or in the middle "
        "of a checkpoint write), then requeued (`scontrol requeue`) or submitted again; what it said "
        "is its SLURM log's line. *survived*: the first run completes "
        "with whole outputs; *diagnosed*: it stops with one `error:` line naming the file and the fault "
        "(and, for a full disk, the free space and the size needed), and the rerun completes; *lost*: "
        "finished rows, checkpoints, eval rows or tables missing at the end. TREE below is the copy's "
        "root (the run directory is TREE/results/faults/fake/m3l/seed0).", "",
        f"**Totals: {n} injected, {surv} survived, {diag} diagnosed, {failed} failed, {lost} lost.**", "",
        *rows, "", "## What the commands said", "", *said, "", "## Not covered", "",
        *(f"* {line}" for line in NOT_COVERED), "", "## Exact resume", "",
        EXACT_RESUME, "",
    ])


EXACT_RESUME = (
    "A checkpoint keeps, besides the learner (weights, optimizers, RNGs, VecNormalize's statistics), "
    "each env's half-finished episode as how it began (the env's RNG state before its reset, or its "
    "reset seed; a worker process's global RNGs) and its actions so far, plus the learner's last "
    "observation, episode starts, VecNormalize's running returns and sb3's recent episodes. A resume "
    "replays each episode (`m3l/runs/resume.py`), so physics, frame stacks, time-limit counters, the "
    "Monitor's partial episode and the task's own state (the active peg, the goal, the door's "
    "placement and robosuite's controllers) are where the checkpoint left them. `tests/test_resume_exact.py` kills runs at three "
    "random points and checks, with `torch_threads: 1`, that train_log.csv, the final weights and "
    "VecNormalize's statistics equal the uninterrupted run's bit for bit (fake task with env "
    "processes; insertion, hand and door in-process). What still differs: the four timing columns of "
    "train_log.csv (`fps`, `rollout_fps`, `update_seconds`, `wall_time`) and the episodes' wall "
    "times; TensorBoard gets the redone iterations again (it keeps the first values). Exactness needs "
    "the same machine and builds (MuJoCo, torch, thread count): a resume elsewhere is the same "
    "experiment, not the same bits, and a replay that ends in another observation than the saved one "
    "says so in a warning. Checkpoints written before this change hold no episodes: resuming from "
    "one starts fresh episodes, as before.")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "reliability.md")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="these injections (function names) only")
    args = parser.parse_args(argv)
    outcomes = run_all(args.only)
    text = table(outcomes)
    if not args.only:
        atomic.atomic_write_text(args.out, text)
    print(text.split("\n\n")[2])
    return 0 if all((o.survived or o.diagnosed) and o.lost == 0 for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
