"""m3l/HandRotate-v0: API contract, determinism, tactile layout and coverage, test condition.

Kept short for a loaded 2-core machine: touch-only envs (no rendering) wherever the image is not
the point of the test.
"""

from __future__ import annotations

import os
import pickle

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import m3l.envs  # noqa: F401  (registers the tasks)
from m3l.envs import hand
from m3l.envs.hand import HandRotateEnv, rotation_distance
from m3l.envs.tactile import symlog

# The release's table (docs/fidelity.md#hand), written out independently of the module: (row, col)
# of each 3x3 map.
EXPECTED_LAYOUT = {
    **{f"{f}{p}": (r, c)
       for p, r in (("distal", 8), ("middle", 11), ("proximal", 14))
       for f, c in (("lf", 2), ("rf", 8), ("mf", 14), ("ff", 20), ("th", 27))},
    "lfmetacarpal": (17, 2),
    "palm": (20, 14),
}


@pytest.fixture
def make_env():
    envs = []

    def make(**kwargs):
        env = HandRotateEnv(**kwargs)
        envs.append(env)
        return env

    yield make
    for env in envs:
        env.close()


def smooth_random_actions(seed: int, n: int) -> np.ndarray:
    """Correlated random actions: they move the fingers through the block instead of jittering."""
    rng = np.random.default_rng(seed)
    actions, a = [], np.zeros(20)
    for _ in range(n):
        a = np.clip(0.8 * a + 0.4 * rng.uniform(-1, 1, 20), -1, 1)
        actions.append(a.copy())
    return np.array(actions)


# --------------------------------------------------------------------------- API contract


def test_env_checker_passes(make_env):
    check_env(make_env(), skip_render_check=True)


@pytest.mark.parametrize(
    "state_type, keys",
    [("vision", {"image"}), ("touch", {"tactile"}), ("vision_and_touch", {"image", "tactile"})],
)
def test_state_type_selects_keys(make_env, state_type, keys):
    env = make_env(state_type=state_type)
    obs, info = env.reset(seed=0)
    assert set(obs) == keys == set(env.observation_space.spaces)
    assert env.observation_space.contains(obs)
    obs, *_, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    if "image" in keys:
        assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    if "tactile" in keys:
        assert obs["tactile"].shape == (3, 32, 32) and obs["tactile"].dtype == np.float32
    assert env.action_space.shape == (20,)
    assert set(info) == {"is_success", "rotation_error"}


