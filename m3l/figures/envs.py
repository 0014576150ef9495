"""Fig. 3: the three tasks' initial and completed states side by side, and the env figure set.

    MUJOCO_GL=egl python -m m3l.figures.envs [NAME ...] [--out figures] [--pad-resolution 32]

``envs`` composes one column pair (initial, completed) per task. Each task's pair comes from
``initial_and_completed(size, pad_resolution)`` in ``m3l.figures.<task>`` when that module
offers one, else from the provider below that drives the task's privileged oracle (insertion:
:class:`InsertionOracle`; door: :class:`DoorOracle`; hand: the cube turned to its goal
orientation in place, as ``m3l.figures.hand`` draws it). A task whose env or oracle cannot be
built is left out, and the figure says which and why, so that a partial checkout still draws.

The other env figures (``observations``, ``objects``, ``generalization_examples`` from
``m3l.figures.insertion``; ``inhand_tactile`` from ``m3l.figures.hand``) are wrapped here under
one ``(out_dir, pad_resolution) -> Path`` signature so that the report and the Snakefile can call
every env figure the same way. :data:`m3l.catalog.ENV_FIGURE_TASKS` says which tasks each one
shows, so that a report draws only the scenes of its spec's tasks (an insertion-only spec
otherwise spent a minute building door and hand scenes nobody asked for).
"""

from __future__ import annotations

import argparse
import importlib
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from m3l.catalog import ENV_FIGURE_TASKS, TASK_TABLE, TASK_TITLES, TASKS

Pair = tuple[np.ndarray, np.ndarray, str]


def _insertion(size: int, pad_resolution: int) -> Pair:
    from m3l.envs.insertion import InsertionEnv  # noqa: PLC0415
    from m3l.envs.insertion_oracle import InsertionOracle  # noqa: PLC0415

    env = InsertionEnv(state_type="touch", pad_resolution=pad_resolution)
    try:
        _, info = env.reset(seed=5, options={"peg": "triangle/square30"})
        initial = env.render_image(size, camera="overview")
        oracle = InsertionOracle()
        for _ in range(300):
            _, _, terminated, _, info = env.step(oracle(info))
            if terminated:
                break
        return initial, env.render_image(size, camera="overview"), "inserted" if info["is_success"] else "final"
    finally:
        env.close()


