"""Does the policy look? Four numbers per evaluated checkpoint and condition that tell a policy
acting on what it sees from one replaying a fixed motion, whatever its return.

* ``feature_spread``: the pooled features' standard deviation across the visited states (mean
  over feature dimensions) relative to their mean magnitude. At initialisation it is ~1e-3: the
  early-conv outputs (~0.05 per element) are small next to the modality embedding and the sin-cos
  positions (~1), and the mean over the tokens shrinks what depends on the state further.
* ``action_spread``: the deterministic (mean) action's standard deviation across states relative
  to the policy's own standard deviation, mean over action dimensions. Below
  :data:`OPEN_LOOP_ACTION_SPREAD` the action is, for practical purposes, the same in every state.
* ``value_ev``: the critic's explained variance of the discounted return on the evaluation
  episodes, ``1 - Var(G - V) / Var(G)``, in raw reward units (the critic learned returns of
  VecNormalize-scaled rewards, so its values are multiplied back by that scale; a truncated
  episode's returns bootstrap from the critic's value of its last observation, as PPO's do).
  Near 0, the critic cannot tell states apart.
* ``probe_r2``: the held-out R^2 of a ridge regression from the standardised features to the
  task's true state (m3l.catalog.PROBE_TARGETS), fitted on even episodes and scored on odd ones.
  Features that vary little but probe well carry the state at a scale the heads cannot use yet;
  features that probe at ~0 do not carry it at all.

The numbers come from the evaluation episodes themselves: hooks on the policy keep the features
and the mean action of every ``predict`` call, so the episodes (and eval.csv) are exactly those
played without the hooks, and the extra work is one critic-MLP pass over the kept features, one
value per truncated episode and a small least-squares fit (README, "Does the policy look?";
docs/pitfalls.md#open-loop-policies).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from m3l.catalog import PROBE_TARGETS

OPEN_LOOP_ACTION_SPREAD = 0.01
"""A policy whose mean action varies across states by less than 1% of its own standard deviation
is called open-loop: what it sees moves its action by a hundredth of the noise it explores with,
so neither its returns nor a success-rate difference between two such policies can come from
sight. The CPU-scale runs committed before these diagnostics were at 1e-5 - 5e-3 (insertion,
door, hand), the paper-scale policies are not measured."""

BLIND_CRITIC_EV = 0.01
"""A critic that explains less than 1% of the evaluation returns' variance is called blind: its
value is, for PPO's advantages, the same in every state (the committed CPU-scale runs stayed
below 2e-3 in every update)."""

LOOK_FIELDS: tuple[str, ...] = ("states", "feature_spread", "action_spread", "value_ev", "probe_r2")
"""The numbers of one (checkpoint, condition), in eval.json's ``look`` entries and look.csv."""


def relative_spread(x: np.ndarray) -> float:
    """Std across rows (mean over columns) over the mean |column mean|: how much a quantity
    varies across states relative to its size. NaN for fewer than 2 rows."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) < 2:
        return math.nan
    return float(x.std(0).mean() / (np.abs(x.mean(0)).mean() + 1e-30))


def action_spread(means: np.ndarray, std: np.ndarray) -> float:
    """Std across states of the mean action, in units of the policy's std, mean over dims."""
    means = np.asarray(means, dtype=np.float64)
    if len(means) < 2:
        return math.nan
    return float((means.std(0) / np.asarray(std, dtype=np.float64)).mean())


def explained_variance(values: np.ndarray, returns: np.ndarray) -> float:
    """``1 - Var(G - V) / Var(G)`` (sb3's definition); NaN when the returns do not vary."""
    values, returns = np.asarray(values, np.float64), np.asarray(returns, np.float64)
    var = returns.var()
    return math.nan if len(returns) < 2 or var == 0 else float(1.0 - (returns - values).var() / var)


def ridge_r2(x: np.ndarray, y: np.ndarray, train: np.ndarray, alpha: float | None = None) -> float:
    """Held-out R^2 (mean over state dims) of ridge regression on z-scored features.

    The penalty defaults to a tenth of the number of training states: enough that 64-128
    features fitted on a few hundred correlated states do not chase noise, little enough that
    a state carried by a few feature directions still probes near 1. NaN without a split.
    """
    x, y, train = np.asarray(x, np.float64), np.asarray(y, np.float64), np.asarray(train, bool)
    if train.all() or not train.any():
        return math.nan
    mu, sd = x[train].mean(0), x[train].std(0) + 1e-12
    z = (x - mu) / sd
    a = np.c_[z, np.ones(len(z))]
    reg = (0.1 * train.sum() if alpha is None else alpha) * np.eye(a.shape[1])
    reg[-1, -1] = 0.0  # no penalty on the intercept
    w = np.linalg.solve(a[train].T @ a[train] + reg, a[train].T @ y[train])
    pred, test = a[~train] @ w, y[~train]
    ss_res = ((pred - test) ** 2).sum(0)
    ss_tot = ((test - test.mean(0)) ** 2).sum(0) + 1e-12
    return float(np.mean(1.0 - ss_res / ss_tot))


def discounted_returns(rewards: list[float], gamma: float, bootstrap: float = 0.0) -> np.ndarray:
    """G_t = r_t + gamma G_{t+1}, G_T = ``bootstrap`` (the value of a truncated episode's end)."""
    out, g = np.empty(len(rewards)), bootstrap
    for t in range(len(rewards) - 1, -1, -1):
        g = rewards[t] + gamma * g
        out[t] = g
    return out


