"""One training run: build env and learner from a RunConfig, resume if possible, log, checkpoint.

The loop is sb3's ``learn()`` unrolled (``_setup_learn``, then collect_rollouts / train) so that
checkpoints land between a ``train()`` and the next rollout: the only moment at which the rollout
buffer is empty and the whole learning state is the model, its optimizers, VecNormalize and the
RNGs. Env simulator states are not saved; a resumed run starts fresh episodes from env seeds
derived from (seed, step), so it continues the same experiment but is not bit-identical to an
uninterrupted one.
"""

from __future__ import annotations

import contextlib
import csv
import datetime
import json
import math
import os
import random
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable
from multiprocessing import resource_tracker
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import SubprocVecEnv, VecEnvWrapper, VecNormalize
from tqdm.auto import tqdm

from m3l.algo import PPOMAE, CompactDictRolloutBuffer
from m3l.atomic import atomic_write_json, atomic_write_text
from m3l.runs.checkpoint import (  # build_policy, policy_kwargs: importable from here as before
    build_policy,  # noqa: F401
    checkpoint_path,
    latest_valid_checkpoint,
    policy_kwargs,
    save_checkpoint,
)
from m3l.spec.schema import resolve_stored
from m3l.runs.device import describe_device, resolve_device, startup_line
from m3l.envs.factory import make_vec_env
from m3l.methods import get_method
from m3l.models.policy import M3LPolicy
from m3l.spec.load import diff_configs
from m3l.spec.schema import LoggingConfig, RunConfig
from m3l.runs.tracking import log_iteration, make_logger

LOG_COLUMNS = [
    "env_steps", "iteration", "episode_return", "episode_length", "success_rate", "rep_loss",
    "rec_image", "rec_tactile", "pg_loss", "value_loss", "entropy_loss", "approx_kl", "clip_fraction",
    "explained_variance", "std", "fps", "rollout_fps", "update_seconds", "wall_time",
]


