"""m3l/Door-v0: API contract, determinism, tactile signal, solvability, test condition, errors.

Pads are 8 x 8 here (the sensors still give 32 x 32 maps) so the file runs in about a minute.
"""

import inspect
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import door_floor_pixels
from gymnasium.utils.env_checker import check_env

import m3l.envs  # noqa: F401  (registers the tasks)
from m3l.envs.door import (
    HOLD_DISTANCE,
    MAX_EPISODE_STEPS,
    PAD_RESOLUTIONS,
    TEST_DOOR_X,
    TEST_DOOR_Y,
    TRAIN_DOOR_XY,
    DoorEnv,
)
from m3l.envs.door_control import ArmOSC
from m3l.envs.door_oracle import DoorOracle
from m3l.envs.door_pads import RELEASE_PAD_RESOLUTION, TOUCH_FOV

RES = 8


@pytest.fixture(scope="module")
def env():
    e = DoorEnv(state_type="vision_and_touch", pad_resolution=RES)
    yield e
    e.close()


@pytest.fixture(scope="module")
def touch_env():
    e = DoorEnv(state_type="touch", pad_resolution=RES)
    yield e
    e.close()


@pytest.fixture(scope="module")
def test_env():
    e = DoorEnv(state_type="touch", condition="test", pad_resolution=RES)
    yield e
    e.close()


def door_xy(e: DoorEnv) -> np.ndarray:
    sim = e.sim_env
    body = e.model.body(sim.door.root_body).id
    return e.model.body_pos[body, :2] - np.asarray(sim.table_offset[:2])


def hinge_params(e: DoorEnv) -> dict[str, float]:
    door = e.sim_env.door
    hinge, latch = (e.model.joint(name).dofadr[0] for name in door.joints[:2])
    return {
        "hinge_damping": e.model.dof_damping[hinge],
        "hinge_friction": e.model.dof_frictionloss[hinge],
        "latch_damping": e.model.dof_damping[latch],
        "latch_friction": e.model.dof_frictionloss[latch],
    }


def test_gymnasium_env_checker(env):
    check_env(env, skip_render_check=True)


def test_registered_with_time_limit():
    e = gym.make("m3l/Door-v0", state_type="touch", pad_resolution=RES)
    try:
        assert e.spec.max_episode_steps == MAX_EPISODE_STEPS
        assert e.action_space.shape == (6,)
        assert set(e.observation_space.spaces) == {"tactile"}
    finally:
        e.close()


def test_observation_contract(env):
    obs, info = env.reset(seed=0)
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["tactile"].shape == (6, 32, 32) and obs["tactile"].dtype == np.float32
    assert set(info) == {"is_success", "hinge_angle", "handle_angle", "handle_distance"}


def test_pads_and_sensors_in_model(env):
    taxels = [i for i in range(env.model.ngeom) if "_taxel_" in env.model.geom(i).name]
    assert len(taxels) == 2 * RES * RES
    assert set(env.model.geom_group[taxels]) == {3}  # hidden from the camera
    assert env.sim_env.tactile_sensors == (
        "gripper0_right_right_touch",
        "gripper0_right_left_touch",
    )
    for name in env.sim_env.tactile_sensors:
        assert env.model.sensor(name).dim[0] == 3 * 32 * 32
    assert env.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_NATIVECCD
    assert not env.model.opt.enableflags & mujoco.mjtEnableBit.mjENBL_MULTICCD


def test_handle_collision_mesh_is_the_handle_box(env):
    """The handle's collision geom is rebuilt as a mesh in a welded body: same place, same shape."""
    m, d = env.model, env.data
    env.reset(seed=0)
    mesh_geom, box_geom = m.geom("Door_handle"), m.geom("Door_handle_visual")
    assert mesh_geom.type[0] == mujoco.mjtGeom.mjGEOM_MESH
    adr, n = m.mesh_vertadr[mesh_geom.dataid[0]], m.mesh_vertnum[mesh_geom.dataid[0]]
    verts = (
        d.geom_xpos[mesh_geom.id]
        + m.mesh_vert[adr : adr + n] @ d.geom_xmat[mesh_geom.id].reshape(3, 3).T
    )
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    corners = (
        d.geom_xpos[box_geom.id]
        + (signs * m.geom_size[box_geom.id]) @ d.geom_xmat[box_geom.id].reshape(3, 3).T
    )
    assert n == 8
    assert max(np.linalg.norm(corners - v, axis=1).min() for v in verts) < 1e-6
    assert m.body_mass[m.body("Door_latch").id] == pytest.approx(0.1)  # explicit latch inertia kept