def is_open_loop(action_spread_value: float) -> bool:
    """:data:`OPEN_LOOP_ACTION_SPREAD`'s verdict; NaN (not measured) is not open-loop."""
    return bool(action_spread_value < OPEN_LOOP_ACTION_SPREAD)


class LookRecorder:
    """Keeps what a policy computes while it plays (``with recorder:`` holds the hooks), for
    :func:`m3l.evaluation.episode.play_episode`'s ``watch``; :meth:`summary` gives the numbers.

    ``return_scale`` turns the critic's values into raw-reward returns (VecNormalize's
    sqrt(ret_rms.var + eps), 1 without reward normalisation); ``gamma`` is the run's.
    """

    def __init__(self, policy: Any, task: str, gamma: float, return_scale: float = 1.0) -> None:
        self.policy, self.gamma, self.return_scale = policy, gamma, return_scale
        self.target = PROBE_TARGETS.get(task)
        self.features: list[np.ndarray] = []
        self.means: list[np.ndarray] = []
        self.states: list[list[float] | None] = []
        self.episode_of: list[int] = []
        self.returns: list[np.ndarray] = []
        self._episode, self._quiet, self._handles = 0, False, []

    def __enter__(self) -> LookRecorder:
        keep = lambda store: lambda module, args, out: None if self._quiet else store.append(
            out[0].detach().float().cpu().numpy().copy())
        self._handles = [self.policy.features_extractor.register_forward_hook(keep(self.features)),
                         self.policy.action_net.register_forward_hook(keep(self.means))]
        return self

    def __exit__(self, *exc: object) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles = []

    def see(self, info: dict[str, Any]) -> None:
        """Before each action: the true state of the observation the policy is about to act on."""
        self.states.append(self.target.read(info) if self.target is not None else None)
        self.episode_of.append(self._episode)

    def end(self, obs: Any, rewards: list[float], truncated: bool) -> None:
        """After an episode: its discounted returns, bootstrapped from the last value if truncated."""
        bootstrap = 0.0
        if truncated:
            import torch as th  # noqa: PLC0415 (this module's numbers need numpy only)

            self._quiet = True  # this forward is not one of the episode's actions
            try:
                with th.inference_mode():
                    tensor, _ = self.policy.obs_to_tensor(obs)
                    bootstrap = float(self.policy.predict_values(tensor)[0, 0]) * self.return_scale
            finally:
                self._quiet = False
        self.returns.append(discounted_returns(rewards, self.gamma, bootstrap))
        self._episode += 1

    def values(self, features: np.ndarray) -> np.ndarray:
        """The critic's values of the kept features, one batched pass of the heads, raw units."""
        import torch as th  # noqa: PLC0415

        policy = self.policy
        with th.inference_mode():
            f = th.as_tensor(features, dtype=th.float32, device=policy.device)
            v = policy.value_net(policy.mlp_extractor.forward_critic(f)).squeeze(-1)
        return v.cpu().numpy().astype(np.float64) * self.return_scale

    def pooled(self, features: np.ndarray) -> np.ndarray:
        """The features before a running norm (model.feature_norm), whose output has mean 0 and
        unit spread by design: the spread and the probe measure what the encoder makes."""
        import torch as th  # noqa: PLC0415

        extractor = self.policy.features_extractor
        if getattr(extractor, "norm", None) is None or not len(features):
            return features
        with th.inference_mode():
            return extractor.pooled(th.as_tensor(features, dtype=th.float32)).double().numpy()

    def summary(self) -> dict[str, float | int]:
        """:data:`LOOK_FIELDS` over everything recorded since construction."""
        if len(self.features) != len(self.states) or len(self.means) != len(self.states):
            raise RuntimeError(f"look: {len(self.features)} features, {len(self.means)} actions for "
                               f"{len(self.states)} states; every action must come from policy.predict")
        f = np.array(self.features, dtype=np.float64).reshape(len(self.features), -1)
        std = np.exp(self.policy.log_std.detach().cpu().numpy().astype(np.float64))
        returns = np.concatenate(self.returns) if self.returns else np.empty(0)
        ev = explained_variance(self.values(f), returns) if len(returns) == len(f) and len(f) else math.nan
        f = self.pooled(f)
        probe = math.nan
        known = [i for i, s in enumerate(self.states) if s is not None]
        if known:
            y = np.array([self.states[i] for i in known], dtype=np.float64)
            probe = ridge_r2(f[known], y, np.array(self.episode_of)[known] % 2 == 0)
        return {"states": len(f), "feature_spread": relative_spread(f),
                "action_spread": action_spread(np.array(self.means), std), "value_ev": ev,
                "probe_r2": probe}


def finite(x: float) -> float | None:
    """A number for JSON: NaN and infinities become null (JSON has no NaN)."""
    return None if x is None or not math.isfinite(x) else round(float(x), 8)


__all__ = [
    "BLIND_CRITIC_EV", "LOOK_FIELDS", "OPEN_LOOP_ACTION_SPREAD", "LookRecorder", "action_spread",
    "discounted_returns", "explained_variance", "finite", "is_open_loop", "relative_spread", "ridge_r2",
]
