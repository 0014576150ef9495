"""End to end: a smoke run writes logs and checkpoints; kills and reruns resume; specs bind dirs."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from conftest import TINY_MODEL

from m3l.envs.factory import make_env
from m3l.run import main as run_main
from m3l.runs.checkpoint import checkpoint_path, list_checkpoints, load_checkpoint, load_policy
from m3l.runs.train import ConfigMismatchError, TrainingInterrupted, train_run
from m3l.spec.load import parse_spec

HERE = Path(__file__).parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(HERE.parent)}


def write_spec(path: Path, **changes) -> Path:
    spec = {
        "experiment": "smoke", "tasks": ["fake"], "methods": ["m3l"], "seeds": [0],
        "train": {"n_envs": 2, "rollout": 64, "batch_size": 32, "n_epochs": 1, "total_steps": 512,
                  "checkpoint_every": 128, "torch_threads": 1},
        "model": TINY_MODEL, "env": {"max_episode_steps": 25},
    }
    for key, value in changes.items():
        spec[key] = {**spec[key], **value} if isinstance(value, dict) else value
    path.write_text(yaml.safe_dump(spec))
    return path


def read_log(run_dir: Path) -> list[dict]:
    with open(run_dir / "train_log.csv", newline="") as f:
        return list(csv.DictReader(f))


def insertion_available() -> bool:
    try:
        import gymnasium as gym

        import m3l.envs  # noqa: F401

        env = gym.make("m3l/Insertion-v0", pad_resolution=8)
        env.reset(seed=0)
        env.close()
        return True
    except Exception:  # noqa: BLE001 (any failure of a work-in-progress env means: skip)
        return False


@pytest.mark.skipif(not insertion_available(), reason="m3l/Insertion-v0 not importable yet")
def test_smoke_training_on_insertion(tmp_path):
    spec = parse_spec({
        "experiment": "smoke", "tasks": ["insertion"], "methods": ["m3l"], "seeds": [0],
        "train": {"n_envs": 2, "rollout": 256, "batch_size": 64, "n_epochs": 1, "total_steps": 2048,
                  "checkpoint_every": 1024, "torch_threads": 1},
        # the fast look: this checks the trainer's plumbing on the real env; the release's two
        # shadow passes would make its 2,048 frames minutes dearer on a CPU rasteriser
        "model": TINY_MODEL, "env": {"pad_resolution": 8, "kwargs": {"look": "fast"}},
    })
    cfg = spec.runs()[0]
    run_dir = cfg.run_dir(tmp_path)
    summary = train_run(cfg, run_dir, progress=False)
    assert summary["env_steps"] == 2048
    assert [p.name for p in list_checkpoints(run_dir)] == ["step_1024.pt", "step_2048.pt"]
    rows = read_log(run_dir)
    assert [int(r["env_steps"]) for r in rows] == list(range(256, 2049, 256))
    assert all(np.isfinite(float(r["rep_loss"])) and float(r["fps"]) > 0 for r in rows)
    assert yaml.safe_load((run_dir / "config.yaml").read_text())["config_hash"] == cfg.config_hash()
    # the evaluation API: policy + config from a checkpoint, acting on a make_env observation
    policy, loaded = load_policy(list_checkpoints(run_dir)[-1])
    assert loaded == cfg
    env = make_env("insertion", loaded, seed=5, condition="test")
    obs, _ = env.reset(seed=5)
    action, _ = policy.predict(obs, deterministic=True)
    assert action.shape == (3,)
    env.close()


def test_kill_and_rerun_resumes(tmp_path):
    spec = write_spec(tmp_path / "spec.yaml")
    root = tmp_path / "results"
    cmd = [sys.executable, str(HERE / "run_with_fakes.py"), str(spec), "--results-root", str(root), "--no-progress"]
    run_dir = root / "smoke" / "fake" / "m3l" / "seed0"
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while not list_checkpoints(run_dir) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert list_checkpoints(run_dir), proc.stderr.read().decode()[-2000:] if proc.poll() is not None else "timeout"
    assert proc.poll() is None, "the run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = max(int(r["env_steps"]) for r in read_log(run_dir))
    first_ckpt = load_checkpoint(list_checkpoints(run_dir)[-1])["num_timesteps"]
    assert not (run_dir / "done.json").exists()
    assert killed_at < 512

    out = subprocess.run(cmd, check=False, env=ENV, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    done = json.loads((run_dir / "done.json").read_text())
    assert done["env_steps"] == 512 and done["resumed_from"].endswith(f"step_{first_ckpt}.pt")
    steps = [int(r["env_steps"]) for r in read_log(run_dir)]
    assert steps == list(range(64, 513, 64))  # continues, no step logged twice, none lost
    assert [p.name for p in list_checkpoints(run_dir)] == ["step_128.pt", "step_256.pt", "step_384.pt", "step_512.pt"]
    final = load_checkpoint(list_checkpoints(run_dir)[-1])
    assert final["num_timesteps"] == 512 and final["n_updates"] == 8

    again = subprocess.run(cmd, check=False, env=ENV, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "done, skipped" in again.stderr


def test_resume_restores_learning_state(tmp_path):
    spec = parse_spec(yaml.safe_load(write_spec(tmp_path / "s.yaml", env={"vec_env": "dummy"},
                                                train={"total_steps": 128, "checkpoint_every": 64}).read_text()))
    cfg = spec.runs()[0]
    run_dir = cfg.run_dir(tmp_path)
    train_run(cfg, run_dir, progress=False)
    first, last = (load_checkpoint(p) for p in list_checkpoints(run_dir))
    assert first["num_timesteps"] == 64 and last["num_timesteps"] == 128
    # resuming from step 64 (as after a kill) reproduces the update from the stored state:
    # optimizer moments, VecNormalize statistics and RNGs come back, not fresh ones.
    os.remove(list_checkpoints(run_dir)[-1])
    os.remove(run_dir / "done.json")
    train_run(cfg, run_dir, progress=False)
    again = load_checkpoint(list_checkpoints(run_dir)[-1])
    assert again["num_timesteps"] == 128 and again["n_updates"] == last["n_updates"]
    assert again["vecnormalize"]["ret_rms"]["count"] > first["vecnormalize"]["ret_rms"]["count"]
    assert again["optimizers"]["policy"]["state"][0]["step"] == last["optimizers"]["policy"]["state"][0]["step"]


def test_corrupt_newest_checkpoint_falls_back(tmp_path):
    spec = parse_spec(yaml.safe_load(write_spec(tmp_path / "s.yaml", env={"vec_env": "dummy"},
                                                train={"total_steps": 192, "checkpoint_every": 64}).read_text()))
    cfg = spec.runs()[0]
    run_dir = cfg.run_dir(tmp_path)
    train_run(cfg, run_dir, progress=False)
    newest = list_checkpoints(run_dir)[-1]
    newest.write_bytes(newest.read_bytes()[:1000])  # truncated, as by a kill mid-write elsewhere
    os.remove(run_dir / "done.json")
    with pytest.warns(UserWarning, match="skipping invalid checkpoint"):
        summary = train_run(cfg, run_dir, progress=False)
    assert summary["resumed_from"].endswith("step_128.pt")
    assert load_checkpoint(newest)["num_timesteps"] == 192


def test_a_stop_request_checkpoints_the_step_reached_and_a_rerun_resumes_there(tmp_path):
    """What SLURM's time-limit signal asks for (m3l.runs.launch.TrainJob): stop at the next safe
    point with a checkpoint of that step, off the checkpoint_every grid, and no done.json."""
    spec = parse_spec(yaml.safe_load(write_spec(tmp_path / "s.yaml", env={"vec_env": "dummy"},
                                                train={"total_steps": 256, "checkpoint_every": 128}).read_text()))
    cfg = spec.runs()[0]
    run_dir = cfg.run_dir(tmp_path)
    polls = []

    def stop_at_once() -> bool:
        polls.append(True)
        return True

    with pytest.raises(TrainingInterrupted, match="stopped on request at 64 env steps"):
        train_run(cfg, run_dir, progress=False, stop=stop_at_once)
    assert len(polls) == 1 and not (run_dir / "done.json").exists()
    assert [p.name for p in list_checkpoints(run_dir)] == ["step_64.pt"]
    assert load_checkpoint(list_checkpoints(run_dir)[-1])["iteration"] == 1
    summary = train_run(cfg, run_dir, progress=False, stop=lambda: False)
    assert summary["resumed_from"].endswith("step_64.pt") and summary["env_steps"] == 256
    assert [p.name for p in list_checkpoints(run_dir)] == ["step_64.pt", "step_128.pt", "step_256.pt"]
    assert [int(r["env_steps"]) for r in read_log(run_dir)] == [64, 128, 192, 256]
    assert load_checkpoint(list_checkpoints(run_dir)[-1])["iteration"] == 4


def test_changed_config_is_refused(tmp_path, capsys):
    spec = write_spec(tmp_path / "spec.yaml", train={"total_steps": 64, "checkpoint_every": 64},
                      env={"vec_env": "dummy"})
    root = tmp_path / "r"
    assert run_main([str(spec), "--results-root", str(root), "--no-progress"]) == 0
    write_spec(spec, train={"total_steps": 64, "checkpoint_every": 64, "learning_rate": 3e-4},
               env={"vec_env": "dummy"})
    assert run_main([str(spec), "--results-root", str(root), "--no-progress"]) == 3
    assert "train.learning_rate" in capsys.readouterr().err
    cfg = parse_spec(yaml.safe_load(spec.read_text())).runs()[0]
    with pytest.raises(ConfigMismatchError, match="train.learning_rate"):
        train_run(cfg, cfg.run_dir(root))


def test_dry_run_and_run_selection(tmp_path, capsys):
    spec = write_spec(tmp_path / "spec.yaml", methods=["m3l", "end_to_end"], seeds=[0, 1])
    assert run_main([str(spec), "--dry-run", "--results-root", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 4 and lines[0].startswith("fake/m3l/seed0\t")
    assert lines[0].split("\t")[1] == str(tmp_path / "smoke" / "fake" / "m3l" / "seed0")
    assert run_main([str(spec), "--dry-run", "--run", "fake/end_to_end/seed1"]) == 0
    assert capsys.readouterr().out.count("\n") == 1
    assert run_main([str(spec), "--dry-run", "--run", "fake/x/seed9"]) == 2
    assert torch.get_num_threads() >= 1


def test_linear_lr_schedule_decays_with_env_steps(tmp_path):
    """train.lr_schedule: linear gives each update lr * (1 - env steps / total_steps), as sb3's
    LinearSchedule on progress remaining; the constant default keeps the release's behaviour."""
    spec_file = write_spec(tmp_path / "spec.yaml", train={"lr_schedule": "linear", "learning_rate": 1e-3})
    cfg = parse_spec(yaml.safe_load(spec_file.read_text())).runs()[0]
    train_run(cfg, tmp_path / "run", progress=False)
    for path in list_checkpoints(tmp_path / "run"):
        payload = load_checkpoint(path)
        used = payload["optimizers"]["policy"]["param_groups"][0]["lr"]
        expected = 1e-3 * (1 - payload["num_timesteps"] / cfg.train.total_steps)
        assert used == pytest.approx(expected), (path.name, used, expected)
    constant = parse_spec(yaml.safe_load(write_spec(tmp_path / "c.yaml").read_text())).runs()[0]
    assert constant.train.lr_schedule == "constant"


