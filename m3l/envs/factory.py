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
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from m3l.catalog import TaskEntry, get_task
from m3l.envs import frame_stack
from m3l.methods import get_method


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
    kwargs.update(state_type=get_method(cfg["method"]).state_type, condition=condition)
    for option in entry.env_options:
        if cfg["env"].get(option) is not None:
            kwargs[option] = cfg["env"][option]
    kwargs.update(cfg["env"].get("kwargs") or {})
    return kwargs


def env_thunk(task: str, cfg: Any, seed: int, condition: str = "train") -> Callable[[], gym.Env]:
    """A picklable constructor; the entry is resolved here so child processes need no registry."""
    cfg_dict = cfg if isinstance(cfg, dict) else cfg.model_dump()
    entry, kwargs = get_task(task), env_kwargs(task, cfg_dict, condition)
    k, max_steps = cfg_dict["train"]["frame_stack"], cfg_dict["env"].get("max_episode_steps")

    def thunk() -> gym.Env:
        import m3l.envs  # noqa: F401 (registers the ids inside a fresh child process)

        env = Monitor(frame_stack(_build(entry, kwargs, max_steps), k))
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
