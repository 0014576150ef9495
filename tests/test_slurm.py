"""The SLURM launchers against a real SLURM (Debian's slurm-wlm), not a mock.

A private one-node cluster (tests/slurm/: install, configure, start, stop) with this machine's
CPUs runs, in order:

1. a two-run smoke spec through ``python -m m3l.run SPEC --launcher slurm`` (submitit job array);
2. a small DAG (train -> aggregate -> figure) through the Snakemake profile ``profiles/slurm``;
3. a training job that is requeued twice while it runs, once by ``scontrol requeue`` (SLURM
   kills and requeues it) and once by USR2 (what SLURM sends before the time limit: submitit's
   ``checkpoint()`` hook requeues it): it resumes each time, its step count continues, and no
   log row or checkpoint is written twice;
4. the SLURM column of docs/reliability.md (scripts/slurm_faults.py): a job's trainer SIGKILLed
   at a random moment and in the middle of a checkpoint write, a torn train_log.csv and a torn
   checkpoint left before the job, a full disk inside it, a stale lock of a dead trainer on
   another node; one job per injection (and one for its rerun), a few seconds of the fake task;
5. the daemons are shut down (fixture teardown, also on failure).

Skipped, with the reason, only where the daemons cannot run: not Linux, or Slurm missing and
not installable (no root / no apt-get), or M3L_SKIP_SLURM=1. A daemon that is installed but does
not start is a failure, with its log in the message.
"""

from __future__ import annotations

import csv
import json
import re
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
import yaml
from conftest import TINY_MODEL, load_script
from slurmcluster import Cluster, started

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = ROOT / "tests" / "slurm"
RUN = [sys.executable, "-m", "m3l.run"]

SMOKE_TRAIN = {"n_envs": 1, "rollout": 64, "batch_size": 32, "n_epochs": 1, "total_steps": 128,
               "checkpoint_every": 64, "torch_threads": 1}
# A dummy vec env (no worker processes) and 8x8 pads: a job is one process on one core. The fast
# look: these jobs test SLURM's machinery, and the release's two shadow passes would make the
# requeue test's 2,048 steps minutes longer on a CPU rasteriser.
SMOKE_ENV = {"pad_resolution": 8, "vec_env": "dummy", "max_episode_steps": 50, "kwargs": {"look": "fast"}}
TEST_SLURM = {"gpus": 0, "cpus_per_task": 1, "mem_gb": 2.0, "time_min": 15, "signal_delay_s": 60}


@pytest.fixture(scope="module")
def cluster(slurm_packages: None):
    with started() as running:
        yield running


def write_spec(path: Path, experiment: str, seeds: list[int], train: dict, slurm: dict | None = TEST_SLURM) -> Path:
    spec = {"experiment": experiment, "tasks": ["insertion"], "methods": ["m3l"], "seeds": seeds,
            "train": train, "model": TINY_MODEL, "env": SMOKE_ENV}
    if slurm is not None:
        spec["slurm"] = slurm
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def log_steps(run_dir: Path) -> list[int]:
    with open(run_dir / "train_log.csv", newline="") as f:
        return [int(r["env_steps"]) for r in csv.DictReader(f)]


def checkpoint_steps(run_dir: Path) -> list[int]:
    return sorted(int(m.group(1)) for p in (run_dir / "checkpoints").iterdir()
                  if (m := re.fullmatch(r"step_(\d+)\.pt", p.name)))


def wait_until(predicate, timeout: float, what: str, cluster: Cluster, poll: float = 1.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}\n{cluster.logs()}")


# --- 1. the submitit launcher --------------------------------------------------------------------------

