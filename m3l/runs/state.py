"""What is on disk: a run directory judged against the config the spec now resolves to.

The same verdict (todo, partial, done or stale) is what ``--dry-run`` prints, what the cost
estimate counts and what :mod:`m3l.figures.report` checks before it aggregates, so that no stage
reports, counts or aggregates a run trained from another config than the spec's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from m3l.runs.checkpoint import latest_valid_checkpoint
from m3l.runs.rundir import RunDir
from m3l.runs.train import stored_config_differences
from m3l.spec.schema import RunConfig


@dataclass(frozen=True)
class RunState:
    """A run directory as the spec's config sees it; ``str()`` is the dry-run's state column."""

    status: Literal["todo", "partial", "done", "stale"]
    steps: int = 0  # env steps already trained and kept (newest valid checkpoint; total when done)
    total: int = 0
    differs: tuple[str, ...] = ()  # stale: the dotted fields where the stored config differs

    def __str__(self) -> str:
        if self.status == "stale":
            return f"stale (differs: {', '.join(self.differs)})"
        if self.status == "partial":
            return f"partial ({self.steps}/{self.total} steps)"
        return self.status


def run_state(cfg: RunConfig, run_dir: str | Path, *, count_steps: bool = True) -> RunState:
    """What training ``cfg`` into ``run_dir`` would do: refuse it (stale), skip it (done), resume it
    (partial, from the steps of the newest checkpoint that loads and belongs to this config, as
    the trainer picks it) or start it (todo). ``count_steps=False`` skips reading checkpoints
    for callers that only need to know whether the run may be used at all."""
    total = cfg.train.total_steps
    differs = stored_config_differences(cfg, run_dir)
    if differs:
        return RunState("stale", total=total, differs=tuple(differs))
    if RunDir(run_dir).is_done:
        return RunState("done", steps=total, total=total)
    if count_steps:
        found = latest_valid_checkpoint(run_dir, cfg.config_hash())
        if found is not None:
            return RunState("partial", steps=int(found[1]["num_timesteps"]), total=total)
    return RunState("todo", total=total)
