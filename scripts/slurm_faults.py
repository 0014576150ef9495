"""The SLURM column of docs/reliability.md: faults injected into training jobs under a real SLURM.

Each injection takes a copy of the finished pipeline of scripts/fault_table.py and a running
one-node cluster (tests/slurmcluster.py: real slurmctld and slurmd), damages the run directory
or arms a fault in the job's own Python (tests/slurm/hook/sitecustomize.py), and submits the run
the way a user does, ``python -m m3l.run SPEC --launcher slurm`` (one submitit job). Where the
job is killed (SIGKILL of slurmstepd's child, the trainer, as a failing node takes it: at a
random moment, and in the middle of a checkpoint write) or stops on its one-line
error, the job is brought back as SLURM or the user would: ``scontrol requeue`` (the same job,
the same pickled call), or the same command again (a new job). Outcomes as in fault_table.py:
*survived* (the job completes, nothing lost), *diagnosed* (it fails with exactly one ``error:``
line in its SLURM log naming the file and the fault, and the command's exit code as its own;
the rerun completes), *lost* (rows or checkpoints of the finished run missing or doubled).

tests/test_slurm.py runs each injection as a test on its module's cluster.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fault_table as ft  # noqa: E402
from slurmcluster import Cluster  # noqa: E402 (fault_table put tests/ on sys.path)

from m3l.runs.rundir import RunDir  # noqa: E402

HOOK = ft.REPO / "tests" / "slurm" / "hook"
STAGE = "SLURM"
# One CPU, no GPU, no time-limit signal within the test: what a one-core job of the fake task needs.
SLURM = {"gpus": 0, "cpus_per_task": 1, "mem_gb": 2.0, "time_min": 15, "signal_delay_s": 60}
ENDED = {"COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "OUT_OF_MEMORY", "BOOT_FAIL", "DEADLINE"}


def submit(tree: ft.Tree, cluster: Cluster, fault: str | None = None) -> str:
    """``m3l.run SPEC --launcher slurm`` for the tree's run; the job id. ``fault`` is armed in the
    job's Python (once: a requeued job runs without it)."""
    spec = tree.root / "slurm.yaml"  # the tree's spec and a slurm: block (the same config hash)
    spec.write_text(yaml.safe_dump({**yaml.safe_load(tree.spec.read_text()), "slurm": SLURM}))
    env = {"PYTHONPATH": os.pathsep.join([str(HOOK), str(ft.REPO), cluster.env.get("PYTHONPATH", "")]),
           "M3L_FAULT": fault or "", "M3L_FAULT_MARK": str(tree.root / "fault.armed")}
    out = cluster.with_env(**env).run([sys.executable, "-m", "m3l.run", str(spec), "--launcher", "slurm",
                                       "--results-root", str(tree.results)])
    (job_id,) = re.findall(r"\tjob (\S+)\t", out.stdout)
    return job_id


def wait(cluster: Cluster, job_id: str, until: Callable[[dict[str, str]], bool], what: str,
         timeout: float = 300) -> dict[str, str]:
    """Poll ``scontrol show job`` until ``until(fields)``; the fields then."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        fields = cluster.job_fields(job_id)
        if until(fields):
            return fields
        time.sleep(0.2)
    raise AssertionError(f"job {job_id}: timed out after {timeout:.0f} s waiting for {what} "
                         f"({cluster.job_fields(job_id)})\n{cluster.logs()}")


def ended(cluster: Cluster, job_id: str, restarts: int = 0) -> dict[str, str]:
    """The job's fields once it has ended (after its ``restarts``-th requeue)."""
    return wait(cluster, job_id, lambda f: f.get("JobState") in ENDED and int(f.get("Restarts", 0)) >= restarts,
                "its end")


def job_log(tree: ft.Tree, job_id: str) -> str:
    """The job's stderr (submitit's ``JOBID_0_log.err``): what the user reads after the job."""
    logs = sorted((tree.results / "faults" / "slurm" / job_id).glob("*_log.err"))  # submitit's folder: %j
    return "".join(p.read_text(errors="replace") for p in logs)


