"""Env steps/s and reset time of m3l/Door-v0 beside robosuite's stock Door, in one process.

    MUJOCO_GL=egl python benchmarks/door_throughput.py [--steps 60] [--rounds 2]
    MUJOCO_GL=egl python benchmarks/door_throughput.py --render-options [--steps 20] [--png P]

The stock env is robosuite 1.5.2's ``Door`` (Panda, Robotiq 85, OSC_POSE, 64x64 ``agentview``
camera observation through robosuite's own offscreen renderer: 4x multisampling, floor
reflections, all proprio observables), started from the same arm pose and door pose as ours with
the gripper closing, so both hold the handle. Ours renders one 64x64 frame with the release's 4x
multisampling and without reflections, and computes no robosuite observables; "antialias=False" is
its fast path without multisampling. "m3l vision, no pads" is ours with the stock fingers: the
like-for-like reference for what the pads and touch sensors cost.

The machine is shared, so the variants are interleaved step by step (every variant takes step t
before any takes step t + 1) and the median step time is reported (steps/s from the mean step
time in brackets). "CPU ms" is the median process CPU time per step (all threads, llvmpipe's
included): it does not grow with other users' load the way wall time does. Actions are small
random deltas; an episode that ends is reset untimed.
``--render-options`` times the door's cheaper pictures instead, against the default in the same
process, step by step in turns: ``meshes="low_poly"``, ``antialias=False`` and both, with a
touch-only env for the physics' share. Per variant it prints steps/s, the render time of one more
frame of the same state (wall and CPU ms), the mesh triangles in the frame, and how far its
pictures are from the default's (mean absolute difference, share of pixels off by more than 8
levels, over every step's state); ``--png`` saves the four pictures of two states side by side.
Targets: at least 1.5x the release's 9.9 steps/s vision+touch, and the pads and
sensors at most 30% over the stock Door's step time. The release's figure was measured for this
project (not by the authors) on another 2-core VM whose CPU has AVX-512 and AMX; the report names
this machine's CPU.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

# m3l.envs before robosuite (which imports mujoco): it sets MUJOCO_GL, which mujoco reads when
# imported, and silences robosuite's import notices (docs/pitfalls.md#headless-rendering)
from m3l.envs.door import DOOR_YAW, INITIAL_QPOS, TRAIN_DOOR_XY, DoorEnv
from m3l.envs.door_meshes import scene_mesh_faces

# isort: split
import numpy as np
import robosuite
from _common import machine_line
from PIL import Image
from robosuite.controllers import load_composite_controller_config

from m3l.atomic import atomic_write_bytes

# the authors' release (robosuite 1.4.1 fork), vision+touch, measured for this project on another
# 2-core VM (AVX-512, AMX CPU)
RELEASE_STEPS_PER_S = 9.9
RELEASE_SPLIT_MS = {"physics": 26.0, "render": 64.0}
STOCK = "stock robosuite Door, camera 64x64"

Step = Callable[[np.ndarray], bool]  # returns True when the episode has ended


class _Stock:
    """robosuite's Door as a robosuite user would run it, holding the handle like ours."""

    def __init__(self, camera: bool):
        self.env = robosuite.make(
            "Door",
            robots="Panda",
            gripper_types="Robotiq85Gripper",
            controller_configs=load_composite_controller_config(robot="Panda"),
            use_latch=True,
            use_camera_obs=camera,
            has_offscreen_renderer=camera,
            has_renderer=False,
            use_object_obs=False,
            reward_shaping=True,
            camera_names="agentview",
            camera_heights=64,
            camera_widths=64,
            initialization_noise=None,
            hard_reset=False,
            ignore_done=True,
            renderer="mujoco",
        )
        self.env.robots[0].init_qpos = np.array(INITIAL_QPOS)
        sampler = self.env.placement_initializer
        x, y = TRAIN_DOOR_XY
        sampler.x_range, sampler.y_range, sampler.rotation = (x, x), (y, y), DOOR_YAW

    def reset(self, seed: int) -> None:
        self.env.reset()

    def step(self, action: np.ndarray) -> bool:
        self.env.step(np.append(action, 1.0))  # gripper: close
        return False

    def close(self) -> None:
        self.env.close()


