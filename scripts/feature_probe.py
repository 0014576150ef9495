"""Do a run's policy features see the state? The check behind issue 10's diagnosis.

    python scripts/feature_probe.py results/cpu_insertion/insertion/m3l/seed0 [--episodes 3 --steps 100]

For the first and the last checkpoint of a run it drives the run's env (the scripted oracle on
insertion, so that the states cover descent and contact; random actions elsewhere) and prints,
over the visited states: how much the pooled features vary relative to their magnitude, the
spread of the critic's values, and the spread of the actor's mean action. A policy whose
features vary by 1e-4 of their size is open-loop, whatever its return says.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from m3l.checkpoint import list_checkpoints, load_policy
from m3l.envfactory import make_env
from m3l.envs.insertion_oracle import InsertionOracle


def probe(path: Path, episodes: int, steps: int) -> dict[str, float | list[float]]:
    policy, cfg = load_policy(path, "cpu")
    env = make_env(cfg.task, cfg, seed=0)
    rng = np.random.default_rng(0)
    features, values, means = [], [], []
    try:
        for episode in range(episodes):
            obs, info = env.reset(seed=500 + episode)
            oracle = InsertionOracle() if cfg.task == "insertion" else None
            for _ in range(steps):
                tensor, _ = policy.obs_to_tensor(obs)
                with torch.no_grad():
                    f = policy.extract_features(tensor, policy.features_extractor)
                    latent_pi, latent_vf = policy.mlp_extractor(f)
                    values.append(float(policy.value_net(latent_vf)))
                    means.append(policy.action_net(latent_pi)[0].numpy())
                features.append(f[0].numpy())
                action = oracle(info) if oracle else rng.uniform(-1, 1, env.action_space.shape)
                obs, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
    finally:
        env.close()
    f = np.array(features)
    return {
        "states": len(f),
        "feature_variation": float(f.std(0).mean() / np.abs(f.mean(0)).mean()),
        "value_std": float(np.std(values)),
        "action_mean_std": [round(float(v), 5) for v in np.array(means, dtype=np.float64).std(0)],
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
              f"magnitude; value std {r['value_std']:.2e}; mean-action std per dim {r['action_mean_std']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