def test_starts_open_around_the_handle_then_grasps_it(env):
    """The release's start: no contact and the handle at 0 rad, then 4 steps of closing grasp it."""
    obs, info = env.reset(seed=0)
    assert info["handle_angle"] == 0.0 and abs(info["hinge_angle"]) < 1e-9
    assert info["handle_distance"] < HOLD_DISTANCE  # the hand is around the handle
    np.testing.assert_array_equal(obs["tactile"], 0.0)
    pads = [
        env.model.body(env.sim_env.robots[0].gripper["right"].pad_body(s)).id
        for s in ("right", "left")
    ]
    assert not any(
        set(env.model.geom_bodyid[[c.geom1, c.geom2]]) & set(pads) for c in env.data.contact
    )
    commands = []
    for _ in range(4):
        obs, _, terminated, _, info = env.step(np.zeros(6, np.float32))
        commands.append(env.sim_env.grip_command)
        assert not terminated
    np.testing.assert_allclose(commands, [0.25, 0.5, 0.75, 1.0])  # 0.01 per substep, 25 substeps
    # The arm pose is ~10 deg off the handle's faces: the right pad grips first and firmly, the left
    # one meets the handle later and lightly, as in the release (docs/fidelity.md#door).
    assert obs["tactile"][2].sum() > 0
    assert np.isfinite(obs["tactile"]).all() and info["handle_distance"] < HOLD_DISTANCE


def test_pads_are_the_releases(env):
    """31 x 31 boxes per pad by default, 8 mm thick, the release's contact parameters."""
    grid = [i for i in range(env.model.ngeom) if "_right_taxel_" in env.model.geom(i).name]
    np.testing.assert_allclose(env.model.geom_size[grid[0]], [0.011 / RES, 0.004, 0.01875 / RES])
    np.testing.assert_allclose(env.model.geom_friction[grid[0]], [0.7, 0.005, 0.0001])
    np.testing.assert_allclose(env.model.geom_solimp[grid[0], :3], [0.95, 0.99, 0.001])
    np.testing.assert_allclose(env.model.geom_solref[grid[0]], [0.004, 1.0])
    assert inspect.signature(DoorEnv).parameters["pad_resolution"].default == RELEASE_PAD_RESOLUTION


def test_touch_sensor_sees_its_pad(env):
    """Seen from the touch site, the pad's face lies inside the release's 14 x 23 deg field of view.

    Only the box row at the palm end of the pad (within a box height of it) lies beyond 23 deg, as
    in the release's layout; across the finger the face sits 0.7 deg inside the border, where the
    old pad's contacts fell on it and two thirds of the force went unsensed.
    """
    m, d = env.model, env.data
    env.reset(seed=0)
    gripper = env.sim_env.robots[0].gripper["right"]
    for side in ("right", "left"):
        site = m.site(f"{gripper.naming_prefix}{side}_touch").id
        grid = [i for i in range(m.ngeom) if f"_{side}_taxel_" in m.geom(i).name]
        corners = np.array(np.meshgrid([-1, 1], [-1], [-1, 1])).reshape(3, -1).T  # face: box -y
        points = np.concatenate(
            [
                d.geom_xpos[g] + (corners * m.geom_size[g]) @ d.geom_xmat[g].reshape(3, 3).T
                for g in grid
            ]
        )
        local = (points - d.site_xpos[site]) @ d.site_xmat[site].reshape(3, 3)
        assert (local[:, 2] < 0).all()  # the face is in front of the site (it looks along -z)
        across = np.degrees(np.arctan2(np.abs(local[:, 0]), -local[:, 2]))
        along = np.degrees(np.arctan2(local[:, 1], -local[:, 2]))
        assert 13.0 < across.max() < TOUCH_FOV[0]
        assert (np.abs(along) > TOUCH_FOV[1]).mean() < 1.5 / RES
        assert -TOUCH_FOV[1] < along.min() or along.max() < TOUCH_FOV[1]  # one end only


def test_image_is_upright(env):
    """The floor fills the bottom of the agent-view frame, not the top (robosuite's raw frames are flipped)."""
    env.reset(seed=0)
    is_floor = door_floor_pixels(env)
    assert is_floor[-16:].mean() > is_floor[:16].mean()
    np.testing.assert_array_equal(env._render_image(), env._observation()["image"])


def test_touch_only_never_creates_a_gl_context(touch_env):
    obs, _ = touch_env.reset(seed=0)
    touch_env.step(np.zeros(6, np.float32))
    assert set(obs) == {"tactile"}
    assert touch_env._renderer is None
    assert touch_env.sim_env.sim._render_context_offscreen is None  # robosuite's own


def test_vision_only_keys():
    e = DoorEnv(state_type="vision", tactile_pads=False)
    try:
        obs, _ = e.reset(seed=0)
        assert set(obs) == {"image"} and e.reader is None
    finally:
        e.close()


