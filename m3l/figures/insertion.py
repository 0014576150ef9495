"""Insertion figures of the paper: observations (Fig. 2), objects (Fig. 8), test pegs (Fig. 4),
initial and completed states (Fig. 3a).

``python -m m3l.figures.insertion [NAME ...] [--out figures] [--pad-resolution 32]``
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

# m3l.envs before mujoco: it sets MUJOCO_GL, which mujoco reads when imported
# (docs/pitfalls.md#headless-rendering)
from m3l.envs.insertion import CONDITION_PEGS, InsertionEnv
from m3l.envs.insertion_oracle import InsertionOracle

# isort: split
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import mujoco
import numpy as np

from m3l.atomic import atomic_save_figure

FIGURES = ("observations", "objects", "generalization_examples", "envs_insertion")


def plot_tactile_arrows(ax: plt.Axes, taxels: np.ndarray, title: str = "") -> None:
    """One (3, H, W) map as arrows: direction = shear, colour = pressure (paper Fig. 2)."""
    shear_x, shear_y, normal = taxels
    rows, cols = np.mgrid[0 : normal.shape[0], 0 : normal.shape[1]]
    magnitude = np.hypot(shear_x, shear_y).max() or 1.0
    ax.quiver(
        cols, rows, shear_x / magnitude, shear_y / magnitude, normal,
        cmap="RdYlGn_r", clim=(0, max(float(normal.max()), 1e-6)), scale=20, width=0.004,
        pivot="mid",
    )
    pressed = normal > 0
    ax.scatter(cols[pressed], rows[pressed], c=normal[pressed], cmap="RdYlGn_r", s=4,
               vmin=0, vmax=max(float(normal.max()), 1e-6))
    ax.set_xlim(-1, normal.shape[1])
    ax.set_ylim(normal.shape[0], -1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title)


def _closeup(env: InsertionEnv, size: int, distance: float = 0.17) -> np.ndarray:
    """The grasped peg from above, the gripper hidden so that the section shows."""
    camera = mujoco.MjvCamera()
    camera.lookat[:] = env.peg_position + [0, 0, 0.03]
    camera.distance, camera.azimuth, camera.elevation = distance, 120, -28
    env._scene_option.geomgroup[1] = 0
    try:
        return env.render_image(size, camera=camera)
    finally:
        env._scene_option.geomgroup[1] = 1


def _run_oracle(env: InsertionEnv, info: dict, steps: int = 300) -> dict:
    oracle = InsertionOracle()
    for _ in range(steps):
        _, _, terminated, _, info = env.step(oracle(info))
        if terminated:
            break
    return info


def observations(out: Path, pad_resolution: int) -> Path:
    """A short rollout towards the hole, stopped while the peg presses on the hole's rim."""
    env = InsertionEnv(pad_resolution=pad_resolution)
    obs, info = env.reset(seed=3, options={"peg": "square/square30"})
    oracle = InsertionOracle()
    for _ in range(60):
        obs, *_, info = env.step(oracle(info))
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.6))
    axes[0].imshow(obs["image"])
    axes[0].set_title("(a) image 64x64")
    axes[0].axis("off")
    plot_tactile_arrows(axes[1], obs["tactile"][3:], "(b) tactile left")
    plot_tactile_arrows(axes[2], obs["tactile"][:3], "(c) tactile right")
    env.close()
    return _save(fig, out / "observations.pdf")


def objects(out: Path, pad_resolution: int) -> Path:
    env = InsertionEnv(state_type="touch", pad_resolution=pad_resolution)
    pegs = CONDITION_PEGS["train"]
    fig, axes = plt.subplots(3, 6, figsize=(12, 6.4))
    for ax, peg in zip(axes.T.ravel(), pegs):
        env.reset(seed=0, options={"peg": peg})
        ax.imshow(_closeup(env, 240))
        ax.set_title(peg.replace("/", "\n"), fontsize=8)
        ax.axis("off")
    env.close()
    return _save(fig, out / "objects.pdf")


def generalization_examples(out: Path, pad_resolution: int) -> Path:
    env = InsertionEnv(state_type="touch", pad_resolution=pad_resolution)
    shown = [("training peg", "square/round17"), ("rectangle", "rectangle/round17"), ("V-shape", "v_shape/round17")]
    fig, axes = plt.subplots(1, 3, figsize=(9, 3.2))
    for ax, (title, peg) in zip(axes, shown):
        env.reset(seed=0, options={"peg": peg})
        ax.imshow(_closeup(env, 400))
        ax.set_title(title)
        ax.axis("off")
    env.close()
    return _save(fig, out / "generalization_examples.pdf")


def envs_insertion(out: Path, pad_resolution: int) -> Path:
    env = InsertionEnv(state_type="touch", pad_resolution=pad_resolution)
    _, info = env.reset(seed=5, options={"peg": "triangle/square30"})
    initial = env.render_image(720, camera="overview")
    info = _run_oracle(env, info)
    final = env.render_image(720, camera="overview")
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.6))
    for ax, image, title in zip(axes, (initial, final), ("initial", "inserted" if info["is_success"] else "final")):
        ax.imshow(image)
        ax.set_title(title)
        ax.axis("off")
    env.close()
    return _save(fig, out / "envs_insertion.pdf")


def _save(fig: plt.Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    atomic_save_figure(fig, path, format="pdf", dpi=200)
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", metavar="NAME", help=f"any of {', '.join(FIGURES)} (default: all)")
    parser.add_argument("--out", type=Path, default=Path("figures"))
    parser.add_argument("--pad-resolution", type=int, default=32)
    args = parser.parse_args(argv)
    unknown = sorted(set(args.names) - set(FIGURES))
    if unknown:
        parser.error(f"unknown figure(s) {unknown}; choose from {list(FIGURES)}")
    for name in args.names or FIGURES:
        print(globals()[name](args.out, args.pad_resolution))


if __name__ == "__main__":
    main()
