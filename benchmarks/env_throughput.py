"""Env throughput: steps/s (random actions, one process) and reset time, against the release.

    python benchmarks/env_throughput.py [--task insertion door hand] [--steps 300]

The release's figures were measured for this project (not by the authors) on another 2-core VM
of this kind (Mesa EGL) whose CPU has AVX-512 and AMX: insertion ~53 steps/s touch-only and ~8
steps/s vision+touch at 32x32 pads, 2.1-3.3 s per reset. Rendering (llvmpipe) and physics run on
the CPU, so every table is printed with this machine's CPU model and flags.
Door and hand have their own scripts beside this one; ``--task`` runs them from here.
"""

from __future__ import annotations

import argparse
import os
import runpy
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from _common import machine_line

RELEASE = {"touch": 53.0, "vision_and_touch": 8.0, "reset_s": 2.1}
TARGET = {"touch": 2.0, "vision_and_touch": 5.0, "reset_s": 0.3}


def bench_insertion(steps: int, resets: int) -> None:
    from m3l.envs.insertion import _GRASP_CACHE, CONDITION_PEGS, InsertionEnv

    print(machine_line())
    print(f"{'pads':>5} {'state_type':>17} {'steps/s':>8} {'x release':>9} {'target':>7} "
          f"{'reset cold s':>12} {'reset warm ms':>13}")
    for pads in (32, 8):
        for state_type in ("touch", "vision_and_touch"):
            env = InsertionEnv(state_type=state_type, pad_resolution=pads)
            _GRASP_CACHE.clear()
            t = time.perf_counter()
            for k, peg in enumerate(CONDITION_PEGS["train"]):  # first visit of every peg
                env.reset(seed=k, options={"peg": peg})
            cold = (time.perf_counter() - t) / len(CONDITION_PEGS["train"])
            t = time.perf_counter()
            for k in range(resets):
                env.reset(seed=100 + k)
            warm = (time.perf_counter() - t) / resets
            rng = np.random.default_rng(0)
            env.reset(seed=0)
            t = time.perf_counter()
            for _ in range(steps):
                _, _, terminated, _, _ = env.step(rng.uniform(-1, 1, 3))
                if terminated:
                    env.reset()
            rate = steps / (time.perf_counter() - t)
            env.close()
            ratio = rate / RELEASE[state_type]
            goal = f">={TARGET[state_type]:.0f}x" if pads == 32 else "-"
            print(f"{pads:>5} {state_type:>17} {rate:8.1f} {ratio:8.1f}x {goal:>7} {cold:12.3f} {warm * 1e3:13.2f}")
    print(f"release reset: {RELEASE['reset_s']}-3.3 s (model rebuilt + 360 scripted grasp steps); "
          f"target <= {TARGET['reset_s']} s. 'cold' = first reset of a peg (grasp simulated once "
          f"and cached), 'warm' = every later reset.")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", nargs="+", default=["insertion", "door", "hand"],
                        choices=["insertion", "door", "hand"])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--resets", type=int, default=50)
    args = parser.parse_args(argv)
    for task in args.task:
        print(f"\n== {task} ==", flush=True)
        if task == "insertion":
            bench_insertion(args.steps, args.resets)
        else:
            script = Path(__file__).with_name(f"{task}_throughput.py")
            if not script.exists():
                print(f"{script.name} is missing: the {task} env has not landed")
                continue
            sys.argv = [str(script)]
            runpy.run_path(str(script), run_name="__main__")


if __name__ == "__main__":
    main()