def warning_said(log: str, needle: str) -> str:
    """The warning of the job's log that says ``needle``, as the commands print one."""
    line = next((x for x in log.splitlines() if needle in x), "")
    return "warning: " + line.split("Warning: ", 1)[1] if "Warning: " in line else line


def rerun(tree: ft.Tree, cluster: Cluster) -> bool:
    """The same command again (a new job): True once that job has completed with exit 0."""
    fields = ended(cluster, submit(tree, cluster))
    return fields["JobState"] == "COMPLETED" and fields["ExitCode"] == "0:0" and tree.run.is_done


def resumed_from(tree: ft.Tree) -> int | None:
    """The checkpoint step the finished run last resumed from (done.json)."""
    named = json.loads(tree.run.done.read_text())["resumed_from"] if tree.run.is_done else None
    return RunDir.step_of(Path(named)) if named else None


# --- the injections --------------------------------------------------------------------------------

TIMING = ["fps", "rollout_fps", "update_seconds", "wall_time"]  # what an exact resume still changes


def same_rows(a: pd.DataFrame, b: pd.DataFrame) -> bool:
    """Equal train logs but for the timing columns (docs/reliability.md, exact resume): the
    resumed job's losses, returns and statistics are the uninterrupted run's, bit for bit."""
    return a.drop(columns=TIMING).equals(b.drop(columns=TIMING))


def trainer_pid(tree: ft.Tree) -> int:
    """The job's trainer, slurmstepd's child: the process run_lock names in the lock file."""
    return int(re.match(r"pid (\d+) ", tree.run.lock.read_text()).group(1))


def slurm_sigkill(tree: ft.Tree, cluster: Cluster, tries: int = 5) -> ft.Outcome:
    """The trainer SIGKILLed, as a failing node takes it, at a random moment of the iteration after
    one of its first two checkpoints (its rollout, update or writes), then ``scontrol requeue``:
    the same job resumes from the newest checkpoint the kill left, exactly: its log is the
    uninterrupted run's (same machine, builds and ``torch_threads``).

    A fake-task iteration lasts a fraction of a second, so on a fast machine the chosen moment
    can fall after the run's last checkpoint: that kill tests nothing. The trainer is therefore
    frozen (SIGSTOP) at the moment, and killed only if its run is not through; otherwise it is
    let go, its job ends, and the injection is made again on a new job, up to ``tries`` times.

    Not ``scancel --signal=KILL``: SLURM treats that as a cancel (SIGCONT, SIGTERM, and SIGKILL
    only KillWait seconds later); submitit ignores the SIGTERM and the trainer trains on."""
    uninterrupted = pd.read_csv(tree.run.train_log)  # the base run, trained in one go
    for _ in range(tries):
        if tree.run.is_done:  # the base run, or a try whose moment came too late
            tree.unfinish(keep=0)
        job_id = submit(tree, cluster)
        after, deadline = random.choice((1, 2)), time.time() + 300
        while len(tree.run.checkpoint_files()) < after and not tree.run.is_done and time.time() < deadline:
            time.sleep(0.01)  # files, not scontrol: a fake-task iteration is shorter than a status query
        time.sleep(random.uniform(0, 0.3))
        pid = trainer_pid(tree)
        try:
            os.kill(pid, signal.SIGSTOP)
        except ProcessLookupError:  # the trainer has exited: the job is ending or ended
            through = True
        else:
            through = tree.run.is_done or ft.STEPS[-1] in [RunDir.step_of(p) for p in tree.run.checkpoint_files()]
            os.kill(pid, signal.SIGCONT if through else signal.SIGKILL)
        killed = ended(cluster, job_id)
        if not through:
            break
    else:
        raise AssertionError(f"the kill came after the run's last checkpoint in each of {tries} tries")
    left = [RunDir.step_of(p) for p in tree.run.checkpoint_files()]
    cluster.run(["scontrol", "requeue", job_id])
    again = ended(cluster, job_id, restarts=1)
    landed = killed["JobState"] == "FAILED" and left and left[-1] < ft.STEPS[-1]  # the kill came mid-run
    ok = bool(landed) and again["JobState"] == "COMPLETED" and resumed_from(tree) == left[-1] \
        and same_rows(uninterrupted, pd.read_csv(tree.run.train_log))
    return ft.Outcome("SIGKILL at a random point", STAGE, ok, False, ft.lost_training(tree), "")