def _door(size: int, pad_resolution: int) -> Pair:
    from m3l.envs.door import DoorEnv  # noqa: PLC0415
    from m3l.envs.door_oracle import DoorOracle  # noqa: PLC0415

    env = DoorEnv(state_type="vision", pad_resolution=pad_resolution, render_size=size, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        initial = env.render()
        oracle = DoorOracle()
        oracle.reset(env)
        info: dict = {}
        for _ in range(300):
            _, _, terminated, truncated, info = env.step(oracle.act(env))
            if terminated or truncated:
                break
        return initial, env.render(), "opened" if info.get("is_success") else "final"
    finally:
        env.close()


def _hand(size: int, pad_resolution: int) -> Pair:
    from m3l.envs.hand import HandRotateEnv  # noqa: PLC0415
    from m3l.figures.hand import _goal_state_render  # noqa: PLC0415

    env = HandRotateEnv(render_mode="rgb_array", width=size, height=size)
    try:
        env.reset(seed=0)
        return env.render(), _goal_state_render(env), "rotated to the goal"
    finally:
        env.close()


PROVIDERS: dict[str, Callable[[int, int], Pair]] = {"insertion": _insertion, "door": _door, "hand": _hand}


def task_pair(task: str, size: int, pad_resolution: int) -> Pair:
    """(initial, completed, label) of one task: its own figure module, else the figure= it was
    registered with (a plugin's), else the paper tasks' providers."""
    try:
        module = importlib.import_module(f"m3l.figures.{task}")
    except ImportError:
        module = None
    own = getattr(module, "initial_and_completed", None) or getattr(TASK_TABLE.get(task), "figure", None)
    return own(size, pad_resolution) if own is not None else PROVIDERS[task](size, pad_resolution)


def envs_figure(tasks: Sequence[str] = TASKS, size: int = 480, pad_resolution: int = 32) -> Figure:
    pairs, skipped = {}, {}
    for task in tasks:
        try:
            pairs[task] = task_pair(task, size, pad_resolution)
        except Exception as err:  # noqa: BLE001 (a task still being written must not stop the rest)
            skipped[task] = f"{type(err).__name__}: {err}".splitlines()[0][:120]
            traceback.print_exc()
    n = max(len(pairs), 1)
    fig = Figure(figsize=(3.2 * 2 * n, 3.6 + 0.25 * len(skipped)), layout="constrained")
    axes = fig.subplots(1, 2 * n, squeeze=False)[0]
    for i, (task, (initial, completed, label)) in enumerate(pairs.items()):
        for ax, image, title in ((axes[2 * i], initial, "initial"), (axes[2 * i + 1], completed, label)):
            ax.imshow(image)
            ax.set_title(f"{TASK_TITLES.get(task, task)}: {title}", fontsize=9)
    for ax in axes:
        ax.set_axis_off()
    if skipped:
        note = "; ".join(f"{t} skipped ({why})" for t, why in skipped.items())
        fig.supxlabel(note, fontsize=7)
    if not pairs:
        axes[0].text(0.5, 0.5, "no task env could be built", ha="center", va="center")
    return fig


# --- the env figure set under one signature -----------------------------------------------------------

def envs(out: Path, pad_resolution: int, size: int = 480, tasks: Sequence[str] = TASKS) -> Path:
    from m3l.figures.results import save_pdf  # noqa: PLC0415

    return save_pdf(envs_figure(tasks, size, pad_resolution), Path(out) / "envs.pdf")


def _insertion_figure(name: str) -> Callable[[Path, int], Path]:
    def make(out: Path, pad_resolution: int) -> Path:
        module = importlib.import_module("m3l.figures.insertion")
        return getattr(module, name)(Path(out), pad_resolution)
    make.__name__ = name
    return make


def inhand_tactile(out: Path, pad_resolution: int) -> Path:
    from m3l.figures.hand import tactile_layout_figure  # noqa: PLC0415
    from m3l.figures.results import save_pdf  # noqa: PLC0415

    return save_pdf(tactile_layout_figure(), Path(out) / "inhand_tactile.pdf")


ENV_FIGURES: dict[str, Callable[[Path, int], Path]] = {
    "observations": _insertion_figure("observations"),
    "envs": envs,
    "generalization_examples": _insertion_figure("generalization_examples"),
    "objects": _insertion_figure("objects"),
    "inhand_tactile": inhand_tactile,
}


def _in_task_order(tasks: Sequence[str]) -> list[str]:
    return [t for t in TASKS if t in tasks] + [t for t in tasks if t not in TASKS]


def env_figures_for(tasks: Sequence[str], names: Sequence[str] = tuple(ENV_FIGURES)) -> list[str]:
    """The ``names`` that show at least one of ``tasks``."""
    return [n for n in names if ENV_FIGURE_TASKS.get(n) is None or set(ENV_FIGURE_TASKS[n]) & set(tasks)]


def make_env_figure(name: str, out: str | Path, pad_resolution: int = 32,
                    tasks: Sequence[str] | None = None) -> Path:
    """``tasks`` (default: all of :data:`TASKS`) picks the panels of ``envs``."""
    if name not in ENV_FIGURES:
        raise ValueError(f"unknown env figure {name!r}; choose from {sorted(ENV_FIGURES)}")
    if name == "envs":
        return envs(Path(out), pad_resolution, tasks=_in_task_order(tasks) if tasks is not None else TASKS)
    return ENV_FIGURES[name](Path(out), pad_resolution)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", metavar="NAME", help=f"any of {', '.join(ENV_FIGURES)} (default: all)")
    parser.add_argument("--out", type=Path, default=Path("figures"))
    parser.add_argument("--pad-resolution", type=int, default=32)
    args = parser.parse_args(argv)
    for name in args.names or ENV_FIGURES:
        print(make_env_figure(name, args.out, args.pad_resolution))


if __name__ == "__main__":
    main()
