"""What a training run shows while it trains: a progress bar that moves with every env step and
one line per iteration on stderr (all that a log file shows of a run under --no-progress)."""

from __future__ import annotations

import datetime
import math
import sys
import time
from typing import TYPE_CHECKING, Any

from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm

if TYPE_CHECKING:
    from m3l.spec.schema import RunConfig


def say(line: str) -> None:
    """A line on stderr that does not tear a progress bar (tqdm clears and redraws around it)."""
    tqdm.write(line, file=sys.stderr)
    sys.stderr.flush()


class StepProgress(BaseCallback):
    """Moves the bar at every env step: with the paper's 32,768-step rollouts a bar updated per
    rollout stands still for many minutes, which looks like a hang."""

    def __init__(self, bar: tqdm) -> None:
        super().__init__()
        self.bar = bar

    def _on_step(self) -> bool:
        self.bar.update(self.num_timesteps - self.bar.n)
        return True


def progress_line(cfg: RunConfig, steps: int, row: dict[str, Any], rate: float,
                  totals: dict[str, float] | None = None) -> str:
    """One line per rollout on stderr, progress bar or not: under Snakemake (--no-progress) it is
    all that train.log shows of a run that takes hours. ``totals`` (the run's episodes and
    successes so far) adds how many episodes have succeeded: ``success`` is sb3's rate over the
    last 100 episodes, which at small budgets hides whether anything succeeded at all."""
    total = cfg.train.total_steps
    eta = datetime.timedelta(seconds=round((total - steps) / rate)) if rate > 0 else "?"

    def fmt(value: float, spec: str) -> str:
        return "n/a" if math.isnan(value) else format(value, spec)

    return (f"{cfg.run_id} step {steps:,}/{total:,} ({100 * steps / total:.0f}%): {row['fps']:.1f} env steps/s, "
            f"return {fmt(row['episode_return'], '.3g')}, success {fmt(row['success_rate'], '.2f')}"
            + (f" ({totals['successes']:,.0f} of {totals['episodes']:,.0f} episodes so far)" if totals else "")
            + f", ETA {eta}")


def report(cfg: RunConfig, bar: tqdm, row: dict[str, Any], first_step: int, start: float,
           totals: dict[str, float] | None = None) -> None:
    """After an iteration: the bar to its step, the progress line, the bar's return and speed."""
    steps = row["env_steps"]
    bar.update(steps - bar.n)
    say(progress_line(cfg, steps, row, (steps - first_step) / max(time.time() - start, 1e-9), totals))
    bar.set_postfix(ret=f"{row['episode_return']:.3g}", fps=f"{row['fps']:.1f}")
