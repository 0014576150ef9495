"""The evaluation protocol: which checkpoints, which conditions, which episode seeds.

eval.csv's rows and the videos walk the same grid (the last ``eval.checkpoints`` checkpoints x
``eval.conditions`` x episodes) through :class:`Protocol`, so both see the same checkpoints, the
same device and threads and the same episode starts. Episodes are seeded by (eval.seed, run seed,
condition, episode index) only: every method and every checkpoint of a seed faces the very same
initial states (common random numbers, docs/pitfalls.md#shared-global-rng).
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import numpy as np

from m3l.catalog import CONDITION_SEED_CODES
from m3l.envs.factory import make_env
from m3l.evaluation.episode import Episode, play_episode
from m3l.evaluation.look import LookRecorder
from m3l.runs.checkpoint import CheckpointError, list_checkpoints, load_checkpoint, load_policy
from m3l.runs.device import describe_device, resolve_device, startup_line
from m3l.runs.rundir import RunDir
from m3l.spec.schema import EvalConfig, RunConfig

EVAL_PRECISION = "fp32"  # the checkpoints' training precision may differ; the forward here is fp32


class EvalError(RuntimeError):
    """A run that cannot be evaluated; the message names the run and what is missing."""


def select_checkpoints(run_id: str, run_dir: str | Path, n: int, require_done: bool = True) -> list[Path]:
    """The last ``n`` checkpoints of a run (fewer if it has fewer), oldest first."""
    run_dir = RunDir(run_dir)
    if not run_dir.path.is_dir():
        raise EvalError(f"run {run_id}: no run directory {run_dir} (train it first: "
                        f"python -m m3l.run SPEC --run {run_id})")
    found = list_checkpoints(run_dir)
    if not found:
        raise EvalError(f"run {run_id}: no checkpoints in {run_dir.checkpoints} (train it first: "
                        f"python -m m3l.run SPEC --run {run_id})")
    if require_done and not run_dir.is_done:
        raise EvalError(f"run {run_id}: training has not finished ({run_dir.done} is missing; "
                        f"newest checkpoint {found[-1].name}); resume it with python -m m3l.run SPEC "
                        f"--run {run_id}, or set eval.require_done: false")
    return found[-n:]


def episode_seed(base: int, run_seed: int, condition: str, episode: int) -> int:
    """The reset seed of one evaluation episode; independent of method and checkpoint. The
    condition enters as its pinned code, never as a position in a display tuple."""
    return int(np.random.SeedSequence([base, run_seed, CONDITION_SEED_CODES[condition], episode])
               .generate_state(1)[0])


def checked_policy(cfg: RunConfig, path: Path, device: str) -> Any:
    """The policy of a checkpoint, refused if it was trained from another config than ``cfg``."""
    try:
        policy, stored = load_policy(path, device)
    except CheckpointError as err:
        raise EvalError(f"run {cfg.run_id}: {err}") from err
    if stored.config_hash() != cfg.config_hash():
        raise EvalError(f"run {cfg.run_id}: {path} was trained with config {stored.config_hash()}, "
                        f"the spec now resolves to {cfg.config_hash()}; retrain or restore the spec")
    return policy


def return_scale(cfg: RunConfig, path: Path) -> float:
    """The factor from a checkpoint's critic values to raw-reward returns: the critic learned the
    returns of rewards that VecNormalize divided by sqrt(ret_rms.var + eps) (sb3's eps, 1e-8)."""
    if not cfg.train.normalize_reward:
        return 1.0
    ret_rms = load_checkpoint(path)["vecnormalize"]["ret_rms"]
    return float(np.sqrt(float(np.asarray(ret_rms["var"])) + 1e-8))


@dataclass(frozen=True)
class Played:
    """One episode of the grid: where it sits, its reset seed, what it earned, how long it took;
    the last episode of a checkpoint and condition carries that group's look diagnostics
    (:mod:`m3l.evaluation.look`) when they were asked for."""

    checkpoint: Path
    step: int
    condition: str
    index: int
    seed: int
    episode: Episode
    seconds: float
    look: dict[str, float | int] | None = None


class Protocol:
    """The grid of one run. Constructing it checks the device and the checkpoints and announces
    the evaluation; ``with`` holds one env per condition, closed on the way out."""

    def __init__(self, cfg: RunConfig, run_dir: str | Path, eval_cfg: EvalConfig, log: Any = None) -> None:
        import torch as th

        self.cfg, self.eval_cfg, self.log = cfg, eval_cfg, log or sys.stderr
        device = resolve_device(eval_cfg.device, "eval.device")  # a missing GPU is an error, not a CPU
        self.checkpoints = select_checkpoints(cfg.run_id, run_dir, eval_cfg.checkpoints, eval_cfg.require_done)
        if cfg.train.torch_threads:
            th.set_num_threads(cfg.train.torch_threads)
        self.device = describe_device(device, eval_cfg.device, EVAL_PRECISION)
        print(startup_line(f"{cfg.run_id}: evaluating", self.device, "eval.device"), file=self.log, flush=True)
        self.envs: dict[str, Any] = {}

    def __enter__(self) -> Self:
        self.envs = {c: make_env(self.cfg.task, self.cfg, self.cfg.seed, c) for c in self.eval_cfg.conditions}
        return self

    def __exit__(self, *exc: object) -> None:
        for env in self.envs.values():
            env.close()
        self.envs = {}

    def play(self, episodes: int, frames: bool = False, look: bool = False) -> Iterator[Played]:
        """The first ``episodes`` episodes of every checkpoint (oldest first) and condition, in that
        order; each checkpoint is loaded, and checked against the run's config, once. ``look``
        records the episodes' look diagnostics (hooks only: the episodes are the same)."""
        cfg, eval_cfg = self.cfg, self.eval_cfg
        for path in self.checkpoints:
            policy = checked_policy(cfg, path, self.device["device"])
            step, scale = RunDir.step_of(path), return_scale(cfg, path) if look else 1.0
            for condition, env in self.envs.items():
                recorder = LookRecorder(policy, cfg.task, cfg.train.gamma, scale) if look else None
                for index in range(episodes):
                    seed = episode_seed(eval_cfg.seed, cfg.seed, condition, index)
                    t0 = time.time()
                    with recorder or contextlib.nullcontext():
                        episode = play_episode(policy, env, seed, eval_cfg.deterministic, frames, recorder)
                    last = recorder is not None and index == episodes - 1
                    yield Played(path, step, condition, index, seed, episode, time.time() - t0,
                                 recorder.summary() if last else None)
