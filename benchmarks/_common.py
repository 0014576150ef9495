"""Shared set-up for the benchmarks: the paper's shapes, a learner without env processes, and
the CPU that every figure is printed with.

The measuring code itself (timers, rates, the learner of a run config, update and rollout-forward
timing) lives in :mod:`m3l.runs.measure`, which ``python -m m3l.calibrate`` uses too, so that a
benchmark's figure and a calibration's constant are timed the same way. The learner is the real
PPOMAE (real buffer, real ``train()``); only the rollout is synthetic, so the update and memory
figures are those of training itself.

The release's figures (``RELEASE`` here, and the constants of the env benchmarks) were measured
for this project, not by the authors, on another 2-core VM of this kind whose CPU has AVX-512
and AMX. Matmul-bound figures (updates, end-to-end training) depend on those instructions, so a
ratio against the release mixes a code difference with a CPU difference unless both ran on the
same CPU: :func:`machine_line` goes with every figure, so a reader can tell.
"""

from __future__ import annotations

import os
import sys
import time

from gymnasium import spaces

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from m3l.algo import PPOMAE
from m3l.runs.calibration import cpu_info
from m3l.runs.measure import fill_buffer, learner_for, peak_rss_gb, stacked_spaces
from m3l.spec.load import parse_spec
from m3l.spec.schema import ModelConfig

PAPER_MODEL = ModelConfig().model_dump()
RELEASE = {  # the release, measured for this project on another 2-core VM (AVX-512, AMX CPU)
    "update_s_per_64": 3.7, "update_s_per_512": 59.0, "update_peak_gb_512": 10.3,
    "train_env_steps_per_s": 1.69, "rollout_steps_per_s": 8.0, "paper_config_peak_gb": (26, 29),
}


CPU_FLAGS = ("avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
RELEASE_MACHINE = ("release figures: measured for this project (not by the authors) on another "
                   "2-core VM of this kind, whose CPU has AVX-512 and AMX; a ratio is like-for-like "
                   "only where this machine's CPU is the same")


def machine_line() -> str:
    """One line naming this machine's CPU, cores and flags, printed with every benchmark figure."""
    model, flags = cpu_info()
    have = " ".join(f"{name}={'yes' if flags[name] else 'no'}" for name in CPU_FLAGS)
    return f"cpu: {model}; {os.cpu_count()} cores; {have}\n{RELEASE_MACHINE}"


def paper_config(*, n_envs: int = 1, rollout: int = 512, batch: int = 512, model: dict | None = None,
                 micro_batch: int | None = None, tactile_dtype: str = "float32", n_epochs: int = 1,
                 bf16: bool = False):
    """The run config of an M3L insertion run at the paper's shapes (k=4, 2 sensors, 3-D actions)."""
    return parse_spec({
        "experiment": "bench", "tasks": ["insertion"], "methods": ["m3l"], "seeds": [0],
        "train": {"n_envs": n_envs, "rollout": rollout, "batch_size": batch, "n_epochs": n_epochs,
                  "micro_batch": micro_batch, "tactile_dtype": tactile_dtype, "amp": "bf16" if bf16 else "none",
                  "total_steps": max(rollout, 10**6), "checkpoint_every": rollout},
        "model": model or PAPER_MODEL,
    }).runs()[0]


def paper_spaces() -> tuple[spaces.Dict, spaces.Box]:
    """The observation and action spaces of the paper's insertion runs (k=4, 2 sensors)."""
    return stacked_spaces(paper_config())


def synthetic_learner(
    n_envs: int, rollout: int, batch: int, *, model: dict | None = None, device: str = "cpu",
    bf16: bool = False, micro_batch: int | None = None, tactile_dtype: str = "float32",
    n_epochs: int = 1, compile: bool = False,
) -> PPOMAE:
    """The training learner of :func:`paper_config` (``m3l.runs.measure.learner_for``), without envs."""
    cfg = paper_config(n_envs=n_envs, rollout=rollout, batch=batch, model=model, micro_batch=micro_batch,
                       tactile_dtype=tactile_dtype, n_epochs=n_epochs, bf16=bf16)
    learner = learner_for(cfg, device, rollout=rollout, n_envs=n_envs, n_epochs=n_epochs)
    if compile:
        learner.compile_modules()
    return learner


def timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


__all__ = ["PAPER_MODEL", "RELEASE", "fill_buffer", "machine_line", "paper_config", "paper_spaces",
           "peak_rss_gb", "synthetic_learner", "timed"]
