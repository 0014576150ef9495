"""Where training curves go besides ``train_log.csv``: TensorBoard (always) and Weights & Biases.

Both are sb3 ``KVWriter``s behind the model's own logger, so whatever PPOMAE records (the MAE and
PPO losses under ``train/``) reaches them together with what the trainer records per iteration
(``rollout/ep_rew_mean``, ``rollout/success_rate``, ``time/fps``...), at the env-step count.

*TensorBoard.* The event files are written into the run directory itself, so that
``tensorboard --logdir results/<experiment>`` names every run by its run id
(``insertion/m3l/seed0``). sb3's ``tensorboard_log`` would make ``PPO_1``, ``PPO_2``... per
``learn()`` call, i.e. a second run after every requeue; here a resumed process adds one more
event file to the same directory and writes TensorBoard's purge marker at the checkpoint's step,
so the iterations that the resume redoes replace the ones logged before the kill instead of
drawing a second curve on top (as ``train_log.csv`` is truncated to the checkpoint).

*W&B* (the spec's ``logging.wandb`` block) is imported only when configured. The run is named by
its run id, grouped by experiment, and its id is fixed per run directory (``wandb_id`` in it,
made on first use), so a requeued or resumed job continues the same W&B run (``resume="allow"``).
``WANDB_MODE`` in the environment overrides the block's ``mode``. After a resume W&B keeps the
values it already had for the redone steps (it never rewrites a step).
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from stable_baselines3.common.logger import KVWriter, Logger, TensorBoardOutputFormat

from m3l.runs.rundir import RunDir

if TYPE_CHECKING:
    from m3l.spec.schema import LoggingConfig, RunConfig, WandbConfig

# train_log.csv column -> logger key (train/* come from PPOMAE.train() itself)
ITERATION_KEYS = {
    "episode_return": "rollout/ep_rew_mean",
    "episode_length": "rollout/ep_len_mean",
    "success_rate": "rollout/success_rate",
    "episodes": "rollout/episodes",
    "successes": "rollout/successes",
    "iteration": "time/iterations",
    "fps": "time/fps",
    "rollout_fps": "time/rollout_fps",
    "update_seconds": "time/update_seconds",
    "wall_time": "time/wall_time",
}


class ResumableTensorBoardFormat(TensorBoardOutputFormat):
    """sb3's TensorBoard writer with ``purge_step``: on resume, older events at or after that step
    are dropped by TensorBoard, so a redone iteration is drawn once."""

    def __init__(self, folder: str | Path, purge_step: int | None = None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.folder = Path(folder)
        _quiet_event_writer_threads()  # first: the writer thread writes its first event at once
        _wait_to_sort_last(Path(folder))
        with self._naming_the_folder():
            self.writer = SummaryWriter(log_dir=str(folder), purge_step=purge_step)
        self._is_closed = False

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        with self._naming_the_folder():
            super().write(key_values, key_excluded, step)

    def close(self) -> None:
        with self._naming_the_folder():
            super().close()

    @contextlib.contextmanager
    def _naming_the_folder(self) -> Iterator[None]:
        """TensorBoard writes from a worker thread and re-raises its error at the next write here,
        without a file name (a full disk: ``[Errno 28]`` alone); the run's one error line must name
        where the space ran out."""
        try:
            yield
        except OSError as exc:
            if exc.filename is None:
                raise OSError(exc.errno, exc.strerror, str(self.folder)) from exc
            raise


def _wait_to_sort_last(folder: Path) -> None:
    """TensorBoard reads a run's event files in name order, and a name starts with the writer's
    start time in whole seconds: a process resumed within the second its predecessor started (a
    quick crash, a full disk at start-up) could sort before it, and the predecessor's purge marker,
    read last, would then erase the resumed curve. Waiting out that second keeps this file last."""
    names = (p.name.split(".") for p in folder.glob("events.out.tfevents.*"))  # ...tfevents.TIME.HOST...
    stamps = [int(parts[3]) for parts in names if len(parts) > 4 and parts[3].isdigit()]
    if stamps:
        delay = max(stamps) + 1 - time.time()
        if delay > 0:
            time.sleep(delay)


def _quiet_event_writer_threads() -> None:
    """Keep TensorBoard's writer thread from printing a traceback for a write error: the same
    error reaches the training thread at its next write (``_naming_the_folder``), which reports it
    as the run's one line. Every other thread's exception is printed as before."""
    previous = threading.excepthook
    if getattr(previous, "m3l_quiet", False):
        return

    def hook(args: threading.ExceptHookArgs) -> None:
        if isinstance(args.exc_value, OSError) and type(args.thread).__name__ == "_AsyncWriterThread":
            return
        previous(args)

    hook.m3l_quiet = True  # type: ignore[attr-defined]
    threading.excepthook = hook


class WandbFormat(KVWriter):
    """Scalars to an open W&B run at the logger's step; ``close()`` finishes the run."""

    def __init__(self, run: Any) -> None:
        self.run = run

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        data = {}
        for key, value in key_values.items():
            excluded = key_excluded.get(key)
            if excluded is not None and "wandb" in excluded:
                continue
            if isinstance(value, bool | int | float) or hasattr(value, "item"):
                try:
                    data[key] = float(value)
                except (TypeError, ValueError):
                    continue
        if data:
            self.run.log(data, step=int(step))

    def close(self) -> None:
        self.run.finish()


