"""The SLURM launcher and the cost estimate without a SLURM: resources, sbatch text, grouping,
idempotent jobs, the run lock, the signal hook, and the cost model. tests/test_slurm.py runs the
same code against real daemons."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import typing
from pathlib import Path

import pytest
import submitit
from conftest import TINY_MODEL

from m3l.runs import cost, launch
from m3l.runs.launch import TrainJob, parse_extra_flags, submitit_parameters
from m3l.runs.lock import RunLockedError, run_lock
from m3l.spec.load import parse_spec
from m3l.spec.schema import SlurmConfig

ENV = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent), "OMP_NUM_THREADS": "1"}


def paper_spec(**extra):
    return parse_spec({"experiment": "paper", "tasks": ["insertion"], "methods": ["m3l"], "seeds": [0], **extra})


def fake_spec(**train):
    return parse_spec({
        "experiment": "fake", "tasks": ["fake", "fake_hand"], "methods": ["m3l"], "seeds": [0, 1],
        "train": {"n_envs": 2, "rollout": 64, "batch_size": 32, "n_epochs": 1, "total_steps": 128,
                  "checkpoint_every": 64, "torch_threads": 1, **train},
        "model": TINY_MODEL, "env": {"vec_env": "dummy", "max_episode_steps": 20},
        "task_overrides": {"fake_hand": {"train": {"n_envs": 4}}},
    })


# --- resources --------------------------------------------------------------------------------------

def test_slurm_config_is_strict_and_paper_sized_by_default():
    cfg = SlurmConfig()
    assert (cfg.gpus, cfg.cpus_per_task, cfg.mem_gb) == (1, None, 40.0)
    with pytest.raises(ValueError, match="gpu"):
        SlurmConfig.model_validate({"gpu": 1})  # a typo must not silently give the default
    with pytest.raises(ValueError):
        SlurmConfig.model_validate({"gpus": "1"})
    assert SlurmConfig.model_validate({"time_min": 60.0}).time_min == 60  # YAML's 6e1


def test_resources_follow_the_run_config():
    run = paper_spec().runs()[0]
    params = submitit_parameters(run, SlurmConfig(partition="gpu", account="lab"), "m3l-paper")
    assert params["slurm_cpus_per_task"] == 8 + 2  # n_envs + 2
    assert params["slurm_gpus_per_node"] == 1
    assert params["slurm_mem"] == "40960M"
    assert (params["slurm_partition"], params["slurm_account"]) == ("gpu", "lab")
    assert "export MUJOCO_GL=egl" in params["slurm_setup"]
    assert "export MUJOCO_EGL_DEVICE_ID=0" in params["slurm_setup"]
    cpu = submitit_parameters(run, SlurmConfig(gpus=0, cpus_per_task=3, env={"MUJOCO_GL": "osmesa"}), "x")
    assert cpu["slurm_cpus_per_task"] == 3 and "slurm_gpus_per_node" not in cpu
    assert cpu["slurm_setup"] == ["export MUJOCO_GL=osmesa"]


def test_extra_flags():
    assert parse_extra_flags(["--constraint=a100", "--exclusive", "--gres gpu:a100:1"]) == {
        "constraint": "a100", "exclusive": True, "gres": "gpu:a100:1"}
    with pytest.raises(ValueError, match="long sbatch flag"):
        parse_extra_flags(["-C a100"])


def test_sbatch_script_that_submitit_writes(tmp_path, monkeypatch):
    # Writing the script needs no SLURM, but submitit's executor refuses to exist without an
    # srun on PATH; pretend one is there, so the test passes where Slurm was never installed.
    monkeypatch.setattr(submitit.slurm.slurm.SlurmExecutor, "affinity", classmethod(lambda cls: 1))
    run = paper_spec().runs()[0]
    slurm = SlurmConfig(extra=["--constraint=h100"], setup=["module load cuda"], signal_delay_s=240)
    executor = submitit.AutoExecutor(folder=tmp_path / "%j", cluster="slurm", slurm_max_num_timeout=30)
    executor.update_parameters(**submitit_parameters(run, slurm, "m3l-paper"))
    text = executor._executor._make_submission_file_text("python -c pass", "uid")
    for line in ("#SBATCH --cpus-per-task=10", "#SBATCH --gpus-per-node=1", "#SBATCH --mem=40960M",
                 "#SBATCH --signal=USR2@240", "#SBATCH --time=1440", "#SBATCH --constraint=h100",
                 "export MUJOCO_GL=egl", "module load cuda"):
        assert line in text, text


class FakeJob:
    def __init__(self, job_id):
        self.job_id = job_id


class FakeExecutor:
    """Records what launch() would submit; one instance per job array."""

    instances: typing.ClassVar[list[FakeExecutor]] = []

    def __init__(self, folder, cluster, **kwargs):
        self.folder, self.kwargs, self.params, self.calls = folder, kwargs, {}, []
        FakeExecutor.instances.append(self)

    def update_parameters(self, **params):
        self.params.update(params)

    def batch(self):
        import contextlib

        return contextlib.nullcontext()

    def submit(self, fn, *args):
        self.calls.append((fn, args))
        return FakeJob(f"{len(FakeExecutor.instances)}_{len(self.calls) - 1}")


def test_launch_submits_one_array_per_resource_shape_and_skips_done(tmp_path, monkeypatch, capsys):
    FakeExecutor.instances = []
    monkeypatch.setattr(submitit, "AutoExecutor", FakeExecutor)
    monkeypatch.setattr(launch.shutil, "which", lambda name: f"/usr/bin/{name}")
    spec = fake_spec()
    runs = spec.runs()
    done_dir = runs[0].run_dir(tmp_path)
    done_dir.mkdir(parents=True)
    (done_dir / "done.json").write_text("{}")
    args = argparse.Namespace(results_root=tmp_path, slurm_logs=None, wait=False)
    assert launch.launch(runs, spec, args, slurm=SlurmConfig(gpus=0)) == 0
    shapes = {ex.params["slurm_cpus_per_task"]: ex for ex in FakeExecutor.instances}
    assert sorted(shapes) == [4, 6]  # fake: 2 envs + 2; fake_hand: 4 envs + 2
    assert len(shapes[4].calls) == 1 and len(shapes[6].calls) == 2  # fake seed0 was done
    fn, (cfg_dict, run_dir, sinks, plugin_records) = shapes[6].calls[0]
    assert isinstance(fn, TrainJob) and cfg_dict["task"] == "fake_hand" and Path(run_dir).is_absolute()
    assert sinks == spec.logging.model_dump(mode="json")  # the logging: block reaches the job
    assert plugin_records == []  # a spec without plugins sends none (tests/test_plugins.py: with)
    assert shapes[4].kwargs["slurm_max_num_timeout"] == SlurmConfig().max_requeues
    assert str(shapes[4].folder).endswith("fake/slurm/%j")
    out = capsys.readouterr()
    assert "fake/m3l/seed0: done, not submitted" in out.err
    assert out.out.count("\tjob ") == 3


# --- the job: idempotent, locked, checkpoint hook -----------------------------------------------------

def test_launch_without_sbatch_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(launch.shutil, "which", lambda name: None)
    spec = fake_spec()
    args = argparse.Namespace(results_root=tmp_path, slurm_logs=None, wait=False)
    assert launch.launch(spec.runs(), spec, args, slurm=SlurmConfig(gpus=0)) == 2
    assert "needs SLURM's sbatch" in capsys.readouterr().err


def test_train_job_is_idempotent_and_requeues_itself(tmp_path):
    cfg = fake_spec().runs()[0]
    run_dir = str(cfg.run_dir(tmp_path))
    job = TrainJob()
    first = job(cfg.to_dict(), run_dir)
    assert first["env_steps"] == 128
    log = (Path(run_dir) / "train_log.csv").read_text()
    again = job(cfg.to_dict(), run_dir)  # a requeued or double-spawned job: nothing retrained
    assert again == json.loads((Path(run_dir) / "done.json").read_text()) == first
    assert (Path(run_dir) / "train_log.csv").read_text() == log
    delayed = job.checkpoint(cfg.to_dict(), run_dir)
    assert isinstance(delayed, submitit.helpers.DelayedSubmission)
    assert delayed.function is job and delayed.args == (cfg.to_dict(), run_dir)


def test_train_job_ends_a_damaged_file_with_one_line_and_the_commands_exit_code(tmp_path, capsys):
    """In a SLURM job, as from ``m3l.run``: the file, the fault and the fix in one line, exit 4,
    no traceback (submitit would print one for an exception); the rerun after the fix completes."""
    cfg = fake_spec().runs()[0]
    run_dir = cfg.run_dir(tmp_path)
    TrainJob()(cfg.to_dict(), str(run_dir))
    log = run_dir / "train_log.csv"
    good = log.read_text()
    lines = good.splitlines(keepends=True)
    log.write_text(lines[0] + "64,garbage\n")
    (run_dir / "done.json").unlink()
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        TrainJob()(cfg.to_dict(), str(run_dir))
    said = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert exit_.value.code == 4
    assert len(said) == 1 and "train_log.csv, line 2" in said[0] and "delete or repair that row" in said[0], said
    log.write_text(good)
    assert TrainJob()(cfg.to_dict(), str(run_dir))["env_steps"] == 128


HOLD = textwrap.dedent("""
    import sys, time
    from m3l.runs.lock import run_lock
    with run_lock(sys.argv[1]):
        print("locked", flush=True)
        time.sleep(60)