def test_a_longer_budget_trains_the_same_first_steps_with_the_constant_schedule(tmp_path):
    """A spec that only doubles ``total_steps`` (cpu_insertion_look_long.yaml) repeats the shorter
    run's first half exactly under the release's constant schedule, so its curve extends that
    run's; under the linear schedule the budget sets every update's step size, and it does not."""
    def weights_at(steps: int, total: int, schedule: str) -> dict:
        spec_file = write_spec(tmp_path / f"{schedule}{total}.yaml", env={"vec_env": "dummy"},
                               train={"total_steps": total, "checkpoint_every": steps, "lr_schedule": schedule})
        cfg = parse_spec(yaml.safe_load(spec_file.read_text())).runs()[0]
        train_run(cfg, tmp_path / f"{schedule}{total}", progress=False)
        return load_checkpoint(checkpoint_path(tmp_path / f"{schedule}{total}", steps))["policy"]

    def same(a: dict, b: dict) -> bool:
        return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    assert same(weights_at(128, 128, "constant"), weights_at(128, 256, "constant"))
    assert not same(weights_at(128, 128, "linear"), weights_at(128, 256, "linear"))


def test_unknown_lr_schedule_names_the_field(tmp_path):
    from m3l.spec.schema import SpecError

    with pytest.raises(SpecError, match="train.lr_schedule"):
        parse_spec(yaml.safe_load(write_spec(tmp_path / "s.yaml", train={"lr_schedule": "cosine"}).read_text()))


