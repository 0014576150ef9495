"""The README's recipes for extending the harness, run: a new task (env in the task table, its two
conditions, its figure) and a new method preset, through ``m3l.run --dry-run``, one training step
and one evaluation episode per condition."""

from __future__ import annotations

import csv
import json
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
import yaml
from conftest import TINY_MODEL
from gymnasium import spaces

from m3l.catalog import TASK_TABLE, TaskEntry
from m3l.envs.factory import make_env
from m3l.methods import METHODS, Method
from m3l.run import main as run_main


class TinyReachEnv(gym.Env):
    """Move a point to a target in the plane. The camera draws both; the one tactile sensor lights
    up under the point once it is within reach. ``condition="test"`` moves the targets to a region
    never seen in training (the kind of shift the paper's test conditions make)."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, state_type: str = "vision_and_touch", condition: str = "train") -> None:
        if condition not in ("train", "test"):
            raise ValueError(f"unknown condition {condition!r}")
        keys: dict[str, spaces.Space] = {"image": spaces.Box(0, 255, (64, 64, 3), np.uint8)}
        if state_type == "vision_and_touch":
            keys["tactile"] = spaces.Box(-np.inf, np.inf, (3, 32, 32), np.float32)
        self.observation_space = spaces.Dict(keys)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.low, self.high = (0.5, 0.9) if condition == "test" else (0.1, 0.5)

    def _obs(self) -> dict[str, np.ndarray]:
        image = np.zeros((64, 64, 3), np.uint8)
        for (x, y), channel in ((self.target, 1), (self.pos, 0)):
            r, c = int(y * 63), int(x * 63)
            image[max(r - 2, 0):r + 3, max(c - 2, 0):c + 3, channel] = 255
        out = {"image": image}
        if "tactile" in self.observation_space.spaces:
            tactile = np.zeros((3, 32, 32), np.float32)
            tactile[2, 12:20, 12:20] = max(0.0, 1.0 - 5.0 * self._distance())  # normal force
            out["tactile"] = tactile
        return out

    def _distance(self) -> float:
        return float(np.linalg.norm(self.pos - self.target))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.target = self.np_random.uniform(self.low, self.high, 2)
        self.pos = self.np_random.uniform(0.0, 1.0, 2)
        return self._obs(), {"target": self.target.copy()}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.1 * np.clip(action, -1, 1), 0.0, 1.0)
        success = self._distance() < 0.05
        return self._obs(), -self._distance() + 10.0 * success, success, False, {"is_success": success}


def tiny_reach_figure(size: int, pad_resolution: int) -> tuple[np.ndarray, np.ndarray, str]:
    """The task's panel pair for figures/envs.pdf: initial and reached."""
    env = TinyReachEnv()
    first = env.reset(seed=0)[0]["image"]
    env.pos = env.target.copy()
    return first, env._obs()["image"], "reached"


@pytest.fixture
def extended(monkeypatch):
    """Register the task and the method for one test (the README puts them in the tables)."""
    monkeypatch.setitem(TASK_TABLE, "tiny_reach", TaskEntry(num_tactile=1, action_dim=2, factory=TinyReachEnv))
    monkeypatch.setitem(METHODS, "vision_end_to_end",
                        Method("vision_end_to_end", "vision", reconstruction=False, policy_streams="all",
                               attention="joint"))


def test_new_task_and_method_run_through_the_harness(tmp_path, extended, capsys):
    spec = tmp_path / "tiny.yaml"
    spec.write_text(yaml.safe_dump({
        "experiment": "tiny", "tasks": ["tiny_reach"], "methods": ["m3l", "vision_end_to_end"], "seeds": [0],
        "train": {"n_envs": 1, "rollout": 16, "batch_size": 16, "n_epochs": 1, "total_steps": 16,
                  "checkpoint_every": 16, "torch_threads": 1},
        "model": TINY_MODEL, "env": {"vec_env": "dummy", "max_episode_steps": 8},
        "eval": {"checkpoints": 1, "episodes": 1},
    }))
    root = tmp_path / "results"
    assert run_main([str(spec), "--dry-run", "--results-root", str(root)]) == 0
    listed = [line.split("\t") for line in capsys.readouterr().out.splitlines()]
    assert [(r[0], r[2]) for r in listed] == [("tiny_reach/m3l/seed0", "todo"),
                                             ("tiny_reach/vision_end_to_end/seed0", "todo")]

    assert run_main([str(spec), "--stage", "all", "--results-root", str(root), "--no-progress"]) == 0
    for method, has_touch in (("m3l", True), ("vision_end_to_end", False)):
        run_dir = root / "tiny" / "tiny_reach" / method / "seed0"
        assert json.loads((run_dir / "done.json").read_text())["env_steps"] == 16
        assert (run_dir / "checkpoints" / "step_16.pt").exists()
        with open(run_dir / "eval.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        assert sorted(r["condition"] for r in rows) == ["test", "train"]
        with open(run_dir / "train_log.csv", newline="") as f:
            (log,) = list(csv.DictReader(f))
        # the preset's switches reached the learner: no reconstruction loss without the MAE
        assert np.isfinite(float(log["rep_loss"])) == (method == "m3l")
        assert ("tactile" in make_env("tiny_reach", yaml.safe_load((run_dir / "config.yaml").read_text()),
                                      0).observation_space.spaces) == has_touch


def test_new_task_conditions_and_figure(extended, monkeypatch):
    from m3l.figures import envs as env_figures

    cfg = {"method": "m3l", "train": {"frame_stack": 1}, "env": {}}
    targets = {}
    for condition in ("train", "test"):
        env = make_env("tiny_reach", cfg, 0, condition)
        targets[condition] = env.reset(seed=3)[1]["target"]
        env.close()
    assert (targets["train"] < 0.5).all() and (targets["test"] >= 0.5).all()

    monkeypatch.setitem(env_figures.PROVIDERS, "tiny_reach", tiny_reach_figure)
    monkeypatch.setitem(env_figures.TASK_TITLES, "tiny_reach", "Tiny Reach")
    fig = env_figures.envs_figure(("tiny_reach",), size=64, pad_resolution=8)
    assert [ax.get_title() for ax in fig.axes] == ["Tiny Reach: initial", "Tiny Reach: reached"]