class TrainingInterrupted(RuntimeError):
    """``stop()`` asked to stop (SLURM's time-limit signal): a checkpoint of this step was saved."""


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C during a run, with what a rerun needs to know: the step reached and the step a rerun
    resumes from (the newest valid checkpoint, 0 without one). Nothing half-written is left:
    every file is written atomically, and the steps after the checkpoint are simply redone."""

    def __init__(self, run_id: str, step: int, resume_step: int) -> None:
        super().__init__(f"{run_id}: interrupted at step {step:,}; rerun the same command to resume "
                         f"from step {resume_step:,}")
        self.run_id, self.step, self.resume_step = run_id, step, resume_step


class ConfigMismatchError(RuntimeError):
    """A run directory exists for a different resolved config; resuming would mix experiments."""


def derived_seed(seed: int, *purpose: int) -> int:
    """Independent 32-bit seeds per component (buffer shuffling, masks, env resets after resume)."""
    return int(np.random.SeedSequence([seed, *purpose]).generate_state(1)[0])


def precision(cfg: RunConfig) -> str:
    return "bf16 autocast (fp32 weights)" if cfg.train.amp == "bf16" else "fp32"


def learning_rate_schedule(t: Any) -> float | Schedule:
    """A constant (the release) or a linear decay to 0 over ``total_steps``.

    sb3 evaluates it on progress remaining, 1 - env steps / total_steps, which train_run keeps
    counting across a resume, so a resumed run continues the same decay.
    """
    return t.learning_rate if t.lr_schedule == "constant" else LinearSchedule(t.learning_rate, 0.0, 1.0)


def build_model(cfg: RunConfig, env: Any, device: th.device | None = None) -> PPOMAE:
    """The learner; ``device`` defaults to ``train.device`` checked by :func:`m3l.runs.device.resolve_device`
    (sb3 alone would put a model meant for a missing GPU on the CPU without a word)."""
    t, method = cfg.train, get_method(cfg.method)
    device = device if device is not None else resolve_device(t.device, "train.device")
    return PPOMAE(
        M3LPolicy, env,
        learning_rate=learning_rate_schedule(t), n_steps=t.rollout // t.n_envs, batch_size=t.batch_size,
        n_epochs=t.n_epochs, gamma=t.gamma, gae_lambda=t.gae_lambda, clip_range=t.clip_range,
        ent_coef=t.ent_coef, vf_coef=t.vf_coef, max_grad_norm=t.max_grad_norm, target_kl=t.target_kl,
        policy_kwargs=policy_kwargs(cfg), seed=cfg.seed, device=device, verbose=0,
        rollout_buffer_class=CompactDictRolloutBuffer,
        rollout_buffer_kwargs={"tactile_dtype": t.tactile_dtype, "seed": derived_seed(cfg.seed, 1)},
        reconstruction=method.reconstruction, update=t.update, rep_steps=t.rep_steps,
        micro_batch=t.micro_batch, attention=method.attention, mae_seed=derived_seed(cfg.seed, 2),
        amp_dtype=th.bfloat16 if t.amp == "bf16" else None,
    )


@contextlib.contextmanager
def _sigint_blocked() -> Any:
    """SIGINT blocked in this thread while env workers start, so that they inherit the mask
    (fork, forkserver and spawn alike) and never see a Ctrl-C.

    A terminal's Ctrl-C reaches the whole process group; workers that took it would each die or
    print a traceback, and the trainer's close would then wait on dead pipes. Blocked rather than
    ignored: a Ctrl-C in the meantime stays pending and interrupts the trainer once unblocked.
    multiprocessing's resource tracker is started first because starting it unblocks SIGINT in
    the calling thread, which would hand an unmasked forkserver (and its workers) the signal.
    """
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    resource_tracker.ensure_running()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def make_training_env(cfg: RunConfig) -> VecNormalize:
    """Parallel envs + reward normalisation exactly as the release (norm_obs False)."""
    with _sigint_blocked():
        venv = make_vec_env(cfg.task, cfg, cfg.seed, "train", cfg.train.n_envs)
    return VecNormalize(venv, norm_obs=False, norm_reward=cfg.train.normalize_reward, gamma=cfg.train.gamma)


# --- run directory --------------------------------------------------------------------------------

# Top-level keys of config.yaml that describe the run rather than define it: they are left out of
# the comparison with the spec (and of the hash), so recording them never orphans a run directory.
RECORD_KEYS = ("config_hash", "devices_used")


def stored_config_differences(cfg: RunConfig, run_dir: str | Path) -> list[str]:
    """Fields where ``run_dir``'s config.yaml differs from ``cfg`` (stored config read through
    today's schema, the trainer's records left out). The one comparison behind every refusal:
    training, evaluation, dry-run and aggregation. Read-only, so that a dry run or a report never
    touches a directory a trainer may be using; a directory without config.yaml is unbound."""
    config_file = Path(run_dir) / "config.yaml"
    if not config_file.is_file():
        return []
    stored = yaml.safe_load(config_file.read_text()) or {}
    for key in RECORD_KEYS:  # what the trainer records about a run, not what defines it
        stored.pop(key, None)
    return diff_configs(resolve_stored(stored), cfg.to_dict())


def prepare_run_dir(cfg: RunConfig, run_dir: str | Path) -> Path:
    """Bind ``run_dir`` to ``cfg``: write config.yaml on first use, refuse a different config later."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    config_file = run_dir / "config.yaml"
    current = {**cfg.to_dict(), "config_hash": cfg.config_hash()}
    if config_file.exists():
        differing = stored_config_differences(cfg, run_dir)
        if differing:
            raise ConfigMismatchError(
                f"{run_dir} was created from a different config; differing fields: {', '.join(differing)}. "
                "Use another experiment name or results root, or delete the directory."
            )
    else:
        atomic_write_text(config_file, yaml.safe_dump(current, sort_keys=False))
    for stale in (run_dir / "checkpoints").glob(".*.tmp.*") if (run_dir / "checkpoints").is_dir() else []:
        stale.unlink(missing_ok=True)  # left by a kill during a checkpoint write
    return run_dir