def test_a_new_config_field_with_its_default_does_not_orphan_a_run(tmp_path):
    """Runs written before a field existed (here: train.lr_schedule) resume and are not refused."""
    spec_file = write_spec(tmp_path / "spec.yaml", train={"total_steps": 256})
    cfg = parse_spec(yaml.safe_load(spec_file.read_text())).runs()[0]
    run_dir = tmp_path / "run"
    train_run(cfg, run_dir, progress=False)
    config = yaml.safe_load((run_dir / "config.yaml").read_text())
    del config["train"]["lr_schedule"]  # what a run from before the field looks like
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config))
    longer = parse_spec(yaml.safe_load(write_spec(tmp_path / "s2.yaml").read_text())).runs()[0]
    with pytest.raises(ConfigMismatchError, match="train.total_steps"):
        train_run(longer, run_dir, progress=False)  # a real difference is still refused
    train_run(cfg, run_dir, progress=False)  # the same run, resumed: accepted


def test_a_device_that_is_not_here_is_refused_before_anything_is_made(tmp_path, monkeypatch):
    """train.device: cuda without CUDA used to train on the CPU and record ``device: cuda``."""
    spec = write_spec(tmp_path / "spec.yaml", train={"device": "cuda"}, env={"vec_env": "dummy"})
    root = tmp_path / "results"
    cmd = [sys.executable, str(HERE / "run_with_fakes.py"), str(spec), "--results-root", str(root), "--no-progress"]
    out = subprocess.run(cmd, env={**ENV, "CUDA_VISIBLE_DEVICES": ""}, capture_output=True, text=True,
                         timeout=120, check=False)
    assert out.returncode == 2, out.stderr[-2000:]
    assert "train.device is 'cuda'" in out.stderr and "train.device: cpu (or auto)" in out.stderr
    assert "Traceback" not in out.stderr
    assert not root.exists()

    from m3l.runs.device import DeviceError

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    cfg = parse_spec(yaml.safe_load(spec.read_text())).runs()[0]
    with pytest.raises(DeviceError, match="train.device"):
        train_run(cfg, cfg.run_dir(root), progress=False)
    assert not root.exists()


