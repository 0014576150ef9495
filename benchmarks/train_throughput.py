"""End-to-end training throughput on insertion: env steps/s including the updates.

n_envs 2, rollout 256, batch 64, 10 epochs (40 minibatch updates per rollout), the paper's model,
real subprocess envs (32x32 pads unless --pads 8). The release on a 2-core CPU: 1.69 env steps/s
(rollouts 8 steps/s, 3.0 s per 64-sample update), measured for this project (not by the authors)
on another VM whose CPU has AVX-512 and AMX; the output names this machine's CPU and flags.

    python benchmarks/train_throughput.py --iterations 1
"""

from __future__ import annotations

import argparse
import time

import torch as th
from _common import RELEASE, machine_line

from m3l.spec import parse_spec
from m3l.train import build_model, make_training_env


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--iterations", type=int, default=1)
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--pads", type=int, default=32)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--method", default="m3l")
    a = p.parse_args()
    print(machine_line())
    if a.threads:
        th.set_num_threads(a.threads)
    cfg = parse_spec({
        "experiment": "bench", "tasks": ["insertion"], "methods": [a.method], "seeds": [0],
        "train": {"n_envs": 2, "rollout": 256, "batch_size": 64, "n_epochs": a.epochs, "total_steps": 10**6},
        "env": {"pad_resolution": a.pads},
    }).runs()[0]
    env = make_training_env(cfg)
    try:
        model = build_model(cfg, env)
        from stable_baselines3.common.logger import configure

        model.set_logger(configure(None, []))
        _, callback = model._setup_learn(10**6, None)
        roll = upd = 0.0
        steps = 0
        for _ in range(a.iterations):
            t0 = time.perf_counter()
            model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
            t1 = time.perf_counter()
            model.train()
            t2 = time.perf_counter()
            roll, upd, steps = roll + t1 - t0, upd + t2 - t1, steps + 256
        n_updates = a.iterations * a.epochs * 256 // 64
        fps = steps / (roll + upd)
        print(f"insertion, pads {a.pads}, 2 envs, rollout 256, batch 64, {a.epochs} epochs, paper model, threads {th.get_num_threads()}")
        print(f"rollout: {steps / roll:.1f} env steps/s; update: {upd / n_updates:.2f} s per 64-sample minibatch")
        print(f"end-to-end: {fps:.2f} env steps/s; release {RELEASE['train_env_steps_per_s']} -> "
              f"{fps / RELEASE['train_env_steps_per_s']:.2f}x (target >= 3x)")
    finally:
        env.close()


if __name__ == "__main__":
    main()
