"""Learning, not just running: PPO + MAE learns on a real insertion placement, on the real env
and the real learner, at a size that fits CI.

Not here yet (issue 10): a test that the MAE alone beats a per-patch-mean predictor on held-out
masked patches of real observations. Tried with 1,000 + 200 observations and 100 s of training,
it reached 75 Adam steps on this busy 2-core machine and ratios of 1.6 (pixels) and 49 (taxels):
at 95% masking most taxel patches never change, so the mean is a strong baseline.

These are the tests that fail when the learner is wired wrong in a way no shape or gradient test
sees: a flipped policy-gradient sign, broken advantages, reward normalisation or action scaling,
or a policy cut off from its gradient (``test_ppo_mae_learns_insertion`` was checked to fail
with the sign flipped).
"""

from __future__ import annotations

import csv
import time

import numpy as np
import pytest

from m3l.checkpoint import list_checkpoints, load_policy
from m3l.envfactory import make_env
from m3l.spec import parse_spec
from m3l.train import build_model, make_training_env, train_run

# --- 1. PPO + MAE learns a real task ---------------------------------------------------------------
#
# The real insertion env, one peg (square/square30), 8x8 pads, vision and touch, method m3l, with
# the hole under the gripper's start (start_range 0, hole_offset_range (0, 0)): the policy must
# learn to descend ~0.1 m and keep x, y on the hole. This is the easiest rung of the placement
# ladder (docs/evidence/cpu_insertion), not the paper's task.
#
# Settings that differ from the paper's, and why (with paper-like settings, model dim 32, lr 1e-4,
# 300-step episodes, rollout 512, the return rose from -921 to -634 within 12k env steps):
#   - 60-step episodes (paper 300): a straight descent takes ~45 steps.
#   - lr 3e-3 (paper 1e-4), rollout 240 / batch 60 / 4 epochs, 1 frame, a tiny model: CI budget.
#
# What is asserted, and what is not (measured, issue 10): within 2400 env steps the deterministic
# policy learns the descent (the peg ends on the hole's rim instead of 19 cm above the floor),
# and that is what a flipped gradient sign, broken advantages, normalisation or action scaling
# destroy. It does NOT yet reach the 80% insertion success within a CI budget: the last
# centimetre needs x, y within ~6 mm of the hole (0.03 in action units) while PPO's exploration
# noise (std ~0.8-1 after 10k steps) moves the base by several centimetres, so in 9600 steps the
# deterministic x, y still wandered by +-0.3 in action units. Reported in the note.
LEARN_STEPS = 2400
PPO_SETTINGS = {
    "train": {"n_envs": 1, "rollout": 240, "batch_size": 60, "n_epochs": 4, "learning_rate": 3e-3,
              "frame_stack": 1, "total_steps": LEARN_STEPS, "checkpoint_every": LEARN_STEPS,
              "torch_threads": 2},
    "model": {"dim": 16, "depth": 1, "heads": 2, "mlp_dim": 32, "decoder_dim": 16,
              "decoder_depth": 1, "decoder_heads": 2, "decoder_mlp_dim": 32, "net_arch": [32, 32]},
    "env": {"pad_resolution": 8, "max_episode_steps": 60, "vec_env": "dummy",
            "kwargs": {"pegs": ["square/square30"], "start_range": 0.0, "hole_offset_range": [0.0, 0.0]}},
}
EVAL_EPISODES = 10
RIM_HEIGHT = 0.035  # m: peg bottom at most 9 mm above the 26 mm wall top, i.e. down at the hole


def easy_insertion_run():
    spec = parse_spec({"experiment": "learning_test", "tasks": ["insertion"], "methods": ["m3l"],
                       "seeds": [0], **PPO_SETTINGS})
    return spec.runs()[0]


def deterministic_outcome(policy, cfg) -> tuple[float, float]:
    """(success rate, mean final peg height above the hole floor) of deterministic episodes."""
    env = make_env("insertion", cfg, seed=0)
    successes, heights = [], []
    try:
        for i in range(EVAL_EPISODES):
            obs, info = env.reset(seed=10_000 + i)
            done = False
            while not done:
                action, _ = policy.predict(obs, deterministic=True)
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
            successes.append(info["is_success"])
            heights.append(info["peg_pos"][2] - info["target_pos"][2])
    finally:
        env.close()
    return float(np.mean(successes)), float(np.mean(heights))


@pytest.mark.learning
def test_ppo_mae_learns_insertion(tmp_path):
    cfg = easy_insertion_run()
    env = make_training_env(cfg)
    untrained = build_model(cfg, env).policy
    env.close()
    success_before, height_before = deterministic_outcome(untrained, cfg)
    assert success_before <= 0.10, f"the untrained policy already succeeds in {success_before:.0%}"
    assert height_before > 0.09, f"the untrained policy already descends ({height_before:.3f} m)"

    start = time.time()
    train_run(cfg, tmp_path, progress=False)
    trained, _ = load_policy(list_checkpoints(tmp_path)[-1], "cpu")
    success_after, height_after = deterministic_outcome(trained, cfg)
    with open(tmp_path / "train_log.csv", newline="") as f:
        returns = [round(float(r["episode_return"]), 1) for r in csv.DictReader(f)]
    assert height_after <= RIM_HEIGHT, (
        f"after {LEARN_STEPS} env steps ({time.time() - start:.0f} s) the peg ends "
        f"{height_after * 1e3:.0f} mm above the hole floor (untrained: {height_before * 1e3:.0f} mm; "
        f"success {success_after:.0%}); training returns {returns}")
    assert returns[-1] > returns[0] + 5, f"the training return did not improve: {returns}"
