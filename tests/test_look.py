"""Does the policy look? The diagnostics of m3l.evaluation.look on constructed cases, on a real
tiny policy, in eval.json -> look.csv -> summary.csv -> claims, and the probe targets of the real
envs' infos."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import TINY_MODEL

from m3l.catalog import PROBE_TARGETS
from m3l.envs.factory import make_env
from m3l.evaluation.episode import play_episode
from m3l.evaluation.look import (
    OPEN_LOOP_ACTION_SPREAD,
    LookRecorder,
    action_spread,
    discounted_returns,
    explained_variance,
    relative_spread,
)
from m3l.runs.checkpoint import build_policy
from m3l.spec.load import parse_spec
from m3l.tables import claims as cl
from m3l.tables import look as tl


def fake_run(max_episode_steps=12, **train):
    spec = parse_spec({"experiment": "look", "tasks": ["fake"], "methods": ["m3l"], "seeds": [0],
                       "train": {"n_envs": 2, "rollout": 32, "batch_size": 16, "n_epochs": 1,
                                 "total_steps": 64, "checkpoint_every": 32, "torch_threads": 1, **train},
                       "model": dict(TINY_MODEL), "env": {"vec_env": "dummy", "max_episode_steps": max_episode_steps}})
    return spec.runs()[0]


# --- the numbers ------------------------------------------------------------------------------------

def test_spreads_and_explained_variance_on_constructed_cases():
    rng = np.random.default_rng(0)
    base = np.ones((200, 8))
    assert relative_spread(base) == 0.0
    assert relative_spread(base + 1e-3 * rng.normal(size=(200, 8))) == pytest.approx(1e-3, rel=0.1)
    assert math.isnan(relative_spread(base[:1]))
    means = rng.normal(size=(500, 3)) * [0.1, 0.2, 0.3]
    assert action_spread(means, np.array([1.0, 1.0, 1.0])) == pytest.approx(0.2, rel=0.1)
    assert action_spread(means, np.array([0.1, 0.2, 0.3])) == pytest.approx(1.0, rel=0.1)
    returns = rng.normal(size=300)
    assert explained_variance(returns, returns) == 1.0
    assert explained_variance(np.full(300, returns.mean()), returns) == pytest.approx(0.0, abs=1e-12)
    assert explained_variance(returns + rng.normal(size=300), returns) < 0.5
    assert math.isnan(explained_variance(np.zeros(4), np.ones(4)))


def test_discounted_returns_bootstrap_a_truncated_episode():
    assert discounted_returns([1.0, 1.0, 1.0], 0.5).tolist() == [1.75, 1.5, 1.0]
    assert discounted_returns([1.0, 1.0], 0.5, bootstrap=4.0).tolist() == [2.5, 3.0]


# --- on a real tiny policy --------------------------------------------------------------------------

@pytest.fixture
def policy_and_env():
    cfg = fake_run()
    env = make_env("fake", cfg, seed=0)
    torch.manual_seed(0)
    policy = build_policy(cfg, env.observation_space, env.action_space)
    policy.set_training_mode(False)
    yield policy, env
    env.close()


def test_recording_leaves_the_episodes_as_they_are(policy_and_env):
    policy, env = policy_and_env
    plain = [play_episode(policy, env, seed, True).rewards for seed in (3, 4)]
    with LookRecorder(policy, "fake", gamma=0.99) as recorder:
        watched = [play_episode(policy, env, seed, True, watch=recorder).rewards for seed in (3, 4)]
    assert watched == plain  # bit for bit: the hooks only read
    look = recorder.summary()
    assert look["states"] == sum(map(len, plain)) == len(recorder.means)
    assert look["feature_spread"] > 0  # the fake env's frames are noise
    assert math.isfinite(look["value_ev"]) and math.isnan(look["probe_r2"])  # no probe target for "fake"
    with LookRecorder(policy, "fake", gamma=0.99) as other:
        pass
    assert not policy.features_extractor._forward_hooks  # the hooks are gone after the block
    assert other.features == []


def test_a_policy_whose_action_ignores_the_state_is_open_loop(policy_and_env):
    policy, env = policy_and_env

    def spread():
        with LookRecorder(policy, "fake", gamma=0.99) as recorder:
            for seed in (0, 1):
                play_episode(policy, env, seed, True, watch=recorder)
        return recorder.summary()["action_spread"]

    with torch.no_grad():
        policy.action_net.weight.zero_()  # mean action = bias: the same in every state
    assert spread() == 0.0 < OPEN_LOOP_ACTION_SPREAD
    with torch.no_grad():
        policy.action_net.weight.normal_(0.0, 100.0)
        for layer in policy.mlp_extractor.policy_net:
            if isinstance(layer, torch.nn.Linear):
                layer.weight.mul_(100.0)
    assert spread() > OPEN_LOOP_ACTION_SPREAD


def test_the_critic_is_scored_in_raw_reward_units():
    """The return scale multiplies the critic's values: with rewards s times larger and the scale
    s, the explained variance is what it was (episodes here end before any truncation, so no
    bootstrap enters); with the scale left at 1 it is not."""
    cfg = fake_run(max_episode_steps=40)  # the fake episodes last 10-30 steps
    env = make_env("fake", cfg, seed=0)
    torch.manual_seed(0)
    policy = build_policy(cfg, env.observation_space, env.action_space)
    looks = {}
    for scale, reward_scale in ((1.0, 1.0), (50.0, 50.0), (1.0, 50.0)):
        with LookRecorder(policy, "fake", gamma=0.9, return_scale=scale) as recorder:
            for seed in (0, 1, 2):
                play_episode(policy, env, seed, True, watch=recorder)
        recorder.returns = [r * reward_scale for r in recorder.returns]
        looks[scale, reward_scale] = recorder.summary()["value_ev"]
    env.close()
    assert looks[50.0, 50.0] == pytest.approx(looks[1.0, 1.0], rel=1e-6, abs=1e-9)
    assert looks[1.0, 50.0] != pytest.approx(looks[1.0, 1.0], rel=1e-3)


# --- training: one number per update ----------------------------------------------------------------

def test_train_log_records_the_feature_spread_of_every_update(tmp_path):
    from m3l.runs.train import train_run

    cfg = fake_run()
    train_run(cfg, tmp_path / "run", progress=False)
    log = pd.read_csv(tmp_path / "run" / "train_log.csv")
    assert len(log) == 2 and (log["feature_spread"] > 0).all() and (log["feature_spread"] < 1).all()


# --- eval.json -> look.csv -> summary.csv -> claims ---------------------------------------------------

def write_eval_json(path, method, seed, spreads, look=True):
    path.parent.mkdir(parents=True, exist_ok=True)
    entries = [{"checkpoint_step": step, "condition": cond, "states": 40, "feature_spread": 1e-3,
                "action_spread": spread, "value_ev": None, "probe_r2": 0.5, "open_loop": spread < 0.01}
               for step, spread in spreads.items() for cond in ("test", "train")]
    prov = {"task": "insertion", "method": method, "seed": seed, **({"look": entries} if look else {})}
    path.write_text(json.dumps(prov))
    return path


def test_look_tables_from_eval_json(tmp_path):
    files = {write_eval_json(tmp_path / f"{m}{s}" / "eval.json", m, s, {100: a, 200: b}): {"frame_stack": 4}
             for m, s, a, b in (("m3l", 0, 1e-3, 3e-3), ("m3l", 1, 2e-3, 4e-3), ("vision_only", 0, 0.5, 0.7))}
    files[write_eval_json(tmp_path / "old" / "eval.json", "vision_only", 1, {}, look=False)] = {"frame_stack": 4}
    looks = tl.load_looks(files)
    assert len(looks) == 12  # 3 runs x 2 checkpoints x 2 conditions; the old file adds none
    assert looks["value_ev"].isna().all() and looks["open_loop"].tolist().count(True) == 8
    summary = tl.summarize_looks(looks)
    m3l = summary[(summary["method"] == "m3l") & (summary["condition"] == "test")].iloc[0]
    assert m3l["action_spread_mean"] == pytest.approx(2.5e-3)  # seeds' means 2e-3 and 3e-3
    assert m3l["action_spread_se"] == pytest.approx(np.std([2e-3, 3e-3], ddof=1) / np.sqrt(2))
    assert m3l["open_loop_seeds"] == 2
    assert summary[summary["method"] == "vision_only"]["open_loop_seeds"].tolist() == [0, 0]
    merged = tl.with_looks(pd.DataFrame([{"task": "insertion", "method": "m3l", "condition": "test",
                                          "frame_stack": 4, "success_mean": 0.1}]), looks)
    assert merged["action_spread_mean"].iloc[0] == pytest.approx(2.5e-3)
    old = tl.with_looks(merged[["task", "method", "condition", "success_mean"]], tl.load_looks({}))
    assert old["action_spread_mean"].isna().all()  # evaluations without diagnostics: not measured
    with pytest.raises(FileNotFoundError, match="missing"):
        tl.load_looks({tmp_path / "missing" / "eval.json": {}})


def test_claims_refuse_a_success_difference_between_open_loop_policies():
    def table(spread_a, spread_b):
        return pd.DataFrame([{"task": "insertion", "method": m, "condition": "test", "n_seeds": 3,
                              "success_mean": mean, "success_se": 0.01, "action_spread_mean": spread}
                             for m, mean, spread in (("m3l", 0.3, spread_a), ("vision_only", 0.1, spread_b))])

    def verdict(summary):
        return {c.id: c for c in cl.flatten(cl.check_claims(summary, tasks=("insertion",)))}["a.insertion"]

    assert verdict(table(0.5, 0.5)).verdict == cl.SUPPORTED
    assert verdict(table(0.5, 1e-5)).verdict == cl.SUPPORTED  # one policy looks: a finding
    both = verdict(table(1e-5, 2e-3))
    assert both.verdict == cl.INCONCLUSIVE and "both open-loop" in both.numbers
    assert verdict(table(math.nan, 1e-5)).verdict == cl.SUPPORTED  # not measured is not open-loop
    assert "open-loop" in cl.RULE


def test_look_figure_draws_each_method_and_an_empty_table():
    from m3l.figures.look import plot_look

    rows = [{"task": t, "method": m, "seed": s, "checkpoint_step": step, "condition": "test",
             "states": 10, "feature_spread": 1e-3 * step, "action_spread": 1e-4 * step,
             "value_ev": 0.01 * step, "probe_r2": 0.1, "open_loop": True}
            for t in ("insertion", "door") for m in ("m3l", "vision_only") for s in (0, 1) for step in (1, 2)]
    axes = plot_look(pd.DataFrame(rows)).axes
    assert len(axes) == 8  # 4 diagnostics x 2 tasks, row-major
    assert [len(ax.lines) for ax in axes[:2]] == [2, 2]  # one line per method
    assert [len(ax.lines) for ax in axes[2:4]] == [3, 3]  # ... and the open-loop threshold
    assert axes[2].lines[-1].get_ydata()[0] == OPEN_LOOP_ACTION_SPREAD
    assert axes[0].get_yscale() == "log" and axes[6].get_yscale() == "linear"
    assert plot_look(pd.DataFrame(columns=tl.ID_COLUMNS)).axes  # the placeholder panel


# --- the real envs expose the probe's state ---------------------------------------------------------

@pytest.mark.parametrize("task", sorted(PROBE_TARGETS))
def test_real_envs_put_the_probe_target_in_info(task):
    spec = parse_spec({"experiment": "look", "tasks": [task], "methods": ["m3l"], "seeds": [0],
                       "env": {"vec_env": "dummy", **({"pad_resolution": 8} if task != "hand" else {})}})
    env = make_env(task, spec.runs()[0], seed=0)
    try:
        _, info = env.reset(seed=0)
        _, _, _, _, step_info = env.step(env.action_space.sample() * 0)
    finally:
        env.close()
    target = PROBE_TARGETS[task]
    for i in (info, step_info):
        state = target.read(i)
        assert len(state) == len(target.names) and all(math.isfinite(v) for v in state)