class _Ours:
    def __init__(self, **kwargs):
        self.env = DoorEnv(**kwargs)

    def reset(self, seed: int) -> None:
        self.env.reset(seed=seed)

    def step(self, action: np.ndarray) -> bool:
        _, _, terminated, truncated, _ = self.env.step(action)
        return terminated or truncated

    def close(self) -> None:
        self.env.close()


VARIANTS: dict[str, Callable[[], object]] = {
    STOCK: lambda: _Stock(camera=True),
    "stock robosuite Door, no camera": lambda: _Stock(camera=False),
    "m3l vision+touch, 31x31 pads": lambda: _Ours(state_type="vision_and_touch"),
    "m3l vision+touch, antialias=False": lambda: _Ours(
        state_type="vision_and_touch", antialias=False
    ),
    "m3l touch, 31x31 pads": lambda: _Ours(state_type="touch"),
    "m3l vision+touch, 8x8 pads": lambda: _Ours(state_type="vision_and_touch", pad_resolution=8),
    "m3l vision, no pads": lambda: _Ours(state_type="vision", tactile_pads=False),
}


def measure_steps(steps: int = 60, rounds: int = 2, seed: int = 0) -> dict[str, dict[str, float]]:
    """Seconds per step of each variant (median and mean), interleaved step by step."""
    actions = np.random.default_rng(seed).uniform(-0.3, 0.3, (steps, 6)).astype(np.float32)
    envs = {name: make() for name, make in VARIANTS.items()}
    times: dict[str, list[float]] = {name: [] for name in VARIANTS}
    cpu: dict[str, list[float]] = {name: [] for name in VARIANTS}
    try:
        for env in envs.values():  # warm-up: GL contexts
            env.reset(seed)
            for a in actions[:3]:
                env.step(a)
        for r in range(rounds):
            for env in envs.values():
                env.reset(seed + r)
            for a in actions:
                for name, env in envs.items():
                    start, start_cpu = time.perf_counter(), time.process_time()
                    ended = env.step(a)
                    times[name].append(time.perf_counter() - start)
                    cpu[name].append(time.process_time() - start_cpu)
                    if ended:
                        env.reset(seed + r)
    finally:
        for env in envs.values():
            env.close()
    return {
        name: {
            "median_s": float(np.median(t)),
            "mean_s": float(np.mean(t)),
            "cpu_s": float(np.median(cpu[name])),
        }
        for name, t in times.items()
    }


def measure_resets(resets: int = 5) -> dict[str, float]:
    """Seconds per reset: ours in both conditions (no grasp at reset, as the release); stock."""
    out: dict[str, float] = {}
    ours = DoorEnv(state_type="vision_and_touch")
    test = DoorEnv(state_type="vision_and_touch", condition="test")
    stock = _Stock(camera=True)
    try:
        ours.reset(seed=0), test.reset(seed=0), stock.reset(0)  # GL contexts
        train, fresh, plain = [], [], []
        for k in range(resets):
            start = time.perf_counter()
            ours.reset(seed=k)
            train.append(time.perf_counter() - start)
            start = time.perf_counter()
            test.reset(seed=k)
            fresh.append(time.perf_counter() - start)
            start = time.perf_counter()
            stock.reset(k)
            plain.append(time.perf_counter() - start)
        out = {
            "m3l train condition": float(np.median(train)),
            "m3l test condition": float(np.median(fresh)),
            STOCK: float(np.median(plain)),
        }
    finally:
        for env in (ours, test, stock):
            env.close()
    return out


