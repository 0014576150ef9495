"""Samples/s of one M3L minibatch update at the paper's model size.

One update = CNNs, MAE (masked encoder + full decoder) and PPO (unmasked encoder + transformer
layer + MLPs) forward and backward, clipping, Adam step: ``PPOMAE.train()`` on a one-minibatch
rollout. Release on a 2-core CPU: 3.7 s per 64 samples (17.3 samples/s), 59 s per 512, measured
for this project (not by the authors) on another VM whose CPU has AVX-512 and AMX: matmul speed,
hence this figure, depends on those, so the output names this machine's CPU and flags.

    python benchmarks/update_throughput.py                      # CPU, batch 64
    python benchmarks/update_throughput.py --device cuda --batch 512 --bf16
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics

import torch as th
from _common import RELEASE, fill_buffer, machine_line, peak_rss_gb, synthetic_learner, timed


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--bf16", action="store_true", help="autocast bf16 (GPU)")
    p.add_argument("--micro-batch", type=int, default=None)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--release-like", action="store_true",
                   help="same-machine baseline: CNNs run twice (MAE and PPO), explicit softmax attention")
    p.add_argument("--compare", action="store_true",
                   help="alternate ours / release-like in one process (same load), report both")
    a = p.parse_args()
    print(machine_line())
    if a.threads:
        th.set_num_threads(a.threads)
    learner = synthetic_learner(1, a.batch, a.batch, device=a.device, bf16=a.bf16, micro_batch=a.micro_batch)
    if a.release_like:
        from m3l.models.encoder import Attention

        Attention.fused, learner.share_cnn = False, False
    fill_buffer(learner)
    learner.train()  # warm-up (allocator, kernels)
    if a.device.startswith("cuda"):
        th.cuda.synchronize()
        th.cuda.reset_peak_memory_stats()

    def step() -> None:
        learner.train()
        if a.device.startswith("cuda"):
            th.cuda.synchronize()

    if a.compare:
        from m3l.models.encoder import Attention

        result = {True: [], False: []}
        for i in range(2 * a.repeats):
            ours = i % 2 == 0
            Attention.fused, learner.share_cnn = ours, ours
            result[ours] += timed(step, 1)
        med = {k: statistics.median(v) for k, v in result.items()}
        print(f"alternating, {a.repeats} each, load {os.getloadavg()[0]:.1f}: ours {med[True]:.2f} s, "
              f"release-like {med[False]:.2f} s per {a.batch}-sample update -> speed-up {med[False] / med[True]:.2f}x")
        return
    cpu0 = resource.getrusage(resource.RUSAGE_SELF).ru_utime
    times = timed(step, a.repeats)
    cpu = (resource.getrusage(resource.RUSAGE_SELF).ru_utime - cpu0) / a.repeats
    best, med = min(times), statistics.median(times)
    sps = a.batch / med
    print(f"device={a.device} batch={a.batch} bf16={a.bf16} micro_batch={a.micro_batch} "
          f"threads={th.get_num_threads()} release_like={a.release_like} load={os.getloadavg()[0]:.1f}")
    print(f"process CPU seconds per update: {cpu:.2f} (wall/CPU shows how much of the cores it got)")
    print(f"seconds per minibatch update: median {med:.3f} (best {best:.3f}, all {[round(t, 3) for t in times]})")
    print(f"samples/s: {sps:.1f} (best {a.batch / best:.1f})")
    if a.device == "cpu":
        release = 64 / RELEASE["update_s_per_64"] if a.batch == 64 else 512 / RELEASE["update_s_per_512"]
        print(f"release samples/s at this batch: {release:.1f}; ratio {sps / release:.2f}x (target >= 2x)")
        print(f"peak host RSS: {peak_rss_gb():.2f} GB")
    else:
        print(f"peak GPU memory: {th.cuda.max_memory_allocated() / 1e9:.2f} GB")


if __name__ == "__main__":
    main()