def test_touch_only_never_creates_a_gl_context(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("state_type='touch' must not create a GL context")

    monkeypatch.setattr(mujoco, "Renderer", forbidden)
    monkeypatch.setattr(mujoco, "GLContext", forbidden)
    env = HandRotateEnv(state_type="touch")
    env.reset(seed=0)
    env.step(np.zeros(20))
    assert env._renderer is None
    env.close()


def test_render_size_sets_the_image_and_pickling_rebuilds_the_env(make_env):
    env = make_env(state_type="vision", render_size=48)
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (48, 48, 3) == env.observation_space["image"].shape
    clone = pickle.loads(pickle.dumps(make_env(state_type="touch", condition="test")))
    assert (clone.state_type, clone.condition) == ("touch", "test")
    clone.close()


def test_registered_env_truncates_at_100_steps_and_never_terminates():
    env = gym.make("m3l/HandRotate-v0", state_type="touch")
    env.reset(seed=0)
    for t in range(100):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (t == 99)
    env.close()


def test_bad_inputs_name_the_allowed_values(make_env):
    allowed = r"'vision', 'touch', 'vision_and_touch'"
    with pytest.raises(ValueError, match=rf"state_type='rgb'.*{allowed}"):
        HandRotateEnv(state_type="rgb")
    with pytest.raises(ValueError, match=r"condition='val'.*'train', 'test'"):
        HandRotateEnv(condition="val")
    with pytest.raises(ValueError, match=r"render_mode='human'.*None, 'rgb_array'"):
        HandRotateEnv(render_mode="human")
    with pytest.raises(ValueError, match="render_size must be a positive integer"):
        HandRotateEnv(render_size=0)
    with pytest.raises(ValueError, match=r"image_mode='480'.*'release', 'fast'"):
        HandRotateEnv(image_mode="480")
    with pytest.raises(ValueError, match=r"collision='hull'.*'mesh', 'capsules'"):
        HandRotateEnv(collision="hull")
    with pytest.raises(ValueError, match=r"normal_sign='positive'.*'release', 'plugin'"):
        HandRotateEnv(normal_sign="positive")
    env = make_env(state_type="touch")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(20,\)"):
        env.step(np.zeros(7))


# --------------------------------------------------------------------------- task


def test_goal_is_fixed_and_start_is_random_about_z(make_env):
    env = make_env(state_type="touch")
    starts = []
    for seed in range(3):
        env.reset(seed=seed)
        np.testing.assert_allclose(env.goal[3:], hand.GOAL_QUAT)
        quat = env.data.qpos[env._object_qpos + 3 : env._object_qpos + 7]
        starts.append(quat.copy())
    # -114.8 degrees about z
    assert np.degrees(2 * np.arccos(hand.GOAL_QUAT[0])) == pytest.approx(114.8, abs=0.1)
    assert hand.GOAL_QUAT[3] < 0 and np.allclose(hand.GOAL_QUAT[1:3], 0)
    assert min(rotation_distance(starts[0], q) for q in starts[1:]) > 0.05


def test_reward_success_and_double_cover(make_env):
    q = np.array([0.6, 0.0, 0.0, 0.8])
    assert rotation_distance(q, -q) == pytest.approx(0.0, abs=1e-6)
    assert rotation_distance(q, q) == pytest.approx(0.0, abs=1e-6)
    env = make_env(state_type="touch")
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros(20))
    assert not info["is_success"] and reward == pytest.approx(-info["rotation_error"])
    # Put the block at the goal orientation (written with the opposite quaternion sign).
    adr = env._object_qpos
    env.data.qpos[adr + 3 : adr + 7] = -hand.GOAL_QUAT
    env.data.qvel[:] = 0
    _, reward, terminated, _, info = env.step(np.zeros(20))
    assert info["rotation_error"] < hand.ROTATION_THRESHOLD and info["is_success"]
    assert reward == pytest.approx(100.0 - info["rotation_error"])
    assert not terminated


def test_goal_block_is_drawn_beside_the_hand(make_env):
    env = make_env(state_type="vision")
    obs, _ = env.reset(seed=0)
    mocap = env.data.mocap_pos[env._target_mocap]
    object_pos = env.data.qpos[env._object_qpos : env._object_qpos + 3]
    np.testing.assert_allclose(mocap - env.goal[:3], [0.15, 0.0, 0.0])
    assert abs(mocap[0] - object_pos[0] - 0.15) < 0.02
    env.data.mocap_pos[env._target_mocap] = [0.0, 0.0, -5.0]  # hide it
    mujoco.mj_kinematics(env.model, env.data)
    without_goal = env._observe()["image"]
    changed = np.abs(obs["image"].astype(int) - without_goal).sum(-1) > 30
    assert changed.sum() > 40  # a visible patch, not a pixel or two


# --------------------------------------------------------------------------- determinism


def test_same_seed_same_actions_same_episode(make_env):
    actions = smooth_random_actions(0, 15)
    runs = []
    for _ in range(2):
        env = make_env(state_type="vision_and_touch")
        obs, _ = env.reset(seed=7)
        frames = [obs]
        for a in actions:
            frames.append(env.step(a)[0])
        runs.append(frames)
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a["image"], b["image"])
        np.testing.assert_array_equal(a["tactile"], b["tactile"])


def test_reset_after_play_replays_a_fresh_episode(make_env):
    actions = smooth_random_actions(1, 20)
    fresh = make_env(state_type="touch")
    used = make_env(state_type="touch")
    used.reset(seed=3)
    for a in smooth_random_actions(2, 30):
        used.step(a)
    for env in (fresh, used):
        env.reset(seed=11)
    for a in actions:
        o1, r1, *_ = fresh.step(a)
        o2, r2, *_ = used.step(a)
        assert r1 == r2
        np.testing.assert_array_equal(o1["tactile"], o2["tactile"])