def has_events(folder: str | Path) -> bool:
    return any(Path(folder).glob("events.out.tfevents.*"))


def wandb_run_id(run_dir: str | os.PathLike[str], cfg: RunConfig) -> str:
    """The run directory's W&B id: made once (path, config hash, time), then read back, so every
    job of this directory resumes the same W&B run and a new directory never does."""
    from m3l.atomic import atomic_write_text

    path = RunDir(run_dir).wandb_id
    if path.exists():
        return path.read_text().strip()
    seed = f"{Path(run_dir).resolve()}|{cfg.config_hash()}|{os.getpid()}|{os.times().elapsed}"
    run_id = hashlib.sha256(seed.encode()).hexdigest()[:16]
    atomic_write_text(path, run_id + "\n")
    return run_id


def start_wandb(cfg: RunConfig, run_dir: str | os.PathLike[str], wandb_cfg: WandbConfig) -> Any:
    """``wandb.init`` for one training run (the only place that imports wandb)."""
    try:
        import wandb
    except ImportError as err:
        raise RuntimeError("the spec's logging.wandb block needs the wandb package: pip install wandb "
                           "(or pip install -e .[wandb])") from err
    kwargs: dict[str, Any] = {}
    if not os.environ.get("WANDB_MODE"):  # the environment wins, as everywhere in W&B
        kwargs["mode"] = wandb_cfg.mode
    return wandb.init(
        project=wandb_cfg.project, entity=wandb_cfg.entity, group=wandb_cfg.group or cfg.experiment,
        tags=list(wandb_cfg.tags) or None, name=cfg.run_id, id=wandb_run_id(run_dir, cfg), resume="allow",
        dir=str(run_dir), job_type="train",
        config={**cfg.to_dict(), "run_id": cfg.run_id, "config_hash": cfg.config_hash()}, **kwargs,
    )


def make_logger(cfg: RunConfig, run_dir: str | os.PathLike[str], logging: LoggingConfig | None,
                resumed_at: int | None) -> Logger:
    """The sb3 logger of one run. ``resumed_at``: the step of the checkpoint being resumed (None
    for a fresh start, whose earlier events, if any, are all purged)."""
    run_dir = RunDir(run_dir)
    tensorboard = True if logging is None else logging.tensorboard
    formats: list[KVWriter] = []
    if tensorboard:
        purge = None
        if has_events(run_dir.tensorboard):
            purge = 0 if resumed_at is None else resumed_at + 1
        formats.append(ResumableTensorBoardFormat(run_dir.tensorboard, purge))
    if logging is not None and logging.wandb is not None:
        formats.append(WandbFormat(start_wandb(cfg, run_dir, logging.wandb)))
    return Logger(folder=str(run_dir.path), output_formats=formats)


def log_iteration(logger: Logger, row: dict[str, Any], step: int) -> None:
    """One train_log.csv row to the logger (with the ``train/`` stats PPOMAE recorded), then dump.
    Empty statistics (no episode finished yet) are left out, as sb3 does."""
    for column, key in ITERATION_KEYS.items():
        value = row.get(column)
        if value is not None and not (isinstance(value, float) and math.isnan(value)):
            logger.record(key, value)
    logger.dump(step=step)