def test_deterministic_under_a_seed(test_env):
    other = DoorEnv(state_type="touch", condition="test", pad_resolution=RES)
    try:
        actions = np.random.default_rng(0).uniform(-0.3, 0.3, (6, 6)).astype(np.float32)
        rollouts = []
        for e in (test_env, other, test_env):
            obs, _ = e.reset(seed=7)
            trace = [obs["tactile"], door_xy(e)]
            for a in actions:
                obs, reward, *_ = e.step(a)
                trace += [obs["tactile"], reward]
            rollouts.append(trace)
        for a, b in zip(rollouts[0], rollouts[1]):
            np.testing.assert_array_equal(a, b)
        for a, b in zip(rollouts[0], rollouts[2]):
            np.testing.assert_array_equal(a, b)
        test_env.reset(seed=8)
        assert not np.allclose(door_xy(test_env), rollouts[0][1])
    finally:
        other.close()


def test_reward_termination_and_truncation(touch_env):
    _, info = touch_env.reset(seed=0)
    _, reward, terminated, truncated, _ = touch_env.step(np.zeros(6, np.float32))
    assert 0.0 <= reward <= 0.75 and not terminated and not truncated

    # The release treated the time limit as a termination; here it is a truncation.
    touch_env._steps = MAX_EPISODE_STEPS - 1
    _, _, terminated, truncated, _ = touch_env.step(np.zeros(6, np.float32))
    assert truncated and not terminated

    # Pulling straight back tears the gripper off the handle: the episode ends, unpaid.
    touch_env.reset(seed=0)
    back = np.array([-1, 0, 1, 0, 0, 0], np.float32)
    for _ in range(40):
        _, reward, terminated, truncated, info = touch_env.step(back)
        if terminated:
            break
    assert terminated and not info["is_success"]
    assert info["handle_distance"] > HOLD_DISTANCE and reward == 0.0


def test_scripted_policy_opens_the_door(touch_env):
    """Turn the handle, then pull: at least 80% of (noisy) train episodes succeed."""
    oracle, successes, episodes = DoorOracle(), 0, 5
    for episode in range(episodes):
        _, info = touch_env.reset(seed=episode)
        oracle.reset(touch_env)
        rng = np.random.default_rng(episode)
        for _ in range(MAX_EPISODE_STEPS):
            action = np.clip(oracle.act(touch_env) + 0.1 * rng.standard_normal(6), -1, 1)
            _, reward, terminated, truncated, info = touch_env.step(action.astype(np.float32))
            if terminated or truncated:
                break
        if info["is_success"]:
            assert reward == 300.0 and terminated and info["hinge_angle"] > 0.3
            successes += 1
    assert successes >= 0.8 * episodes


def test_train_condition_is_fixed(touch_env):
    yaws = []
    for seed in (0, 1):
        touch_env.reset(seed=seed)
        np.testing.assert_allclose(door_xy(touch_env), TRAIN_DOOR_XY, atol=1e-12)
        yaws.append(touch_env.sim_env.door_pose[2])
    # The release's training yaw ~ U[-pi/2 - 0.25, -pi/2], kept as the default.
    assert all(-np.pi / 2 - 0.25 <= y <= -np.pi / 2 for y in yaws) and yaws[0] != yaws[1]
    assert hinge_params(touch_env) == pytest.approx(
        {"hinge_damping": 1.0, "hinge_friction": 1.0, "latch_damping": 0.0, "latch_friction": 0.1}
    )


def test_test_condition_moves_the_door_and_stiffens_both_hinges(test_env):
    positions = []
    for seed in range(4):
        test_env.reset(seed=seed)
        x, y = door_xy(test_env)
        assert TEST_DOOR_X[0] <= x <= TEST_DOOR_X[1] and TEST_DOOR_Y[0] <= y <= TEST_DOOR_Y[1]
        positions.append((x, y))
        # 10x, recomputed from the train values on every reset (no compounding); 10 x 0 stays 0.
        assert hinge_params(test_env) == pytest.approx(
            {
                "hinge_damping": 10.0,
                "hinge_friction": 10.0,
                "latch_damping": 0.0,
                "latch_friction": 1.0,
            }
        )
    assert len(set(positions)) == 4
    assert not np.allclose(positions, TRAIN_DOOR_XY)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"state_type": "rgb"}, "state_type"),
        ({"condition": "validation"}, "condition"),
        ({"pad_resolution": 7}, "pad_resolution"),
    ],
)
def test_bad_inputs_name_the_allowed_values(kwargs, name):
    with pytest.raises(ValueError, match=name) as err:
        DoorEnv(**kwargs)
    allowed = {
        "state_type": ["vision", "touch", "vision_and_touch"],
        "condition": ["train", "test"],
        "pad_resolution": list(PAD_RESOLUTIONS),
    }[name]
    assert str(allowed) in str(err.value)


def test_bad_action_shape(touch_env):
    touch_env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        touch_env.step(np.zeros(7, np.float32))