def record_device(run_dir: str | Path, info: dict[str, Any], step: int) -> None:
    """Note in config.yaml's ``devices_used`` the device this session trains on from ``step``.

    ``train.device`` says what was asked for and is part of the config; this says what ran, and a
    run resumed elsewhere (another node, another torch) gets a new entry rather than a silent edit.
    """
    config_file = Path(run_dir) / "config.yaml"
    stored = yaml.safe_load(config_file.read_text()) or {}
    used = list(stored.get("devices_used") or [])
    if used and {k: v for k, v in used[-1].items() if k != "from_step"} == info:
        return
    stored["devices_used"] = [*used, {"from_step": int(step), **info}]
    atomic_write_text(config_file, yaml.safe_dump(stored, sort_keys=False))


def is_done(run_dir: str | Path) -> bool:
    return (Path(run_dir) / "done.json").exists()


def _truncate_log(path: Path, max_step: int) -> None:
    """Drop log rows written after the checkpoint being resumed: those steps are redone."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if int(r["env_steps"]) <= max_step]
    lines = [",".join(LOG_COLUMNS)] + [",".join(r.get(c, "") for c in LOG_COLUMNS) for r in rows]
    atomic_write_text(path, "\n".join(lines) + "\n")


# --- state capture / restore ------------------------------------------------------------------------

def _capture(model: PPOMAE, env: VecNormalize, cfg: RunConfig, iteration: int) -> dict[str, Any]:
    rng = {
        "python": random.getstate(), "numpy": np.random.get_state(), "torch": th.get_rng_state(),
        "mae": model.mae_generator.get_state(), "buffer": model.rollout_buffer.rng.bit_generator.state,
    }
    if th.cuda.is_available():
        rng["cuda"] = th.cuda.get_rng_state_all()
    return {
        "config": cfg.to_dict(), "config_hash": cfg.config_hash(), "num_timesteps": int(model.num_timesteps),
        "n_updates": int(model._n_updates), "iteration": iteration, "episode_num": int(model._episode_num),
        "policy": model.policy.state_dict(),
        "optimizers": {
            "policy": model.policy.optimizer.state_dict(),
            "mae": model.mae_optimizer.state_dict() if model.mae_optimizer is not None else None,
        },
        "vecnormalize": {"ret_rms": vars(env.ret_rms).copy(), "obs_rms": env.__dict__.get("obs_rms"),
                         "training": env.training},
        "rng": rng,
        "spaces": {"observation": model.observation_space, "action": model.action_space},
        "saved_at": datetime.datetime.now(datetime.UTC).isoformat(),
    }


def _restore(model: PPOMAE, env: VecNormalize, payload: dict[str, Any]) -> int:
    model.policy.load_state_dict(payload["policy"])
    model.policy.optimizer.load_state_dict(payload["optimizers"]["policy"])
    if model.mae_optimizer is not None:
        model.mae_optimizer.load_state_dict(payload["optimizers"]["mae"])
    vars(env.ret_rms).update(payload["vecnormalize"]["ret_rms"])
    if payload["vecnormalize"]["obs_rms"] is not None:
        env.obs_rms = payload["vecnormalize"]["obs_rms"]
    model.num_timesteps = payload["num_timesteps"]
    model._n_updates = payload["n_updates"]
    model._episode_num = payload["episode_num"]
    rng = payload["rng"]
    random.setstate(rng["python"])
    np.random.set_state(rng["numpy"])
    th.set_rng_state(rng["torch"])
    if "cuda" in rng and th.cuda.is_available():
        th.cuda.set_rng_state_all(rng["cuda"])
    model.mae_generator.set_state(rng["mae"])
    model.rollout_buffer.rng.bit_generator.state = rng["buffer"]
    return payload["iteration"]


# --- the run ----------------------------------------------------------------------------------------

def resume_step(run_dir: str | Path, cfg: RunConfig) -> int:
    """The step a rerun of ``cfg`` in ``run_dir`` resumes from: its newest valid checkpoint's, or 0."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # skipped files are reported when the rerun resumes
        found = latest_valid_checkpoint(run_dir, cfg.config_hash())
    return int(found[1]["num_timesteps"]) if found else 0


