"""One evaluation episode: the only loop that plays a policy to the end of an episode.

eval.csv's rows and the MP4s of :mod:`m3l.evaluation.video` both come from :func:`play_episode`, so
a video shows the very episode the tables count: the same reset seed, the same actions, the same
return (summed in the same order) and the same success. Like the video module it imports nothing
of the harness, so any script can record a policy with ``play_episode(..., frames=True)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Episode:
    """What one episode earned, and, when asked for, the raw observations that a video draws
    (the newest frame of each stack: frame 0 is the reset observation, so T steps give T + 1)."""

    rewards: list[float] = field(default_factory=list)
    success: bool = False  # the env's is_success at the last step
    images: list[np.ndarray] = field(default_factory=list)  # (64, 64, 3) uint8
    tactile: list[np.ndarray] = field(default_factory=list)  # (C, 32, 32) float32, may stay empty

    @property
    def total(self) -> float:
        """The return, summed step by step from 0.0: eval.csv's values depend on the order, and
        the builtin ``sum`` compensates rounding from Python 3.12 on, which would change them."""
        total = 0.0
        for reward in self.rewards:
            total += reward
        return total

    @property
    def length(self) -> int:
        return len(self.rewards)

    def keep(self, obs: dict[str, np.ndarray]) -> None:
        """Store the newest frame of an observation's image and tactile stacks."""
        self.images.append(_newest(obs["image"], 3).copy())
        if "tactile" in obs:
            self.tactile.append(_newest(obs["tactile"], 3).astype(np.float32))


def _newest(x: np.ndarray, rank: int) -> np.ndarray:
    """The newest frame of a stacked observation (frame stacking adds a leading axis)."""
    x = np.asarray(x)
    return x[-1] if x.ndim > rank else x


def play_episode(policy: Any, env: Any, seed: int, deterministic: bool, frames: bool = False,
                 watch: Any = None) -> Episode:
    """One episode of ``policy`` in ``env`` from ``reset(seed=seed)``, to termination or truncation.

    The whole episode runs under ``torch.inference_mode``: no step needs autograd, and the video
    frames are numpy copies of the observations, never tensors. ``watch`` (e.g. a
    :class:`m3l.evaluation.look.LookRecorder`) is told each step's ``info`` before the policy acts
    on its observation (``watch.see(info)``) and, at the end, the last observation, the rewards and
    whether the episode was truncated (``watch.end(obs, rewards, truncated)``); it never changes
    an action.
    """
    import torch as th

    episode = Episode()
    with th.inference_mode():
        obs, info = env.reset(seed=seed)
        if frames:
            episode.keep(obs)
        done = False
        while not done:
            if watch is not None:
                watch.see(info)
            action, _ = policy.predict(obs, deterministic=deterministic)
            obs, reward, terminated, truncated, info = env.step(action)
            episode.rewards.append(float(reward))
            if frames:
                episode.keep(obs)
            done = terminated or truncated
        if watch is not None:
            watch.end(obs, episode.rewards, bool(truncated and not terminated))
    episode.success = bool(info.get("is_success", False))
    return episode