def test_launcher_slurm_runs_a_two_run_spec(cluster, tmp_path):
    spec = write_spec(tmp_path / "smoke.yaml", "slurm_smoke", [0, 1], SMOKE_TRAIN)
    results = tmp_path / "results"
    dry = cluster.run([*RUN, str(spec), "--dry-run", "--results-root", str(results)])
    assert dry.stdout.count("slurm_smoke") == 2, dry.stdout  # the run table, unchanged
    assert "cost: 2 run(s) to train" in dry.stderr and "GPU-hours" in dry.stderr, dry.stderr

    t0 = time.time()
    out = cluster.run([*RUN, str(spec), "--launcher", "slurm", "--wait", "--results-root", str(results)],
                      timeout=420)
    job_ids = re.findall(r"\tjob (\S+)\t", out.stdout)
    assert len(job_ids) == 2 and all("_" in j for j in job_ids), out.stdout  # one array, two tasks
    for seed in (0, 1):
        run_dir = results / "slurm_smoke" / "insertion" / "m3l" / f"seed{seed}"
        done = json.loads((run_dir / "done.json").read_text())
        assert done["env_steps"] == 128
        assert log_steps(run_dir) == [64, 128]
        assert checkpoint_steps(run_dir) == [64, 128]
    print(f"launcher check: {time.time() - t0:.0f} s")

    # Rerunning the same command submits nothing: every run is done.
    again = cluster.run([*RUN, str(spec), "--launcher", "slurm", "--results-root", str(results)])
    assert "job" not in again.stdout and "done, not submitted" in again.stderr


# --- 2. the Snakemake profile ----------------------------------------------------------------------------

# This cluster has no slurmdbd (no sacct), no accounts, 2 CPUs and no GPU, and it reacts fast.
TEST_CLUSTER_ARGS = ["--slurm-status-command", "squeue", "--slurm-no-account",
                     "--slurm-init-seconds-before-status-checks", "2", "--jobs", "2",
                     "--default-resources", "mem_mb=1000", "runtime=10", "cpus_per_task=1",
                     "--set-resources", *[f"{rule}:{res}" for rule in ("train", "evaluate", "aggregate", "figure")
                                          for res in ("gpu=0", "cpus_per_task=1", "mem_mb=2000", "runtime=10")]]


def repo_dag(work: Path) -> list[str] | None:
    """The repository's Snakefile on a tiny spec of fake tasks (no physics), or None if that
    Snakefile cannot plan it yet (then the test uses tests/slurm/Snakefile and warns)."""
    main = {"experiment": "dag", "tasks": ["fake"], "methods": ["m3l", "end_to_end"], "seeds": [0],
            "train": {"n_envs": 2, "rollout": 32, "batch_size": 16, "n_epochs": 1, "total_steps": 64,
                      "checkpoint_every": 32, "torch_threads": 1},
            "model": TINY_MODEL, "env": {"vec_env": "dummy", "max_episode_steps": 10},
            "eval": {"checkpoints": 2, "episodes": 2},
            "report": {"frame_stack_spec": None, "env_figures": [], "bootstrap_reps": 20, "curve_bins": 5,
                       "mae": {"samples": 2}}}
    (work / "main.yaml").write_text(yaml.safe_dump(main, sort_keys=False))
    fakes = ROOT / "tests" / "with_fakes.py"
    cmd = [sys.executable, "-m", "snakemake", "figures/dag/generalization.pdf", "-s", str(ROOT / "Snakefile"),
           "--directory", str(work), "--config", f"spec={work / 'main.yaml'}", "results_root=results",
           "figures_dir=figures", f"launcher={sys.executable} {fakes}", f"preload={fakes}"]
    if not ((ROOT / "Snakefile").exists() and fakes.exists()):
        return None
    plan = subprocess.run([*cmd, "--dry-run", "--cores", "1"], capture_output=True, text=True, timeout=300,
                          check=False)
    return cmd if plan.returncode == 0 else None


