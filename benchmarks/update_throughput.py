"""Seconds per M3L minibatch update at the paper's model size: fp32 eager and each fast path.

One update = CNNs, MAE (masked encoder + full decoder) and PPO (unmasked encoder + transformer
layer + MLPs) forward and backward, clipping, Adam step: ``PPOMAE.train()`` on a one-minibatch
rollout. Every path (fp32 eager, bf16 autocast, torch.compile, both) is a learner of its own with
the same initial weights, built in this one process and timed in turns (A B C D A B C D ...), so
the other load on a shared machine falls on all of them alike; the ratios to fp32 eager are the
figures. The fp32 eager path is what the release's speed compares with on the same machine
(3.84 / 4.10 s release vs 3.60 / 4.35 s ours per 64 samples, one AVX-512 + AMX VM); the
release's own number is printed only as context, never as a denominator, since it was measured on
another CPU. bf16 only pays on CPUs with AVX-512-BF16 or AMX (printed with the figures).

    python benchmarks/update_throughput.py                          # CPU, batch 64, all paths
    python benchmarks/update_throughput.py --paths fp32,bf16 --repeats 5
    python benchmarks/update_throughput.py --device cuda --batch 512 --bf16   # = --paths fp32,bf16
"""

from __future__ import annotations

import argparse
import os
import statistics

import torch as th
from _common import RELEASE, fill_buffer, machine_line, peak_rss_gb, synthetic_learner

from m3l.runs.measure import time_updates

# name: (bf16, compiled)
PATHS = {"fp32": (False, False), "bf16": (True, False), "compile": (False, True),
         "compile+bf16": (True, True)}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--paths", default="fp32,bf16,compile,compile+bf16",
                   help=f"comma-separated, from {', '.join(PATHS)}; the first is the denominator")
    p.add_argument("--bf16", action="store_true", help="shorthand for --paths fp32,bf16")
    p.add_argument("--micro-batch", type=int, default=None)
    p.add_argument("--repeats", type=int, default=3,
                   help="timed updates per path (after one warm-up)")
    p.add_argument("--threads", type=int, default=None)
    a = p.parse_args()
    paths = ["fp32", "bf16"] if a.bf16 else a.paths.split(",")
    if unknown := [x for x in paths if x not in PATHS]:
        p.error(f"unknown paths {unknown}; choose from {list(PATHS)}")
    if a.threads:
        th.set_num_threads(a.threads)
    learners = {}
    for name in paths:
        bf16, compiled = PATHS[name]
        learner = synthetic_learner(1, a.batch, a.batch, device=a.device, bf16=bf16,
                                    micro_batch=a.micro_batch, compile=compiled)
        fill_buffer(learner)
        learners[name] = learner
    # one warm-up each (allocator, kernels and, when compiled, the compilation itself), then in
    # turns; CUDA events with synchronisation on a GPU (m3l.runs.measure, as m3l.calibrate times them)
    timing = time_updates(learners, a.device, repeats=a.repeats)
    times = {name: t.seconds for name, t in timing.items()}
    cpu = {name: statistics.mean(t.cpu_seconds) for name, t in timing.items()}
    warmup = {name: t.first_call_s for name, t in timing.items()}

    print(machine_line())
    print(f"device={a.device} batch={a.batch} micro_batch={a.micro_batch} "
          f"threads={th.get_num_threads()} repeats={a.repeats} (interleaved) "
          f"load={os.getloadavg()[0]:.1f}")
    base = statistics.median(times[paths[0]])
    for name in paths:
        med = statistics.median(times[name])
        runs = [round(x, 2) for x in times[name]]
        print(f"{name:>13}: {med:6.2f} s per {a.batch}-sample update (all {runs}; CPU "
              f"{cpu[name]:.2f} s; first call {warmup[name]:.1f} s) -> "
              f"{a.batch / med:5.1f} samples/s, {base / med:.2f}x {paths[0]} "
              f"(CPU seconds: {cpu[paths[0]] / cpu[name]:.2f}x)")
    if a.device == "cpu":
        release = (RELEASE["update_s_per_64"] if a.batch == 64
                   else RELEASE["update_s_per_512"] * a.batch / 512)
        print(f"context only (another CPU): the release took {release:.1f} s per {a.batch} "
              "samples there")
        print(f"peak host RSS: {peak_rss_gb():.2f} GB")
    else:
        print(f"peak GPU memory: {th.cuda.max_memory_allocated() / 1e9:.2f} GB")


if __name__ == "__main__":
    main()
