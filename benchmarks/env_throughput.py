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
import runpy
import sys
import time
from pathlib import Path

import numpy as np
from _common import machine_line  # imports m3l.envs, which sets MUJOCO_GL, before any mujoco import

from m3l.catalog import TASKS
from m3l.runs.measure import env_stepper, run_timed

RELEASE = {"touch": 53.0, "vision_and_touch": 8.0, "reset_s": 2.1}
TARGET = {"touch": 2.0, "vision_and_touch": 5.0, "reset_s": 0.3}


def bench_insertion(steps: int, resets: int) -> None:
    """Every pad size x (touch, vision + touch in each look): the faithful look's cost is the ratio
    of its row to the ``fast`` row (docs/fidelity.md#rendering)."""
    from m3l.envs.insertion import _GRASP_CACHE, CONDITION_PEGS, LOOKS, InsertionEnv

    print(machine_line())
    print(f"{'pads':>5} {'state_type':>17} {'look':>14} {'steps/s':>8} {'x release':>9} {'target':>7} "
          f"{'reset cold s':>12} {'reset warm ms':>13}")
    rows = [("touch", "release"), *(("vision_and_touch", look) for look in LOOKS)]
    for pads in (32, 8):
        for state_type, look in rows:
            env = InsertionEnv(state_type=state_type, pad_resolution=pads, look=look)
            _GRASP_CACHE.clear()
            t = time.perf_counter()
            for k, peg in enumerate(CONDITION_PEGS["train"]):  # first visit of every peg
                env.reset(seed=k, options={"peg": peg})
            cold = (time.perf_counter() - t) / len(CONDITION_PEGS["train"])
            t = time.perf_counter()
            for k in range(resets):
                env.reset(seed=100 + k)
            warm = (time.perf_counter() - t) / resets
            env.reset(seed=0)
            # random actions, resets included (m3l.runs.measure: the step rate m3l.calibrate measures)
            rate = run_timed(env_stepper(env, seed=0), units=steps, chunks=1).rate
            env.close()
            ratio = rate / RELEASE[state_type]
            goal = f">={TARGET[state_type]:.0f}x" if pads == 32 else "-"
            look = look if state_type != "touch" else "-"
            print(f"{pads:>5} {state_type:>17} {look:>14} {rate:8.1f} {ratio:8.1f}x {goal:>7} {cold:12.3f} "
                  f"{warm * 1e3:13.2f}", flush=True)
    print(f"release reset: {RELEASE['reset_s']}-3.3 s (model rebuilt + 360 scripted grasp steps); "
          f"target <= {TARGET['reset_s']} s. 'cold' = first reset of a peg (grasp simulated once "
          f"and cached), 'warm' = every later reset. look 'release' (the default) renders the "
          f"release's shadows, reflection and multisampling; 'coarse_shadows' draws the same with "
          f"1024 shadow maps for MuJoCo's 4096; 'fast' leaves them out.")


def bench_profile(steps: int) -> None:
    """Where an insertion step goes, per look at 32x32 pads: physics (mj_step, the touch sensors
    included), the tactile read-out and the frame; inside physics, MuJoCo's own timer of the
    narrow-phase collision. On a GPU node the frame moves to the GPU; physics is what stays."""
    import mujoco

    from m3l.envs.insertion import ACTION_RANGES, LOOKS, SUBSTEPS, InsertionEnv

    print(machine_line())
    print(f"{'look':>14} {'physics ms':>10} {'of it narrow phase':>18} {'tactile ms':>10} {'render ms':>9} {'steps/s':>8}")
    lo, hi = ACTION_RANGES[:, 0], ACTION_RANGES[:, 1]
    for look in LOOKS:
        env = InsertionEnv(pad_resolution=32, look=look)
        env.reset(seed=0)
        m, d, rng = env.model, env.data, np.random.default_rng(0)
        seconds = np.zeros(3)
        for timer in d.timer:
            timer.duration, timer.number = 0.0, 0
        for _ in range(steps):  # the env's step taken apart (random actions, no resets)
            t0 = time.perf_counter()
            d.ctrl[:3] = lo + (rng.uniform(-1, 1, 3) + 1) / 2 * (hi - lo)
            mujoco.mj_step(m, d, nstep=SUBSTEPS)
            t1 = time.perf_counter()
            env.tactile_reader.read(d)
            t2 = time.perf_counter()
            env.render_image()
            seconds += [t1 - t0, t2 - t1, time.perf_counter() - t2]
        narrow = d.timer[int(mujoco.mjtTimer.mjTIMER_COL_NARROW)].duration / steps  # s per env step
        env.close()
        physics, tactile, render = seconds / steps * 1e3
        print(f"{look:>14} {physics:10.2f} {narrow * 1e3:18.2f} {tactile:10.2f} {render:9.2f} "
              f"{steps / seconds.sum():8.1f}", flush=True)


def bench_render(frames: int) -> None:
    """64x64 insertion frames with the pads pressed: mujoco.Renderer against CameraRenderer, in turns."""
    import mujoco

    from m3l.envs.insertion import InsertionEnv
    from m3l.envs.rendering import CameraRenderer

    print(machine_line())
    print(f"{'pads':>5} {'stock frames/s':>14} {'ours frames/s':>13} {'ratio':>6} {'same pixels':>11}")
    for pads in (32, 8):
        env = InsertionEnv(pad_resolution=pads, pegs=["square/square30"])
        env.reset(seed=0)
        for _ in range(15):
            env.step(np.array([0.0, 0.0, -1.0]))  # grip + the peg on the floor: every taxel map is lit
        renderers = {"stock": mujoco.Renderer(env.model, 64, 64), "ours": CameraRenderer(env.model, 64, 64)}
        seconds, images = {name: 0.0 for name in renderers}, {}
        for _ in range(frames // 10):  # interleaved, so that load changes hit both alike
            for name, renderer in renderers.items():
                t = time.perf_counter()
                for _ in range(10):
                    renderer.update_scene(env.data, camera=env.camera, scene_option=env._scene_option)
                    images[name] = renderer.render()
                seconds[name] += time.perf_counter() - t
        rates = {name: frames / s for name, s in seconds.items()}
        same = np.array_equal(images["stock"], images["ours"])
        print(f"{pads:>5} {rates['stock']:14.1f} {rates['ours']:13.1f} {rates['ours'] / rates['stock']:5.1f}x {same!s:>11}")
        for renderer in renderers.values():
            renderer.close()
        env.close()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", nargs="+", default=list(TASKS), choices=TASKS)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--resets", type=int, default=50)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--profile-steps", type=int, default=60)
    args = parser.parse_args(argv)
    for task in args.task:
        print(f"\n== {task} ==", flush=True)
        if task == "insertion":
            bench_insertion(args.steps, args.resets)
            print("\n== insertion step profile, 32x32 pads (same run) ==", flush=True)
            bench_profile(args.profile_steps)
            print("\n== insertion camera frames: stock renderer vs CameraRenderer (same run) ==", flush=True)
            bench_render(args.frames)
        else:
            script = Path(__file__).with_name(f"{task}_throughput.py")
            if not script.exists():
                print(f"{script.name} is missing: the {task} env has not landed")
                continue
            sys.argv = [str(script)]
            runpy.run_path(str(script), run_name="__main__")


if __name__ == "__main__":
    main()
