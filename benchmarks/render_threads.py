"""llvmpipe's rasteriser threads against one thread per process, on every task's default picture.

Mesa's llvmpipe (the software rasteriser behind ``MUJOCO_GL=egl`` on a machine without a GPU)
starts one rasteriser thread per core in every process that renders. Where several renderers
share the cores (two envs, two runs) those threads compete, so ``LP_NUM_THREADS=1`` looked like
a free gain; measured, it is not one (README, Benchmarks), and the harness leaves Mesa's default.
Each setting runs in its own process (Mesa reads the variable once), in turns, ``solo`` (one
process, the machine otherwise as it is) and ``pair`` (two at once, as two envs or two runs on
a 2-core machine); every frame's digest must be the same under both settings.

    MUJOCO_GL=egl python benchmarks/render_threads.py [--task door insertion hand] [--steps 40]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

SETTINGS = {"Mesa's default (a thread per core)": None, "LP_NUM_THREADS=1": "1"}


def child(task: str, steps: int) -> None:
    """One env, random actions, resets included; prints steps/s, CPU ms per step and a digest."""
    import gymnasium as gym
    import numpy as np

    import m3l.envs  # noqa: F401  (MUJOCO_GL)
    from m3l.catalog import TASK_TABLE

    env = gym.make(TASK_TABLE[task].env_id, state_type="vision_and_touch").unwrapped
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, *env.action_space.shape)).astype(np.float32)
    digest = hashlib.sha256()
    wall, cpu = time.perf_counter(), time.process_time()
    for action in actions:
        obs, *_ = env.step(action)
        digest.update(np.ascontiguousarray(obs["image"]).tobytes())
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    print(json.dumps({"rate": steps / wall, "cpu_ms": 1e3 * cpu / steps, "digest": digest.hexdigest()[:16]}))


def measure(task: str, steps: int, threads: str | None, copies: int) -> list[dict]:
    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    env["LP_NUM_THREADS"] = threads if threads is not None else str(os.cpu_count())  # Mesa's default
    cmd = [sys.executable, __file__, "--child", task, "--steps", str(steps)]
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
             for _ in range(copies)]
    return [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]


def main(argv: list[str] | None = None) -> None:
    from _common import machine_line

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", nargs="+", default=["door", "insertion", "hand"])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return child(args.child, args.steps)
    print(machine_line(), f"load average {os.getloadavg()[0]:.1f}", sep="; ")
    print(f"{'task':>9} {'mode':>5} {'setting':>38} {'steps/s per env':>16} {'CPU ms/step':>11} {'vs default':>10}")
    for task in args.task:
        digests = set()
        for mode, copies in (("solo", 1), ("pair", 2)):
            rates: dict[str, list[float]] = {name: [] for name in SETTINGS}
            cpus: dict[str, list[float]] = {name: [] for name in SETTINGS}
            for _ in range(args.rounds):  # in turns: drifting load falls on both settings alike
                for name, threads in SETTINGS.items():
                    for row in measure(task, args.steps, threads, copies):
                        rates[name].append(row["rate"])
                        cpus[name].append(row["cpu_ms"])
                        digests.add(row["digest"])
            base = sum(rates[next(iter(SETTINGS))])
            for name in SETTINGS:
                rate, cpu = sum(rates[name]) / len(rates[name]), sum(cpus[name]) / len(cpus[name])
                print(f"{task:>9} {mode:>5} {name:>38} {rate:16.1f} {cpu:11.1f} "
                      f"{sum(rates[name]) / base:9.2f}x", flush=True)
        print(f"{task:>9} frames identical under both settings: {len(digests) == 1}", flush=True)


if __name__ == "__main__":
    main()
