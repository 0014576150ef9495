"""PPO with a masked-autoencoding loss on every minibatch (M3L), on top of stable-baselines3."""

from m3l.algo.buffer import CompactDictRolloutBuffer
from m3l.algo.ppo_mae import PPOMAE

__all__ = ["PPOMAE", "CompactDictRolloutBuffer"]
