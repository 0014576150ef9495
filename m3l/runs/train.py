"""One training run: build env and learner from a RunConfig, resume if possible, log, checkpoint.

The loop is sb3's ``learn()`` unrolled (``_setup_learn``, then collect_rollouts / train) so that
checkpoints land between a ``train()`` and the next rollout: the only moment at which the rollout
buffer is empty and the whole learning state is the model, its optimizers, VecNormalize and the
RNGs, plus each env's half-finished episode, which a resume replays (:mod:`m3l.runs.resume`), so
that a resumed run is the uninterrupted one (docs/reliability.md#exact-resume says what differs).

:func:`train_run` reads as its phases: resume (:func:`_resume`), then per iteration collect,
update, log (train_log.csv, fsynced row by row, and the tracking sinks), checkpoint
(:class:`_Checkpoints`, the one save path), report (:mod:`m3l.runs.progress`) and stop; done.json
is written last. What a checkpoint holds is :func:`m3l.runs.checkpoint.capture`'s.
"""

from __future__ import annotations

import datetime
import math
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import VecNormalize
from tqdm.auto import tqdm

from m3l.algo import PPOMAE, CompactDictRolloutBuffer
from m3l.atomic import atomic_write_json, atomic_write_text
from m3l.files import read_json, read_yaml
from m3l.methods import get_method
from m3l.models.policy import M3LPolicy
from m3l.runs import trainlog
from m3l.runs.checkpoint import (
    capture,
    latest_valid_checkpoint,
    policy_kwargs,
    restore,
    save_checkpoint,
)
from m3l.runs.device import describe_device, resolve_device, startup_line
from m3l.runs.episodes import EpisodeTally
from m3l.runs.progress import StepProgress, report, say
from m3l.runs.resume import capture_envs, make_recording_vec_env, restore_envs
from m3l.runs.rundir import RunDir
from m3l.runs.tracking import log_iteration, make_logger
from m3l.runs.workers import close_envs, sigint_blocked
from m3l.spec.load import diff_configs
from m3l.spec.schema import LoggingConfig, RunConfig, resolve_stored

# train_log.csv's columns, by group; their order is the file's (old logs are read by it)
PROGRESS_COLUMNS = ["env_steps", "iteration"]
# return, length and success rate over sb3's last 100 episodes; episodes and successes: this
# rollout's own counts (m3l.runs.episodes), which sum to the run's totals
EPISODE_COLUMNS = ["episode_return", "episode_length", "success_rate", "episodes", "successes"]
UPDATE_COLUMNS = ["rep_loss", "rec_image", "rec_tactile", "pg_loss", "value_loss", "entropy_loss",
                  "approx_kl", "clip_fraction", "explained_variance", "std",
                  "feature_spread"]  # PPOMAE.train_stats' keys
SPEED_COLUMNS = ["fps", "rollout_fps", "update_seconds", "wall_time"]
LOG_COLUMNS = [*PROGRESS_COLUMNS, *EPISODE_COLUMNS, *UPDATE_COLUMNS, *SPEED_COLUMNS]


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
        micro_batch=t.micro_batch, mae_seed=derived_seed(cfg.seed, 2),
        amp_dtype=th.bfloat16 if t.amp == "bf16" else None, update_threads=t.update_threads,
    )


def make_training_env(cfg: RunConfig) -> VecNormalize:
    """Parallel envs + reward normalisation exactly as the release (norm_obs False)."""
    with sigint_blocked():
        venv = make_recording_vec_env(cfg.task, cfg, cfg.seed, cfg.train.n_envs)
    return VecNormalize(venv, norm_obs=False, norm_reward=cfg.train.normalize_reward, gamma=cfg.train.gamma)


# --- run directory --------------------------------------------------------------------------------

# Top-level keys of config.yaml that describe the run rather than define it: they are left out of
# the comparison with the spec (and of the hash), so recording them never orphans a run directory.
RECORD_KEYS = ("config_hash", "devices_used")


def stored_config_differences(cfg: RunConfig, run_dir: str | os.PathLike[str]) -> list[str]:
    """Fields where ``run_dir``'s config.yaml differs from ``cfg`` (stored config read through
    today's schema, the trainer's records left out). The one comparison behind every refusal:
    training, evaluation, dry-run and aggregation. Read-only, so that a dry run or a report never
    touches a directory a trainer may be using; a directory without config.yaml is unbound."""
    config_file = RunDir(run_dir).config
    if not config_file.is_file():
        return []
    stored = read_yaml(config_file, CONFIG_FIX)
    for key in RECORD_KEYS:  # what the trainer records about a run, not what defines it
        stored.pop(key, None)
    return diff_configs(resolve_stored(stored), cfg.to_dict())