def test_sensors_on_last_substep_only_read_the_same_maps(make_env):
    fast = make_env(state_type="touch")
    slow = make_env(state_type="touch")
    slow._mujoco_step = lambda action: mujoco.mj_step(slow.model, slow.data, nstep=slow.n_substeps)
    fast.reset(seed=5)
    slow.reset(seed=5)
    for a in smooth_random_actions(5, 20):
        np.testing.assert_array_equal(fast.step(a)[0]["tactile"], slow.step(a)[0]["tactile"])


# --------------------------------------------------------------------------- tactile


def test_layout_table_matches_the_reference():
    assert hand.TACTILE_LAYOUT == EXPECTED_LAYOUT
    assert len(hand.SENSOR_NAMES) == 17


@pytest.mark.parametrize("normal_sign", ["release", "plugin"])
def test_each_sensor_lands_where_the_layout_says(make_env, normal_sign):
    env = make_env(state_type="touch", normal_sign=normal_sign)
    env.reset(seed=0)
    model, data = env.model, env.data
    expected = np.zeros((3, 32, 32), dtype=np.float32)
    for i, key in enumerate(hand.TACTILE_LINKS):
        sid = model.sensor(f"touch:{key}").id
        adr = model.sensor_adr[sid]
        # Raw plugin layout: [channel (normal, tangent x, tangent y)][row][col]; a distinct,
        # signed value per sensor, channel and taxel (normals of both signs).
        raw = (i + 1) * 100 + np.arange(27, dtype=np.float64).reshape(3, 3, 3)
        raw[1:] *= -1
        raw[0, 0] *= -1
        data.sensordata[adr : adr + 27] = raw.ravel()
        row, col = EXPECTED_LAYOUT[key]
        # m3l channels: (shear x, shear y, normal) = raw (1, 2, 0); the release's convention
        # writes every normal reading as negative pressure, shear keeps its sign.
        m3l = raw[[1, 2, 0]]
        if normal_sign == "release":
            m3l[2] = -np.abs(m3l[2])
        expected[:, row : row + 3, col : col + 3] = symlog(m3l)
    np.testing.assert_allclose(env.tactile(), expected, rtol=1e-6)
    # Everything outside the 17 blocks is padding.
    mask = np.zeros((32, 32), bool)
    for row, col in EXPECTED_LAYOUT.values():
        mask[row : row + 3, col : col + 3] = True
    assert mask.sum() == 17 * 9
    assert np.all(env.tactile()[:, ~mask] == 0)


def test_sensors_see_the_block_while_the_hand_touches_it(make_env):
    env = make_env(state_type="touch")
    slots = hand.TACTILE_LAYOUT
    touching_steps = seen_steps = link_events = link_seen = 0
    for episode in range(2):
        env.reset(seed=episode)
        for a in smooth_random_actions(episode, 100):
            obs = env.step(a)[0]["tactile"]
            links = env.touching_links()
            if not links:
                continue
            touching_steps += 1
            seen_steps += bool(np.any(obs))
            for key in links:
                row, col = slots[key]
                link_events += 1
                link_seen += bool(np.any(obs[:, row : row + 3, col : col + 3]))
    assert touching_steps >= 100  # the block sits in the palm: contact is the common case
    assert seen_steps / touching_steps >= 0.95
    # Each touching link's own map lights up (at the release's on-axis sites ~0.9).
    assert link_seen / link_events >= 0.95


def test_normal_channel_reads_pressure_as_negative(make_env):
    env = make_env(state_type="touch")
    env.reset(seed=0)
    normal = env.step(np.zeros(20))[0]["tactile"][2]
    row, col = EXPECTED_LAYOUT["palm"]
    assert normal[row : row + 3, col : col + 3].min() < 0  # the block rests on the palm
    assert normal.max() == 0


# --------------------------------------------------------------------------- conditions


