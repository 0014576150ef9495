"""End-to-end training throughput on insertion: fp32 eager and each fast path, in one process.

n_envs 2, rollout 256, batch 64, 10 epochs (40 minibatch updates per rollout), the paper's model,
real subprocess envs (32x32 pads unless --pads 8). Every path (fp32, bf16, compile, compile+bf16)
is a learner of its own on the same envs, timed in turns (A B A B ...: each collects a rollout
from where the previous one left the envs, then updates), so a shared machine's other load falls
on all of them alike; the ratios to the first path are the figures. ``--epochs 1`` times 4 updates
per rollout instead of 40, and the 10-epoch figure is then projected from the measured rollout
and per-update times (printed as such). The rollout-time forward (batch = n_envs) is also timed on
its own: sb3's no_grad against the inference mode that PPOMAE's rollouts use.

The release's end-to-end speed is printed as context only: it was measured on another CPU.

    python benchmarks/train_throughput.py --paths fp32,bf16 --epochs 1 --iterations 2
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch as th
from _common import RELEASE, machine_line
from stable_baselines3.common.logger import configure

from m3l.runs.measure import rollout_forward_times
from m3l.runs.train import build_model, make_training_env
from m3l.spec.load import parse_spec

PATHS = {"fp32": ("none", False), "bf16": ("bf16", False), "compile": ("none", True),
         "compile+bf16": ("bf16", True)}
CARRIED = ("_last_obs", "_last_episode_starts", "_last_original_obs")


def time_rollout_forward(models: dict, env, repeats: int = 20) -> dict[str, dict[str, float]]:
    """Median seconds of one rollout step's policy call at batch n_envs, sb3's no_grad vs
    inference mode (m3l.runs.measure.rollout_forward_times: the same timing as m3l.calibrate's)."""
    obs = env.reset()
    device = next(iter(models.values())).device
    times = rollout_forward_times({n: m.policy for n, m in models.items()}, obs, device,
                                  modes=("no_grad", "inference_mode"), repeats=repeats)
    return {n: {m: statistics.median(v) for m, v in modes.items()} for n, modes in times.items()}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--iterations", type=int, default=2, help="timed rollout+update rounds per path")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--pads", type=int, default=32)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--method", default="m3l")
    p.add_argument("--paths", default="fp32,bf16",
                   help=f"comma-separated, from {', '.join(PATHS)}; the first is the denominator")
    a = p.parse_args()
    paths = a.paths.split(",")
    if unknown := [x for x in paths if x not in PATHS]:
        p.error(f"unknown paths {unknown}; choose from {list(PATHS)}")
    if a.threads:
        th.set_num_threads(a.threads)

    def config(amp: str):
        return parse_spec({
            "experiment": "bench", "tasks": ["insertion"], "methods": [a.method], "seeds": [0],
            "train": {"n_envs": 2, "rollout": 256, "batch_size": 64, "n_epochs": a.epochs,
                      "total_steps": 10**6, "amp": amp},
            "env": {"pad_resolution": a.pads},
        }).runs()[0]

    env = make_training_env(config("none"))
    try:
        models, callbacks = {}, {}
        for name in paths:
            amp, compiled = PATHS[name]
            model = build_model(config(amp), env)
            if compiled:
                model.compile_modules()
            model.set_logger(configure(None, []))
            _, callbacks[name] = model._setup_learn(10**6, None)
            models[name] = model
        forward = time_rollout_forward(models, env)
        for name in paths:
            _, callbacks[name] = models[name]._setup_learn(10**6, None)  # each resets the envs
        carried = {key: getattr(models[paths[-1]], key) for key in CARRIED}  # the last reset's

        roll: dict[str, list[float]] = {n: [] for n in paths}
        upd: dict[str, list[float]] = {n: [] for n in paths}
        first = {}
        for it in range(a.iterations + 1):  # round 0 warms up (allocator; compilation if compiled)
            for name, model in models.items():
                for key in CARRIED:
                    setattr(model, key, carried[key])
                t0 = time.perf_counter()
                model.collect_rollouts(model.env, callbacks[name], model.rollout_buffer,
                                       model.n_steps)
                t1 = time.perf_counter()
                model.train()
                t2 = time.perf_counter()
                carried = {key: getattr(model, key) for key in CARRIED}
                if it == 0:
                    first[name] = t2 - t0
                else:
                    roll[name].append(t1 - t0)
                    upd[name].append(t2 - t1)

        updates = a.epochs * 256 // 64
        print(machine_line())
        print(f"insertion, pads {a.pads}, 2 envs, rollout 256, batch 64, {a.epochs} epochs "
              f"({updates} updates per rollout), paper model, threads {th.get_num_threads()}, "
              f"{a.iterations} interleaved iterations per path, load {os.getloadavg()[0]:.1f}")
        e2e = {}
        for name in paths:
            r, total = statistics.median(roll[name]), statistics.median(upd[name])
            e2e[name] = (r, total / updates, 256 / (r + total), 256 / (r + 40 * total / updates))
        base = e2e[paths[0]]
        for name in paths:
            r, u, measured, projected = e2e[name]
            f = forward[name]
            how = "projected" if a.epochs != 10 else "measured"
            print(f"{name:>13}: rollout {256 / r:5.1f} env steps/s ({r:.1f} s), update {u:.2f} s "
                  f"per 64 samples; end-to-end {measured:.2f} env steps/s at {a.epochs} epochs "
                  f"({measured / base[2]:.2f}x {paths[0]}), 10 epochs {how} {projected:.2f} "
                  f"({projected / base[3]:.2f}x); warm-up round {first[name]:.0f} s")
            print(f"{'':>13}  rollout forward (batch 2): no_grad {1e3 * f['no_grad']:.1f} ms, "
                  f"inference_mode {1e3 * f['inference_mode']:.1f} ms "
                  f"({f['no_grad'] / f['inference_mode']:.2f}x)")
        print(f"context only (another CPU): the release trained at "
              f"{RELEASE['train_env_steps_per_s']} env steps/s there "
              f"(rollouts {RELEASE['rollout_steps_per_s']} steps/s)")
    finally:
        env.close()


if __name__ == "__main__":
    main()
