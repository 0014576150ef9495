"""A cheap stand-in with the exact spaces of the m3l tasks, for learner tests without physics."""

from __future__ import annotations

from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from m3l.catalog import TASK_TABLE, TaskEntry, register_task


class FakeVisuoTactileEnv(gym.Env):
    """Random frames; reward pays for pushing action[0] towards the sign of the image mean, so a
    learner has something to pick up. Episodes last 10-30 steps and end in success if the return
    is high, so success rates and episode returns appear in logs."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, state_type: str = "vision_and_touch", condition: str = "train",
                 num_tactile: int = 2, action_dim: int = 3, pad_resolution: int | None = None,
                 success_return: float = 0.3):
        keys: dict[str, spaces.Space] = {}
        if state_type in ("vision", "vision_and_touch"):
            keys["image"] = spaces.Box(0, 255, (64, 64, 3), np.uint8)
        if state_type in ("touch", "vision_and_touch"):
            keys["tactile"] = spaces.Box(-np.inf, np.inf, (3 * num_tactile, 32, 32), np.float32)
        self.observation_space = spaces.Dict(keys)
        self.action_space = spaces.Box(-1.0, 1.0, (action_dim,), np.float32)
        self.state_type, self.condition = state_type, condition
        self.success_return = success_return  # per step; lower it for a test that needs successes

    def _obs(self) -> dict[str, np.ndarray]:
        out = {}
        for key, space in self.observation_space.spaces.items():
            if key == "image":
                out[key] = self.np_random.integers(0, 256, space.shape, dtype=np.uint8)
            else:
                out[key] = self.np_random.normal(0, 0.5, space.shape).astype(np.float32)
        self._sign = 1.0 if self.np_random.random() < 0.5 else -1.0
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._t, self._len, self._ret = 0, int(self.np_random.integers(10, 31)), 0.0
        return self._obs(), {}

    def step(self, action):
        reward = float(self._sign * np.clip(action[0], -1, 1))
        self._t += 1
        self._ret += reward
        terminated = self._t >= self._len
        info = {"is_success": bool(terminated and self._ret > self.success_return * self._len)}
        return self._obs(), reward, terminated, False, info


def register_fake_tasks() -> None:
    """Once per process: conftest registers them, and scripts the tests load (fault_table.py)
    register them again for their own command-line use; a second registration is refused."""
    if "fake" in TASK_TABLE:
        return
    register_task("fake", TaskEntry(2, 3, factory=FakeVisuoTactileEnv, env_options=("pad_resolution",)))
    register_task("fake_hand", TaskEntry(1, 20, factory=FakeVisuoTactileEnv,
                                         default_kwargs={"num_tactile": 1, "action_dim": 20}))