def _close_env(env: VecNormalize, interrupted: bool) -> None:
    """Close the envs; after a Ctrl-C, end the workers instead of asking them to close: a step
    may be half received, and SubprocVecEnv.close would wait for replies that never come."""
    base = env
    while isinstance(base, VecEnvWrapper):
        base = base.venv
    if not (interrupted and isinstance(base, SubprocVecEnv)):
        env.close()
        return
    for process in base.processes:
        process.terminate()
    for process in base.processes:
        process.join(timeout=10)
    for remote in base.remotes:
        remote.close()
    base.closed = True


def _mean(values: Any) -> float:
    values = list(values)
    return float(np.mean(values)) if values else math.nan


def _say(line: str) -> None:
    """A line on stderr that does not tear a progress bar (tqdm clears and redraws around it)."""
    tqdm.write(line, file=sys.stderr)
    sys.stderr.flush()


class _StepProgress(BaseCallback):
    """Moves the bar at every env step: with the paper's 32,768-step rollouts a bar updated per
    rollout stands still for many minutes, which looks like a hang."""

    def __init__(self, bar: tqdm) -> None:
        super().__init__()
        self.bar = bar

    def _on_step(self) -> bool:
        self.bar.update(self.num_timesteps - self.bar.n)
        return True


def _progress_line(cfg: RunConfig, steps: int, row: dict[str, Any], rate: float) -> str:
    """One line per rollout on stderr, progress bar or not: under Snakemake (--no-progress) it is
    all that train.log shows of a run that takes hours."""
    total = cfg.train.total_steps
    eta = datetime.timedelta(seconds=round((total - steps) / rate)) if rate > 0 else "?"

    def fmt(value: float, spec: str) -> str:
        return "n/a" if math.isnan(value) else format(value, spec)

    return (f"{cfg.run_id} step {steps:,}/{total:,} ({100 * steps / total:.0f}%): {row['fps']:.1f} env steps/s, "
            f"return {fmt(row['episode_return'], '.3g')}, success {fmt(row['success_rate'], '.2f')}, ETA {eta}")


