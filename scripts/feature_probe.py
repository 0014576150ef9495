"""Do a run's policy features see the state? Run it before reading a return curve.

    python scripts/feature_probe.py results/cpu_insertion/insertion/m3l/seed0 [--episodes 3 --steps 100]

For the first and the last checkpoint of a run it drives the run's env (the scripted oracles on
insertion and door, so that the states cover descent, contact, turning and pulling; random
actions on the hand) and prints, over the visited states: how much the pooled features vary
relative to their magnitude, the spread of the critic's values, the spread of the actor's mean
action, and a linear probe: the held-out R^2 of a ridge regression from the standardised
features to the task's state (insertion: peg minus hole position; door: hinge and handle angles;
hand: rotation error), fitted on even episodes and scored on odd ones.

Every evaluation now records the same numbers on its own episodes (m3l.evaluation.look, eval.json's
``look``); this script stays for the states the oracles reach, which an open-loop policy never
visits, and for runs evaluated before the diagnostics existed.

The two tell different failures apart. Features that vary by 1e-4 of their size but probe well
carry the state at a scale the MLP heads cannot use yet (the encoder must grow it); features that
probe at R^2 ~ 0 do not carry it at all. Either way the policy is open-loop, whatever its return.

With ``model.feature_norm: running`` the features are measured before the norm (what the encoder
makes of the state), and one more number says whether the norm does its job: its running std over
the features' std across these states (median over dimensions). Near 1, the heads see the state at
unit scale; far above 1, the norm's variance is mostly the features' drift from one update to the
next (its statistics span several rollouts, each under another encoder), and the standardised
features still barely move (docs/evidence/cpu_door_look/). With ``feature_norm: reference`` the
norm's std is that of its reference states through the checkpoint's weights.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from m3l.catalog import PROBE_TARGETS
from m3l.envs.door_oracle import DoorOracle
from m3l.envs.factory import make_env
from m3l.envs.insertion_oracle import InsertionOracle
from m3l.evaluation.look import relative_spread, ridge_r2
from m3l.runs.checkpoint import list_checkpoints, load_policy


def probe(path: Path, episodes: int, steps: int) -> dict[str, float | list[float]]:
    policy, cfg = load_policy(path, "cpu")
    env = make_env(cfg.task, cfg, seed=0)
    rng = np.random.default_rng(0)
    features, values, means, states, episode_of = [], [], [], [], []
    target = PROBE_TARGETS.get(cfg.task)
    try:
        for episode in range(episodes):
            obs, info = env.reset(seed=500 + episode)
            oracle = InsertionOracle() if cfg.task == "insertion" else None
            door = DoorOracle() if cfg.task == "door" else None
            if door is not None:
                door.reset(env)
            for _ in range(steps):
                tensor, _ = policy.obs_to_tensor(obs)
                with torch.no_grad():
                    f = policy.extract_features(tensor, policy.features_extractor)
                    latent_pi, latent_vf = policy.mlp_extractor(f)
                    values.append(float(policy.value_net(latent_vf)))
                    means.append(policy.action_net(latent_pi)[0].numpy())
                features.append(policy.features_extractor.pooled(f)[0].numpy())
                episode_of.append(episode)
                if target is not None:
                    states.append(target.read(info))
                if oracle is not None:
                    action = oracle(info)
                elif door is not None:
                    action = door.act(env)
                else:
                    action = rng.uniform(-1, 1, env.action_space.shape)
                obs, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
    finally:
        env.close()
    f = np.array(features, dtype=np.float64)
    probe_r2 = float("nan")
    if states:
        probe_r2 = ridge_r2(f, np.array(states, dtype=np.float64), np.array(episode_of) % 2 == 0)
    norm = policy.features_extractor.norm
    norm_scale = float("nan")
    if norm is not None and len(f) > 1:
        norm_scale = float(np.median(np.sqrt(norm.var.double().numpy()) / (f.std(0) + 1e-30)))
    return {
        "states": len(f),
        "feature_variation": relative_spread(f),
        "norm_scale": norm_scale,
        "value_std": float(np.std(values)),
        "action_mean_std": [round(float(v), 5) for v in np.array(means, dtype=np.float64).std(0)],
        "state_probe_r2": probe_r2,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args(argv)
    checkpoints = list_checkpoints(args.run_dir)
    if not checkpoints:
        raise SystemExit(f"no checkpoints under {args.run_dir}/checkpoints: train the run first")
    for path in dict.fromkeys([checkpoints[0], checkpoints[-1]]):
        r = probe(path, args.episodes, args.steps)
        print(f"{path.name}: {r['states']} states; features vary by {r['feature_variation']:.2e} of their "
              f"magnitude; value std {r['value_std']:.2e}; mean-action std per dim {r['action_mean_std']}; "
              f"linear probe of the state, held-out R^2 {r['state_probe_r2']:.3f}"
              + (f"; the feature norm's std {r['norm_scale']:.3g}x the features' std across these states"
                 if np.isfinite(r["norm_scale"]) else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
