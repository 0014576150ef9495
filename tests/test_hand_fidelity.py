"""m3l/HandRotate-v0 measured against the authors' release, at reference states.

The release's numbers were measured by running its own env (its fork of gymnasium-robotics
1.2.3, MuJoCo 3.1.6, its XML), and are written out here with where each comes from; our side is
measured the same way at the same kind of state. docs/fidelity.md#hand has the table.

Reference states:
* **rest**: ``reset(seed)`` then 20 zero actions (the block settles in the palm), and 60 to see
  the settling end;
* **frame**: ``reset(seed=0)`` then 30 zero actions, one 64x64 policy image;
* **play**: seeds 0-2, 100 uniform random actions each (``default_rng(0)``), raw touch_grid
  normals read after every step (before symlog and the sign convention).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest

from m3l.envs import hand
from m3l.envs.hand import HandRotateEnv

# --- the release's figures (measured on the release, rebuilt and run) -------------------------
RELEASE_ACTIVE_FRACTION = 0.0044  # non-zero normal taxels of the 32x32 canvas, random play
RELEASE_SUMMED_NORMAL = 3.45  # N, summed |raw normal| over the 17 sensors, mean over random play
RELEASE_NEGATIVE_SHARE = 0.99  # of the non-zero normal taxels
RELEASE_SINK_MM = 0.4  # the block's drop over the first 20 zero-action steps after reset
RELEASE_FRAME_MEAN, RELEASE_FRAME_STD = 210.0, 75.0  # one 64x64 frame, 0-255
RELEASE_COLLIDING, RELEASE_COLLIDING_MESHES = 306, 301  # its convex-decomposition parts
# Derived, not measured directly: summed force over active taxels (0.44% of 1024 = 4.5 taxels).
RELEASE_NORMAL_PER_ACTIVE = RELEASE_SUMMED_NORMAL / (RELEASE_ACTIVE_FRACTION * 1024)  # 0.77 N

BLOCK_WEIGHT = 0.025**3 * 8 * 567 * 9.81  # N: the stock 5 cm block at density 567


@pytest.fixture(scope="module")
def play() -> np.ndarray:
    """Raw normal maps (T, 17, 3, 3) of the play reference state."""
    env = HandRotateEnv(state_type="touch")
    rng = np.random.default_rng(0)
    normals = []
    try:
        for seed in range(3):
            env.reset(seed=seed)
            for _ in range(100):
                env.step(rng.uniform(-1, 1, 20))
                normals.append(env._reader.read(env.data)[2::3].copy())
    finally:
        env.close()
    return np.array(normals)


def test_tactile_magnitudes_match_the_release(play):
    # Over three action seeds ours varies by about 10% (0.40-0.45%, 3.99-4.22 N); the tolerances
    # allow that plus the convex hulls' larger contact patches (see docs/fidelity.md#hand).
    active = (play != 0).sum(axis=(1, 2, 3)).mean() / 1024
    assert active == pytest.approx(RELEASE_ACTIVE_FRACTION, rel=0.25)
    summed = np.abs(play).sum(axis=(1, 2, 3)).mean()
    assert summed == pytest.approx(RELEASE_SUMMED_NORMAL, rel=0.35)
    # The mean force on an active taxel is a ratio of the two (heavy-tailed): within 1.5x.
    per_active = np.abs(play[play != 0]).mean()
    assert RELEASE_NORMAL_PER_ACTIVE / 1.5 < per_active < RELEASE_NORMAL_PER_ACTIVE * 1.5


def test_the_sensed_force_is_spread_over_the_hand(play):
    # Not a release figure (it has no per-sensor numbers): random play loads every link, the palm,
    # which carries the block, takes 16%, and the ring fingertip most (28%: it rests on the little
    # finger's middle phalanx through the stock finger-finger contact pair).
    per_sensor = np.abs(play).sum(axis=(2, 3)).mean(axis=0)
    assert (per_sensor > 0).sum() >= 14
    assert per_sensor[list(hand.TACTILE_LINKS).index("palm")] > 0.08 * per_sensor.sum()
    assert per_sensor.max() < 0.5 * per_sensor.sum()


def test_normal_channel_follows_the_release_sign_and_why(play):
    env = HandRotateEnv(state_type="touch")
    plugin = HandRotateEnv(state_type="touch", normal_sign="plugin")
    capsules = HandRotateEnv(state_type="touch", normal_sign="plugin", collision="capsules")
    shares = []
    try:
        for e in (env, plugin, capsules):
            rng = np.random.default_rng(0)
            e.reset(seed=0)
            values = []
            for _ in range(60):
                normal = e.step(rng.uniform(-1, 1, 20))[0]["tactile"][2]
                values.append(normal[normal != 0])
            values = np.concatenate(values)
            assert values.size > 50
            shares.append((values < 0).mean())
    finally:
        for e in (env, plugin, capsules):
            e.close()
    # The default: pressure reads negative on every taxel (the release: 99%).
    assert shares[0] >= RELEASE_NEGATIVE_SHARE
    # Why the release's was negative: touch_grid's sign follows the contact's geom order, which
    # MuJoCo sets by geom type. Block (box) before hand mesh: negative; capsule before box:
    # positive. The plugin's own sign on our mesh hand is mostly negative, on capsules positive.
    assert shares[1] > 0.7
    assert shares[2] < 0.3


def test_the_hand_collides_with_its_meshes():
    model = hand.build_model()
    colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    meshes = colliding & (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    others = {model.geom(g).name for g in np.flatnonzero(colliding & ~meshes)}
    # The release: 306 colliding geoms, 301 of them convex parts of the hand's meshes. Ours: the
    # 22 shipped hand meshes and the forearm hull, one convex hull each.
    assert meshes.sum() == 23 and colliding.sum() == 27
    assert meshes.sum() < RELEASE_COLLIDING_MESHES  # hulls, not a decomposition: stated, not hidden
    # Besides the meshes: the floor, the block and the stock's two 1 mm thumb boxes.
    assert others == {"floor0", "object", "robot0:V_thbase", "robot0:V_thhub"}
    stock = hand.build_model(collision="capsules")
    stock_meshes = (stock.geom_contype != 0) & (stock.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    assert stock_meshes.sum() == 1  # the stock: capsules and boxes, the forearm hull only


def _heights_mm(env: HandRotateEnv, seed: int, steps: int) -> np.ndarray:
    """The block's height (mm) at the first observation of ``seed`` and after each zero action."""
    env.reset(seed=seed)
    heights = [env.data.qpos[env._object_qpos + 2]]
    for _ in range(steps):
        env.step(np.zeros(20))
        heights.append(env.data.qpos[env._object_qpos + 2])
    return 1e3 * np.array(heights)