def test_snakemake_profile_runs_a_dag_to_a_figure(cluster, tmp_path):
    work = tmp_path / "dag"
    work.mkdir()
    cmd = repo_dag(work)
    if cmd is not None:  # the reproduction's own DAG: train -> evaluate -> aggregate -> figure
        pdf, runs = work / "figures" / "dag" / "generalization.pdf", ["dag/fake/m3l/seed0", "dag/fake/end_to_end/seed0"]
        expected = ["aggregate", "evaluate", "evaluate", "figure", "train", "train"]
    else:
        warnings.warn("the repository Snakefile cannot plan the tiny spec yet: the SLURM profile is "
                      "checked on tests/slurm/Snakefile instead", stacklevel=1)
        # The training rule runs `m3l.run --run ID` inside its job (launcher local): no slurm block.
        spec = write_spec(work / "spec.yaml", "dag_smoke", [0, 1], SMOKE_TRAIN, slurm=None)
        cmd = [sys.executable, "-m", "snakemake", "figures/dag_smoke/curves.pdf", "-s", str(SCRIPTS / "Snakefile"),
               "--directory", str(work), "--config", f"spec={spec}", "experiment=dag_smoke"]
        pdf, runs = work / "figures" / "dag_smoke" / "curves.pdf", ["dag_smoke/insertion/m3l/seed0",
                                                                     "dag_smoke/insertion/m3l/seed1"]
        expected = ["aggregate", "figure", "train", "train"]
    t0 = time.time()
    out = cluster.run([*cmd, "--profile", str(ROOT / "profiles" / "slurm"), *TEST_CLUSTER_ARGS], timeout=480)
    assert pdf.read_bytes()[:5] == b"%PDF-"
    for run in runs:
        assert (work / "results" / run / "done.json").exists(), run
    # every rule ran as its own SLURM job
    submitted = re.findall(r"submitted with SLURM jobid \d+ \(log: \S*/slurm_logs/rule_(\w+)/", out.stdout + out.stderr)
    assert sorted(submitted) == expected, (out.stdout + out.stderr)[-4000:]
    print(f"snakemake check ({'repository Snakefile' if 'with_fakes' in ' '.join(cmd) else 'tests/slurm/Snakefile'}): "
          f"{time.time() - t0:.0f} s")


# --- 3. requeue: resume from the checkpoint, step count continues, nothing duplicated ---------------------

# Long enough to be still running after the first requeue's resume on a loaded machine (polling
# the job's log and state takes seconds there), so that the second requeue finds it running.
REQUEUE_TRAIN = {**SMOKE_TRAIN, "total_steps": 2048, "checkpoint_every": 128}