def prepare_run_dir(cfg: RunConfig, run_dir: str | os.PathLike[str]) -> Path:
    """Bind ``run_dir`` to ``cfg``: write config.yaml on first use, refuse a different config later."""
    run = RunDir(run_dir)
    run_dir = run.path
    run_dir.mkdir(parents=True, exist_ok=True)
    if run.config.exists():
        differing = stored_config_differences(cfg, run_dir)
        if differing:
            raise ConfigMismatchError(
                f"{run_dir} was created from a different config; differing fields: {', '.join(differing)}. "
                "Use another experiment name or results root, or delete the directory."
            )
    else:
        bound = {**cfg.to_dict(), "config_hash": cfg.config_hash()}
        atomic_write_text(run.config, yaml.safe_dump(bound, sort_keys=False))
    for stale in run.partial_writes():
        stale.unlink(missing_ok=True)  # left by a kill during a checkpoint write
    return run_dir


def record_device(run_dir: str | os.PathLike[str], info: dict[str, Any], step: int) -> None:
    """Note in config.yaml's ``devices_used`` the device this session trains on from ``step``.

    ``train.device`` says what was asked for and is part of the config; this says what ran, and a
    run resumed elsewhere (another node, another torch) gets a new entry rather than a silent edit.
    """
    config_file = RunDir(run_dir).config
    stored = read_yaml(config_file, CONFIG_FIX)
    used = list(stored.get("devices_used") or [])
    if used and {k: v for k, v in used[-1].items() if k != "from_step"} == info:
        return
    stored["devices_used"] = [*used, {"from_step": int(step), **info}]
    atomic_write_text(config_file, yaml.safe_dump(stored, sort_keys=False))


CONFIG_FIX = ("the trainer writes it once, whole; delete it to bind the directory to the spec's config "
              "again (checkpoints of any other config are skipped on resume)")
DONE_FIX = "delete it and rerun: training resumes from the newest checkpoint and writes it again"


# --- resumption -------------------------------------------------------------------------------------

def resume_step(run_dir: str | os.PathLike[str], cfg: RunConfig) -> int:
    """The step a rerun of ``cfg`` in ``run_dir`` resumes from: its newest valid checkpoint's, or 0."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # skipped files are reported when the rerun resumes
        found = latest_valid_checkpoint(run_dir, cfg.config_hash())
    return int(found[1]["num_timesteps"]) if found else 0


def _mean(values: Any) -> float:
    values = list(values)
    return float(np.mean(values)) if values else math.nan


# --- the phases of one iteration: collect, update, log, checkpoint, report, stop --------------------

def _resume(cfg: RunConfig, run_dir: RunDir, model: PPOMAE,
            env: VecNormalize) -> tuple[int, Path | None, dict[str, Any] | None]:
    """The learning state of the newest valid checkpoint, if there is one; then the env seeds.
    Returns the iteration reached, the checkpoint resumed from (None for a fresh start) and its
    envs' episodes to replay (None where it has none: a fresh start or an older checkpoint)."""
    iteration, resumed_from, episodes = 0, None, None
    found = latest_valid_checkpoint(run_dir, cfg.config_hash())
    if found is not None:
        resumed_from, payload = found
        iteration, episodes = restore(model, env, payload), payload.get("envs")
        say(f"{cfg.run_id}: resuming from step {model.num_timesteps:,} ({resumed_from})")
    # Env i resets with base + i; the base is derived rather than the bare seed so that run
    # seeds never share env streams (seed 0's env 1 == seed 1's env 0 with seed + rank), and
    # it moves with the step so that a resumed run does not replay its first episodes.
    env.seed(derived_seed(cfg.seed, 3, model.num_timesteps))
    return iteration, resumed_from, episodes


def _collect(model: PPOMAE, callback: BaseCallback) -> float | None:
    """One rollout into the buffer; its seconds, or None when a callback ended training."""
    start = time.time()
    if not model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps):
        return None
    return time.time() - start


def _update(model: PPOMAE, total: int) -> float:
    """The PPO (and representation) update on the rollout just collected; its seconds."""
    start = time.time()
    model._update_current_progress_remaining(model.num_timesteps, total)
    model.train()
    return time.time() - start


def _log_row(model: PPOMAE, tally: EpisodeTally, iteration: int, steps: int, rollout_s: float,
             update_s: float, wall_s: float) -> dict[str, Any]:
    """One train_log.csv row: where the run is, its recent episodes and the rollout's own, the
    update's statistics (NaN for those the method does not compute) and its speed."""
    stats = model.train_stats
    return {
        "env_steps": model.num_timesteps, "iteration": iteration,
        "episode_return": _mean(ep["r"] for ep in model.ep_info_buffer),
        "episode_length": _mean(ep["l"] for ep in model.ep_info_buffer),
        "success_rate": _mean(model.ep_success_buffer),
        "episodes": tally.episodes, "successes": tally.successes,
        **{column: stats.get(column, math.nan) for column in UPDATE_COLUMNS},
        "fps": steps / (rollout_s + update_s), "rollout_fps": steps / rollout_s, "update_seconds": update_s,
        "wall_time": wall_s,
    }


