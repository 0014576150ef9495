"""Tactile door opening, ``m3l/Door-v0`` (paper section 5.2, docs/fidelity.md#door).

A Panda with a Robotiq 2F-85 gripper grasps the handle of robosuite's latched door and must turn
the handle, then pull the door open. Both fingers carry the release's tactile pad: a grid of small
collision boxes (``pad_resolution`` per side, the release's 31 by default) read by one MuJoCo
``touch_grid`` sensor per pad, whose output is always 32 x 32 x 3 whatever the pad resolution.

The task is split in three modules: this one is the task (episode, reward, conditions, the
gymnasium face), :mod:`m3l.envs.door_scene` builds and drives the robosuite scene, and
:mod:`m3l.envs.door_pads` adds the pads and their sensors.

Observation (keys selected by ``state_type``)
    ``image``: uint8 (64, 64, 3), robosuite's ``agentview`` camera, upright (row 0 = top of the
    scene; robosuite's own offscreen images are vertically flipped and the release flipped them
    back), with the release's 4x multisampling unless ``antialias=False``, and the release's
    visual meshes unless ``meshes="low_poly"`` (docs/fidelity.md#door-rendering).
    ``tactile``: float32 (6, 32, 32) = [right finger (shear x, shear y, normal), left finger (same)],
    symlog, each map in its own pad frame (x across the finger, y along it). This is the insertion
    order (right first); the release's door gave **left first** (docs/fidelity.md#observations).

Action: 6-D delta end-effector pose in [-1, 1] for robosuite's OSC_POSE controller (0.05 m and
0.5 rad per unit). The gripper command is not exposed: it always closes (the release's 7th action
dimension was overwritten with "close" anyway).

Episode
    As in the release: reset puts the arm at its fixed joint configuration with the hand open
    around the handle (no contact, handle at 0 rad), and the gripper closes during the first 4
    control steps (0.01 of its range per physics substep). Turning the handle to ~75 deg is needed
    before the bolt clears the frame.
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

Differences from the release worth knowing
    * Door yaw: the release draws it from U[-pi/2 - 0.25, -pi/2] in both conditions although the
      paper calls the training door fixed. The release's behaviour is the default
      (``randomize_yaw=True``); ``randomize_yaw=False`` fixes it at the middle of that range.
    * Rendering: one 64 x 64 offscreen buffer with the release's 4x multisampling, without floor
      reflections (reflectance 0.01); pad collision boxes in hidden geom group 3.
    * Pads never collide with the gripper's own links (docs/fidelity.md#door-pads).
    * Physics flags are explicit: native CCD and multi-CCD off, so results do not follow MuJoCo's
      changing defaults (docs/pitfalls.md#mujoco-version-drift).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from m3l.catalog import CONDITIONS, IMAGE_SIZE, STATE_TYPES
from m3l.envs.common import check_choice, observation_space, uses_touch, uses_vision
from m3l.envs.door_meshes import MESHES
from m3l.envs.door_pads import RELEASE_PAD_RESOLUTION
from m3l.envs.door_scene import (
    DOOR_YAW,
    INITIAL_QPOS,
    RELEASE_YAW_RANGE,
    TRAIN_DOOR_XY,
    TactileDoor,
)
from m3l.envs.rendering import CameraRenderer
from m3l.envs.tactile import TouchGridReader

__all__ = [
    "DOOR_YAW", "HOLD_DISTANCE", "INITIAL_QPOS", "MAX_EPISODE_STEPS", "OSC_POS_SCALE",
    "PAD_RESOLUTIONS", "TEST_DOOR_X", "TEST_DOOR_Y", "TRAIN_DOOR_XY", "VISUAL_GROUPS", "DoorEnv",
    "door_reward",
]  # fmt: skip

TEST_DOOR_X = (0.06, 0.10)
TEST_DOOR_Y = (-0.01, 0.01)
TEST_HINGE_SCALE = 10.0
SUCCESS_HINGE = 0.3  # rad
HOLD_DISTANCE = 0.1  # m, gripper site to handle site
SUCCESS_REWARD = 300.0
MAX_EPISODE_STEPS = 300
PAD_RESOLUTIONS = (8, 16, RELEASE_PAD_RESOLUTION, 32)
VISUAL_GROUPS = (0, 1, 0, 0, 0, 0)  # robosuite's visual meshes; collision and pad boxes hidden
OSC_POS_SCALE = 0.05  # m per unit action (robosuite's OSC_POSE output_max)
MULTISAMPLES = 4  # the release's offscreen multisampling (MuJoCo's default)


def door_reward(handle_angle: float, hinge_angle: float, handle_distance: float) -> float:
    """The release's shaping: only turning the handle the right way and opening the door pay."""
    if handle_distance >= HOLD_DISTANCE:
        return 0.0
    if hinge_angle > SUCCESS_HINGE:
        return SUCCESS_REWARD
    turn = np.clip(0.25 * handle_angle / (0.5 * np.pi), 0.0, 0.25)
    swing = np.clip(0.5 * hinge_angle / SUCCESS_HINGE, 0.0, 0.5)
    return float(turn + swing)