""")


def test_run_lock_keeps_a_second_trainer_out_and_dies_with_its_holder(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path)], stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(RunLockedError, match=f"pid {holder.pid}"), run_lock(tmp_path, wait_s=0.5, poll_s=0.1):
            pass
        holder.kill()  # SIGKILL: no cleanup code runs, the kernel releases the lock
        holder.wait()
        with run_lock(tmp_path, wait_s=5, poll_s=0.1):
            pass
    finally:
        holder.kill()


STOP = textwrap.dedent("""
    import multiprocessing as mp, os, signal, sys, time
    from m3l.runs.preemption import StopRequest

    def submitit_handler(signum, frame):   # stands in for submitit's checkpoint_and_try_requeue
        print("submitit handler", flush=True)
        sys.exit(42)

    def worker():
        time.sleep(30)

    if __name__ == "__main__":
        signal.signal(signal.SIGUSR2, submitit_handler)
        stop = StopRequest(grace_s=float(sys.argv[1]))
        stop.install()
        ctx = mp.get_context("forkserver")      # sb3's SubprocVecEnv default
        child = ctx.Process(target=worker, daemon=True)
        child.start()
        print(f"ready {child.pid}", flush=True)
        for _ in range(100):                    # "training": safe points every 0.1 s
            time.sleep(0.1)
            if stop.requested() and sys.argv[2] == "safe":
                time.sleep(1.0)                 # a killed forkserver child is reported late
                print(f"stop at a safe point; worker alive: {child.is_alive()}", flush=True)
                stop.hand_over()
        print("never stopped", flush=True)
