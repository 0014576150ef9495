"""Env steps/s of m3l/HandRotate-v0 beside the stock gymnasium-robotics env, in one process.

    MUJOCO_GL=egl python benchmarks/hand_throughput.py [--steps 100] [--rounds 3]
        [--baseline-dir /tmp/hand_base]   # an older checkout's hand env, timed in the same turns

The stock env is ``HandManipulateBlockRotateZDense-v1`` stepping and rendering 64x64 (its own
``MujocoRenderer``, the model's 4x multisampling, an ``mj_forward`` per frame). Ours by default
renders the release's picture: 480x480 with 4x multisampling and the detailed forearm, resized
to 64x64 with area interpolation (``image_mode="release"``); "fast image" is the direct 64x64
path (``image_mode="fast"``: no multisampling, the low-poly forearm), a different picture.
"vision+touch" minus "vision" isolates what the 17 touch sensors cost. ``--baseline-dir`` loads
``m3l/envs/hand.py`` of another checkout (e.g. ``git worktree add /tmp/hand_base 69f2c0b``) as a
module of its own, running against this tree's shared modules (tactile, rendering), so the
before/after ratio is measured in the same turns on the same machine.

The machine is shared, so the variants are interleaved step by step and the median step time is
reported (steps/s from the mean step time in brackets); each round's reset is timed once per
variant. The release's figure (26.5 steps/s vision+touch) was measured for this project (not by
the authors) on another 2-core VM whose CPU has AVX-512 and AMX; the report names this
machine's CPU.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from collections.abc import Callable
from pathlib import Path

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
STOCK = "stock gymnasium-robotics, render 64x64"
DEFAULT = "m3l vision+touch"
FAST = "m3l vision+touch, fast image"
BASELINE = "baseline vision+touch"

Maker = Callable[[], tuple[gym.Env, Callable[[np.ndarray], None]]]


def _stock_env() -> tuple[gym.Env, Callable[[np.ndarray], None]]:
    gym.register_envs(gymnasium_robotics)
    env = gym.make(STOCK_ID, render_mode="rgb_array", width=64, height=64).unwrapped

    def step(action: np.ndarray) -> None:
        env.step(action)
        env.render()

    return env, step


def _ours(env_class: type = HandRotateEnv, **kwargs) -> Maker:
    def make() -> tuple[gym.Env, Callable[[np.ndarray], None]]:
        env = env_class(**kwargs)
        return env, env.step

    return make


def _baseline_class(checkout: Path) -> type:
    """``HandRotateEnv`` of another checkout's ``m3l/envs/hand.py``, loaded under its own name."""
    path = checkout / "m3l" / "envs" / "hand.py"
    if not path.is_file():
        raise FileNotFoundError(f"--baseline-dir: no {path}; pass a checkout of this repository")
    spec = importlib.util.spec_from_file_location("baseline_hand", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while it executes
    spec.loader.exec_module(module)
    return module.HandRotateEnv


def variants(baseline: Path | None) -> dict[str, Maker]:
    out: dict[str, Maker] = {
        STOCK: _stock_env,
        DEFAULT: _ours(state_type="vision_and_touch"),
        FAST: _ours(state_type="vision_and_touch", image_mode="fast"),
        "m3l vision": _ours(state_type="vision"),
        "m3l touch": _ours(state_type="touch"),
    }
    if baseline is not None:
        out[BASELINE] = _ours(_baseline_class(baseline), state_type="vision_and_touch")
    return out


def measure(
    makers: dict[str, Maker], steps: int = 100, rounds: int = 3, seed: int = 0
) -> dict[str, dict[str, float]]:
    """Seconds per step of each variant (median and mean of the per-step times) and per reset.

    The variants are interleaved step by step (every variant takes step t before any takes step
    t + 1), so load from other users on a shared machine lands on all of them alike. Every
    variant sees the same actions.
    """
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, 20)).astype(np.float32)
    envs = {name: make() for name, make in makers.items()}
    times: dict[str, list[float]] = {name: [] for name in makers}
    resets: dict[str, list[float]] = {name: [] for name in makers}
    try:
        for env, step in envs.values():  # warm-up: GL contexts, caches
            env.reset(seed=seed)
            for a in actions[:5]:
                step(a)
        for r in range(rounds):
            for name, (env, _) in envs.items():
                start = time.perf_counter()
                env.reset(seed=seed + r)
                resets[name].append(time.perf_counter() - start)
            for a in actions:
                for name, (_, step) in envs.items():
                    start = time.perf_counter()
                    step(a)
                    times[name].append(time.perf_counter() - start)
    finally:
        for env, _ in envs.values():
            env.close()
    return {
        name: {"median_s": float(np.median(t)), "mean_s": float(np.mean(t)),
               "reset_s": float(np.median(resets[name]))}
        for name, t in times.items()
    }


def report(results: dict[str, dict[str, float]]) -> str:
    stock = results[STOCK]["median_s"]
    lines = [f"{'variant':40s} {'steps/s':>16s} {'ms/step':>8s} {'vs stock':>9s} {'reset ms':>9s}"]
    for name, r in results.items():
        rate, mean_rate = 1.0 / r["median_s"], 1.0 / r["mean_s"]
        overhead = 100.0 * (r["median_s"] / stock - 1.0)
        lines.append(
            f"{name:40s} {rate:7.1f} [{mean_rate:6.1f}] {1e3 * r['median_s']:8.2f} "
            f"{overhead:+8.1f}% {1e3 * r['reset_s']:9.1f}"
        )
    vt, fast = results[DEFAULT]["median_s"], results[FAST]["median_s"]
    vision, touch = results["m3l vision"]["median_s"], results["m3l touch"]["median_s"]
    lines += [
        "",
        (f"release (480x480 render + resize): {RELEASE_STEPS_PER_S} steps/s vision+touch, on "
         f"another CPU; m3l vision+touch {1 / vt:.1f} steps/s ({RELEASE_STEPS_PER_S * vt:.2f}x "
         f"the release's step time), fast image {1 / fast:.1f}"),
        f"the release's picture costs {vt / fast:.2f}x the fast image's step time",
        (f"touch sensors alone (vision+touch - vision): {1e3 * (vt - vision):+.2f} ms/step "
         f"= {100 * (vt - vision) / stock:+.1f}% of the stock step"),
        # What a GPU node keeps (its EGL renders on the GPU): physics, control and touch.
        (f"per step: physics + control + touch {1e3 * touch:.2f} ms; render + read-back (+ resize) "
         f"{1e3 * (vt - touch):.2f} ms (release picture), {1e3 * (fast - touch):.2f} ms (fast image)"),
    ]
    if BASELINE in results:
        base = results[BASELINE]["median_s"]
        lines.append(
            f"vs the baseline checkout, same turns: default {base / vt:.2f}x its steps/s, "
            f"fast image {base / fast:.2f}x"
        )
    lines += ["", machine_line()]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="timed steps per round")
    parser.add_argument("--rounds", type=int, default=3, help="round-robin repeats")
    parser.add_argument("--baseline-dir", type=Path, default=None,
                        help="another checkout whose hand env is timed in the same turns")
    args = parser.parse_args()
    print(report(measure(variants(args.baseline_dir), args.steps, args.rounds)))


if __name__ == "__main__":
    main()
