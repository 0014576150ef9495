"""Tactile door opening, ``m3l/Door-v0`` (paper section 5.2, docs/fidelity.md#door).

A Panda with a Robotiq 2F-85 gripper holds the handle of robosuite's latched door and must turn the
handle, then pull the door open. Both fingers carry a tactile pad: a grid of small collision boxes
(``pad_resolution`` per side) read by one MuJoCo ``touch_grid`` sensor per pad, whose output is
always 32 x 32 x 3 whatever the pad resolution.

Built on the robosuite 1.5.2 wheel by subclassing (``Door`` task, ``Panda``, ``Robotiq85Gripper``,
OSC pose controller); nothing is vendored. The pads are added to the compiled model through
``mujoco.MjSpec`` with the shared helpers in :mod:`m3l.envs.tactile`.

Observation (keys selected by ``state_type``)
    ``image``: uint8 (64, 64, 3), robosuite's ``agentview`` camera, upright (row 0 = top of the
    scene; robosuite's own offscreen images are vertically flipped and the release flipped them back).
    ``tactile``: float32 (6, 32, 32) = [right finger (shear x, shear y, normal), left finger (same)],
    symlog, each map in its own pad frame (x across the finger, y along it). This is the insertion
    order (right first); the release's door gave **left first** (docs/fidelity.md#observations).

Action: 6-D delta end-effector pose in [-1, 1] for robosuite's OSC_POSE controller (0.05 m and
0.5 rad per unit). The gripper command is not exposed: it is held closed (the release's 7th action
dimension was overwritten with "close" anyway).

Episode
    Reset puts the arm at the release's fixed joint configuration and grasps the handle before the
    first observation (14 control steps: the open hand slides until the handle sits between the
    fingertips, then the fingers close), so every episode starts with the handle held. That grasp is
    deterministic given the door pose, so the train condition simulates it once and replays the
    saved MuJoCo state afterwards. Turning the handle to ~75 deg is needed before the bolt clears
    the frame.
    Reward (the release's shaping): while the gripper is within 10 cm of the handle,
    clip(0.25 * handle_angle / (pi/2), 0, 0.25) + clip(0.5 * hinge / 0.3, 0, 0.5); 300 on success
    (hinge > 0.3 rad, still holding). Terminated on success or when the gripper leaves the handle
    (> 10 cm). **Truncated** (not terminated) after 300 steps, so PPO bootstraps the value at the
    time limit; the release returned the time limit as a termination.

Conditions
    ``train``: door at (0.07, 0.00) from the table centre, as in the paper.
    ``test``: door x ~ U[0.06, 0.10], y ~ U[-0.01, 0.01], and 10x the damping and friction loss of
    the door hinge and of the handle (latch) hinge. The release never implemented the 10x part. The
    latch has zero damping, so 10 x 0 stays 0 there: only its friction loss (0.1 -> 1) changes.
    The hinge values are those of robosuite's ``door_lock.xml`` (damping 1, frictionloss 1), which the
    release also used (it disabled robosuite's override to friction 0 / damping 0.1; we do the same).

Differences from the release worth knowing
    * Door yaw: the release draws it from U[-pi/2 - 0.25, -pi/2] in both conditions although the
      paper calls the training door fixed. The release's behaviour is the default
      (``randomize_yaw=True``); ``randomize_yaw=False`` fixes it at the middle of that range.
    * Rendering: one 64 x 64 offscreen buffer without multisampling and without floor reflections.
      On a software rasteriser (llvmpipe) both dominate frame time (README, Benchmarks) while the
      floor's reflectance is 0.01, so the picture barely changes; the image statistics do differ
      slightly from robosuite's default (4x MSAA) images.
    * Pads: 32 x 32 boxes friction 0.9 (the insertion pads) instead of the release's 31 x 31,
      friction 0.7; pad collision boxes sit in hidden geom group 3 and one visual box is drawn.
    * Physics flags are explicit: native CCD and multi-CCD off, so results do not follow MuJoCo's
      changing defaults (docs/pitfalls.md#mujoco-version-drift).
    * The handle's collision box is rebuilt as a box-shaped mesh in a body welded to the latch
      (same pose, shape, contact parameters and inertia): one contact per pad cell instead of up to
      four, and a cheap mid-phase (``TactileDoor._rebuild_handle_collision``).
    * The start grasp: the release only closed the gripper from its fixed arm pose. That pose is
      ~10 deg off the handle's faces, so the pads meet the handle near one edge each (the right pad
      firmly, the left lightly): the tactile maps at reset are sparse (about 10 and 1-2 lit
      taxels at 32 x 32) and change as the handle turns and the contact rolls.

The task is one module because its scene edits (pads, handle collider), the start grasp and the
reward read the same robosuite model ids; split, each part would reach into the others' state.
"""

