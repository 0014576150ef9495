"""train_log.csv's per-rollout episode counts: exact, what sb3's success window is made of, summed
by the progress line, and empty (not zero) where an env reports no success."""

from __future__ import annotations

import csv
import math
import re

import numpy as np
from conftest import TINY_MODEL

from m3l.runs.episodes import EpisodeTally
from m3l.runs.train import train_run
from m3l.runs.trainlog import column_totals
from m3l.spec.load import parse_spec


def _tally_steps(tally: EpisodeTally, steps: list[tuple[list[bool], list[dict]]]) -> None:
    for dones, infos in steps:
        tally.update_locals({"dones": np.array(dones), "infos": infos})
        tally._on_step()


def test_the_tally_counts_the_episodes_that_end_and_restarts_with_each_rollout():
    tally = EpisodeTally()
    _tally_steps(tally, [
        ([False, False], [{}, {}]),
        ([True, False], [{"is_success": True}, {"is_success": True}]),  # env 1 has not ended: no count
        ([True, True], [{"is_success": False}, {"is_success": np.bool_(True)}]),
    ])
    assert (tally.episodes, tally.successes) == (3, 2.0)
    tally.on_rollout_start()
    assert (tally.episodes, tally.successes) == (0, 0.0)
    _tally_steps(tally, [([True, True], [{}, {}])])  # an env without is_success
    assert tally.episodes == 2 and math.isnan(tally.successes)


def _run(tmp_path, total: int = 1024):
    spec = parse_spec({
        "experiment": "tally", "tasks": ["fake"], "methods": ["m3l"], "seeds": [1],
        "train": {"n_envs": 2, "rollout": 64, "batch_size": 32, "n_epochs": 1, "total_steps": total,
                  "checkpoint_every": 256, "torch_threads": 1, "learning_rate": 3e-3},
        "model": dict(TINY_MODEL), "env": {"vec_env": "dummy", "kwargs": {"success_return": 0.0}},  # about half succeed
    })
    cfg = spec.runs()[0]
    run_dir = cfg.run_dir(tmp_path)
    train_run(cfg, run_dir, progress=False)
    with open(run_dir / "train_log.csv", newline="") as f:
        return cfg, run_dir, list(csv.DictReader(f))


def test_the_counts_are_what_sb3s_success_window_averages(tmp_path, capsys):
    """While fewer than 100 episodes have ended, sb3's success_rate is the mean over all of them:
    the running sums of the rows' counts must give it exactly, row by row; the progress line
    shows the same running sums."""
    _, run_dir, rows = _run(tmp_path)
    episodes = np.cumsum([int(r["episodes"]) for r in rows])
    successes = np.cumsum([float(r["successes"]) for r in rows])
    assert episodes[-1] >= 1024 // 30 and successes[-1] >= 1, "the fake task should end and succeed"
    window = [(float(r["success_rate"]), s / e) for r, s, e in zip(rows, successes, episodes, strict=True)
              if 0 < e <= 100]
    assert len(window) == len(rows) - (episodes == 0).sum()
    assert all(math.isclose(a, b, rel_tol=1e-12) for a, b in window), window
    shown = re.findall(r"success \S+ \((\d+) of (\d+) episodes so far\)", capsys.readouterr().err)
    assert [(int(s), int(e)) for s, e in shown] == list(zip(successes.astype(int), episodes, strict=True))
    assert column_totals(run_dir / "train_log.csv", ("episodes", "successes")) == {
        "episodes": episodes[-1], "successes": successes[-1]}


def test_totals_of_a_log_written_before_the_columns_existed(tmp_path):
    """A log from before the counts (an old run resumed today) sums over the rows that have them."""
    path = tmp_path / "train_log.csv"
    assert column_totals(path, ("episodes",)) == {"episodes": 0.0}
    path.write_text("env_steps,success_rate,episodes,successes\n64,0.5,,\n128,0.5,4,1\n192,nan,3,nan\n")
    assert column_totals(path, ("episodes", "successes")) == {"episodes": 7.0, "successes": 1.0}


def test_a_resumed_run_counts_on_from_the_rows_it_keeps(tmp_path, capsys):
    """After a resume the progress line's totals are the uninterrupted run's: the kept rows' sums
    plus the redone rollouts' own counts (the redone rows replace the dropped ones)."""
    cfg, run_dir, rows = _run(tmp_path)
    first = re.findall(r"\((\d+ of \d+) episodes so far\)", capsys.readouterr().err)
    for name in ("step_1024.pt", "step_768.pt"):
        (run_dir / "checkpoints" / name).unlink()
    (run_dir / "done.json").unlink()
    train_run(cfg, run_dir, progress=False)
    again = re.findall(r"\((\d+ of \d+) episodes so far\)", capsys.readouterr().err)
    assert again == first[-len(again):] and len(again) == (1024 - 512) // 64
