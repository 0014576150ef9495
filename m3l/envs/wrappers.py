"""Wrappers shared by every task."""

from __future__ import annotations

import gymnasium as gym
from gymnasium.wrappers import FrameStackObservation


def frame_stack(env: gym.Env, k: int) -> gym.Env:
    """Stack the last ``k`` observations on a new leading axis of every key, oldest first.

    gymnasium's own wrapper handles Dict spaces; ``padding_type="reset"`` fills the stack with
    copies of the first observation, as the authors' wrapper did (docs/fidelity.md#observations).
    """
    if not isinstance(k, int) or k < 1:
        raise ValueError(f"frame_stack k must be a positive integer, got {k!r}")
    return FrameStackObservation(env, stack_size=k, padding_type="reset")