def report(steps: dict[str, dict[str, float]], resets: dict[str, float]) -> str:
    stock = steps[STOCK]["median_s"]
    lines = [f"{'variant':36s} {'steps/s':>16s} {'ms/step':>8s} {'vs stock':>9s} {'CPU ms':>7s}"]
    for name, r in steps.items():
        rate, mean_rate = 1.0 / r["median_s"], 1.0 / r["mean_s"]
        lines.append(
            f"{name:36s} {rate:7.1f} [{mean_rate:6.1f}] {1e3 * r['median_s']:8.1f} "
            f"{100.0 * (r['median_s'] / stock - 1.0):+8.1f}% {1e3 * r['cpu_s']:7.1f}"
        )
    vt = steps["m3l vision+touch, 31x31 pads"]["median_s"]
    touch = steps["m3l touch, 31x31 pads"]["median_s"]
    bare = steps["m3l vision, no pads"]["median_s"]
    stock_physics = steps["stock robosuite Door, no camera"]["median_s"]
    target = 1.5 * RELEASE_STEPS_PER_S
    lines += [
        "",
        (
            f"release: {RELEASE_STEPS_PER_S} steps/s vision+touch (physics {RELEASE_SPLIT_MS['physics']:.0f}"
            f" ms, render+read-back {RELEASE_SPLIT_MS['render']:.0f} ms); target >= {target:.2f}: "
            f"m3l {1 / vt:.1f} steps/s ({'met' if 1 / vt >= target else 'NOT met'})"
        ),
        (
            f"m3l split: physics+control+touch {1e3 * touch:.1f} ms, render+read-back "
            f"{1e3 * (vt - touch):.1f} ms; stock physics+control {1e3 * stock_physics:.1f} ms, "
            f"stock render+observables {1e3 * (stock - stock_physics):.1f} ms"
        ),
        (
            f"step time over stock (target <= 30%): {100 * (vt / stock - 1):+.1f}% "
            f"({'met' if vt <= 1.3 * stock else 'NOT met'}); pads+sensors alone "
            f"(vision+touch - vision no pads): {1e3 * (vt - bare):+.1f} ms = "
            f"{100 * (vt - bare) / stock:+.1f}% of the stock step, {100 * (vt / bare - 1):+.1f}% "
            f"over ours without pads"
        ),
        "",
        "reset (median):",
    ]
    lines += [f"  {name:52s} {1e3 * s:8.1f} ms" for name, s in resets.items()]
    lines += ["", machine_line()]
    return "\n".join(lines)


RENDER_OPTIONS: dict[str, dict[str, object]] = {
    "default (4x MSAA, release meshes)": {},
    'meshes="low_poly"': {"meshes": "low_poly"},
    "antialias=False": {"antialias": False},
    'meshes="low_poly", antialias=False': {"meshes": "low_poly", "antialias": False},
}
PHYSICS = "touch only (physics, control, touch)"


def _timed(call: Callable[[], object]) -> tuple[object, float, float]:
    start, start_cpu = time.perf_counter(), time.process_time()
    out = call()
    return out, time.perf_counter() - start, time.process_time() - start_cpu


def measure_render_options(steps: int = 20, seed: int = 0) -> dict[str, dict[str, object]]:
    """Step, render and picture figures of each render option, in turns on the same states."""
    actions = np.random.default_rng(seed).uniform(-0.3, 0.3, (steps, 6)).astype(np.float32)
    envs = {
        name: DoorEnv(state_type="vision_and_touch", **kw) for name, kw in RENDER_OPTIONS.items()
    }
    envs[PHYSICS] = DoorEnv(state_type="touch")
    keys = ("step", "step_cpu", "render", "render_cpu", "diff", "changed")
    out: dict[str, dict[str, list]] = {name: {k: [] for k in keys} for name in envs}
    frames: list[list[np.ndarray]] = []
    try:
        for env in envs.values():  # warm-up: GL contexts; the same actions keep the same states
            env.reset(seed=seed)
            env.step(actions[0])
        for a in actions:
            obs = {}
            for name, env in envs.items():
                (o, _, terminated, truncated, _), wall, cpu = _timed(
                    lambda env=env, a=a: env.step(a)
                )
                obs[name] = o.get("image")
                out[name]["step"].append(wall)
                out[name]["step_cpu"].append(cpu)
                if name != PHYSICS:
                    _, wall, cpu = _timed(env._render_image)
                    out[name]["render"].append(wall)
                    out[name]["render_cpu"].append(cpu)
            reference = obs[next(iter(RENDER_OPTIONS))].astype(int)
            for name in RENDER_OPTIONS:
                diff = np.abs(obs[name].astype(int) - reference)
                out[name]["diff"].append(diff.mean())
                out[name]["changed"].append((diff.max(-1) > 8).mean())
            frames.append([obs[name] for name in RENDER_OPTIONS])
            if terminated or truncated:  # identical physics: every env ends together
                for env in envs.values():
                    env.reset(seed=seed)
        faces = {
            n: scene_mesh_faces(e._renderer.scene, e.model) for n, e in envs.items() if n != PHYSICS
        }
    finally:
        for env in envs.values():
            env.close()
    figures = {name: {k: float(np.median(v)) if k.startswith(("step", "render")) and v else
                      float(np.mean(v)) if v else float("nan") for k, v in d.items()}
               for name, d in out.items()}  # fmt: skip
    for name, n in faces.items():
        figures[name]["faces"] = n
    figures["frames"] = {"first": frames[0], "last": frames[-1]}
    return figures