def test_the_device_used_is_announced_and_recorded_outside_the_config(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    spec = write_spec(tmp_path / "s.yaml", env={"vec_env": "dummy"}, train={"total_steps": 128, "checkpoint_every": 64})
    cfg = parse_spec(yaml.safe_load(spec.read_text())).runs()[0]
    run_dir = cfg.run_dir(tmp_path)
    train_run(cfg, run_dir, progress=False)
    err = capsys.readouterr().err
    assert (f"fake/m3l/seed0: training on cpu [train.device: auto, no CUDA device visible]; "
            f"torch {torch.__version__} (") in err
    assert "1 CPU thread, precision fp32" in err
    config = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert config["train"]["device"] == "auto" and config["config_hash"] == cfg.config_hash()
    (used,) = config["devices_used"]
    assert used == {"from_step": 0, "device": "cpu", "name": None, "requested": "auto", "torch": torch.__version__,
                    "cuda_build": torch.version.cuda, "threads": 1, "precision": "fp32"}

    # resumed on the same device: nothing new; resumed on another one: a second entry, same run
    os.remove(list_checkpoints(run_dir)[-1])
    os.remove(run_dir / "done.json")
    train_run(cfg, run_dir, progress=False)
    assert len(yaml.safe_load((run_dir / "config.yaml").read_text())["devices_used"]) == 1
    config["devices_used"][0]["name"] = "elsewhere"
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    os.remove(list_checkpoints(run_dir)[-1])
    os.remove(run_dir / "done.json")
    assert train_run(cfg, run_dir, progress=False)["resumed_from"].endswith("step_64.pt")
    devices = yaml.safe_load((run_dir / "config.yaml").read_text())["devices_used"]
    assert [d["from_step"] for d in devices] == [0, 64] and devices[1]["name"] is None


def test_a_line_per_rollout_and_a_resume_line_without_a_progress_bar(tmp_path, capsys):
    spec = write_spec(tmp_path / "s.yaml", env={"vec_env": "dummy"}, train={"total_steps": 128, "checkpoint_every": 64})
    cfg = parse_spec(yaml.safe_load(spec.read_text())).runs()[0]
    run_dir = cfg.run_dir(tmp_path)
    train_run(cfg, run_dir, progress=False)
    line = (r"^fake/m3l/seed0 step {step}/128 \({pct}%\): \d+\.\d env steps/s, return (n/a|-?[\d.e+-]+), "
            r"success (n/a|[01]\.\d\d) \(\d+ of \d+ episodes so far\), ETA \d+:\d\d:\d\d$")
    lines = capsys.readouterr().err.splitlines()
    first, second = (x for x in lines if x.startswith("fake/m3l/seed0 step "))
    assert re.match(line.format(step=64, pct=50), first), first
    assert re.match(line.format(step=128, pct=100), second), second
    assert not any("resuming" in x for x in lines)

    os.remove(list_checkpoints(run_dir)[-1])
    os.remove(run_dir / "done.json")
    train_run(cfg, run_dir, progress=False)
    lines = capsys.readouterr().err.splitlines()
    assert any(x.startswith("fake/m3l/seed0: resuming from step 64 (") for x in lines)
    assert [bool(re.match(line.format(step=128, pct=100), x)) for x in lines].count(True) == 1


def test_the_progress_bar_moves_during_a_rollout(tmp_path, monkeypatch):
    """The bar follows env steps, not rollouts: one 64-step rollout shows 2, 4, ... on the way."""
    import m3l.runs.train

    seen = []

    class Recording(m3l.runs.train.tqdm):
        def update(self, n=1):
            out = super().update(n)
            seen.append(self.n)
            return out

    monkeypatch.setattr(m3l.runs.train, "tqdm", Recording)
    spec = write_spec(tmp_path / "s.yaml", env={"vec_env": "dummy"}, train={"total_steps": 64, "checkpoint_every": 64})
    cfg = parse_spec(yaml.safe_load(spec.read_text())).runs()[0]
    train_run(cfg, cfg.run_dir(tmp_path), progress=True)
    assert 0 < min(seen) < 64 and seen[-1] == 64
    assert sorted(set(seen)) == list(range(2, 65, 2))  # n_envs=2: every vector step


def _descendants(pid: int) -> list[int]:
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(stat.parent.name)] = int(fields[1])
    found, frontier = [], [pid]
    while frontier:
        children = [c for c, p in parents.items() if p in frontier]
        found += children
        frontier = children
    return found