""")


@pytest.mark.parametrize("mode", ["safe", "deadline"])
def test_stop_request_defers_usr2_and_shields_env_workers(mode, tmp_path):
    """SLURM signals every process of the step. The trainer must reach a safe point (or its grace
    deadline), then hand over to submitit; the env workers must survive the signal meanwhile."""
    script = tmp_path / "stop_script.py"  # a file: forkserver children import the main module
    script.write_text(STOP)
    proc = subprocess.Popen([sys.executable, str(script), "3.0" if mode == "safe" else "1.0", mode], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        line = proc.stdout.readline().strip()
        assert line.startswith("ready"), proc.stderr.read()
        child = int(line.split()[1])
        time.sleep(0.3)
        for pid in (proc.pid, child):  # as slurmstepd does
            os.kill(pid, signal.SIGUSR2)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 42, err
    assert "submitit handler" in out and "never stopped" not in out
    if mode == "safe":
        assert "worker alive: True" in out
    else:
        assert "no safe point before the grace period ended" in err


# --- the cost estimate -----------------------------------------------------------------------------------

def test_cost_of_a_paper_run():
    run = paper_spec().runs()[0]
    c = cost.run_cost(run, SlurmConfig())
    env_rate = 8 * cost.THROUGHPUT["env_insertion_vision_and_touch"].value * cost.THROUGHPUT["env_scaling"].value
    rollout_h = (3e6 / env_rate + 3e6 / 8 * cost.THROUGHPUT["inference_gpu"].value) / 3600
    update_h = 3e6 * 10 / cost.THROUGHPUT["update_gpu"].value / 3600
    assert c.rollout_h == pytest.approx(rollout_h) and c.update_h == pytest.approx(update_h)
    assert (c.cpus, c.gpus) == (10, 1)
    assert c.gpu_h == pytest.approx(c.wall_h) and c.cpu_h == pytest.approx(10 * c.wall_h)
    assert "update_gpu" in c.assumed  # not measured: the estimate must say so
    faster = cost.run_cost(run, SlurmConfig(), {"update_gpu": 2 * cost.THROUGHPUT["update_gpu"].value})
    assert faster.update_h == pytest.approx(update_h / 2) and "update_gpu" not in faster.assumed
    on_cpu = cost.run_cost(run, SlurmConfig(gpus=0))
    assert on_cpu.gpus == 0 and on_cpu.gpu_h == 0 and on_cpu.update_h > 10 * update_h


def test_cost_block_of_the_dry_run():
    spec = parse_spec({"experiment": "paper", "tasks": ["insertion", "hand"], "methods": ["m3l", "vision_only"],
                       "n_seeds": 5})
    runs = spec.runs()
    text = cost.format_estimate(runs, SlurmConfig(time_min=240), done={runs[0].run_id})
    assert "19 run(s) to train (1 done), 57,000,000 env steps" in text
    assert "CPU-hours" in text and "GPU-hours" in text
    measured = cost.THROUGHPUT["env_insertion_vision_and_touch"].value
    assert "ASSUMED update_gpu" in text and f"env_insertion_vision_and_touch = {measured:g} steps/s" in text
    given = cost.format_estimate(runs, SlurmConfig(), {"update_gpu": 5000.0})
    assert "ASSUMED update_gpu" not in given and "given update_gpu = 5000" in given
    assert "allocations of slurm.time_min=240" in text
    with pytest.raises(ValueError, match="NAME=VALUE"):
        cost.parse_overrides(["update_tpu=3"])
    assert cost.parse_overrides(["update_gpu=5200"]) == {"update_gpu": 5200.0}


def test_cheaper_pictures_shorten_the_built_in_rollout_estimate():
    """env.kwargs that pick a cheaper picture scale the default picture's built-in steps/s by the
    factor the benchmarks measured; a given rate is the run's own."""
    def rollout_h(task, overrides=None, **kwargs):
        spec = parse_spec({"experiment": "c", "tasks": [task], "methods": ["m3l"], "seeds": [0],
                           "env": {"kwargs": kwargs}})
        return cost.run_cost(spec.runs()[0], SlurmConfig(gpus=0), overrides).rollout_h

    def env_h(task, **kwargs):  # the env's share of the rollout: without the policy's forward
        spec = parse_spec({"experiment": "c", "tasks": [task], "methods": ["m3l"], "seeds": [0]})
        run = spec.runs()[0]
        return rollout_h(task, **kwargs) - run.train.total_steps / run.train.n_envs * cost.THROUGHPUT["inference_cpu"].value / 3600

    assert env_h("insertion") / env_h("insertion", look="fast") == pytest.approx(7.0)
    assert env_h("insertion") / env_h("insertion", look="coarse_shadows") == pytest.approx(2.6)
    assert env_h("insertion", look="release") == pytest.approx(env_h("insertion"))
    assert env_h("hand") / env_h("hand", image_mode="fast") == pytest.approx(6.1)
    assert env_h("door") / env_h("door", meshes="low_poly", antialias=False) == pytest.approx(2.8)
    given = {"env_insertion_vision_and_touch": 50.0}
    assert rollout_h("insertion", overrides=given, look="fast") == pytest.approx(rollout_h("insertion", overrides=given))


