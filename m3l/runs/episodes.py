"""Episodes counted as they end, per rollout: train_log.csv's ``episodes`` and ``successes``.

sb3's ``success_rate`` is the mean over its last 100 finished episodes (``ep_success_buffer``), so
one row does not say how many episodes succeeded, and summing the column over rows counts one
success once per row that still holds it in its window: on the hand (~10 episodes per rollout) a
single success shows in ten rows. At small budgets, where a run has a handful of successes in
thousands of episodes, that is the difference between "it began to succeed" and "it learned".
These counts are exact per rollout, sum to the run's totals, and need no state across a resume:
a rollout is counted while it is collected, and a resume redoes whole rollouts.
"""

from __future__ import annotations

import math

from stable_baselines3.common.callbacks import BaseCallback


class EpisodeTally(BaseCallback):
    """Counts, over one rollout, the episodes that ended and those whose last ``info`` says
    ``is_success``: the same episodes and the same flag that sb3's ``ep_success_buffer`` takes."""

    def __init__(self) -> None:
        super().__init__()
        self.episodes = self.judged = self.succeeded = 0

    def _on_rollout_start(self) -> None:
        self.episodes = self.judged = self.succeeded = 0

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
            if done:
                self.episodes += 1
                if "is_success" in info:
                    self.judged += 1
                    self.succeeded += bool(info["is_success"])
        return True

    @property
    def successes(self) -> float:
        """Successful episodes of the rollout; NaN where episodes ended but none reported success
        (an env without ``is_success``, whose ``success_rate`` sb3 leaves empty too)."""
        return math.nan if self.episodes and not self.judged else float(self.succeeded)