def test_test_condition_doubles_mass_and_moves_the_camera(make_env):
    train = make_env(condition="train", state_type="vision")
    test = make_env(condition="test", state_type="vision")
    body = train.model.body("object").id
    assert train.model.body_mass[body] == pytest.approx(0.025**3 * 8 * 567)  # the stock block
    assert test.model.body_mass[body] == pytest.approx(2 * train.model.body_mass[body])
    np.testing.assert_allclose(test.model.body_inertia[body], 2 * train.model.body_inertia[body])

    assert train._camera.azimuth == 55.0 and train._camera.elevation == -25.0
    assert train._camera.distance == 0.5
    np.testing.assert_allclose(train._camera.lookat, [1.0, 0.96, 0.14])
    delta = hand.TEST_CAMERA_DELTA
    assert test._camera.azimuth == pytest.approx(55.0 + delta["azimuth"])
    assert test._camera.elevation == pytest.approx(-25.0 + delta["elevation"])
    assert test._camera.distance == pytest.approx(0.5 + delta["distance"])
    assert 0 < abs(delta["azimuth"]) <= 10 and 0 < abs(delta["elevation"]) <= 10
    assert 0 < abs(delta["distance"]) <= 0.02

    # Same scene state, only the camera differs: the frames differ.
    train.reset(seed=0)
    test.reset(seed=0)
    test.data.qpos[:] = train.data.qpos
    mujoco.mj_forward(test.model, test.data)
    a, b = train._observe()["image"], test._observe()["image"]
    assert np.abs(a.astype(int) - b).mean() > 2.0


def test_fast_image_uses_the_low_poly_forearm_and_the_others_the_detailed_one(make_env):
    faithful = make_env(state_type="vision")
    assert faithful._scene_option.geomgroup[hand.DETAIL_VIEW_GROUP] == 1
    assert faithful._scene_option.geomgroup[hand.POLICY_VIEW_GROUP] == 0
    assert faithful._renderer.width == hand.RELEASE_RENDER_SIZE
    env = make_env(
        state_type="vision", render_mode="rgb_array", width=96, height=96, image_mode="fast"
    )
    env.reset(seed=0)
    model = env.model
    assert model.geom("robot0:V_forearm").group == hand.DETAIL_VIEW_GROUP
    assert model.geom("m3l:V_forearm_lowpoly").group == hand.POLICY_VIEW_GROUP
    assert env._scene_option.geomgroup[hand.POLICY_VIEW_GROUP] == 1
    assert env._scene_option.geomgroup[hand.DETAIL_VIEW_GROUP] == 0
    assert env._renderer.width == 64 and env.image().shape == (64, 64, 3)
    frame = env.render()
    assert frame.shape == (96, 96, 3)
    viewer = env.mujoco_renderer._get_viewer("rgb_array")
    assert viewer.vopt.geomgroup[hand.DETAIL_VIEW_GROUP] == 1
    assert viewer.vopt.geomgroup[hand.POLICY_VIEW_GROUP] == 0
    # The visual swap leaves the dynamics alone.
    forearm = model.body("robot0:forearm").id
    assert model.body_mass[forearm] == pytest.approx(4.0)


def test_golden_physics_after_reset_seed_0(make_env):
    """Fails loudly when the physics drifts (MuJoCo defaults, collision flags, model edits).

    Recorded with mujoco 3.3.7 and gymnasium-robotics 1.4.2 (docs/pitfalls.md#mujoco-version-drift:
    a collision-default change once multiplied the insertion contacts by four with no other
    symptom). Re-recorded when the hand began to collide with its meshes and to write the normal
    channel as negative pressure (the release's, docs/fidelity.md#hand).
    """
    env = make_env(state_type="touch")
    env.reset(seed=0)
    for _ in range(10):
        obs, *_, info = env.step(np.zeros(20))
    assert env.data.ncon == 4
    assert float(obs["tactile"].sum()) == pytest.approx(-0.9656652, rel=1e-4)
    assert float(np.abs(obs["tactile"]).sum()) == pytest.approx(1.9531621, rel=1e-4)
    block = env.data.qpos[env._object_qpos : env._object_qpos + 7]
    np.testing.assert_allclose(
        block, [1.0031909, 0.8757208, 0.1682647, 0.9137281, 0.0811349, -0.0417101, 0.3959525],
        atol=1e-5,
    )
    assert info["rotation_error"] == pytest.approx(2.8225629, abs=1e-5)