from __future__ import annotations

import itertools
import math
from collections import OrderedDict
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from robosuite.controllers import load_composite_controller_config
from robosuite.environments.manipulation.door import Door
from robosuite.models.grippers import GRIPPER_MAPPING, Robotiq85Gripper
from robosuite.utils.binding_utils import MjSim

from m3l.catalog import CONDITIONS, IMAGE_SIZE, STATE_TYPES
from m3l.envs.common import (
    check_choice,
    observation_space,
    uses_touch,
    uses_vision,
)
from m3l.envs.rendering import CameraRenderer
from m3l.envs.tactile import TouchGridReader, add_pad_grid, add_touch_grid

# The release's fixed arm configuration: the open gripper straddles the handle
# (docs/fidelity.md#door).
INITIAL_QPOS = (-0.073, 0.016, -0.392, -2.502, 0.240, 2.676, 0.189)
TRAIN_DOOR_XY = (0.07, 0.00)
TEST_DOOR_X = (0.06, 0.10)
TEST_DOOR_Y = (-0.01, 0.01)
RELEASE_YAW_RANGE = (-math.pi / 2 - 0.25, -math.pi / 2)
DOOR_YAW = sum(RELEASE_YAW_RANGE) / 2
TEST_HINGE_SCALE = 10.0
SUCCESS_HINGE = 0.3  # rad
HOLD_DISTANCE = 0.1  # m, gripper site to handle site
SUCCESS_REWARD = 300.0
MAX_EPISODE_STEPS = 300
PAD_RESOLUTIONS = (8, 16, 32)
VISUAL_GROUPS = (0, 1, 0, 0, 0, 0)  # robosuite's visual meshes; collision and pad boxes hidden
# Control steps of the grasp at reset: opening and centring the hand, then closing it (the finger
# command ramps over 5 steps at robosuite's speed 0.2 per step; the rest lets the grasp settle).
OPEN_STEPS = 4
CLOSE_STEPS = 10
OSC_POS_SCALE = 0.05  # m per unit action (robosuite's OSC_POSE output_max)
# What the rebuilt handle geom keeps from robosuite's box (everything but its shape's encoding).
HANDLE_GEOM_ATTRIBUTES = (
    "pos", "quat", "friction", "condim", "contype", "conaffinity", "priority", "solref", "solimp",
    "solmix", "margin", "gap", "group", "rgba", "material",
)  # fmt: skip


