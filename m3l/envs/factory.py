"""One place that turns (task, config, seed, condition) into an env, for training and evaluation.

Tasks are looked up in :data:`m3l.catalog.TASK_TABLE` rather than hard-coded so that tests (and
later tasks) can register their own entry; a training env and an evaluation env of the same task
therefore always get the same wrappers, in the same order (TimeLimit from registration -> frame
stack -> Monitor).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from m3l import plugins
from m3l.catalog import TaskEntry, get_task
from m3l.envs import frame_stack
from m3l.methods import get_method
from m3l.plugins import PluginError


class DeclaredTask(gym.Wrapper):
    """A plugin's task held to what it registered: its first reset must return the declared
    observation keys, shapes and dtypes (and its action space the declared size), else a
    :class:`m3l.plugins.PluginError` naming the key; its success key is copied to ``is_success``,
    the key sb3 and the evaluation read. The paper's tasks are not wrapped (their tests check them)."""

    def __init__(self, env: gym.Env, task: str, entry: TaskEntry, state_type: str) -> None:
        super().__init__(env)
        self.task, self.entry, self.declared = task, entry, entry.observation_shapes(state_type)
        self.checked = False
        shape = getattr(env.action_space, "shape", None)
        if shape != (entry.action_dim,):
            raise self._error(f"action_dim={entry.action_dim}, but its action space is {env.action_space}")

    def _error(self, what: str) -> PluginError:
        return PluginError(f"task {self.task!r} (registered by {self.entry.origin}) declares {what}: fix the env "
                           "or what register_task declares")

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        if not self.checked:
            self._check(obs)
            self.checked = True
        return obs, info

    def _check(self, obs: Any) -> None:
        got = {k: np.asarray(v) for k, v in obs.items()} if isinstance(obs, dict) else {}
        if set(got) != set(self.declared):
            raise self._error(f"the keys {sorted(self.declared)}, but its first reset returned {sorted(got)}")
        for key, shape in self.declared.items():
            dtype = np.uint8 if key == "image" else np.float32
            if got[key].shape != shape or got[key].dtype != dtype:
                raise self._error(f"{key} {shape} {np.dtype(dtype).name}, but its first reset returned {key} "
                                  f"{got[key].shape} {got[key].dtype.name}")

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.entry.success != "is_success" and self.entry.success in info:
            info = {**info, "is_success": bool(info[self.entry.success])}
        return obs, reward, terminated, truncated, info


def _build(entry: TaskEntry, kwargs: dict[str, Any], max_episode_steps: int | None) -> gym.Env:
    if entry.factory is not None:
        env = entry.factory(**kwargs)
        return gym.wrappers.TimeLimit(env, max_episode_steps) if max_episode_steps else env
    extra = {"max_episode_steps": max_episode_steps} if max_episode_steps else {}
    return gym.make(entry.env_id, **kwargs, **extra)


def env_kwargs(task: str, cfg: Any, condition: str) -> dict[str, Any]:
    """Constructor kwargs for ``task`` under run config ``cfg`` (a RunConfig or its dict)."""
    cfg = cfg if isinstance(cfg, dict) else cfg.model_dump()
    entry = get_task(task)
    kwargs = dict(entry.default_kwargs)
    kwargs.update(state_type=get_method(cfg["method"]).state_type, **entry.condition_kwargs(condition))
    for option in entry.env_options:
        if cfg["env"].get(option) is not None:
            kwargs[option] = cfg["env"][option]
    kwargs.update(cfg["env"].get("kwargs") or {})
    return kwargs


def env_thunk(task: str, cfg: Any, seed: int, condition: str = "train") -> Callable[[], gym.Env]:
    """A picklable constructor; the entry is resolved here so child processes need no registry.

    A child process (sb3 starts env workers by forkserver or spawn) imports the run's plugins
    first, which register the gymnasium ids their tasks may use."""
    cfg_dict = cfg if isinstance(cfg, dict) else cfg.model_dump()
    entry, kwargs = get_task(task), env_kwargs(task, cfg_dict, condition)
    k, max_steps = cfg_dict["train"]["frame_stack"], cfg_dict["env"].get("max_episode_steps")
    needed = [p.to_dict() for p in plugins.loaded(cfg_dict.get("plugins"))]
    state_type = get_method(cfg_dict["method"]).state_type

    def thunk() -> gym.Env:
        import m3l.envs  # noqa: F401 (registers the ids inside a fresh child process)

        plugins.ensure(needed)
        env = _build(entry, kwargs, max_steps)
        if entry.origin is not None:
            env = DeclaredTask(env, task, entry, state_type)
        env = Monitor(frame_stack(env, k))
        env.action_space.seed(seed)
        return env

    return thunk


def make_env(task: str, cfg: Any, seed: int, condition: str = "train") -> gym.Env:
    """A single frame-stacked, monitored env (evaluation); reset it with ``seed`` yourself."""
    return env_thunk(task, cfg, seed, condition)()


def make_vec_env(task: str, cfg: Any, seed: int, condition: str = "train", n_envs: int | None = None) -> VecEnv:
    """``n_envs`` envs in subprocesses (or in-process when ``env.vec_env == "dummy"``).

    Env i is seeded with seed + i on its first reset through ``VecEnv.seed`` by the caller.
    """
    cfg_dict = cfg if isinstance(cfg, dict) else cfg.model_dump()
    n = n_envs or cfg_dict["train"]["n_envs"]
    thunks = [env_thunk(task, cfg_dict, seed + i, condition) for i in range(n)]
    if cfg_dict["env"].get("vec_env", "subproc") == "dummy":
        return DummyVecEnv(thunks)
    return SubprocVecEnv(thunks, start_method=cfg_dict["env"].get("start_method"))
