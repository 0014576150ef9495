"""Peak host memory of a paper-size configuration: 8 envs x 4096 steps, batch 512, paper model.

Allocates and fills the real rollout buffer (32768 samples), computes GAE, then runs one real
minibatch update of 512 samples (MAE + PPO forward/backward, clip, Adam) and reports the
process's peak RSS. The release needs about 26-29 GB for this (float32 buffer, its flattened
copy, ~9 GB of batch-512 activations). Env processes are not included (each is a separate
MuJoCo process in both implementations).

    python benchmarks/peak_memory.py                  # micro_batch 128 (the default)
    python benchmarks/peak_memory.py --micro-batch 0  # whole minibatch at once
"""

from __future__ import annotations

import argparse
import itertools
import time

import torch as th
from _common import RELEASE, fill_buffer, machine_line, peak_rss_gb, synthetic_learner


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--micro-batch", type=int, default=128)
    p.add_argument("--tactile-dtype", default="float32")
    p.add_argument("--threads", type=int, default=None)
    a = p.parse_args()
    print(machine_line())
    if a.threads:
        th.set_num_threads(a.threads)
    micro = a.micro_batch or None
    learner = synthetic_learner(8, 32768, 512, micro_batch=micro, tactile_dtype=a.tactile_dtype)
    t = time.perf_counter()
    fill_buffer(learner)
    print(f"buffer: {learner.rollout_buffer.nbytes() / 1e9:.2f} GB filled in {time.perf_counter() - t:.0f} s; "
          f"peak RSS so far {peak_rss_gb():.2f} GB")
    full_get = learner.rollout_buffer.get
    learner.rollout_buffer.get = lambda batch_size=None: itertools.islice(full_get(batch_size), 1)
    t = time.perf_counter()
    learner.train()  # n_epochs=1, one minibatch of 512
    print(f"one 512-sample minibatch update: {time.perf_counter() - t:.1f} s (micro_batch={micro})")
    peak = peak_rss_gb()
    lo, hi = RELEASE["paper_config_peak_gb"]
    print(f"peak host RSS: {peak:.2f} GB (target <= 12 GB; release {lo}-{hi} GB -> {peak / lo:.0%}-{peak / hi:.0%} of it)")


if __name__ == "__main__":
    main()
