"""The harness's name tables, one home each: tasks, conditions, observation streams, the main
frame stack, and which figure reads which table.

Every stage (the spec schema, the envs, the tables, the figures, the Snakefile) reads these
names here, so that no two copies can drift apart. The module imports nothing of the harness and
no third-party package: the spec schema validates task names against :data:`TASK_TABLE` without
importing gymnasium or sb3. Method names live with their presets in :mod:`m3l.methods`.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

# --- tasks ------------------------------------------------------------------------------------------

TASKS: tuple[str, ...] = ("insertion", "door", "hand")
"""The paper's tasks, in the order tables and figures list them."""

TASK_TITLES: dict[str, str] = {"insertion": "Tactile Insertion", "door": "Door Opening",
                               "hand": "In-hand Rotation"}
"""Each task's name in figure titles (others: its name)."""


@dataclass(frozen=True)
class TaskEntry:
    """How to build a task and what the harness may expect of it.

    ``env_id`` (a gymnasium id) or ``factory`` (a callable returning the env) builds it.
    ``env_options`` lists the ``env:`` config fields forwarded as constructor kwargs when set.
    ``conditions`` maps each harness condition (:data:`CONDITIONS`) to the constructor kwargs that
    select it; the default passes ``condition=<name>``, as the paper's tasks take it. ``success``
    names the ``info`` key whose truth at an episode's last step is success (sb3 and the
    evaluation read ``is_success``; another key is copied there). ``figure`` draws the task's
    (initial, completed, label) pair for ``figures/<experiment>/envs.pdf``. ``origin`` is the
    plugin that registered it (None: the harness), which decides whether its observations are
    checked against the declared shapes before a run starts.
    """

    num_tactile: int
    action_dim: int
    env_id: str | None = None
    factory: Callable[..., Any] | None = None
    env_options: tuple[str, ...] = ()
    default_kwargs: dict[str, Any] = field(default_factory=dict)
    conditions: dict[str, dict[str, Any]] | None = None
    success: str = "is_success"
    figure: Callable[[int, int], Any] | None = None
    origin: str | None = None

    def condition_kwargs(self, condition: str) -> dict[str, Any]:
        """The constructor kwargs of ``condition`` (``train`` or ``test``)."""
        if condition not in CONDITIONS:
            raise ValueError(f"unknown condition {condition!r}; choose one of {list(CONDITIONS)}")
        return {"condition": condition} if self.conditions is None else dict(self.conditions[condition])

    def observation_shapes(self, state_type: str = "vision_and_touch") -> dict[str, tuple[int, ...]]:
        """The shape of each observation key of one (unstacked) frame under ``state_type``."""
        shapes: dict[str, tuple[int, ...]] = {}
        if state_type in ("vision", "vision_and_touch"):
            shapes["image"] = (IMAGE_SIZE, IMAGE_SIZE, 3)
        if state_type in ("touch", "vision_and_touch"):
            shapes["tactile"] = (3 * self.num_tactile, TACTILE_SIZE, TACTILE_SIZE)
        return shapes


class RegistrationError(ValueError):
    """A task or method that cannot be registered: the message names the field and the fix."""


TASK_TABLE: dict[str, TaskEntry] = {}
"""Every task the spec may name, registered through :func:`register_task` (the paper's below,
a plugin's when its spec loads it: m3l.plugins)."""


def register_task(
    name: str,
    entry: TaskEntry | None = None,
    *,
    env_id: str | None = None,
    factory: Callable[..., Any] | None = None,
    observation_shapes: dict[str, tuple[int, ...]] | None = None,
    action_dim: int | None = None,
    conditions: dict[str, dict[str, Any]] | None = None,
    success: str = "is_success",
    env_options: tuple[str, ...] = (),
    default_kwargs: dict[str, Any] | None = None,
    title: str | None = None,
    figure: Callable[[int, int], Any] | None = None,
) -> TaskEntry:
    """Add a task under ``name``, as gymnasium's ``register`` adds an id; returns its entry.

    ``observation_shapes`` declares one frame of the env's ``vision_and_touch`` observation:
    ``{"image": (64, 64, 3), "tactile": (3 * sensors, 32, 32)}``, the sizes the encoder's patch
    grid is built for; a plugin's task is checked against it on its first reset. ``conditions``
    gives the kwargs of ``train`` and ``test`` (default: ``condition=<name>``). A prebuilt
    ``entry`` may be given instead of the keywords. A name is registered once: a second
    registration is a :class:`RegistrationError`, never a silent replacement.
    """
    from_plugin = _registering_plugin()
    if entry is None:
        entry = _task_entry(name, env_id, factory, observation_shapes, action_dim, conditions, success,
                            tuple(env_options), dict(default_kwargs or {}), figure, from_plugin)
    elif from_plugin is not None and entry.origin is None:
        entry = replace(entry, origin=from_plugin)
    if name in TASK_TABLE:
        raise RegistrationError(f"task {name!r} is registered twice (first by "
                                f"{TASK_TABLE[name].origin or 'the harness'}, again by "
                                f"{from_plugin or 'the harness'}): give the new task another name")
    TASK_TABLE[name] = entry
    if title is not None:
        TASK_TITLES[name] = title
    return entry


