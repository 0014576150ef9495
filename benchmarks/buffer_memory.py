"""Rollout-buffer bytes per sample at the paper's observation shapes (k=4, 2 sensors).

Compares the release's layout (sb3 2.3 DictRolloutBuffer, the env's float images: everything
float32), sb3 2.9's DictRolloutBuffer with our uint8 image space, and CompactDictRolloutBuffer.
sb3's ``get()`` also builds a flattened copy of every observation array (swap_and_flatten), so its
peak is twice its storage; ours indexes the stored frames and makes no copy.

    python benchmarks/buffer_memory.py
"""

from __future__ import annotations

import numpy as np
from _common import machine_line, paper_spaces
from gymnasium import spaces
from stable_baselines3.common.buffers import DictRolloutBuffer

from m3l.algo import CompactDictRolloutBuffer

PAPER_SAMPLES, N_ENVS = 32768, 8
STEPS = PAPER_SAMPLES // N_ENVS


def obs_bytes(buf) -> float:
    stores = buf.frames if isinstance(buf, CompactDictRolloutBuffer) else buf.observations
    return sum(a.nbytes for a in stores.values())


def main() -> None:
    """Buffers are built at the paper's size; numpy's zeros are lazily mapped, so nothing is touched."""
    obs, act = paper_spaces()
    release_obs = spaces.Dict({k: spaces.Box(-np.inf, np.inf, s.shape, np.float32) for k, s in obs.spaces.items()})
    rows = [
        ("release: sb3 DictRolloutBuffer, float32 obs", DictRolloutBuffer(STEPS, release_obs, act, "cpu", n_envs=N_ENVS), 2),
        ("sb3 2.9 DictRolloutBuffer, uint8 image space", DictRolloutBuffer(STEPS, obs, act, "cpu", n_envs=N_ENVS), 2),
        ("CompactDictRolloutBuffer, float32 taxels (exact)", CompactDictRolloutBuffer(STEPS, obs, act, "cpu", n_envs=N_ENVS), 1),
        ("CompactDictRolloutBuffer, float16 taxels", CompactDictRolloutBuffer(STEPS, obs, act, "cpu", n_envs=N_ENVS, tactile_dtype="float16"), 1),
    ]
    base = obs_bytes(rows[0][1]) / PAPER_SAMPLES
    print(machine_line())
    print(f"observations of {PAPER_SAMPLES} samples (8 envs x 4096), k=4, image 64x64x3, 2 x 3x32x32 taxels")
    print(f"{'layout':52s} {'B/sample':>9s} {'vs release':>10s} {'GB':>6s} {'peak GB':>8s}")
    for name, buf, peak_factor in rows:
        per = obs_bytes(buf) / PAPER_SAMPLES
        total = per * PAPER_SAMPLES / 1e9
        print(f"{name:52s} {per:9.0f} {per / base:10.1%} {total:6.2f} {total * peak_factor:8.2f}")
    print("peak = storage + sb3's flattened copy in get(); the compact buffer makes none")


if __name__ == "__main__":
    main()