def _sigint_blocked_or_ignored(pid: int) -> bool:
    status = dict(line.split(":\t", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                  if ":\t" in line)
    return bool((int(status["SigBlk"], 16) | int(status["SigIgn"], 16)) & (1 << (signal.SIGINT - 1)))


def test_ctrl_c_says_where_a_rerun_resumes_and_leaves_nothing_half_written(tmp_path):
    """A terminal's Ctrl-C (SIGINT to the whole process group, env workers included)."""
    spec = write_spec(tmp_path / "spec.yaml", train={"total_steps": 1024})
    root = tmp_path / "results"
    cmd = [sys.executable, str(HERE / "run_with_fakes.py"), str(spec), "--results-root", str(root)]
    run_dir = root / "smoke" / "fake" / "m3l" / "seed0"
    # A terminal's process takes SIGINT; a test run from a background job (`cmd &` in a script)
    # inherits it ignored, and Python then never raises KeyboardInterrupt: give the child the default.
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 60
    if Path("/proc/self/status").exists():  # Linux: only the trainer may take the Ctrl-C
        # checked while the first rollouts run, so that the Ctrl-C below can follow the first
        # checkpoint at once (a /proc scan takes seconds on a loaded machine; the run would end)
        while len(helpers := _descendants(proc.pid)) < 3 and time.time() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert len(helpers) >= 2  # the env workers (and multiprocessing's forkserver and resource tracker)
        assert all(_sigint_blocked_or_ignored(pid) for pid in helpers), helpers
    while not list_checkpoints(run_dir) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None and list_checkpoints(run_dir), "no checkpoint, or finished before the Ctrl-C"
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-3000:]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    found = re.search(r"fake/m3l/seed0: interrupted at step ([\d,]+); rerun the same command to resume from "
                      r"step ([\d,]+)$", err, re.MULTILINE)
    assert found, err[-3000:]
    step, resume = (int(g.replace(",", "")) for g in found.groups())
    assert resume == load_checkpoint(list_checkpoints(run_dir)[-1])["num_timesteps"] and resume <= step < 1024
    assert not [p.name for p in run_dir.rglob("*") if ".tmp." in p.name]
    assert not (run_dir / "done.json").exists()

    out = subprocess.run([*cmd, "--no-progress"], env=ENV, capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"resuming from step {resume:,} (" in out.stderr
    assert [int(r["env_steps"]) for r in read_log(run_dir)] == list(range(64, 1025, 64))
