"""How much of the hand's 64x64 picture carries the state that sets its return? (run from the
repository root)

    MUJOCO_GL=egl python docs/evidence/cpu_hand_look/yaw_visibility.py [OUT.png]

The hand's return is minus the block's rotation error about z, summed over 100 steps, so the
critic must read the block's yaw off the picture. For 8 reset states of the training condition
(the env of ``cpu_hand_look.yaml``: ``image_mode="fast"``), the block alone is turned about the
world z axis by each offset and re-rendered (no physics step): per offset, the share of pixels
that change by more than 8 grey levels in some channel and the mean change over the picture;
the union over 12 offsets (30 deg apart) is the block's visible area. For scale, one env step
under a uniform random action from the same reset states. Optionally saves the first state's
frames at 0 / 45 / 90 / 180 deg, 4x enlarged.
"""

import sys

import mujoco
import numpy as np

from m3l.envs.hand import HandRotateEnv

OFFSETS = (5, 10, 45, 90, 180)
THRESHOLD = 8


def turned(env: HandRotateEnv, base_quat: np.ndarray, degrees: float) -> np.ndarray:
    adr = env._object_qpos
    turn, quat = np.zeros(4), np.zeros(4)
    mujoco.mju_axisAngle2Quat(turn, np.array([0.0, 0.0, 1.0]), np.radians(degrees))
    mujoco.mju_mulQuat(quat, turn, base_quat)
    env.data.qpos[adr + 3:adr + 7] = quat
    mujoco.mj_forward(env.model, env.data)
    return env.image().astype(np.int16)


def changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a - b).max(-1) > THRESHOLD


env = HandRotateEnv(image_mode="fast")
share = {k: [] for k in OFFSETS}
mean_grey = {k: [] for k in OFFSETS}
area, step_share = [], []
for seed in range(8):
    env.reset(seed=seed)
    base_quat = env.data.qpos[env._object_qpos + 3:env._object_qpos + 7].copy()
    base = turned(env, base_quat, 0)
    frames = {0: base}
    for k in OFFSETS:
        frames[k] = turned(env, base_quat, k)
        share[k].append(changed(frames[k], base).mean())
        mean_grey[k].append(np.abs(frames[k] - base).mean())
    union = np.zeros(base.shape[:2], bool)
    for k in range(30, 360, 30):
        union |= changed(turned(env, base_quat, k), base)
    area.append(union.mean())
    if seed == 0 and len(sys.argv) > 1:
        from PIL import Image
        row = np.concatenate([frames[k] for k in (0, 45, 90, 180)], 1).astype(np.uint8)
        Image.fromarray(row).resize((row.shape[1] * 4, row.shape[0] * 4), Image.NEAREST).save(sys.argv[1])
    env.reset(seed=seed)
    before = env.image().astype(np.int16)
    env.step(np.random.default_rng(seed).uniform(-1, 1, env.action_space.shape))
    step_share.append(changed(env.image().astype(np.int16), before).mean())
env.close()

print(f"8 reset states, 64x64 fast image; 'changed' = a channel off by > {THRESHOLD} grey levels")
for k in OFFSETS:
    print(f"block turned {k:3d} deg about z: {np.mean(share[k]):.3f} of pixels changed "
          f"(range {min(share[k]):.3f}-{max(share[k]):.3f}), mean change {np.mean(mean_grey[k]):.2f} grey levels")
print(f"block's visible area (union over 12 turns, 30 deg apart): {np.mean(area):.3f} of pixels "
      f"({np.mean(area) * 64 * 64:.0f} of 4096; range {min(area):.3f}-{max(area):.3f})")
print(f"one env step under a uniform random action: {np.mean(step_share):.3f} of pixels changed "
      f"(range {min(step_share):.3f}-{max(step_share):.3f})")
