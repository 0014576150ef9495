"""Env steps/s of m3l/HandRotate-v0 beside the stock gymnasium-robotics env, in one process.

    MUJOCO_GL=egl python benchmarks/hand_throughput.py [--steps 100] [--rounds 3]

The stock env is ``HandManipulateBlockRotateZDense-v1`` stepping and rendering 64x64 (its own
``MujocoRenderer``, the model's 4x multisampling, an ``mj_forward`` per frame). Ours renders 64x64
directly with one persistent renderer (multisampling off by default, a low-poly forearm; see
``m3l/envs/hand.py``). "vision+touch, 4x MSAA" is ours with the stock's multisampling, and
"vision+touch" minus "vision" isolates what the 17 touch sensors cost.

The machine is shared, so the variants are interleaved step by step and the median step time is
reported (steps/s from the mean step time in brackets). Targets: at least 2x the
release's 26.5 steps/s vision+touch, and at most 30% over the stock env's step time. The
release's figure was measured for this project (not by the authors) on another 2-core VM whose
CPU has AVX-512 and AMX; the report names this machine's CPU.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

# m3l.envs before gymnasium_robotics (which imports mujoco): it sets MUJOCO_GL, which mujoco
# reads when imported, and silences the import notices (docs/pitfalls.md#headless-rendering)
from m3l.envs.hand import HandRotateEnv

# isort: split
import gymnasium as gym
import gymnasium_robotics
import numpy as np
from _common import machine_line

RELEASE_STEPS_PER_S = 26.5  # the release, vision+touch, measured on another 2-core VM (AVX-512, AMX)
STOCK_ID = "HandManipulateBlockRotateZDense-v1"


def _stock_env() -> tuple[gym.Env, Callable[[np.ndarray], None]]:
    gym.register_envs(gymnasium_robotics)
    env = gym.make(STOCK_ID, render_mode="rgb_array", width=64, height=64).unwrapped

    def step(action: np.ndarray) -> None:
        env.step(action)
        env.render()

    return env, step


def _ours(**kwargs) -> Callable[[], tuple[gym.Env, Callable[[np.ndarray], None]]]:
    def make() -> tuple[gym.Env, Callable[[np.ndarray], None]]:
        env = HandRotateEnv(**kwargs)
        return env, env.step

    return make


VARIANTS: dict[str, Callable[[], tuple[gym.Env, Callable[[np.ndarray], None]]]] = {
    "stock gymnasium-robotics, render 64x64": _stock_env,
    "m3l vision+touch": _ours(state_type="vision_and_touch"),
    "m3l vision+touch, 4x MSAA": _ours(state_type="vision_and_touch", antialias=True),
    "m3l vision": _ours(state_type="vision"),
    "m3l touch": _ours(state_type="touch"),
}


def measure(steps: int = 100, rounds: int = 3, seed: int = 0) -> dict[str, dict[str, float]]:
    """Seconds per step of each variant: median and mean of the per-step times.

    The variants are interleaved step by step (every variant takes step t before any takes step
    t + 1), so load from other users on a shared machine lands on all of them alike. Each round
    starts from a fresh reset (not timed); every variant sees the same actions.
    """
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, 20)).astype(np.float32)
    envs = {name: make() for name, make in VARIANTS.items()}
    times: dict[str, list[float]] = {name: [] for name in VARIANTS}
    try:
        for env, step in envs.values():  # warm-up: GL contexts, caches
            env.reset(seed=seed)
            for a in actions[:5]:
                step(a)
        for r in range(rounds):
            for env, _ in envs.values():
                env.reset(seed=seed + r)
            for a in actions:
                for name, (_, step) in envs.items():
                    start = time.perf_counter()
                    step(a)
                    times[name].append(time.perf_counter() - start)
    finally:
        for env, _ in envs.values():
            env.close()
    return {
        name: {"median_s": float(np.median(t)), "mean_s": float(np.mean(t))}
        for name, t in times.items()
    }


def report(results: dict[str, dict[str, float]]) -> str:
    stock = results["stock gymnasium-robotics, render 64x64"]["median_s"]
    lines = [f"{'variant':40s} {'steps/s':>16s} {'ms/step':>8s} {'vs stock':>9s}"]
    for name, r in results.items():
        rate, mean_rate = 1.0 / r["median_s"], 1.0 / r["mean_s"]
        overhead = 100.0 * (r["median_s"] / stock - 1.0)
        lines.append(
            f"{name:40s} {rate:7.1f} [{mean_rate:6.1f}] {1e3 * r['median_s']:8.2f} "
            f"{overhead:+8.1f}%"
        )
    vt = results["m3l vision+touch"]["median_s"]
    vt_aa = results["m3l vision+touch, 4x MSAA"]["median_s"]
    vision = results["m3l vision"]["median_s"]
    met = "met" if 1 / vt >= 2 * RELEASE_STEPS_PER_S else "NOT met"
    lines += [
        "",
        (f"release (480x480 render + resize): {RELEASE_STEPS_PER_S} steps/s vision+touch; "
         f"target >= {2 * RELEASE_STEPS_PER_S:.0f}: m3l vision+touch {1 / vt:.1f} steps/s ({met})"),
        (f"step time over stock (target <= 30%): default {100 * (vt / stock - 1):+.1f}%, "
         f"same 4x MSAA as stock {100 * (vt_aa / stock - 1):+.1f}%"),
        (f"touch sensors alone (vision+touch - vision): {1e3 * (vt - vision):+.2f} ms/step "
         f"= {100 * (vt - vision) / stock:+.1f}% of the stock step"),
        "",
        machine_line(),
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="timed steps per round")
    parser.add_argument("--rounds", type=int, default=3, help="round-robin repeats")
    args = parser.parse_args()
    print(report(measure(args.steps, args.rounds)))


if __name__ == "__main__":
    main()
