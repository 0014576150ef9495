"""The measurements behind the cost model and the benchmarks: one implementation of each.

``python -m m3l.calibrate`` (the constants of :mod:`m3l.runs.cost`, on the machine it runs on) and the
scripts in ``benchmarks/`` (ratios against the release or a baseline) time the same things, so
they call the same functions here; a fix to how something is timed then reaches both.

* :func:`run_timed`: a step function called in chunks, either for a number of calls or for a
  number of seconds; each chunk gives one rate, so a figure comes with its spread. The env step
  rate of one process and of ``n_envs`` processes are this around ``env.step``.
* :func:`learner_for`: the real learner of a run config (``m3l.runs.train.build_model``: the same
  PPOMAE, buffer and keyword arguments as training), over a stand-in env that only carries the
  spaces, with a one-minibatch rollout; :func:`fill_buffer` fills it as a rollout would.
* :func:`time_updates`: ``PPOMAE.train()`` on such learners, in turns after one warm-up each.
* :func:`rollout_forward_times`: one vector step's policy call as a rollout pays it (observation
  to tensor, forward, actions back to numpy), batch ``n_envs``.
* :func:`timer_for`: how a block is timed on a device. On the CPU the work is done when a call
  returns, so the wall clock is right; CUDA kernels run asynchronously, so a host clock stopped
  when Python returns would time the launches: :class:`CudaTimer` synchronises and reads CUDA
  events. The CUDA path has not been run in this project (no GPU was available to it); its
  logic is unit-tested with stand-in events.
"""

from __future__ import annotations

import math
import resource
import statistics
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Self

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import DummyVecEnv

from m3l.algo import PPOMAE, CompactDictRolloutBuffer
from m3l.catalog import get_task
from m3l.envs.common import observation_space
from m3l.methods import get_method
from m3l.runs.train import build_model
from m3l.spec.schema import RunConfig

# --- timers ----------------------------------------------------------------------------------------


class WallTimer:
    """``perf_counter`` around a block: right on the CPU, where the work is done when it returns."""

    name = "wall clock"

    def __init__(self) -> None:
        self.seconds = math.nan
        self.wall_seconds = math.nan

    def __enter__(self) -> Self:
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.seconds = self.wall_seconds = time.perf_counter() - self._t0


class CudaTimer:
    """CUDA events around a block, with the device synchronised before and after.

    Kernels are queued and run asynchronously; without the synchronisation a host clock measures
    how fast Python queues work. ``seconds`` is the events' elapsed time (what the GPU's stream
    took, idle gaps included), ``wall_seconds`` the host's clock between the two synchronisations.
    ``event`` and ``synchronize`` are injectable so that the logic is testable without a GPU.
    """

    name = "CUDA events, synchronised"

    def __init__(self, device: th.device | str, event: Callable[[], Any] | None = None,
                 synchronize: Callable[[], None] | None = None) -> None:
        self.device = th.device(device)
        self._event = event or (lambda: th.cuda.Event(enable_timing=True))
        self._synchronize = synchronize or (lambda: th.cuda.synchronize(self.device))
        self.seconds = math.nan
        self.wall_seconds = math.nan

    def __enter__(self) -> Self:
        self._synchronize()
        self._start, self._end = self._event(), self._event()
        self._t0 = time.perf_counter()
        self._start.record()
        return self

    def __exit__(self, *exc: object) -> None:
        self._end.record()
        self._synchronize()
        self.wall_seconds = time.perf_counter() - self._t0
        self.seconds = self._start.elapsed_time(self._end) / 1e3  # CUDA events report milliseconds


def timer_for(device: th.device | str) -> Callable[[], WallTimer | CudaTimer]:
    """A timer factory for ``device``: CUDA events on a CUDA device, the wall clock elsewhere."""
    device = th.device(device)
    if device.type == "cuda":
        return lambda: CudaTimer(device)
    return WallTimer


class PeakMemory:
    """Peak GPU memory allocated by torch inside a block (None on the CPU, where the process's peak
    RSS, :func:`peak_rss_gb`, is the closest figure and cannot be reset)."""

    def __init__(self, device: th.device | str) -> None:
        self.device = th.device(device)
        self.gb: float | None = None

    def __enter__(self) -> Self:
        if self.device.type == "cuda":
            th.cuda.synchronize(self.device)
            th.cuda.reset_peak_memory_stats(self.device)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.device.type == "cuda":
            th.cuda.synchronize(self.device)
            self.gb = th.cuda.max_memory_allocated(self.device) / 1e9


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kB on Linux