class Robotiq85TactileGripper(Robotiq85Gripper):
    """robosuite's Robotiq 2F-85 with a tactile pad on each inner fingertip.

    The pad is added to the compiled model (``attach_tactile_pads``) rather than to robosuite's XML
    tree because its resolution is an env option and the touch_grid plugin is only reliably
    configured through MjSpec. The pad tiles the fingertip's inner face (22 mm x 37.5 mm) and sticks
    out 2 mm beyond it, so contacts with the handle go through the pad boxes; the stock thin
    "fingerpad" collision box, which would sit inside the pad, is taken out of collisions.
    """

    PAD_WIDTH = 0.022  # across the finger (finger x)
    PAD_HEIGHT = 0.0375  # along the finger (finger z)
    PAD_THICKNESS = 0.003
    PAD_PROTRUSION = 0.002  # beyond the fingertip's inner face
    FACE_Y = -0.0220203 - 0.003175  # fingertip box centre y minus its half thickness
    FACE_Z0 = 0.03242 - 0.01875  # bottom edge of the fingertip box
    SENSOR_DISTANCE = 0.04  # touch site behind the pad face, looking back through it
    SIDES = ("right", "left")  # the order of the tactile channels

    def attach_tactile_pads(self, spec: mujoco.MjSpec, resolution: int) -> tuple[str, ...]:
        """Add pad boxes, a visual pad, a touch site and a touch_grid per finger; return sensor names."""
        sensors = []
        standoff = self.SENSOR_DISTANCE + self.PAD_PROTRUSION
        fov = (
            math.degrees(math.atan(self.PAD_WIDTH / 2 / standoff)),
            math.degrees(math.atan(self.PAD_HEIGHT / 2 / standoff)),
        )
        for side in self.SIDES:
            finger = spec.body(self.naming_prefix + f"{side}_inner_finger")
            stock_pad = spec.geom(self.naming_prefix + f"{side}_fingerpad_collision")
            stock_pad.contype, stock_pad.conaffinity = 0, 0
            pad = finger.add_body(
                name=self.naming_prefix + f"{side}_tactile_pad",
                pos=[0.0, self.FACE_Y, self.FACE_Z0],
            )
            centre_y = self.PAD_THICKNESS / 2 - self.PAD_PROTRUSION
            add_pad_grid(
                pad,
                name=self.naming_prefix + f"{side}_taxel",
                width=self.PAD_WIDTH,
                height=self.PAD_HEIGHT,
                thickness=self.PAD_THICKNESS,
                resolution=resolution,
                y=centre_y,
            )
            pad.add_geom(
                name=self.naming_prefix + f"{side}_tactile_pad_visual",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[self.PAD_WIDTH / 2, self.PAD_THICKNESS / 2, self.PAD_HEIGHT / 2],
                pos=[0.0, centre_y, self.PAD_HEIGHT / 2],
                contype=0,
                conaffinity=0,
                group=1,
                mass=0.0,
                rgba=[0.15, 0.15, 0.15, 1.0],
            )
            site = self.naming_prefix + f"{side}_touch"
            # zaxis = finger +y (away from the handle): the sensor looks along -z, through the pad.
            pad.add_site(
                name=site,
                pos=[0.0, self.SENSOR_DISTANCE, self.PAD_HEIGHT / 2],
                quat=[math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0],
                size=[0.001, 0.001, 0.001],
                group=5,
            )
            add_touch_grid(spec, site=site, name=site, fov=fov)
            sensors.append(site)
        return tuple(sensors)


# robosuite builds grippers by name from this table (what its ``register_gripper`` fills).
GRIPPER_MAPPING.setdefault(Robotiq85TactileGripper.__name__, Robotiq85TactileGripper)