def train_run(cfg: RunConfig, run_dir: str | Path, progress: bool = True,
              stop: Callable[[], bool] | None = None,
              logging: LoggingConfig | None = None) -> dict[str, Any]:
    """Train (or resume, or skip if finished) one run into ``run_dir``; returns done.json's content.

    ``stop`` is polled after every update (the only point where the learning state is complete):
    when it returns True the run checkpoints there and raises :class:`TrainingInterrupted`, so a
    job that SLURM is about to end loses no finished iteration (m3l.runs.launch.TrainJob uses it).
    ``logging`` (the spec's ``logging:`` block) picks the curve sinks besides train_log.csv
    (:mod:`m3l.runs.tracking`: TensorBoard by default, W&B on request); it never changes training.
    A Ctrl-C raises :class:`RunInterrupted` (a KeyboardInterrupt) that says where a rerun resumes.
    """
    device = resolve_device(cfg.train.device, "train.device")  # before anything is created
    run_dir = prepare_run_dir(cfg, run_dir)
    if is_done(run_dir):
        return json.loads((run_dir / "done.json").read_text())
    if cfg.train.torch_threads:
        th.set_num_threads(cfg.train.torch_threads)
    device_info = describe_device(device, cfg.train.device, precision(cfg))
    _say(startup_line(f"{cfg.run_id}: training", device_info, "train.device"))

    env = make_training_env(cfg)
    logger = bar = model = None
    interrupted = False
    try:
        model = build_model(cfg, env, device)
        iteration, resumed_from = 0, None
        found = latest_valid_checkpoint(run_dir, cfg.config_hash())
        if found is not None:
            resumed_from, payload = found
            iteration = _restore(model, env, payload)
            _say(f"{cfg.run_id}: resuming from step {model.num_timesteps:,} ({resumed_from})")
        record_device(run_dir, device_info, model.num_timesteps)
        logger = make_logger(cfg, run_dir, logging, model.num_timesteps if found else None)
        model.set_logger(logger)
        # Env i resets with base + i; the base is derived rather than the bare seed so that run
        # seeds never share env streams (seed 0's env 1 == seed 1's env 0 with seed + rank), and
        # it moves with the step so that a resumed run does not replay its first episodes.
        env.seed(derived_seed(cfg.seed, 3, model.num_timesteps))
        log_path = run_dir / "train_log.csv"
        _truncate_log(log_path, model.num_timesteps if found else -1)

        total = cfg.train.total_steps
        bar = tqdm(total=total, initial=model.num_timesteps, desc=cfg.run_id, unit="step",
                   disable=not progress, dynamic_ncols=True)
        _, callback = model._setup_learn(total - model.num_timesteps, _StepProgress(bar), reset_num_timesteps=False)
        callback.on_training_start(locals(), globals())
        last_ckpt = first_step = model.num_timesteps
        every = cfg.train.checkpoint_every
        new_log = not log_path.exists()
        start = time.time()
        with open(log_path, "a", newline="") as log_file:
            writer = csv.DictWriter(log_file, LOG_COLUMNS)
            if new_log:
                writer.writeheader()
            while model.num_timesteps < total:
                before, t0 = model.num_timesteps, time.time()
                if not model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps):
                    break
                t1 = time.time()
                model._update_current_progress_remaining(model.num_timesteps, total)
                model.train()
                t2 = time.time()
                iteration += 1
                steps = model.num_timesteps - before
                s = model.train_stats
                row = {
                    "env_steps": model.num_timesteps, "iteration": iteration,
                    "episode_return": _mean(ep["r"] for ep in model.ep_info_buffer),
                    "episode_length": _mean(ep["l"] for ep in model.ep_info_buffer),
                    "success_rate": _mean(model.ep_success_buffer),
                    **{k: s.get(k, math.nan) for k in LOG_COLUMNS[5:15]},
                    "fps": steps / (t2 - t0), "rollout_fps": steps / (t1 - t0), "update_seconds": t2 - t1,
                    "wall_time": time.time() - start,
                }
                writer.writerow(row)
                log_file.flush()
                os.fsync(log_file.fileno())
                log_iteration(logger, row, model.num_timesteps)
                finished = model.num_timesteps >= total
                if model.num_timesteps // every > last_ckpt // every or finished:
                    save_checkpoint(checkpoint_path(run_dir, model.num_timesteps), _capture(model, env, cfg, iteration))
                    last_ckpt = model.num_timesteps
                bar.update(model.num_timesteps - bar.n)
                _say(_progress_line(cfg, model.num_timesteps, row,
                                    (model.num_timesteps - first_step) / max(time.time() - start, 1e-9)))
                if stop is not None and not finished and stop():
                    if last_ckpt != model.num_timesteps:
                        save_checkpoint(checkpoint_path(run_dir, model.num_timesteps),
                                        _capture(model, env, cfg, iteration))
                        last_ckpt = model.num_timesteps
                    bar.close()
                    raise TrainingInterrupted(f"{cfg.run_id}: stopped on request at {model.num_timesteps} "
                                              "env steps, checkpoint saved")
                bar.set_postfix(ret=f"{_mean(ep['r'] for ep in model.ep_info_buffer):.3g}",
                                fps=f"{steps / (t2 - t0):.1f}")
        bar.close()
        callback.on_training_end()
        summary = {
            "run_id": cfg.run_id, "env_steps": int(model.num_timesteps), "config_hash": cfg.config_hash(),
            "checkpoint": str(checkpoint_path(run_dir, model.num_timesteps).relative_to(run_dir)),
            "resumed_from": str(resumed_from) if resumed_from else None,
            "finished_at": datetime.datetime.now(datetime.UTC).isoformat(),
        }
        atomic_write_json(run_dir / "done.json", summary)
        return summary
    except KeyboardInterrupt:
        interrupted = True
        if bar is not None:
            bar.close()
        resume = resume_step(run_dir, cfg)
        step = int(model.num_timesteps) if model is not None else resume
        raise RunInterrupted(cfg.run_id, max(step, resume), resume) from None
    finally:
        if logger is not None:
            logger.close()
        _close_env(env, interrupted)