def slurm_kill_mid_write(tree: ft.Tree, cluster: Cluster) -> ft.Outcome:
    """The trainer (slurmstepd's child) SIGKILLed in the middle of writing step_96.pt, as a node
    that dies takes it; then the same command again."""
    tree.unfinish()
    job_id = submit(tree, cluster, fault="stall:step_96.pt")
    mark = tree.root / "fault.armed"  # the hook marks the hang: the temp file is partly written
    wait(cluster, job_id, lambda f: mark.exists() or f.get("JobState") in ENDED, "the write to hang")
    if mark.exists():
        os.kill(trainer_pid(tree), signal.SIGKILL)
    killed = ended(cluster, job_id)
    torn = tree.run.partial_writes()
    ok = killed["JobState"] == "FAILED" and bool(torn) and rerun(tree, cluster) and not tree.run.partial_writes()
    return ft.Outcome("SIGKILL mid-write", STAGE, ok, False, ft.lost_training(tree), "")


def slurm_torn_log(tree: ft.Tree, cluster: Cluster) -> ft.Outcome:
    tree.unfinish()
    with open(tree.run.train_log, "a") as f:
        f.write("96,3,-4.1")  # the append of step 96 cut short by the job before
    return resumed_past_torn_file(tree, cluster, "dropped a torn last row")


def slurm_torn_checkpoint(tree: ft.Tree, cluster: Cluster) -> ft.Outcome:
    tree.unfinish(keep=3)
    ft.cut(tree.run.checkpoint_files()[-1])  # step_96.pt, half of it
    return resumed_past_torn_file(tree, cluster, "skipping invalid checkpoint")


def resumed_past_torn_file(tree: ft.Tree, cluster: Cluster, warning: str) -> ft.Outcome:
    """A job over a torn file completes, resumed from step 64, and its log warns of the file."""
    job_id = submit(tree, cluster)
    fields = ended(cluster, job_id)
    said = warning_said(job_log(tree, job_id), warning)
    ok = fields["JobState"] == "COMPLETED" and bool(said) and resumed_from(tree) == 64
    return ft.Outcome("torn file", STAGE, ok, False, ft.lost_training(tree), said)


def slurm_enospc(tree: ft.Tree, cluster: Cluster) -> ft.Outcome:
    """The disk fills under checkpoints/ inside the job: one line and exit 6 (m3l.files.EXIT_WRITE)."""
    tree.unfinish()
    job_id = submit(tree, cluster, fault=f"enospc:{tree.run.checkpoints}")
    fields = ended(cluster, job_id)
    log = job_log(tree, job_id)
    named = ft.error_line(log, "step_96.pt", "No space left on device", "free on", "needed")
    kept = [RunDir.step_of(p) for p in tree.run.checkpoint_files()] == ft.STEPS[:2]  # nothing finished lost
    ok = fields["JobState"] == "FAILED" and fields["ExitCode"] == "6:0" and named and kept \
        and not tree.run.partial_writes() and rerun(tree, cluster)  # the mark: the space is free now
    lost = ft.lost_training(tree) if tree.run.is_done else max(ft.lost_training(tree), 1)
    return ft.Outcome("ENOSPC", STAGE, False, ok, lost, ft.last_line(log))


def slurm_stale_lock_elsewhere(tree: ft.Tree, cluster: Cluster) -> ft.Outcome:
    """A lock file left by a trainer on another node that died: no process holds its flock."""
    tree.unfinish()
    tree.run.lock.write_text("pid 4194301 on node-b17.cluster job 8812_3\n")
    job_id = submit(tree, cluster)
    fields = ended(cluster, job_id)
    ok = fields["JobState"] == "COMPLETED" and f"job {job_id}" in tree.run.lock.read_text()
    return ft.Outcome("stale lock (another host)", STAGE, ok, False, ft.lost_training(tree), "")


INJECTIONS: list[Callable[[ft.Tree, Cluster], ft.Outcome]] = [
    slurm_sigkill, slurm_kill_mid_write, slurm_torn_log, slurm_torn_checkpoint, slurm_enospc,
    slurm_stale_lock_elsewhere,
]