class TactileDoor(Door):
    """robosuite's latched Door with the release's start pose, reward and (optional) tactile pads.

    Only the pieces the gymnasium env needs are kept alive: no robosuite observables (they would
    be sampled on every one of the 25 substeps), no robosuite renderer, no model rebuild on reset.
    The door pose is chosen by the owner through ``door_pose`` before each ``reset``.
    """

    def __init__(self, pad_resolution: int | None = 32, **kwargs: Any):
        self.pad_resolution = pad_resolution
        self.tactile_sensors: tuple[str, ...] = ()
        self.door_pose = (*TRAIN_DOOR_XY, DOOR_YAW)
        gripper = "Robotiq85TactileGripper" if pad_resolution else "Robotiq85Gripper"
        super().__init__(
            robots="Panda",
            gripper_types=gripper,
            controller_configs=load_composite_controller_config(robot="Panda"),
            initialization_noise=None,
            use_latch=True,
            use_camera_obs=False,
            use_object_obs=False,
            reward_scale=1.0,
            reward_shaping=True,
            has_renderer=False,
            has_offscreen_renderer=False,
            renderer="mujoco",
            hard_reset=False,
            ignore_done=True,
            horizon=10**9,
            **kwargs,
        )

    # -- model ---------------------------------------------------------------------------------
    def _load_model(self) -> None:
        super()._load_model()
        self.robots[0].init_qpos = np.array(INITIAL_QPOS)
        # robosuite overrides door_lock.xml's hinge (damping 1, frictionloss 1) with friction 0 and
        # damping 0.1; the release commented that override out, and so do we
        # (docs/fidelity.md#door).
        hinge = self.door.worldbody.find(f".//joint[@name='{self.door.hinge_joint}']")
        hinge.set("damping", "1")
        hinge.set("frictionloss", "1")

    def _initialize_sim(self, xml_string: str | None = None) -> None:
        """Compile through MjSpec so the pads and explicit collision flags go into the model."""
        xml = xml_string if xml_string else self.model.get_xml()
        for processor in self._xml_processors:
            xml = processor(xml)
        spec = mujoco.MjSpec.from_string(xml)
        self._rebuild_handle_collision(spec)
        if self.pad_resolution:
            gripper = self.robots[0].gripper["right"]
            self.tactile_sensors = gripper.attach_tactile_pads(spec, self.pad_resolution)
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_NATIVECCD
        spec.option.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_MULTICCD)
        spec.visual.quality.offsamples = 0
        self.sim = MjSim(spec.compile())
        self.sim.forward()
        self.initialize_time(self.control_freq)

    def _rebuild_handle_collision(self, spec: mujoco.MjSpec) -> None:
        """Same handle, cheaper contacts: a box-shaped mesh in its own body welded to the latch.

        Two changes, neither of which moves the handle or its contact parameters:
        * A child body: MuJoCo's mid-phase then tests the pads' 2 x 1024 boxes against the handle
          alone instead of the latch's four-geom bounding-volume tree (handle, long spindle, bolt),
          which made collision detection several times dearer whenever the handle was held. The
          latch's inertia is given explicitly, so geoms carry no mass and the dynamics are
          unchanged.
        * A mesh instead of a box primitive: box-box collisions return up to 4 points per pad cell
          on a flat press (about 4000 contacts per physics substep with 32x32 pads);
          the convex collider returns one per cell, which is what a taxel grid needs.
        """
        name = self.door.naming_prefix + "handle"
        geom = spec.geom(name)
        keep = {key: getattr(geom, key) for key in HANDLE_GEOM_ATTRIBUTES}
        keep = {key: np.array(v) if np.ndim(v) else v for key, v in keep.items()}
        half = np.array(geom.size)
        corners = np.array(list(itertools.product(*[(-h, h) for h in half])))
        spec.delete(geom)
        spec.add_mesh(name=name + "_box", uservert=corners.ravel().tolist())
        latch = spec.body(self.door.latch_body)
        latch.add_body(name=name + "_body").add_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name + "_box", mass=0.0, **keep
        )

    def _setup_observables(self) -> OrderedDict:
        return OrderedDict()

    def _pre_action(self, action: np.ndarray, policy_step: bool = False) -> None:
        # One robot takes the whole action. robosuite's version slices it by ``robot.action_dim``,
        # which rebuilds the controller's action limits twice per substep (README, Benchmarks).
        self.robots[0].control(action, policy_step=policy_step)

    def _reset_internal(self) -> None:
        x, y, yaw = self.door_pose
        sampler = self.placement_initializer
        sampler.x_range, sampler.y_range, sampler.rotation = (x, x), (y, y), yaw
        super()._reset_internal()

    # -- task quantities -----------------------------------------------------------------------
    @property
    def hinge_angle(self) -> float:
        return float(self.sim.data.qpos[self.hinge_qpos_addr])

    @property
    def handle_angle(self) -> float:
        return float(self.sim.data.qpos[self.handle_qpos_addr])

    @property
    def handle_distance(self) -> float:
        return float(self._gripper_to_handle)

    def _check_success(self) -> bool:
        return self.handle_distance < HOLD_DISTANCE and self.hinge_angle > SUCCESS_HINGE

    def reward(self, action: np.ndarray | None = None) -> float:
        """The release's shaping: only turning the handle the right way and opening the door pay."""
        if self._check_success():
            return SUCCESS_REWARD
        if self.handle_distance >= HOLD_DISTANCE:
            return 0.0
        turn = np.clip(0.25 * self.handle_angle / (0.5 * np.pi), 0.0, 0.25)
        swing = np.clip(0.5 * self.hinge_angle / SUCCESS_HINGE, 0.0, 0.5)
        return float(turn + swing)