def _sink_mm(env: HandRotateEnv, seed: int) -> float:
    heights = _heights_mm(env, seed, 20)
    return heights[0] - heights[-1]


def test_reset_settles_as_the_stock_env_and_the_release():
    # The first observation comes after the stock settle, which the release's env inherits
    # unchanged: 10 zero-action steps of 20 substeps, every servo at the centre of its range,
    # from the straight hand. A longer settle would hide the sink below (see the next test).
    env = HandRotateEnv(state_type="touch")
    try:
        env.reset(seed=0)
        model, data = env.model, env.data
        assert data.time == pytest.approx(10 * 20 * model.opt.timestep)
        np.testing.assert_allclose(data.ctrl, model.actuator_ctrlrange.mean(axis=1))
        hand_joints = env.initial_qpos[model.jnt_qposadr[model.actuator_trnid[:, 0]]]
        np.testing.assert_array_equal(hand_joints, 0.0)  # each episode starts from qpos0
    finally:
        env.close()


def test_block_rests_in_the_palm_under_zero_actions():
    env = HandRotateEnv(state_type="touch")
    try:
        heights = np.array([_heights_mm(env, seed, 60) for seed in range(5)])
        raw = env._reader.read(env.data)[2::3]
    finally:
        env.close()
    drops = heights[:, :-20:20] - heights[:, 20::20]  # (seed, window): steps 0-20, 20-40, 40-60
    # Ours: 3.0 mm (1.7-4.2 over seeds 0-4) in the first window, the release's 0.4 mm is the
    # next test; guards the value we have against drift.
    assert 0.0 < drops[:, 0].mean() < 5.0
    # A settling transient, not a steady creep: by steps 40-60 (2 s after the reset) the block
    # drops as little as the release's does at its first observation (ours 0.34 mm).
    assert drops[:, 2].mean() < 2.5 * RELEASE_SINK_MM < drops[:, 0].mean()
    # At rest the sensed normal force holds the block and the squeeze of the fingers: between one
    # and four times its weight (ours 1.4 N for a 0.70 N block, seed 4 after 60 steps).
    assert BLOCK_WEIGHT < np.abs(raw).sum() < 4 * BLOCK_WEIGHT


@pytest.mark.xfail(strict=True, reason="docs/fidelity.md#hand: the release's block sinks 0.4 mm, "
                   "ours 3 mm; not the reset (the stock's, as the release's), not the MuJoCo "
                   "version, not the hull geometry; cause open")
def test_block_sinks_as_little_as_the_release():
    env = HandRotateEnv(state_type="touch")
    try:
        sinks = [_sink_mm(env, seed) for seed in range(5)]
    finally:
        env.close()
    assert np.mean(sinks) < 2.5 * RELEASE_SINK_MM


def test_frame_statistics_match_the_release():
    env = HandRotateEnv(state_type="vision")
    try:
        env.reset(seed=0)
        for _ in range(30):
            obs = env.step(np.zeros(20))[0]
    finally:
        env.close()
    image = obs["image"].astype(np.float64)
    # A bright near-white background behind a dark hand. The tolerance covers the pose
    # difference between two different simulations at step 30 (ours 210.2 / 74.8).
    assert image.mean() == pytest.approx(RELEASE_FRAME_MEAN, abs=8.0)
    assert image.std() == pytest.approx(RELEASE_FRAME_STD, abs=8.0)
    background = image[:6, :6].mean(axis=(0, 1))  # the top-left corner: sky
    assert np.all(background > 235)
    darkest = np.sort(image.mean(axis=-1).ravel())[:200].mean()
    assert darkest < 40  # the hand is dark (MatViz 0.13), not the stock's light grey
