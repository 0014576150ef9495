"""A rollout buffer that stores each frame once.

sb3's DictRolloutBuffer keeps every frame-stacked observation whole: with k = 4 each frame is stored
four times, taxels in float32, and ``get()`` flattens a second copy of everything (about 9.6 GB
at the paper's rollout in the release: docs/fidelity.md#rollout-buffer). Consecutive stacks of
one env overlap in k-1 frames, so this buffer keeps only the newest frame per step (plus the k-1
frames that precede the rollout) and rebuilds stacks per minibatch. The rebuilt stacks are
bit-identical to what the env emitted, so the learning math is unchanged; ``add`` checks that on
every step and refuses an env whose stacking does not follow the rule (gymnasium
FrameStackObservation with ``padding_type="reset"``: an episode's first stack is k copies of its
first frame; docs/pitfalls.md#frame-stack-rule).
"""

from __future__ import annotations

from collections.abc import Generator
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer
from stable_baselines3.common.type_aliases import DictRolloutBufferSamples

NO_START = np.iinfo(np.int64).min // 2


class CompactDictRolloutBuffer(DictRolloutBuffer):
    """DictRolloutBuffer with deduplicated frame stacks, uint8 images and optional float16 taxels.

    ``tactile_dtype="float32"`` keeps taxels exact (12.5% of the float32 layout at k=4);
    ``"float16"`` halves them again at a ~1e-3 relative rounding of the inputs.
    Minibatch shuffling uses the buffer's own generator so that nothing else touching numpy's
    global RNG (an eval env, a library) can change which samples are drawn.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        gae_lambda: float = 1,
        gamma: float = 0.99,
        n_envs: int = 1,
        tactile_dtype: str = "float32",
        seed: int | None = None,
        verify_stacks: bool = True,
    ):
        stacks = {key: space.shape[0] for key, space in observation_space.spaces.items()}
        if len(set(stacks.values())) != 1:
            raise ValueError(f"all observation keys must share one frame-stack axis, got {stacks}")
        self.k = next(iter(stacks.values()))
        self.tactile_dtype = np.dtype(tactile_dtype)
        self.verify_stacks = verify_stacks
        self.rng = np.random.default_rng(seed)
        self.frames: dict[str, np.ndarray] = {}
        super().__init__(buffer_size, observation_space, action_space, device, gae_lambda, gamma, n_envs)

    def _storage_dtype(self, key: str) -> np.dtype:
        dtype = self.observation_space[key].dtype
        return self.tactile_dtype if np.issubdtype(dtype, np.floating) else dtype

    def reset(self) -> None:
        if not self.frames:  # allocated once and reused: a 1 GB array per rollout is churn
            for key, shape in self.obs_shape.items():
                rows = self.k - 1 + self.buffer_size
                self.frames[key] = np.zeros((rows, self.n_envs, *shape[1:]), self._storage_dtype(key))
        self.observations = {}
        self.last_start = np.full((self.buffer_size, self.n_envs), NO_START, dtype=np.int64)
        shape = (self.buffer_size, self.n_envs)
        self.actions = np.zeros((*shape, self.action_dim), dtype=self.action_space.dtype)
        for name in ("rewards", "returns", "episode_starts", "values", "log_probs", "advantages"):
            setattr(self, name, np.zeros(shape, dtype=np.float32))
        self.generator_ready = False
        super(RolloutBuffer, self).reset()

    def _rows(self, t: np.ndarray, e: np.ndarray) -> np.ndarray:
        """Frame rows (len(t), k) of the stacks at steps t of envs e, oldest first."""
        back = np.arange(self.k - 1, -1, -1)
        return self.k - 1 + np.maximum(t[:, None] - back, self.last_start[t, e][:, None])

    def add(  # type: ignore[override]
        self,
        obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        episode_start: np.ndarray,
        value: th.Tensor,
        log_prob: th.Tensor,
    ) -> None:
        pos, envs = self.pos, np.arange(self.n_envs)
        starts = np.asarray(episode_start, dtype=bool)
        previous = self.last_start[pos - 1] if pos > 0 else np.full(self.n_envs, NO_START)
        self.last_start[pos] = np.where(starts, pos, previous)
        for key, frames in self.frames.items():
            x = np.asarray(obs[key])
            if pos == 0:
                frames[: self.k] = x.swapaxes(0, 1)  # the stack carries the pre-rollout history
            else:
                frames[self.k - 1 + pos] = x[:, -1]
            if self.verify_stacks:
                rebuilt = frames[self._rows(np.full(self.n_envs, pos), envs), envs[:, None]]
                if not np.array_equal(rebuilt, x.astype(frames.dtype, copy=False)):
                    raise ValueError(
                        f"observation '{key}' at step {pos} is not the previous stack shifted by one "
                        "frame (or k copies at an episode start); this buffer cannot rebuild it. "
                        "Use frame_stack with padding_type='reset', or sb3's DictRolloutBuffer."
                    )
        self.actions[pos] = np.asarray(action).reshape((self.n_envs, self.action_dim))
        self.rewards[pos] = np.asarray(reward)
        self.episode_starts[pos] = np.asarray(episode_start)
        self.values[pos] = value.clone().cpu().numpy().flatten()
        self.log_probs[pos] = log_prob.clone().cpu().numpy().reshape(-1)
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True

    def get(  # type: ignore[override]
        self, batch_size: int | None = None
    ) -> Generator[DictRolloutBufferSamples, None, None]:
        assert self.full, "the rollout is not complete"
        total = self.buffer_size * self.n_envs
        indices = self.rng.permutation(total)
        if not self.generator_ready:
            for name in ("actions", "values", "log_probs", "advantages", "returns"):
                self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
            self.generator_ready = True
        batch_size = total if batch_size is None else batch_size
        for start in range(0, total, batch_size):
            yield self._get_samples(indices[start : start + batch_size])

    def _get_samples(self, batch_inds: np.ndarray, env: Any = None) -> DictRolloutBufferSamples:  # type: ignore[override]
        # swap_and_flatten orders samples env-major: flat index = env * buffer_size + step.
        e, t = np.divmod(batch_inds, self.buffer_size)
        rows = self._rows(t, e)
        observations = {}
        for key, frames in self.frames.items():
            x = th.as_tensor(frames[rows, e[:, None]]).to(self.device)
            observations[key] = x.float() if x.is_floating_point() else x
        return DictRolloutBufferSamples(
            observations=observations,
            actions=self.to_torch(self.actions[batch_inds].astype(np.float32, copy=False)),
            old_values=self.to_torch(self.values[batch_inds].flatten()),
            old_log_prob=self.to_torch(self.log_probs[batch_inds].flatten()),
            advantages=self.to_torch(self.advantages[batch_inds].flatten()),
            returns=self.to_torch(self.returns[batch_inds].flatten()),
        )

    def nbytes(self) -> int:
        arrays = list(self.frames.values()) + [
            self.last_start, self.actions, self.rewards, self.returns, self.episode_starts,
            self.values, self.log_probs, self.advantages,
        ]
        return int(sum(a.nbytes for a in arrays))