# --- rates in chunks ---------------------------------------------------------------------------------

@dataclass
class Rates:
    """Units done per second, per chunk and overall."""

    chunk_rates: list[float]
    units: int
    seconds: float
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def rate(self) -> float:
        return self.units / self.seconds if self.seconds > 0 else math.nan

    @property
    def low(self) -> float:
        return min(self.chunk_rates)

    @property
    def high(self) -> float:
        return max(self.chunk_rates)


def run_timed(step: Callable[[], int], *, seconds: float | None = None, units: int | None = None,
              chunks: int = 5) -> Rates:
    """Call ``step`` (which returns the units it did, e.g. env steps) in ``chunks`` chunks, until
    ``units`` units in all or for about ``seconds``; every chunk makes at least one call, so a
    step slower than a chunk still yields a rate."""
    if (seconds is None) == (units is None):
        raise ValueError("give seconds or units")
    rates, total, spent = [], 0, 0.0
    per_chunk = None if units is None else max(units // chunks, 1)
    for _ in range(chunks):
        done, t0 = 0, time.perf_counter()
        while True:
            done += step()
            elapsed = time.perf_counter() - t0
            if per_chunk is not None and done >= per_chunk:
                break
            if seconds is not None and elapsed >= seconds / chunks:
                break
        rates.append(done / elapsed)
        total, spent = total + done, spent + elapsed
    return Rates(rates, total, spent)


def env_stepper(env: gym.Env, seed: int = 0) -> Callable[[], int]:
    """One random-action step of a gymnasium env, resetting when an episode ends (as training
    does: resets are part of the rate)."""
    env.action_space.seed(seed)

    def step() -> int:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
        return 1

    return step


def vec_env_stepper(venv: Any, seed: int = 0) -> Callable[[], int]:
    """One random-action step of every env of a VecEnv (which resets finished envs itself)."""
    rng = np.random.default_rng(seed)
    space = venv.action_space
    low, high = np.broadcast_to(space.low, space.shape), np.broadcast_to(space.high, space.shape)

    def step() -> int:
        venv.step(rng.uniform(low, high, (venv.num_envs, *space.shape)).astype(space.dtype))
        return venv.num_envs

    return step


def summary(values: Iterable[float]) -> tuple[float, float, float, int]:
    """(median, min, max, n)."""
    values = list(values)
    return statistics.median(values), min(values), max(values), len(values)


# --- learners ----------------------------------------------------------------------------------------

class SpacesEnv(gym.Env):
    """Only the spaces of a task: lets the real learner be built without simulating anything."""

    def __init__(self, observation: spaces.Dict, action: spaces.Box) -> None:
        self.observation_space, self.action_space = observation, action

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def stacked_spaces(cfg: RunConfig) -> tuple[spaces.Dict, spaces.Box]:
    """The frame-stacked observation space and the action space a run's learner sees."""
    entry = get_task(cfg.task)
    k = cfg.train.frame_stack
    single = observation_space(get_method(cfg.method).state_type, 3 * entry.num_tactile)
    stacked = spaces.Dict({key: spaces.Box(np.repeat(s.low[None], k, 0), np.repeat(s.high[None], k, 0),
                                           dtype=s.dtype) for key, s in single.spaces.items()})
    return stacked, spaces.Box(-1.0, 1.0, (entry.action_dim,), np.float32)


def learner_for(cfg: RunConfig, device: th.device | str, *, amp: str | None = None,
                rollout: int | None = None, n_envs: int = 1, n_epochs: int = 1) -> PPOMAE:
    """The learner ``m3l.runs.train.build_model`` makes for ``cfg``, with a rollout of ``rollout``
    samples over ``n_envs`` envs (default: one minibatch, so that ``train()`` is one update)."""
    t = cfg.train
    rollout = rollout or t.batch_size
    train = t.model_copy(update={"rollout": rollout, "n_envs": n_envs, "n_epochs": n_epochs,
                                 "amp": amp or t.amp, "total_steps": max(rollout, t.total_steps),
                                 "checkpoint_every": rollout})
    one = cfg.model_copy(update={"train": train})
    obs, act = stacked_spaces(cfg)
    env = DummyVecEnv([lambda: SpacesEnv(obs, act)] * n_envs)
    learner = build_model(one, env, th.device(device))
    learner.set_logger(configure(None, []))
    return learner


def fill_buffer(learner: PPOMAE, seed: int = 0) -> None:
    """Random frames and returns, as if a rollout had just been collected."""
    rng = np.random.default_rng(seed)
    rb = learner.rollout_buffer
    stores = rb.frames if isinstance(rb, CompactDictRolloutBuffer) else rb.observations
    for arr in stores.values():
        for i in range(arr.shape[0]):  # row by row: no full-size temporary
            if arr.dtype == np.uint8:
                arr[i] = rng.integers(0, 256, arr.shape[1:], dtype=np.uint8)
            else:
                arr[i] = rng.standard_normal(arr.shape[1:], dtype=np.float32).astype(arr.dtype)
    rb.rewards[:] = rng.standard_normal(rb.rewards.shape)
    rb.values[:] = rng.standard_normal(rb.values.shape)
    rb.log_probs[:] = -rng.random(rb.log_probs.shape)
    rb.actions[:] = rng.uniform(-1, 1, rb.actions.shape)
    rb.pos, rb.full = rb.buffer_size, True
    rb.compute_returns_and_advantage(th.zeros(rb.n_envs), np.zeros(rb.n_envs))


@dataclass
class UpdateTimes:
    seconds: list[float]  # per timed update (device time: CUDA events on a GPU)
    cpu_seconds: list[float]  # process CPU time per timed update
    first_call_s: float  # the warm-up update (allocator, kernels; the compilation when compiled)


def time_updates(learners: dict[str, PPOMAE], device: th.device | str, *, repeats: int | None = None,
                 seconds: float | None = None) -> dict[str, UpdateTimes]:
    """``train()`` of each learner: one warm-up each, then rounds in turns (A B C A B C ...), so the
    other load of a shared machine falls on all alike, for ``repeats`` rounds or until ``seconds``
    have passed (one round at least)."""
    if (repeats is None) == (seconds is None):
        raise ValueError("give repeats or seconds")
    new_timer = timer_for(device)
    out: dict[str, UpdateTimes] = {}
    for name, learner in learners.items():
        with new_timer() as timer:
            learner.train()
        out[name] = UpdateTimes([], [], timer.seconds)
    start = time.perf_counter()
    while True:
        for name, learner in learners.items():
            cpu = time.process_time()
            with new_timer() as timer:
                learner.train()
            out[name].seconds.append(timer.seconds)
            out[name].cpu_seconds.append(time.process_time() - cpu)
        rounds = len(next(iter(out.values())).seconds)
        if (repeats is not None and rounds >= repeats) or (
                seconds is not None and time.perf_counter() - start >= seconds):
            return out


def random_obs(space: spaces.Dict, batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {}
    for key, s in space.spaces.items():
        if s.dtype == np.uint8:
            out[key] = rng.integers(0, 256, (batch, *s.shape), dtype=np.uint8)
        else:
            out[key] = rng.standard_normal((batch, *s.shape), dtype=np.float32).astype(s.dtype)
    return out


def rollout_forward_times(policies: dict[str, Any], obs: dict[str, np.ndarray], device: th.device | str, *,
                          modes: tuple[str, ...] = ("inference_mode",), repeats: int | None = None,
                          seconds: float | None = None) -> dict[str, dict[str, list[float]]]:
    """Seconds of one rollout step's policy call per policy and autograd mode (``no_grad``: sb3's;
    ``inference_mode``: PPOMAE's rollouts), in turns after two warm-up calls each: observation to
    tensor, forward (actions, values, log-probs), actions back to numpy, which is what the
    trainer's main process pays per vector step between two env steps."""
    if (repeats is None) == (seconds is None):
        raise ValueError("give repeats or seconds")
    contexts = {"no_grad": th.no_grad, "inference_mode": th.inference_mode}
    new_timer = timer_for(device)

    def call(policy: Any, mode: str) -> None:
        with contexts[mode]():
            actions, _, _ = policy(obs_as_tensor(obs, policy.device))
            actions.cpu().numpy()

    for policy in policies.values():
        policy.set_training_mode(False)
        for mode in modes:
            call(policy, mode)
            call(policy, mode)
    out = {name: {mode: [] for mode in modes} for name in policies}
    start, rounds = time.perf_counter(), 0
    while True:
        for name, policy in policies.items():
            for mode in modes:
                with new_timer() as timer:
                    call(policy, mode)
                out[name][mode].append(timer.seconds)
        rounds += 1
        if (repeats is not None and rounds >= repeats) or (
                seconds is not None and time.perf_counter() - start >= seconds and rounds >= 5):
            return out