def test_sensors_in_the_last_substep_only_change_nothing(touch_env, monkeypatch):
    """Touch is computed in the last of the 25 substeps only: same trajectory, same observations."""
    sim = touch_env.sim_env
    flags = []
    original = type(sim)._sensors_only_in_last_substep

    def recording(self):
        original(self)
        flags.append(
            bool(self.sim.model._model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_SENSOR)
        )

    monkeypatch.setattr(type(sim), "_sensors_only_in_last_substep", recording)
    actions = np.random.default_rng(3).uniform(-0.3, 0.3, (8, 6)).astype(np.float32)
    traces = []
    for every in (True, False):
        sim.touch_every_substep = every
        flags.clear()
        obs, _ = touch_env.reset(seed=3)
        trace = [obs["tactile"]]
        for a in actions:
            obs, reward, *_ = touch_env.step(a)
            trace += [obs["tactile"], touch_env.data.qpos.copy(), reward]
        traces.append(trace)
    sim.touch_every_substep = False
    assert flags == ([True] * 24 + [False]) * len(actions)  # off in 24 substeps of each step
    assert (
        not touch_env.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_SENSOR
    )  # on between steps
    assert traces[0][-3].any()  # the hand holds the handle: the maps are not trivially equal
    for a, b in zip(*traces):
        np.testing.assert_array_equal(a, b)


def test_arm_control_shortcut_gives_robosuites_torques(touch_env, monkeypatch):
    """ArmOSC in the loop gives robosuite's ``Robot.control`` commands to 1e-9 in every substep
    where the two paths are in the same state.

    The paths' states drift apart by rounding (1e-15 after a few substeps), and the Robotiq
    linkage's contacts can turn that into a jump: on an AVX2-only EPYC the finger joints differ
    by 4e-4 rad after the 10th substep of the first step, and every command after it. So the
    commands are compared where the states agree to 1e-12, which must include the first 5
    substeps (the policy step's goal and the gripper ramp among them)."""
    sim = touch_env.sim_env
    pre_action, substeps = type(sim)._pre_action, []

    def recording(self, action, policy_step=False):
        pre_action(self, action, policy_step)
        substeps.append((self.sim.data.qpos.copy(), self.sim.data.ctrl.copy()))

    monkeypatch.setattr(type(sim), "_pre_action", recording)
    actions = np.random.default_rng(4).uniform(-0.5, 0.5, (6, 6)).astype(np.float32)
    traces = []
    try:
        for robosuite_control in (True, False):
            sim.robosuite_control = robosuite_control
            touch_env.reset(seed=5)
            substeps.clear()
            for a in actions:
                touch_env.step(a)
            traces.append(list(substeps))
    finally:
        sim.robosuite_control = False
    assert np.abs(traces[0][0][1][:7]).max() > 0  # the arm's torques are live
    same_state = [i for i, (a, b) in enumerate(zip(*traces)) if np.abs(a[0] - b[0]).max() < 1e-12]
    assert same_state[:5] == list(range(5)), same_state
    for i in same_state:
        np.testing.assert_allclose(traces[0][i][1], traces[1][i][1], rtol=0, atol=1e-9, err_msg=f"substep {i}")
    # Each path alone is deterministic (test_deterministic_under_a_seed).


def test_arm_osc_torques_equal_robosuites_on_recorded_states(touch_env):
    """ArmOSC against robosuite's own OSC ``run_controller`` on states of a random rollout."""
    sim, m, d = touch_env.sim_env, touch_env.model, touch_env.data
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states, state = [], np.empty(mujoco.mj_stateSize(m, spec))
    touch_env.reset(seed=6)
    controller = sim.robots[0].part_controllers["right"]
    for a in np.random.default_rng(6).uniform(-1, 1, (10, 6)).astype(np.float32):
        touch_env.step(a)
        mujoco.mj_getState(m, d, state, spec)
        states.append((state.copy(), controller.goal_pos.copy(), controller.goal_ori.copy()))
    ours = ArmOSC(controller, m, d)
    for state, goal_pos, goal_ori in states:
        mujoco.mj_setState(m, d, state, spec)
        mujoco.mj_forward(m, d)
        controller.goal_pos, controller.goal_ori = goal_pos, goal_ori
        fast = ours.torques().copy()
        controller.new_update = True
        reference = controller.run_controller()
        assert np.abs(reference).max() > 1.0  # the arm is working against gravity and the goal
        np.testing.assert_allclose(fast, reference, rtol=0, atol=1e-9)


def test_arm_osc_refuses_other_controllers(touch_env):
    controller = touch_env.sim_env.robots[0].part_controllers["right"]
    controller.uncoupling = False
    try:
        with pytest.raises(ValueError, match="uncoupled"):
            ArmOSC(controller, touch_env.model, touch_env.data)
    finally:
        controller.uncoupling = True