@dataclass
class _Checkpoints:
    """The one way a run saves its learning state: at each ``checkpoint_every`` boundary it
    crosses, at its last step, and when asked to stop; never twice at one step."""

    cfg: RunConfig
    run_dir: RunDir
    model: PPOMAE
    env: VecNormalize
    last: int  # the step of the newest checkpoint this session knows of

    def due(self) -> bool:
        steps, every = self.model.num_timesteps, self.cfg.train.checkpoint_every
        return steps // every > self.last // every or steps >= self.cfg.train.total_steps

    def save(self, iteration: int) -> None:
        steps = self.model.num_timesteps
        if steps != self.last:
            payload = {**capture(self.model, self.env, self.cfg, iteration),
                       "envs": capture_envs(self.model, self.env)}
            save_checkpoint(self.run_dir.checkpoint(steps), payload)
            self.last = steps


def _learn(cfg: RunConfig, run_dir: RunDir, model: PPOMAE, env: VecNormalize, logger: Any, bar: tqdm,
           iteration: int, stop: Callable[[], bool] | None, episodes: dict[str, Any] | None) -> None:
    """Iterate until ``total_steps``: sb3's ``learn()`` unrolled (see the module docstring)."""
    total = cfg.train.total_steps
    tally = EpisodeTally()
    _, callback = model._setup_learn(total - model.num_timesteps, [StepProgress(bar), tally],
                                     reset_num_timesteps=False)
    if episodes is not None:  # the envs where the checkpoint left them, instead of _setup_learn's reset
        restore_envs(model, env, episodes)
    callback.on_training_start(locals(), globals())
    checkpoints = _Checkpoints(cfg, run_dir, model, env, last=model.num_timesteps)
    first_step, start = model.num_timesteps, time.time()
    with trainlog.appender(run_dir.train_log, first_step, LOG_COLUMNS) as write_row:
        totals = trainlog.column_totals(run_dir.train_log, ("episodes", "successes"))  # the rows kept
        while model.num_timesteps < total:
            before = model.num_timesteps
            rollout_s = _collect(model, callback)
            if rollout_s is None:
                break
            update_s = _update(model, total)
            iteration += 1
            row = _log_row(model, tally, iteration, model.num_timesteps - before, rollout_s, update_s,
                           time.time() - start)
            totals = {k: v + (0 if math.isnan(row[k]) else row[k]) for k, v in totals.items()}
            write_row(row)
            log_iteration(logger, row, model.num_timesteps)
            if checkpoints.due():
                checkpoints.save(iteration)
            report(cfg, bar, row, first_step, start, totals)
            if stop is not None and model.num_timesteps < total and stop():
                checkpoints.save(iteration)  # nothing to do where this step was just saved
                bar.close()
                raise TrainingInterrupted(f"{cfg.run_id}: stopped on request at {model.num_timesteps} "
                                          "env steps, checkpoint saved")
    bar.close()
    callback.on_training_end()


def _finish(cfg: RunConfig, run_dir: RunDir, model: PPOMAE, resumed_from: Path | None) -> dict[str, Any]:
    """done.json, the run's last write: from then on every stage takes the run as finished."""
    summary = {
        "run_id": cfg.run_id, "env_steps": int(model.num_timesteps), "config_hash": cfg.config_hash(),
        "checkpoint": str(run_dir.checkpoint(model.num_timesteps).relative_to(run_dir.path)),
        "resumed_from": str(resumed_from) if resumed_from else None,
        "finished_at": datetime.datetime.now(datetime.UTC).isoformat(),
    }
    atomic_write_json(run_dir.done, summary)
    return summary


# --- the run ----------------------------------------------------------------------------------------

def train_run(cfg: RunConfig, run_dir: str | os.PathLike[str], progress: bool = True,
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
    run_dir = RunDir(prepare_run_dir(cfg, run_dir))
    if run_dir.is_done:
        return read_json(run_dir.done, DONE_FIX)
    if cfg.train.torch_threads:
        th.set_num_threads(cfg.train.torch_threads)
    device_info = describe_device(device, cfg.train.device, precision(cfg))
    say(startup_line(f"{cfg.run_id}: training", device_info, "train.device"))

    env = make_training_env(cfg)
    logger = bar = model = None
    interrupted = False
    try:
        model = build_model(cfg, env, device)
        iteration, resumed_from, episodes = _resume(cfg, run_dir, model, env)
        record_device(run_dir, device_info, model.num_timesteps)
        logger = make_logger(cfg, run_dir, logging, model.num_timesteps if resumed_from else None)
        model.set_logger(logger)
        bar = tqdm(total=cfg.train.total_steps, initial=model.num_timesteps, desc=cfg.run_id, unit="step",
                   disable=not progress, dynamic_ncols=True)
        _learn(cfg, run_dir, model, env, logger, bar, iteration, stop, episodes)
        return _finish(cfg, run_dir, model, resumed_from)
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
        close_envs(env, interrupted)
