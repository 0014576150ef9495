"""Figure of the door task (paper Fig. 2b): the initial state and the opened door, high resolution.

    MUJOCO_GL=egl python -m m3l.figures.door [--out figures]

writes ``envs_door.pdf``: the episode start (the hand open around the handle) and the door opened by the scripted
oracle (turn the handle, then pull), each rendered at 900x900 with 4x multisampling from a camera
that frames gripper, handle and door, then what the policy gets at the start: the 64x64 image and
the normal channel of both tactile maps (right finger first, as in the observation).
"""

from __future__ import annotations

import argparse
from pathlib import Path

# m3l.envs before mujoco: it sets MUJOCO_GL, which mujoco reads when imported
# (docs/pitfalls.md#headless-rendering)
from m3l.atomic import atomic_save_figure
from m3l.envs.door import MAX_EPISODE_STEPS, VISUAL_GROUPS, DoorEnv
from m3l.envs.door_oracle import DoorOracle
from m3l.envs.rendering import CameraRenderer

# isort: split
import mujoco
import numpy as np
from matplotlib.figure import Figure

SIZE = 900
# From the robot's right, facing the door and the hand on its handle.
VIEW = {"distance": 1.05, "azimuth": -65.0, "elevation": -20.0}


class _HighRes:
    """A second, large renderer on the env's model (the env's own stays 64x64, no multisampling)."""

    def __init__(self, env: DoorEnv, size: int = SIZE):
        model = env.model
        saved = (
            model.vis.global_.offwidth,
            model.vis.global_.offheight,
            model.vis.quality.offsamples,
        )
        model.vis.global_.offwidth = model.vis.global_.offheight = size
        model.vis.quality.offsamples = 4
        self.renderer = CameraRenderer(model, size, size)
        model.vis.global_.offwidth, model.vis.global_.offheight, model.vis.quality.offsamples = (
            saved
        )
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = VISUAL_GROUPS  # as the policy camera sees the scene
        self.camera = mujoco.MjvCamera()
        self.camera.distance, self.camera.azimuth, self.camera.elevation = (
            VIEW["distance"],
            VIEW["azimuth"],
            VIEW["elevation"],
        )
        self.env = env

    def __call__(self, lookat: np.ndarray) -> np.ndarray:
        self.camera.lookat[:] = lookat
        self.renderer.update_scene(self.env.data, self.camera, self.option)
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()


def _open_the_door(env: DoorEnv, seed: int) -> dict:
    oracle = DoorOracle()
    _, info = env.reset(seed=seed)
    oracle.reset(env)
    for _ in range(MAX_EPISODE_STEPS):
        _, _, terminated, truncated, info = env.step(oracle.act(env))
        if terminated or truncated:
            break
    return info


def envs_figure(seed: int = 0) -> Figure:
    env = DoorEnv(state_type="vision_and_touch", seed=seed)
    highres = _HighRes(env)
    try:
        obs, start = env.reset(seed=seed)
        lookat = env.data.site_xpos[env.sim_env.door_handle_site_id] + np.array([0.0, 0.05, -0.05])
        initial = highres(lookat)
        end = _open_the_door(env, seed)
        opened = highres(lookat)
    finally:
        highres.close()
        env.close()

    fig = Figure(figsize=(13.0, 3.4))
    axes = fig.subplots(1, 5, gridspec_kw={"width_ratios": [3, 3, 1.2, 1.2, 1.2]})
    axes[0].imshow(initial)
    axes[0].set_title(
        f"initial: hand open around the handle (hinge {np.degrees(start['hinge_angle']):.0f} deg)",
        fontsize=9,
    )
    state = "opened" if end["is_success"] else "NOT opened"
    axes[1].imshow(opened)
    axes[1].set_title(
        f"door {state} by the scripted oracle\n(hinge {np.degrees(end['hinge_angle']):.0f}"
        f" deg, handle {np.degrees(end['handle_angle']):.0f} deg)",
        fontsize=9,
    )
    axes[2].imshow(obs["image"], interpolation="nearest")
    axes[2].set_title("policy image\n64x64, agentview", fontsize=9)
    normal = obs["tactile"][[2, 5]]
    vmax = float(normal.max()) or 1.0
    for ax, taxels, finger in zip(axes[3:], normal, ("right", "left")):
        im = ax.imshow(taxels, cmap="magma", interpolation="nearest", vmin=0, vmax=vmax)
        ax.set_title(f"{finger} finger, normal\n(symlog force, 32x32)", fontsize=9)
    fig.colorbar(im, ax=axes[4], fraction=0.046, pad=0.04)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    return fig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("figures"), help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="reset seed of the rendered episode")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "envs_door.pdf"
    atomic_save_figure(envs_figure(args.seed), path, dpi=300)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
