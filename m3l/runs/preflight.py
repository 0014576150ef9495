"""A plugin's task and method tried once, before any run directory exists.

A plugin that imports may still be wrong where only a built env or network shows it: a task whose
first reset does not match the shapes it declared, an objective that does not keep its encoder or
does not return ``(loss, logs)``, an extractor of the wrong kind. :func:`check_plugin_runs` builds
each (task, method) pair of the runs that involves a plugin once, on the train condition, and
runs one objective and one policy forward on its first observation; the paper's own pairs are
skipped (their tests cover them, and their envs take seconds to build).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from m3l.catalog import get_task
from m3l.envs.factory import make_env
from m3l.methods import ORIGINS
from m3l.plugins import PluginError
from m3l.runs.checkpoint import build_policy
from m3l.spec.schema import RunConfig


def check_plugin_runs(runs: Sequence[RunConfig]) -> None:
    """Raises :class:`PluginError` (its message says what to fix) for the first pair that fails."""
    seen: set[tuple[str, str]] = set()
    for cfg in runs:
        pair = (cfg.task, cfg.method)
        if pair in seen or (get_task(cfg.task).origin is None and ORIGINS.get(cfg.method) is None):
            continue
        seen.add(pair)
        _try_pair(cfg)


def _try_pair(cfg: RunConfig) -> None:
    env = make_env(cfg.task, cfg, cfg.seed, "train")  # a plugin task is checked on this reset
    try:
        obs, _ = env.reset(seed=cfg.seed)
        try:
            policy = build_policy(cfg, env.observation_space, env.action_space)
        except (TypeError, ValueError) as err:
            raise PluginError(f"method {cfg.method!r}: {err}") from None
        # a batch of two, as float as sb3's preprocessing hands it to the extractor
        batch = {k: torch.as_tensor(v).float()[None].repeat(2, *([1] * v.ndim)) for k, v in obs.items()}
        with torch.no_grad():
            features = policy.features_extractor(batch)
            inputs = policy.mae.encoder.split_obs(batch)
            out = policy.mae(inputs, None, generator=torch.Generator().manual_seed(0))
        _check_objective(cfg.method, out)
        if features.shape != (2, policy.features_extractor.features_dim):
            raise PluginError(f"method {cfg.method!r}: its extractor returned features of shape "
                              f"{tuple(features.shape)}, not (batch, features_dim={policy.features_extractor.features_dim})")
    finally:
        env.close()


def _check_objective(method: str, out: object) -> None:
    """The objective's contract: ``(scalar loss tensor, {name: scalar tensor})``."""
    ok = (isinstance(out, tuple) and len(out) == 2 and torch.is_tensor(out[0]) and out[0].dim() == 0
          and isinstance(out[1], dict) and all(torch.is_tensor(v) and v.numel() == 1 for v in out[1].values()))
    if not ok:
        raise PluginError(f"method {method!r}: its objective must return (scalar loss tensor, "
                          f"{{name: scalar tensor}}), got {type(out).__name__} "
                          "(docs/extending.md#a-representation-objective)")


__all__ = ["check_plugin_runs"]