def test_requeued_training_job_resumes_from_its_checkpoint(cluster, tmp_path):
    spec = write_spec(tmp_path / "requeue.yaml", "slurm_requeue", [0], REQUEUE_TRAIN)
    results = tmp_path / "results"
    run_dir = results / "slurm_requeue" / "insertion" / "m3l" / "seed0"
    t0 = time.time()
    out = cluster.run([*RUN, str(spec), "--launcher", "slurm", "--results-root", str(results)])
    (job_id,) = re.findall(r"\tjob (\S+)\t", out.stdout)
    err_log = next(iter(results.glob(f"slurm_requeue/slurm/{job_id}/{job_id}_0_log.err")), None) \
        or results / "slurm_requeue" / "slurm" / job_id / f"{job_id}_0_log.err"

    def starts() -> list[str]:
        return re.findall(r"m3l: insertion/m3l/seed0 -> .*restart (\d+)", err_log.read_text()) \
            if err_log.exists() else []

    def ckpts() -> list[int]:
        return checkpoint_steps(run_dir) if (run_dir / "checkpoints").is_dir() else []

    # (a) SLURM requeues it: `scontrol requeue` kills the running job and queues it again.
    wait_until(lambda: ckpts() and cluster.job_state(job_id) == "RUNNING", 240, "a first checkpoint", cluster)
    first = ckpts()[-1]
    first_mtime = (run_dir / "checkpoints" / f"step_{first}.pt").stat().st_mtime_ns
    cluster.run(["scontrol", "requeue", job_id])
    wait_until(lambda: len(starts()) >= 2, 180, "the job to start again after scontrol requeue", cluster)
    wait_until(lambda: ckpts() and ckpts()[-1] > first, 240, "a checkpoint after the first resume", cluster)

    # (b) USR2, as SLURM sends it signal_delay_s before the time limit: submitit's checkpoint()
    # hook (after the trainer's own checkpoint at a safe point, where train_run supports it)
    # requeues the job itself.
    second = ckpts()[-1]
    assert cluster.job_state(job_id) == "RUNNING", "the run finished before the second requeue"
    cluster.run(["scancel", "--signal=USR2", job_id])
    wait_until(lambda: len(starts()) >= 3, 180, "the job to start again after USR2", cluster)
    wait_until(lambda: (run_dir / "done.json").exists(), 300, "the requeued run to finish", cluster)
    elapsed = time.time() - t0

    log = err_log.read_text()
    assert starts() == ["0", "1", "2"], log[-3000:]
    assert "SIGUSR2" in log, log[-3000:]  # submitit (or the trainer) saw the signal
    done = json.loads((run_dir / "done.json").read_text())
    total, every = REQUEUE_TRAIN["total_steps"], REQUEUE_TRAIN["checkpoint_every"]
    assert done["env_steps"] == total
    assert done["resumed_from"] is not None
    assert int(re.search(r"step_(\d+)", done["resumed_from"]).group(1)) >= second
    # The step count continued: every iteration logged exactly once, none from the killed tails.
    assert log_steps(run_dir) == list(range(64, total + 1, 64))
    # Checkpoints: each step once; the first one was never rewritten (no restart from zero).
    steps = ckpts()
    assert steps == sorted(set(steps)) and steps[-1] == total
    assert set(range(every, total + 1, every)) <= set(steps)
    assert all(s % 64 == 0 for s in steps)  # a signal checkpoint lands on an iteration boundary
    assert (run_dir / "checkpoints" / f"step_{first}.pt").stat().st_mtime_ns == first_mtime
    # Where the trainer takes the signal itself, it checkpointed where it stopped: the third start
    # resumed exactly there, so no env step after the signal was lost.
    stopped = re.findall(r"stopped on request at (\d+) env steps", log)
    if stopped:
        assert int(re.search(r"step_(\d+)", done["resumed_from"]).group(1)) == int(stopped[-1]), log[-3000:]
    assert not [p for p in (run_dir / "checkpoints").iterdir() if p.name.startswith(".")]
    print(f"requeue check: {elapsed:.0f} s, checkpoints {steps}")


# --- 4. faults injected into training jobs (the SLURM column of docs/reliability.md) ------------------

slurm_faults = load_script("slurm_faults")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    return slurm_faults.ft.build(tmp_path_factory.mktemp("slurm-faults") / "base", train_only=True)


@pytest.mark.parametrize("inject", slurm_faults.INJECTIONS, ids=lambda f: f.__name__)
def test_a_fault_in_a_slurm_job_is_survived_or_diagnosed_and_nothing_is_lost(inject, cluster, trained, tmp_path):
    copy = tmp_path / "tree"
    shutil.copytree(trained.root, copy)
    t0 = time.time()
    outcome = inject(slurm_faults.ft.Tree(copy), cluster)
    print(f"{inject.__name__}: {time.time() - t0:.0f} s")
    jobs = "\n".join(f"--- {p}\n{p.read_text()[-2000:]}" for p in sorted(copy.glob("results/*/slurm/*/*_log.*")))
    assert outcome.survived or outcome.diagnosed, f"{outcome}\n{jobs}"
    assert outcome.lost == 0, f"{outcome}\n{jobs}"


def test_a_sigkill_whose_moment_comes_after_the_run_is_made_again(cluster, trained, tmp_path, monkeypatch):
    """On a fast machine the random moment can fall after the fake run's last checkpoint, where a
    kill tests nothing (a CI run once failed so): the injection lets that job finish and kills a new
    one. Here the first moment is 5 s late, long after the run is through."""
    copy = tmp_path / "tree"
    shutil.copytree(trained.root, copy)
    moments = []

    def late_first(a: float, b: float) -> float:
        moments.append(5.0 if not moments else (a + b) / 2)
        return moments[-1]

    monkeypatch.setattr(slurm_faults.random, "uniform", late_first)
    outcome = slurm_faults.slurm_sigkill(slurm_faults.ft.Tree(copy), cluster)
    assert len(moments) == 2, moments  # the late try, then one that landed mid-run
    assert outcome.survived and outcome.lost == 0, outcome
