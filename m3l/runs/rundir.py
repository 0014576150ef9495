"""The one place that names what a run directory holds.

Every stage reads and writes the same files: training writes config.yaml, train_log.csv,
checkpoints/step_<N>.pt and done.json last; evaluation reads the checkpoints and writes eval.csv
and eval.json; the report, the DAG and the evidence scripts read them back. These names are a
file format (old run directories are resumed, evaluated and aggregated by them, and
tests/test_pinned.py pins them), so they are spelled here once and nowhere else.

Where a run directory lies is derived once, by :meth:`m3l.spec.schema.RunConfig.run_dir`
(``<results_root>/<experiment>/<task>/<method>[/<variant>]/seed<k>``); a :class:`RunDir` wraps that
path and never derives it again.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

STEP_RE = re.compile(r"^step_(\d+)\.pt$")


@dataclass(frozen=True)
class RunDir(os.PathLike):
    """A run directory and the paths of its files; a path-like, so it goes wherever a path does.

    The ``ClassVar`` names are the layout relative to the directory, for callers that build paths
    from patterns rather than from one directory (the Snakefile's ``{run}`` wildcards).
    """

    path: Path  # the directory: RunConfig.run_dir(results_root)

    CONFIG: ClassVar[str] = "config.yaml"
    TRAIN_LOG: ClassVar[str] = "train_log.csv"
    DONE: ClassVar[str] = "done.json"
    EVAL_CSV: ClassVar[str] = "eval.csv"
    EVAL_JSON: ClassVar[str] = "eval.json"
    CHECKPOINTS: ClassVar[str] = "checkpoints"
    VIDEOS: ClassVar[str] = "videos"
    VIDEO_INDEX: ClassVar[str] = "videos/index.csv"
    LOCK: ClassVar[str] = ".train.lock"
    WANDB_ID: ClassVar[str] = "wandb_id"

    def __post_init__(self) -> None:  # a str or another RunDir is taken as its path
        object.__setattr__(self, "path", Path(self.path))

    def __fspath__(self) -> str:
        return os.fspath(self.path)

    def __str__(self) -> str:
        return str(self.path)

    # --- what training writes ---------------------------------------------------------------------

    @property
    def config(self) -> Path:
        """config.yaml: the resolved config the directory is bound to, plus the trainer's records."""
        return self.path / self.CONFIG

    @property
    def train_log(self) -> Path:
        return self.path / self.TRAIN_LOG

    @property
    def done(self) -> Path:
        """done.json, written last: its presence is what "finished" means to every stage."""
        return self.path / self.DONE

    @property
    def is_done(self) -> bool:
        return self.done.exists()

    @property
    def tensorboard(self) -> Path:
        """TensorBoard's event files lie in the run directory itself, so that ``tensorboard
        --logdir results/<experiment>`` names each run by its run id."""
        return self.path

    @property
    def wandb_id(self) -> Path:
        return self.path / self.WANDB_ID

    @property
    def lock(self) -> Path:
        """The trainer's flock file (:func:`m3l.runs.launch.run_lock`)."""
        return self.path / self.LOCK

    @property
    def checkpoints(self) -> Path:
        return self.path / self.CHECKPOINTS

    def checkpoint(self, step: int) -> Path:
        return self.checkpoints / f"step_{int(step)}.pt"

    @staticmethod
    def step_of(checkpoint: str | os.PathLike[str]) -> int:
        """The env step in a checkpoint's file name (``step_<N>.pt``); a ValueError for any other name."""
        name = Path(checkpoint).name
        match = STEP_RE.match(name)
        if match is None:
            raise ValueError(f"{checkpoint}: not a checkpoint file name (step_<N>.pt)")
        return int(match.group(1))

    def checkpoint_files(self) -> list[Path]:
        """The checkpoints, oldest step first (not their content: see m3l.runs.checkpoint)."""
        if not self.checkpoints.is_dir():
            return []
        found = [p for p in self.checkpoints.iterdir() if STEP_RE.match(p.name)]
        return sorted(found, key=self.step_of)

    def partial_writes(self) -> list[Path]:
        """Temp files a kill during an atomic checkpoint write left behind (m3l.atomic's names)."""
        return sorted(self.checkpoints.glob(".*.tmp.*")) if self.checkpoints.is_dir() else []

    # --- what evaluation writes -------------------------------------------------------------------

    @property
    def eval_csv(self) -> Path:
        return self.path / self.EVAL_CSV

    @property
    def eval_json(self) -> Path:
        """eval.json: the provenance of eval.csv (and what --skip-evaluated compares)."""
        return self.path / self.EVAL_JSON

    @property
    def videos(self) -> Path:
        return self.path / self.VIDEOS

    @property
    def video_index(self) -> Path:
        """videos/index.csv, written after every MP4 it lists."""
        return self.path / self.VIDEO_INDEX

    def video(self, step: int, condition: str, episode: int) -> Path:
        return self.videos / f"step_{int(step)}" / f"{condition}_ep{episode}.mp4"

    # --- the directory itself ---------------------------------------------------------------------

    def archived(self, stamp: str) -> Path:
        """Where ``--archive-stale`` moves a directory bound to another config: a sibling."""
        return self.path.with_name(f"{self.path.name}.stale-{stamp}")