class DoorEnv(gym.Env):
    """Gymnasium face of :class:`TactileDoor`: 6-D actions, image/tactile dict, train/test condition.

    ``tactile_pads=False`` builds the stock Robotiq fingers (vision only); it exists to measure what
    the pads cost, not for experiments, since the pads change the contact physics.
    ``antialias=False`` renders without multisampling, ``meshes="low_poly"`` draws the robot,
    gripper and pedestal with each visual part's mesh simplified to 2 cm (11k triangles in the
    frame instead of ~175k): two cheaper pictures that combine, the physics and touch unchanged
    (docs/fidelity.md#door-rendering). The default is the release's picture.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        state_type: str = "vision_and_touch",
        condition: str = "train",
        pad_resolution: int = RELEASE_PAD_RESOLUTION,
        render_size: int = IMAGE_SIZE,
        seed: int | None = None,
        randomize_yaw: bool = True,
        tactile_pads: bool = True,
        render_mode: str | None = None,
        camera: str = "agentview",
        antialias: bool = True,
        meshes: str = "release",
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
        self.antialias = antialias
        self.meshes = check_choice("meshes", meshes, MESHES)

        self.sim_env = TactileDoor(
            pad_resolution=pad_resolution if tactile_pads else None, meshes=meshes
        )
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
        self.sim_env.reset()  # the hand open around the handle, no contact (docs/fidelity.md#door)
        self._steps = 0
        return self._observation(), self._info()

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (6,):
            raise ValueError(f"action must have shape (6,), got {action.shape}")
        self.sim_env.step(np.append(np.clip(action, -1.0, 1.0), 1.0))  # gripper: close
        self._steps += 1
        info = self._info()
        reward = door_reward(info["handle_angle"], info["hinge_angle"], info["handle_distance"])
        terminated = info["is_success"] or info["handle_distance"] > HOLD_DISTANCE
        truncated = not terminated and self._steps >= MAX_EPISODE_STEPS
        return self._observation(), reward, bool(terminated), bool(truncated), info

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

    def _render_image(self) -> np.ndarray:
        if self._renderer is None:
            size = self.render_size
            # One small offscreen buffer: llvmpipe pays for every pixel of it (and per sample).
            self.model.vis.global_.offwidth = self.model.vis.global_.offheight = size
            self.model.vis.quality.offsamples = MULTISAMPLES if self.antialias else 0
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
        distance, hinge = env.handle_distance, env.hinge_angle
        return {
            "is_success": bool(distance < HOLD_DISTANCE and hinge > SUCCESS_HINGE),
            "hinge_angle": hinge,
            "handle_angle": env.handle_angle,
            "handle_distance": distance,
        }