class DoorEnv(gym.Env):
    """Gymnasium face of :class:`TactileDoor`: 6-D actions, image/tactile dict, train/test condition.

    ``tactile_pads=False`` builds the stock Robotiq fingers (vision only); it exists to measure what
    the pads cost, not for experiments, since the pads change the contact physics.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        state_type: str = "vision_and_touch",
        condition: str = "train",
        pad_resolution: int = 32,
        render_size: int = IMAGE_SIZE,
        seed: int | None = None,
        randomize_yaw: bool = True,
        tactile_pads: bool = True,
        render_mode: str | None = None,
        camera: str = "agentview",
    ):
        self.state_type = check_choice("state_type", state_type, STATE_TYPES)
        self.condition = check_choice("condition", condition, CONDITIONS)
        self.pad_resolution = check_choice("pad_resolution", pad_resolution, PAD_RESOLUTIONS)
        self.render_mode = check_choice(
            "render_mode", render_mode, (None, *self.metadata["render_modes"])
        )
        if not isinstance(render_size, int) or render_size < 1:
            raise ValueError(f"render_size must be a positive integer, got {render_size!r}")
        if uses_touch(state_type) and not tactile_pads:
            raise ValueError(f"state_type={state_type!r} needs tactile_pads=True")
        self.render_size = render_size
        self.randomize_yaw = randomize_yaw
        self.camera = camera

        self.sim_env = TactileDoor(pad_resolution=pad_resolution if tactile_pads else None)
        sim = self.sim_env.sim
        self.model: mujoco.MjModel = sim.model._model
        self.data: mujoco.MjData = sim.data._data
        self.reader = (
            TouchGridReader(self.model, self.sim_env.tactile_sensors) if tactile_pads else None
        )

        obs_space = observation_space(state_type, 6)
        if uses_vision(state_type) and render_size != IMAGE_SIZE:
            obs_space["image"] = spaces.Box(0, 255, (render_size, render_size, 3), np.uint8)
        self.observation_space = obs_space
        self.action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)

        # Hinge and latch dofs, with their train values kept to restore after a test episode.
        door = self.sim_env.door
        self._hinge_dofs = np.array(
            [self.model.joint(name).dofadr[0] for name in (door.joints[0], door.joints[1])]
        )
        self._train_damping = self.model.dof_damping[self._hinge_dofs].copy()
        self._train_frictionloss = self.model.dof_frictionloss[self._hinge_dofs].copy()

        self._renderer: mujoco.Renderer | None = None  # created on first use: touch needs no GL
        self._grasp_cache: tuple[tuple, np.ndarray] | None = None
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._steps = 0
        self._last_image: np.ndarray | None = None
        self.np_random, _ = gym.utils.seeding.np_random(seed)

    # -- gymnasium API -------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        pose = self._sample_door_pose()
        scale = TEST_HINGE_SCALE if self.condition == "test" else 1.0
        self.model.dof_damping[self._hinge_dofs] = self._train_damping * scale
        self.model.dof_frictionloss[self._hinge_dofs] = self._train_frictionloss * scale

        self.sim_env.door_pose = pose
        self.sim_env.reset()
        key = (pose, scale)
        if self._grasp_cache is not None and self._grasp_cache[0] == key:
            # Closing the gripper is deterministic given the pose, so replay its result.
            mujoco.mj_setState(self.model, self.data, self._grasp_cache[1], self._state_spec)
            mujoco.mj_forward(self.model, self.data)
        else:
            self._close_gripper()
            mujoco.mj_forward(self.model, self.data)  # as after a restore: same first observation
            state = np.empty(mujoco.mj_stateSize(self.model, self._state_spec))
            mujoco.mj_getState(self.model, self.data, state, self._state_spec)
            self._grasp_cache = (key, state)
        # Controllers cache the robot state between substeps: refresh them from the grasped state.
        robot = self.sim_env.robots[0]
        robot.gripper["right"].current_action = np.ones(1)
        robot.composite_controller.update_state()
        for controller in robot.part_controllers.values():
            controller.update(force=True)
        robot.composite_controller.reset()
        self._steps = 0
        return self._observation(), self._info()

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (6,):
            raise ValueError(f"action must have shape (6,), got {action.shape}")
        _, reward, _, _ = self.sim_env.step(np.append(np.clip(action, -1.0, 1.0), 1.0))
        self._steps += 1
        info = self._info()
        terminated = info["is_success"] or info["handle_distance"] > HOLD_DISTANCE
        truncated = not terminated and self._steps >= MAX_EPISODE_STEPS
        return self._observation(), float(reward), bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return self._render_image() if self._last_image is None else self._last_image.copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.sim_env.close()

    # -- internals -----------------------------------------------------------------------------
    def _sample_door_pose(self) -> tuple[float, float, float]:
        if self.condition == "test":
            x = float(self.np_random.uniform(*TEST_DOOR_X))
            y = float(self.np_random.uniform(*TEST_DOOR_Y))
        else:
            x, y = TRAIN_DOOR_XY
        yaw = float(self.np_random.uniform(*RELEASE_YAW_RANGE)) if self.randomize_yaw else DOOR_YAW
        return (x, y, yaw)

    def _close_gripper(self) -> None:
        """Put the open hand around the handle, then close it, so episodes start grasped.

        The release's fixed arm pose leaves the handle ~1 cm off the gripper's centre line. With
        the arm held still one finger then closes on the handle and the other barely reaches it,
        and for doors near x = 0.06 (test condition) a half-closed finger can land on top of the
        handle. So the hand first opens while it slides until the handle's centre lies between the
        fingertips (across and along the fingers; its place along the handle is kept), then closes
        while it keeps centring across. Deterministic given the door pose.
        """
        prefix = self.sim_env.robots[0].gripper["right"].naming_prefix
        tips = [
            self.model.geom(f"{prefix}{side}_fingertip_collision").id for side in ("right", "left")
        ]
        handle = self.model.geom(self.sim_env.door.naming_prefix + "handle").id
        command = np.zeros(7)
        for step in range(OPEN_STEPS + CLOSE_STEPS):
            opening = step < OPEN_STEPS
            right, left = self.data.geom_xpos[tips]
            across = (right - left) / np.linalg.norm(right - left)
            along = self.data.geom_xmat[tips[0]].reshape(3, 3)[:, 2]  # finger direction
            offset = self.data.geom_xpos[handle] - (right + left) / 2
            move = (across @ offset) * across
            if opening:
                move = move + (along @ offset) * along
            command[:3] = np.clip(move / OSC_POS_SCALE, -1.0, 1.0)
            command[-1] = -1.0 if opening else 1.0
            self.sim_env.step(command)

    def _render_image(self) -> np.ndarray:
        if self._renderer is None:
            size = self.render_size
            # One small offscreen buffer: llvmpipe pays for every pixel of it (and for MSAA).
            self.model.vis.global_.offwidth = self.model.vis.global_.offheight = size
            self._renderer = CameraRenderer(self.model, size, size)
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            self._scene_option = mujoco.MjvOption()
            self._scene_option.geomgroup[:] = VISUAL_GROUPS
        self._renderer.update_scene(self.data, camera=self.camera, scene_option=self._scene_option)
        return self._renderer.render()  # mujoco.Renderer returns row 0 = top: already upright

    def _observation(self) -> dict[str, np.ndarray]:
        obs: dict[str, np.ndarray] = {}
        if uses_vision(self.state_type):
            self._last_image = self._render_image()
            obs["image"] = self._last_image
        if uses_touch(self.state_type):
            obs["tactile"] = self.reader.read(self.data)
        return obs

    def _info(self) -> dict[str, Any]:
        env = self.sim_env
        return {
            "is_success": bool(env._check_success()),
            "hinge_angle": env.hinge_angle,
            "handle_angle": env.handle_angle,
            "handle_distance": env.handle_distance,
        }