def test_every_constant_names_its_source():
    for name, c in cost.THROUGHPUT.items():
        assert c.value > 0 and c.unit and len(c.source) > 10, name
        assert c.measured or "assum" in c.source.lower() or "not measured" in c.source.lower(), name


class _Paths:
    def __init__(self, folder: Path, job_id: str):
        self.result_pickle = folder / f"{job_id}_result.pkl"
        self.stderr = folder / f"{job_id}.err"


class WaitJob:
    def __init__(self, folder: Path, job_id: str, outcome):
        self.job_id, self.paths, self.outcome = job_id, _Paths(folder, job_id), outcome

    def result(self):
        if isinstance(self.outcome, Exception):
            raise self.outcome
        return self.outcome


def test_wait_for_reports_finished_failed_and_vanished_jobs(tmp_path, monkeypatch, capsys):
    """Without sacct: a result file ends a job; a job SLURM no longer knows, without one, failed;
    a requeued (PENDING) job is waited for; a failing squeue never fails a job by itself."""
    cfgs = [*fake_spec().runs()[:4], fake_spec(total_steps=256).runs()[0]]
    ok, err, gone, requeued, full = (WaitJob(tmp_path, j, o) for j, o in (
        ("1_0", {"env_steps": 128}), ("1_1", RuntimeError("boom")), ("1_2", None), ("1_3", {"env_steps": 128}),
        ("1_4", None)))
    for job in (ok, err):
        job.paths.result_pickle.write_bytes(b"")
    full.paths.stderr.write_text("m3l: ...\nerror: cannot write /r/step_96.pt: No space left on device\n")
    calls = {"n": 0}

    def states(ids):
        calls["n"] += 1
        if calls["n"] == 1:
            return None  # squeue hiccup
        if calls["n"] == 3:
            requeued.paths.result_pickle.write_bytes(b"")  # the requeued job finishes later
        return {"1_3": "PENDING", "1_4": "FAILED"}

    monkeypatch.setattr(launch, "squeue_states", states)
    code = launch.wait_for(list(zip(cfgs, (ok, err, gone, requeued, full), strict=True)), poll_s=0.01,
                           grace_s=0.05)
    out = capsys.readouterr().err
    assert code == 1
    assert f"{cfgs[0].run_id}: finished at 128" in out and f"{cfgs[3].run_id}: finished at 128" in out
    assert f"{cfgs[1].run_id}: FAILED in job 1_1: RuntimeError: boom" in out
    assert f"{cfgs[2].run_id}: FAILED: job 1_2 ended (unknown to squeue)" in out
    # a job that ended on its one error line (TrainJob) leaves no result: that line is the outcome
    assert f"{cfgs[4].run_id}: FAILED: job 1_4 ended (FAILED) with error: cannot write /r/step_96.pt" in out