def _task_entry(name: str, env_id: str | None, factory: Callable[..., Any] | None,
                shapes: dict[str, tuple[int, ...]] | None, action_dim: int | None,
                conditions: dict[str, dict[str, Any]] | None, success: str, env_options: tuple[str, ...],
                default_kwargs: dict[str, Any], figure: Callable[[int, int], Any] | None,
                origin: str | None) -> TaskEntry:
    """A checked entry: every field wrong in a way the first run would only find later is refused."""
    where = f"register_task({name!r})"
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        raise RegistrationError(f"{where}: the name becomes a directory of results/; use letters, digits, _ . -")
    if (env_id is None) == (factory is None):
        raise RegistrationError(f"{where}: give exactly one of env_id= (a gymnasium id) or factory= (a callable)")
    if not isinstance(action_dim, int) or action_dim < 1:
        raise RegistrationError(f"{where}: action_dim= must be the positive size of the Box action space")
    shapes = {k: tuple(v) for k, v in (shapes or {}).items()}
    tactile = shapes.get("tactile", ())
    if (set(shapes) != {"image", "tactile"} or shapes["image"] != (IMAGE_SIZE, IMAGE_SIZE, 3)
            or len(tactile) != 3 or tactile[0] % 3 or tactile[0] < 3 or tactile[1:] != (TACTILE_SIZE, TACTILE_SIZE)):
        raise RegistrationError(
            f"{where}: observation_shapes= must be {{'image': ({IMAGE_SIZE}, {IMAGE_SIZE}, 3), 'tactile': "
            f"(3 * sensors, {TACTILE_SIZE}, {TACTILE_SIZE})}} (the encoder's patch grid), got {shapes or None}")
    if conditions is not None and set(conditions) != set(CONDITIONS):
        raise RegistrationError(f"{where}: conditions= must give kwargs for exactly {list(CONDITIONS)}, "
                                f"got {sorted(conditions)}")
    if figure is not None and not callable(figure):
        raise RegistrationError(f"{where}: figure= must be a callable (size, pad_resolution) -> (initial, completed, label)")
    return TaskEntry(tactile[0] // 3, action_dim, env_id, factory, env_options, default_kwargs,
                     None if conditions is None else {k: dict(v) for k, v in conditions.items()},
                     success, figure, origin)


def get_task(name: str) -> TaskEntry:
    try:
        return TASK_TABLE[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; choose one of {sorted(TASK_TABLE)}") from None


PLUGIN_LOADING: list[str] = []
"""The plugin being imported (m3l.plugins pushes and pops it), so that what it registers carries
its name as ``origin``: errors say who registered a name first, and its tasks get checked."""


def _registering_plugin() -> str | None:
    return PLUGIN_LOADING[-1] if PLUGIN_LOADING else None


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

# --- the paper's tasks, through the same call a plugin makes -----------------------------------------

def _paper_shapes(sensors: int) -> dict[str, tuple[int, ...]]:
    return {"image": (IMAGE_SIZE, IMAGE_SIZE, 3), "tactile": (3 * sensors, TACTILE_SIZE, TACTILE_SIZE)}


# m3l.envs registers the gymnasium ids (importing it builds nothing: the entry points are strings).
register_task("insertion", env_id="m3l/Insertion-v0", observation_shapes=_paper_shapes(2), action_dim=3,
              env_options=("pad_resolution",))
register_task("door", env_id="m3l/Door-v0", observation_shapes=_paper_shapes(2), action_dim=6,
              env_options=("pad_resolution",))
register_task("hand", env_id="m3l/HandRotate-v0", observation_shapes=_paper_shapes(1), action_dim=20)
