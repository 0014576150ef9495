"""Figures of the in-hand rotation task: the 32x32 tactile layout (appendix Fig. 9) and renders.

    MUJOCO_GL=egl python -m m3l.figures.hand [--out figures]

writes ``inhand_tactile.pdf`` (where each of the 17 3x3 maps sits on the canvas, drawn from the
env's own layout table, so the figure cannot disagree with the code) and ``envs_hand.pdf`` (the
initial state, the goal reached, and what the policy gets: the 64x64 image and the touch map).
Figures are built without pyplot, so nothing needs a display.
"""

from __future__ import annotations

import argparse
from pathlib import Path

# m3l.envs before mujoco: it sets MUJOCO_GL, which mujoco reads when imported
# (docs/pitfalls.md#headless-rendering)
from m3l.atomic import atomic_save_figure
from m3l.envs.hand import GOAL_QUAT, TACTILE_LAYOUT, HandRotateEnv

# isort: split
import mujoco
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

FINGER_LABELS = {"lf": "little", "rf": "ring", "mf": "middle", "ff": "fore", "th": "thumb"}
REGION_COLOURS = {
    "distal": "#4c72b0",
    "middle": "#55a868",
    "proximal": "#c44e52",
    "lfmetacarpal": "#8172b2",
    "palm": "#ccb974",
}


def _region_label(key: str) -> tuple[str, str]:
    """(text, colour key) for a sensor key such as 'ffdistal'."""
    if key in ("palm", "lfmetacarpal"):
        return ("palm" if key == "palm" else "little\nmetacarpal"), key
    finger, phalanx = key[:2], key[2:]
    return f"{FINGER_LABELS[finger]}\n{phalanx}", phalanx


def tactile_layout_figure() -> Figure:
    """The 32x32 canvas with each sensor's 3x3 block outlined, coloured by link and labelled."""
    fig = Figure(figsize=(6.0, 6.0))
    ax = fig.add_subplot()
    ax.add_patch(Rectangle((0, 0), 32, 32, facecolor="#f2f2f2", edgecolor="none"))
    for key, (row, col) in TACTILE_LAYOUT.items():
        text, colour_key = _region_label(key)
        ax.add_patch(Rectangle((col, row), 3, 3, facecolor=REGION_COLOURS[colour_key],
                               edgecolor="black", linewidth=0.8, alpha=0.85))
        ax.text(col + 1.5, row + 1.5, text, ha="center", va="center", fontsize=4.2,
                color="white", fontweight="bold")
    for k in range(33):  # taxel grid
        ax.axhline(k, color="white", linewidth=0.3, zorder=0.5)
        ax.axvline(k, color="white", linewidth=0.3, zorder=0.5)
    ax.set_xlim(0, 32)
    ax.set_ylim(32, 0)  # row 0 at the top, as the array is indexed
    ax.set_aspect("equal")
    ticks = np.arange(0, 33, 4)
    ax.set_xticks(ticks)
    ax.set_yticks(ticks)
    ax.set_xlabel("column")
    ax.set_ylabel("row")
    ax.set_title("In-hand rotation: 17 touch maps (3x3) on the 32x32 tactile canvas\n"
                 "zero padding elsewhere; channels (shear x, shear y, normal)", fontsize=9)
    fig.tight_layout()
    return fig


def _goal_state_render(env: HandRotateEnv) -> np.ndarray:
    """The block turned to the goal orientation in place: what success looks like."""
    adr = env._object_qpos
    saved = env.data.qpos.copy()
    env.data.qpos[adr + 3 : adr + 7] = GOAL_QUAT
    mujoco.mj_forward(env.model, env.data)
    frame = env.render()
    env.data.qpos[:] = saved
    mujoco.mj_forward(env.model, env.data)
    return frame


def envs_figure(seed: int = 0) -> Figure:
    """Initial and rotated (goal) states in high resolution, then the policy's two inputs."""
    env = HandRotateEnv(render_mode="rgb_array", width=480, height=480)
    try:
        obs, info = env.reset(seed=seed)
        initial = env.render()
        goal = _goal_state_render(env)
    finally:
        env.close()

    fig = Figure(figsize=(11.0, 3.2))
    axes = fig.subplots(1, 4, gridspec_kw={"width_ratios": [1, 1, 1, 1]})
    axes[0].imshow(initial)
    error = np.degrees(info["rotation_error"])
    axes[0].set_title(f"initial (rotation error {error:.0f} deg)", fontsize=9)
    axes[1].imshow(goal)
    axes[1].set_title("rotated to the goal", fontsize=9)
    axes[2].imshow(obs["image"], interpolation="nearest")
    axes[2].set_title("policy image, 64x64\n(goal block drawn at right)", fontsize=9)
    # The normal channel reads pressure as negative (the release's sign, docs/fidelity.md#hand):
    # drawn negated, so that pressure is bright.
    pressure = -obs["tactile"][2]
    im = axes[3].imshow(pressure, cmap="magma", interpolation="nearest", vmin=0)
    axes[3].set_title("policy touch, -normal channel\n(symlog pressure, 32x32)", fontsize=9)
    fig.colorbar(im, ax=axes[3], fraction=0.046, pad=0.04)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    return fig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("figures"), help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="reset seed of the rendered state")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for name, fig in (("inhand_tactile.pdf", tactile_layout_figure()),
                      ("envs_hand.pdf", envs_figure(args.seed))):
        path = args.out / name
        atomic_save_figure(fig, path)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
