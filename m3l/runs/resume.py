"""Exact resume: the envs' half-finished episodes, rebuilt by replaying them.

A checkpoint lands between an update and the next rollout, but the envs are then in the middle of
their episodes: physics, the frame stacks, the time-limit counters, the Monitor's partial return,
task state such as the active peg or the door's placement, robosuite's controllers. Rather than
capture each of these (and every one a task adds later), each env records how its current episode
began, the env's RNG state (and, in a worker process, the process's global numpy and python RNG
states) just before its reset, or the seed it was reset with, and every action it has taken
since. A resume resets each env from that RNG state and steps it through the same actions; the
simulators are deterministic, so every wrapper and the task end where they were. The checkpoint
also keeps what lives outside the envs: the learner's last observation and episode starts,
VecNormalize's running returns and sb3's recent episode returns and successes (the log's
``episode_return`` and ``success_rate``). The replayed observation is compared with the saved
one; a difference is warned about, since the resume is then not exact (an env whose reset does not
fully reset it, or a different simulator build).

The cost is one replay of at most one episode per env at each resume. docs/reliability.md#exact-resume
lists what still differs from an uninterrupted run.
"""

from __future__ import annotations

import random
import warnings
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

from m3l.envs.factory import env_thunk

RECORD, REPLAY = "m3l_episode_record", "m3l_replay_episode"


class EpisodeRecorder(gym.Wrapper):
    """The outermost wrapper of a training env: how the current episode began and its actions."""

    def __init__(self, env: gym.Env, own_process: bool) -> None:
        super().__init__(env)
        self.own_process = own_process  # a worker's global RNGs are the env's alone
        self._record: dict[str, Any] = {"seed": None, "rng": None, "globals": None}
        self._actions: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if options:
            raise ValueError("EpisodeRecorder: reset options cannot be replayed on resume")
        base = self.env.unwrapped
        rng = None if seed is not None or base._np_random is None else base.np_random.bit_generator.state
        globals_ = {"numpy": np.random.get_state(), "python": random.getstate()} if self.own_process else None
        self._record = {"seed": seed, "rng": rng, "globals": globals_}
        self._actions = []
        return self.env.reset(seed=seed)

    def step(self, action: Any):
        self._actions.append(np.array(action, copy=True))
        return self.env.step(action)

    def m3l_episode_record(self) -> dict[str, Any]:
        actions = np.stack(self._actions) if self._actions else np.zeros((0, *self.action_space.shape))
        return {**self._record, "actions": actions}

    def m3l_replay_episode(self, record: dict[str, Any]) -> Any:
        """Reset as the recorded episode began and take its actions; the last observation."""
        if record["globals"] is not None and self.own_process:
            np.random.set_state(record["globals"]["numpy"])
            random.setstate(record["globals"]["python"])
        if record["seed"] is None:
            base = self.env.unwrapped
            base.np_random  # noqa: B018 (creates the generator of an env never reset yet)
            base.np_random.bit_generator.state = record["rng"]
        obs, _ = self.reset(seed=record["seed"])
        self._record = {k: record[k] for k in ("seed", "rng", "globals")}  # as it was recorded
        for action in record["actions"]:
            obs, _, terminated, truncated, _ = self.step(action)
            if terminated or truncated:
                raise RuntimeError("the replayed episode ended before its recorded actions did")
        return obs


def make_recording_vec_env(task: str, cfg: Any, seed: int, n_envs: int) -> VecEnv:
    """:func:`m3l.envs.factory.make_vec_env`'s envs, each inside an :class:`EpisodeRecorder`."""
    cfg_dict = cfg if isinstance(cfg, dict) else cfg.model_dump()
    dummy = cfg_dict["env"].get("vec_env", "subproc") == "dummy"

    def recorded(i: int) -> Any:
        thunk = env_thunk(task, cfg_dict, seed + i, "train")
        return lambda: EpisodeRecorder(thunk(), own_process=not dummy)

    thunks = [recorded(i) for i in range(n_envs)]
    if dummy:
        return DummyVecEnv(thunks)
    return SubprocVecEnv(thunks, start_method=cfg_dict["env"].get("start_method"))


def capture_envs(model: Any, env: VecNormalize) -> dict[str, Any]:
    """What a resume needs besides the learner: each env's episode so far and the rollout's edge."""
    return {
        "episodes": env.env_method(RECORD),
        "last_obs": model._last_obs,
        "episode_starts": np.asarray(model._last_episode_starts, dtype=bool),
        "returns": np.asarray(env.returns, dtype=np.float64),
        "ep_info": [{k: float(v) for k, v in ep.items()} for ep in model.ep_info_buffer],
        "ep_success": [bool(s) for s in model.ep_success_buffer],
    }


def restore_envs(model: Any, env: VecNormalize, state: dict[str, Any]) -> None:
    """Replay each env's episode and put back the rollout's edge; after sb3's ``_setup_learn``
    (whose reset this replaces). The trainer's own RNGs are left as the checkpoint restored them."""
    saved = random.getstate(), np.random.get_state()
    replayed = [env.env_method(REPLAY, record, indices=[i])[0] for i, record in enumerate(state["episodes"])]
    random.setstate(saved[0])
    np.random.set_state(saved[1])
    last = state["last_obs"]
    for i, obs in enumerate(replayed):
        differs = [k for k in last if not np.array_equal(np.asarray(obs[k]), last[k][i])]
        if differs:
            warnings.warn(f"env {i}: the replayed episode ends in another observation ({', '.join(differs)}) "
                          "than the one saved: this resume is not exact", stacklevel=2)
    model._last_obs = last
    model._last_episode_starts = state["episode_starts"]
    env.returns = state["returns"].copy()
    model.ep_info_buffer = deque(state["ep_info"], maxlen=model.ep_info_buffer.maxlen)
    model.ep_success_buffer = deque(state["ep_success"], maxlen=model.ep_success_buffer.maxlen)
