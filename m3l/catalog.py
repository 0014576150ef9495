"""The harness's name tables, one home each: tasks, conditions, observation streams, the main
frame stack, and which figure reads which table.

Every stage (the spec schema, the envs, the tables, the figures, the Snakefile) reads these
names here, so that no two copies can drift apart. The module imports nothing of the harness and
no third-party package: the spec schema validates task names against :data:`TASK_TABLE` without
importing gymnasium or sb3. Method names live with their presets in :mod:`m3l.methods`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

# --- tasks ------------------------------------------------------------------------------------------

TASKS: tuple[str, ...] = ("insertion", "door", "hand")
"""The paper's tasks, in the order tables and figures list them."""

TASK_TITLES: dict[str, str] = {"insertion": "Tactile Insertion", "door": "Door Opening",
                               "hand": "In-hand Rotation"}
"""Each task's name in figure titles (others: its name)."""


@dataclass(frozen=True)
class TaskEntry:
    """How to build a task: a gymnasium id or a factory, and which config keys it understands.

    ``env_options`` lists the ``env:`` config fields forwarded as constructor kwargs when set.
    """

    num_tactile: int
    action_dim: int
    env_id: str | None = None
    factory: Callable[..., Any] | None = None
    env_options: tuple[str, ...] = ()
    default_kwargs: dict[str, Any] = field(default_factory=dict)


# Tests and later tasks register their own entry (register_task); m3l.envs registers the ids.
TASK_TABLE: dict[str, TaskEntry] = {
    "insertion": TaskEntry(2, 3, "m3l/Insertion-v0", env_options=("pad_resolution",)),
    "door": TaskEntry(2, 6, "m3l/Door-v0", env_options=("pad_resolution",)),
    "hand": TaskEntry(1, 20, "m3l/HandRotate-v0"),
}


def register_task(name: str, entry: TaskEntry) -> None:
    TASK_TABLE[name] = entry


def get_task(name: str) -> TaskEntry:
    try:
        return TASK_TABLE[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; choose one of {sorted(TASK_TABLE)}") from None


# --- conditions -------------------------------------------------------------------------------------

CONDITIONS: tuple[str, ...] = ("train", "test")
"""The two conditions, in the order tables list them: ``train`` is what a run trains on, ``test``
the shifted setting reported as generalization. Reordering it reorders table rows, never seeds."""

EVAL_CONDITIONS: tuple[str, ...] = ("test", "train")
"""The conditions an evaluation runs by default, in the order it runs them (eval.csv's rows)."""

CONDITION_SEED_CODES: dict[str, int] = {"test": 0, "train": 1}
"""A condition's number inside every evaluation episode's seed (m3l.evaluation.evaluate's
``episode_seed``). Pinned by tests/test_pinned.py: a changed code gives every evaluation episode
other starts, and new eval.csv files would no longer be comparable with old ones."""

# --- observations -----------------------------------------------------------------------------------

STATE_TYPES: tuple[str, ...] = ("vision", "touch", "vision_and_touch")
"""What an env produces: a method's ``state_type`` picks the observation keys."""

IMAGE_SIZE = 64
"""The side of the camera image (uint8, IMAGE_SIZE x IMAGE_SIZE x 3)."""

TACTILE_SIZE = 32
"""The side of one tactile channel's map (float32, C x TACTILE_SIZE x TACTILE_SIZE)."""

MAIN_FRAME_STACK = 4
"""The frame stack of the paper's main results; the frame-stack ablation varies it."""

# --- tables and figures -----------------------------------------------------------------------------

TABLES: tuple[str, ...] = ("summary.csv", "robust.csv", "curves.csv", "auc.csv", "look.csv")
"""The tidy tables the aggregate stage writes under results/<experiment>/ (look.csv: the look
diagnostics of every evaluated checkpoint, m3l.tables.look)."""

RESULT_FIGURE_TABLES: dict[str, tuple[str, ...]] = {
    "learning_curves": ("curves.csv",),
    "generalization": ("summary.csv",),
    "baselines": ("curves.csv",),
    "frame_stack": ("curves.csv",),  # the frame-stack experiment's, when the spec names one
    "mae_reconstruction": (),  # a checkpoint of one run, no table
    "look": ("look.csv",),  # does the policy look? over training, per method
}
"""Each result figure -> the tables it is drawn from (the Snakefile's inputs of its rule)."""

RESULT_FIGURES: tuple[str, ...] = tuple(RESULT_FIGURE_TABLES)

ENV_FIGURE_TASKS: dict[str, tuple[str, ...] | None] = {
    "observations": ("insertion",),
    "envs": None,
    "generalization_examples": ("insertion",),
    "objects": ("insertion",),
    "inhand_tactile": ("hand",),
}
"""Each env figure -> the tasks it shows; None: one (initial, completed) pair per task it is given.
Env figures read no table: they depend on code only."""

ENV_FIGURE_NAMES: tuple[str, ...] = tuple(ENV_FIGURE_TASKS)

# --- the true state a linear probe reads from the policy's features ------------------------------


@dataclass(frozen=True)
class ProbeTarget:
    """A task's true state, read from an env step's (or reset's) public ``info``: what the
    evaluation's linear probe (m3l.evaluation.look) tries to predict from the pooled features.

    The envs already put these quantities into ``info`` for their rewards and oracles, so the probe
    needs no change of the observations; ``names`` label the target's dimensions.
    """

    names: tuple[str, ...]
    read: Callable[[dict[str, Any]], list[float]]


def _peg_to_hole(info: dict[str, Any]) -> list[float]:
    return [float(p) - float(t) for p, t in zip(info["peg_pos"], info["target_pos"], strict=True)]


PROBE_TARGETS: dict[str, ProbeTarget] = {
    "insertion": ProbeTarget(("peg_to_hole_x", "peg_to_hole_y", "peg_to_hole_z"), _peg_to_hole),
    "door": ProbeTarget(("hinge_angle", "handle_angle"),
                        lambda info: [float(info["hinge_angle"]), float(info["handle_angle"])]),
    "hand": ProbeTarget(("rotation_error",), lambda info: [float(info["rotation_error"])]),
}
"""Task -> the state its policy must see to act closed-loop (insertion: the peg-to-hole offset;
door: the hinge and handle angles; hand: the orientation error). A task without an entry gets no
probe (its R^2 is NaN); a registered task may add one."""
