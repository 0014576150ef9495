"""Shared set-up for the benchmarks: the paper's shapes, a learner without env processes, and
the CPU that every figure is printed with.

The learner is the real PPOMAE (real buffer, real ``train()``); only the rollout is synthetic,
so the update and memory figures are those of training itself.

The release's figures (``RELEASE`` here, and the constants of the env benchmarks) were measured
for this project, not by the authors, on another 2-core VM of this kind whose CPU has AVX-512
and AMX. Matmul-bound figures (updates, end-to-end training) depend on those instructions, so a
ratio against the release mixes a code difference with a CPU difference unless both ran on the
same CPU: :func:`machine_line` goes with every figure, so a reader can tell.
"""

from __future__ import annotations

import os
import platform
import resource
import sys
import time

import numpy as np
import torch as th
from gymnasium import spaces

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from m3l.algo import PPOMAE, CompactDictRolloutBuffer
from m3l.models.policy import M3LPolicy
from m3l.spec import ModelConfig

PAPER_MODEL = ModelConfig().model_dump()
RELEASE = {  # the release, measured for this project on another 2-core VM (AVX-512, AMX CPU)
    "update_s_per_64": 3.7, "update_s_per_512": 59.0, "update_peak_gb_512": 10.3,
    "train_env_steps_per_s": 1.69, "rollout_steps_per_s": 8.0, "paper_config_peak_gb": (26, 29),
}


CPU_FLAGS = ("avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
RELEASE_MACHINE = ("release figures: measured for this project (not by the authors) on another "
                   "2-core VM of this kind, whose CPU has AVX-512 and AMX; a ratio is like-for-like "
                   "only where this machine's CPU is the same")


def cpu_info() -> tuple[str, dict[str, bool]]:
    """(CPU model, which of CPU_FLAGS it has): what decides matmul speed on a CPU-only VM."""
    model, flags = "", set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and not model:
                    model = value.strip()
                elif key.strip() == "flags":
                    flags = set(value.split())
                    break
    except OSError:  # not Linux: the model only, flags unknown (reported as no)
        pass
    return model or platform.processor() or platform.machine(), {f: f in flags for f in CPU_FLAGS}


def machine_line() -> str:
    """One line naming this machine's CPU, cores and flags, printed with every benchmark figure."""
    model, flags = cpu_info()
    have = " ".join(f"{name}={'yes' if on else 'no'}" for name, on in flags.items())
    return f"cpu: {model}; {os.cpu_count()} cores; {have}\n{RELEASE_MACHINE}"


def paper_spaces(k: int = 4, num_tactile: int = 2, action_dim: int = 3) -> tuple[spaces.Dict, spaces.Box]:
    obs = spaces.Dict({
        "image": spaces.Box(0, 255, (k, 64, 64, 3), np.uint8),
        "tactile": spaces.Box(-np.inf, np.inf, (k, 3 * num_tactile, 32, 32), np.float32),
    })
    return obs, spaces.Box(-1.0, 1.0, (action_dim,), np.float32)


def synthetic_learner(
    n_envs: int, rollout: int, batch: int, *, model: dict | None = None, device: str = "cpu",
    bf16: bool = False, micro_batch: int | None = None, tactile_dtype: str = "float32",
    n_epochs: int = 1, buffer_class: type = CompactDictRolloutBuffer, compile: bool = False,
) -> PPOMAE:
    obs_space, act_space = paper_spaces()
    kwargs = {"rollout_buffer_kwargs": {"tactile_dtype": tactile_dtype, "seed": 0}} \
        if buffer_class is CompactDictRolloutBuffer else {}
    learner = PPOMAE(
        M3LPolicy, None, _init_setup_model=False, n_steps=rollout // n_envs, batch_size=batch,
        n_epochs=n_epochs, learning_rate=1e-4, seed=0, device=device,
        policy_kwargs={"model": model or PAPER_MODEL}, rollout_buffer_class=buffer_class,
        micro_batch=micro_batch, amp_dtype=th.bfloat16 if bf16 else None, compile=compile, **kwargs,
    )
    learner.observation_space, learner.action_space, learner.n_envs = obs_space, act_space, n_envs
    learner._setup_model()
    from stable_baselines3.common.logger import configure

    learner.set_logger(configure(None, []))
    return learner


def fill_buffer(learner: PPOMAE, seed: int = 0) -> None:
    """Random frames and returns, as if a rollout had just been collected."""
    rng = np.random.default_rng(seed)
    rb = learner.rollout_buffer
    if isinstance(rb, CompactDictRolloutBuffer):
        stores = rb.frames
    else:
        stores = rb.observations
    for arr in stores.values():
        for i in range(arr.shape[0]):  # row by row: no full-size temporary
            if arr.dtype == np.uint8:
                arr[i] = rng.integers(0, 256, arr.shape[1:], dtype=np.uint8)
            else:
                arr[i] = rng.standard_normal(arr.shape[1:], dtype=np.float32).astype(arr.dtype)
    rb.rewards[:] = rng.standard_normal(rb.rewards.shape)
    rb.values[:] = rng.standard_normal(rb.values.shape)
    rb.log_probs[:] = -rng.random(rb.log_probs.shape)
    rb.actions[:] = rng.uniform(-1, 1, rb.actions.shape)
    rb.pos, rb.full = rb.buffer_size, True
    rb.compute_returns_and_advantage(th.zeros(rb.n_envs), np.zeros(rb.n_envs))


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kB on Linux


def timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out
