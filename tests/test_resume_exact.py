"""Exact resume: a run killed at random points and resumed each time is the uninterrupted run.

The kill is a KeyboardInterrupt raised inside the update of chosen iterations: the process's
memory is lost as by a SIGKILL (each rerun builds envs and learner afresh from the files), and
the rows and checkpoints written by then are what a kill leaves. Compared with the uninterrupted
run: every train_log.csv column but the four timing ones, the final weights and VecNormalize's
statistics, bit for bit (``torch_threads: 1``).
"""

from __future__ import annotations

import csv
import random
import warnings

import pytest
import torch
from conftest import TINY_MODEL

import m3l.runs.train as train
from m3l.runs.checkpoint import list_checkpoints, load_checkpoint
from m3l.spec.load import parse_spec

TIMING = ("fps", "rollout_fps", "update_seconds", "wall_time")


def _cfg(task: str, vec_env: str, total: int, episode: int, model: dict | None = None, **env):
    spec = parse_spec({
        "experiment": "exact", "tasks": [task], "methods": ["m3l"], "seeds": [3],
        "train": {"n_envs": 2, "rollout": 64, "batch_size": 32, "n_epochs": 1, "total_steps": total,
                  "checkpoint_every": 128, "torch_threads": 1},
        "model": {**TINY_MODEL, **(model or {})}, "env": {"max_episode_steps": episode, "vec_env": vec_env, **env},
    })
    return spec.runs()[0]


def _train_killed_at(cfg, run_dir, kills: set[int], monkeypatch) -> int:
    """Train to the end, killed in the update of each iteration in ``kills`` (counted over every
    attempt); returns the number of attempts."""
    update, calls, attempts = train._update, [0], 0

    def killing_update(model, total):
        calls[0] += 1
        if calls[0] in kills:
            raise KeyboardInterrupt
        return update(model, total)

    monkeypatch.setattr(train, "_update", killing_update)
    while True:
        attempts += 1
        try:
            train.train_run(cfg, run_dir, progress=False)
            return attempts
        except KeyboardInterrupt:
            continue


def _rows(run_dir) -> list[dict]:
    with open(run_dir / "train_log.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


def _assert_same_run(a, b) -> None:
    assert _rows(a) == _rows(b)
    final_a, final_b = (load_checkpoint(list_checkpoints(d)[-1]) for d in (a, b))
    assert final_a["policy"].keys() == final_b["policy"].keys()
    assert all(torch.equal(final_a["policy"][k], final_b["policy"][k]) for k in final_a["policy"])
    assert final_a["vecnormalize"]["ret_rms"] == final_b["vecnormalize"]["ret_rms"]
    assert final_a["envs"]["returns"].tolist() == final_b["envs"]["returns"].tolist()


# Insertion on its fast look: a replay restores physics, and the frames follow from it in either
# look; the release's two shadow passes would only double this test's time.
CASES = {  # task, vec env, total steps, episode length, env options
    "fake-subprocess": ("fake", "subproc", 448, 25, {}),
    "insertion": ("insertion", "dummy", 384, 40, {"pad_resolution": 8, "kwargs": {"look": "fast"}}),
    "hand": ("hand", "dummy", 384, 40, {}),
    "door": ("door", "dummy", 384, 40, {"pad_resolution": 8}),
    # the reference norm's reference states are taken after the first update: they must resume too
    "fake-reference-norm": ("fake", "dummy", 448, 25, {"model": {"conv_scale": 20.0, "feature_norm": "reference"}}),
    "fake-reference-grad-norm": ("fake", "dummy", 448, 25,
                                 {"model": {"conv_scale": 20.0, "feature_norm": "reference_grad"}}),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_run_killed_three_times_and_resumed_is_the_uninterrupted_run(case, tmp_path, monkeypatch):
    task, vec_env, total, episode, env = CASES[case]
    cfg = _cfg(task, vec_env, total, episode, **env)
    iterations = total // 64
    kills = set(random.Random(case).sample(range(2, iterations + 3), 3))  # over the attempts' updates
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # a replay that diverges warns: fail on it
        train.train_run(cfg, tmp_path / "straight", progress=False)
        attempts = _train_killed_at(cfg, tmp_path / "killed", kills, monkeypatch)
    assert attempts == 4
    _assert_same_run(tmp_path / "straight", tmp_path / "killed")


def test_without_the_replay_a_resumed_run_differs(tmp_path, monkeypatch):
    """The comparison above can fail: resuming into fresh episodes (what older checkpoints, which
    hold no episodes, still do) changes the rows and the statistics."""
    cfg = _cfg("fake", "dummy", 320, 25)
    train.train_run(cfg, tmp_path / "straight", progress=False)
    monkeypatch.setattr(train, "restore_envs", lambda *args: None)
    _train_killed_at(cfg, tmp_path / "killed", {3}, monkeypatch)
    with pytest.raises(AssertionError):
        _assert_same_run(tmp_path / "straight", tmp_path / "killed")
