"""Round 4's drift measurement: is the change of a door run's pooled features between consecutive
checkpoints common to all states? (run from the repository root)

    MUJOCO_GL=egl python docs/evidence/look_probes/round4_drift.py RUN_DIR

150 states of 3 oracle episodes (50 steps each, reset seeds 500-502), their pooled features
(before the norm) under every checkpoint. Per pair of consecutive checkpoints, medians over the
feature dimensions: the common shift (mean change over the states) over the features' std across
the states; the std across the states of what is left of the change; and the correlation of each
dimension's pattern over the states between the two checkpoints.
"""

import sys
from itertools import pairwise
from pathlib import Path

import numpy as np
import torch

from m3l.envs.door_oracle import DoorOracle
from m3l.envs.factory import make_env
from m3l.runs.checkpoint import list_checkpoints, load_policy

run = Path(sys.argv[1])
checkpoints = list_checkpoints(run)
_, cfg = load_policy(checkpoints[-1], "cpu")
env = make_env(cfg.task, cfg, seed=0)
frames = []
for episode in range(3):
    obs, _ = env.reset(seed=500 + episode)
    door = DoorOracle()
    door.reset(env)
    for _ in range(50):
        frames.append({k: np.array(v) for k, v in obs.items()})
        obs, _, terminated, truncated, _ = env.step(door.act(env))
        if terminated or truncated:
            break
env.close()
batch = {k: np.stack([f[k] for f in frames]) for k in frames[0]}
features = {}
for path in checkpoints:
    policy, _ = load_policy(path, "cpu")
    with torch.no_grad():
        tensor, _ = policy.obs_to_tensor(batch)
        f = policy.extract_features(tensor, policy.features_extractor)
        features[path.stem] = policy.features_extractor.pooled(f).double().numpy()
print(f"{run}: {len(frames)} states")
names = list(features)
for a, b in pairwise(names):
    fa, fb = features[a], features[b]
    spread, change = fa.std(0), fb - fa
    common = change.mean(0)
    corr = np.median([np.corrcoef(fa[:, j], fb[:, j])[0, 1] for j in range(fa.shape[1])])
    print(f"{a} -> {b}: common shift {np.median(np.abs(common) / spread):.1f}x the spread, the rest "
          f"{np.median((change - common).std(0) / spread):.2f}x, pattern correlation {corr:.2f}, "
          f"spread {np.median(spread / np.abs(fa).mean(0)):.2e} of the size")