def report_render_options(figures: dict[str, dict[str, object]]) -> str:
    base = figures[next(iter(RENDER_OPTIONS))]
    physics = figures[PHYSICS]["step_cpu"]
    header = (f"{'variant':38s} {'steps/s':>7s} {'CPU ms':>7s} {'x':>5s} {'render ms':>9s} "
              f"{'CPU':>6s} {'x':>5s} {'faces':>7s} {'diff':>5s} {'>8 lv':>6s}")  # fmt: skip
    lines = [header]
    for name in (*RENDER_OPTIONS, PHYSICS):
        f = figures[name]
        row = f"{name:38s} {1 / f['step']:7.2f} {1e3 * f['step_cpu']:7.1f} {base['step_cpu'] / f['step_cpu']:5.2f}"
        if name != PHYSICS:
            row += (f" {1e3 * f['render']:9.1f} {1e3 * f['render_cpu']:6.1f} "
                    f"{base['render_cpu'] / f['render_cpu']:5.2f} {f['faces']:7d} "
                    f"{f['diff']:5.2f} {100 * f['changed']:5.1f}%")  # fmt: skip
        lines.append(row)
    lines.append("")
    lines.append(
        "x: the default's CPU time over the variant's (same process, in turns); diff: mean |pixel|"
    )
    lines.append(
        "difference from the default's frame of the same state; >8 lv: pixels off by more than 8"
    )
    for name in RENDER_OPTIONS:
        f = figures[name]
        lines.append(f"  {name:38s} step CPU: physics {1e3 * physics:.1f} ms + render and the rest "
                     f"{1e3 * (f['step_cpu'] - physics):.1f} ms")  # fmt: skip
    return "\n".join(lines + ["", machine_line()])


def save_side_by_side(frames: dict[str, list[np.ndarray]], path: str, scale: int = 3) -> None:
    """The four pictures (columns, in RENDER_OPTIONS order) of the first and last state (rows)."""
    grid = np.concatenate([np.concatenate(row, axis=1) for row in frames.values()], axis=0)
    image = Image.fromarray(grid).resize(
        (grid.shape[1] * scale, grid.shape[0] * scale), Image.NEAREST
    )
    atomic_write_bytes(path, lambda f: image.save(f, format="PNG", optimize=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=60, help="timed steps per round")
    parser.add_argument("--rounds", type=int, default=2, help="round-robin repeats")
    parser.add_argument("--resets", type=int, default=5, help="timed resets per variant")
    parser.add_argument("--render-options", action="store_true",
                        help='time meshes="low_poly" and antialias=False against the default')  # fmt: skip
    parser.add_argument("--png", help="with --render-options: save the pictures side by side here")
    args = parser.parse_args()
    load = os.getloadavg()[0]
    print(f"load average before: {load:.2f} on {os.cpu_count()} cores", flush=True)
    if args.render_options:
        figures = measure_render_options(args.steps)
        print(report_render_options(figures))
        if args.png:
            save_side_by_side(figures["frames"], args.png)
        print(f"load average after: {os.getloadavg()[0]:.2f}")
        return
    steps = measure_steps(args.steps, args.rounds)
    resets = measure_resets(args.resets)
    print(report(steps, resets))
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
