"""Tactile in-hand cube rotation, ``m3l/HandRotate-v0`` (paper section 5.3, appendix E).

The task is gymnasium-robotics' Shadow-hand block env (``MujocoHandBlockEnv``), subclassed, not
forked; its model edits (sensors, the release's look and mesh collision, goal mocap) are in
``m3l/envs/hand_scene.py``. This module is the task: reset, step, reward, and the observation.

* **The policy image as the release's** (``image_mode="release"``, the default): the release's free
  camera rendered at 480 x 480 with the stock 4x multisampling and the detailed forearm, then
  resized to 64 x 64 with OpenCV's area interpolation, as its resize wrapper did.
  ``image_mode="fast"`` renders 64 x 64 directly (no multisampling unless ``antialias=True``, the
  low-poly forearm): several times cheaper on a software rasteriser, a different picture (README,
  Benchmarks; docs/fidelity.md#hand).
* **The normal channel as the release's** (``normal_sign="release"``, the default): pressure reads
  negative. touch_grid flips a contact's force by the ids of the two bodies, but MuJoCo orders a
  contact's geoms by geom type, so the sign of a reading is an accident of the geometry: the
  release's mesh-vs-box contacts come out negative, the stock capsule-vs-box ones positive. The
  harness writes the normal as -|binned normal force| on every taxel; ``normal_sign="plugin"``
  keeps the plugin's raw sign (docs/fidelity.md#hand).
* **Sensors computed on the last substep only**, the one that is observed.

The policy sees the goal only through the image (the goal block drawn +0.15 m in x), so the
observation has no goal vector: ``image`` uint8 (64, 64, 3) and/or ``tactile`` float32 (3, 32, 32).
"""

from __future__ import annotations

from typing import Any, ClassVar

import cv2
import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from gymnasium_robotics.envs.shadow_dexterous_hand.manipulate_block import MujocoHandBlockEnv
from gymnasium_robotics.utils import rotations

from m3l.catalog import CONDITIONS, IMAGE_SIZE, STATE_TYPES, TACTILE_SIZE
from m3l.envs.common import (
    check_choice,
    observation_space,
    uses_touch,
    uses_vision,
)
from m3l.envs.hand_scene import (
    COLLISIONS,
    DETAIL_VIEW_GROUP,
    POLICY_VIEW_GROUP,
    SENSOR_NAMES,
    TACTILE_LAYOUT,
    TACTILE_LINKS,
    TEST_MASS_SCALE,
    build_model,
)
from m3l.envs.rendering import CameraRenderer
from m3l.envs.tactile import TouchGridReader, pack_maps, symlog

__all__ = [
    "COLLISIONS", "DETAIL_VIEW_GROUP", "GOAL_QUAT", "IMAGE_MODES", "NORMAL_SIGNS",
    "POLICY_VIEW_GROUP", "RELEASE_RENDER_SIZE", "ROTATION_THRESHOLD", "SENSOR_NAMES",
    "TACTILE_LAYOUT", "TACTILE_LINKS", "TEST_CAMERA_DELTA", "TEST_MASS_SCALE", "HandRotateEnv",
    "build_model", "camera_pose", "rotation_distance",
]

# The release's fixed goal: a rotation of about -114.8 degrees about world z
# (docs/fidelity.md#hand).
GOAL_QUAT = np.array([0.53887393, 0.0, 0.0, -0.84238643])
ROTATION_THRESHOLD = 0.1  # rad
SUCCESS_BONUS = 100.0
GOAL_IMAGE_OFFSET = np.array([0.15, 0.0, 0.0])  # the goal block is drawn beside the hand

# Free camera of the release (gymnasium-robotics' default hand camera).
TRAIN_CAMERA = {"distance": 0.5, "azimuth": 55.0, "elevation": -25.0, "lookat": (1.0, 0.96, 0.14)}
# Test condition. The paper only says "slightly perturb the camera pose" and gives no values; these
# are ours: a small orbit of the same free camera about the same look-at point.
TEST_CAMERA_DELTA = {"distance": 0.005, "azimuth": 4.0, "elevation": -3.0}

IMAGE_MODES = ("release", "fast")
RELEASE_RENDER_SIZE = 480  # the release rendered this, then resized to the observation size
NORMAL_SIGNS = ("release", "plugin")


def camera_pose(condition: str) -> dict[str, Any]:
    """The free camera for ``condition``: the release's pose, orbited slightly for "test"."""
    check_choice("condition", condition, CONDITIONS)
    pose = dict(TRAIN_CAMERA)
    if condition == "test":
        for key, delta in TEST_CAMERA_DELTA.items():
            pose[key] = pose[key] + delta
    pose["lookat"] = np.array(pose["lookat"], dtype=np.float64)
    return pose


def _check_arguments(
    state_type: str, condition: str, render_mode: str | None, render_size: int
) -> None:
    check_choice("state_type", state_type, STATE_TYPES)
    check_choice("condition", condition, CONDITIONS)
    check_choice("render_mode", render_mode, (None, "rgb_array"))
    if not isinstance(render_size, int) or isinstance(render_size, bool) or render_size < 1:
        raise ValueError(f"render_size must be a positive integer, got {render_size!r}")


def rotation_distance(quat_a: np.ndarray, quat_b: np.ndarray) -> np.ndarray:
    """Angle between orientations, safe for the quaternion double cover (q and -q are equal).

    Upstream's 2*arccos(w) reports ~2*pi for two equal orientations written with opposite signs;
    arccos(2 w^2 - 1) does not (the release's fix, docs/fidelity.md#hand).
    """
    w = rotations.quat_mul(quat_a, rotations.quat_conjugate(quat_b))[..., 0]
    return np.arccos(np.clip(2.0 * w * w - 1.0, -1.0, 1.0))


class HandRotateEnv(MujocoHandBlockEnv):
    """Rotate the block in the Shadow hand to one fixed orientation about z, from vision and touch.

    Dense reward -d_rot, plus 100 while d_rot < 0.1 rad; success does not terminate (the
    ``TimeLimit`` of the registration truncates at 100 steps). The 20-D action is the stock
    absolute joint-position control.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        state_type: str = "vision_and_touch",
        condition: str = "train",
        render_size: int = IMAGE_SIZE,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        antialias: bool = False,
        image_mode: str = "release",
        collision: str = "mesh",
        normal_sign: str = "release",
    ) -> None:
        _check_arguments(state_type, condition, render_mode, render_size)
        self.condition = condition
        self.image_mode = check_choice("image_mode", image_mode, IMAGE_MODES)
        self.collision = check_choice("collision", collision, COLLISIONS)
        self.normal_sign = check_choice("normal_sign", normal_sign, NORMAL_SIGNS)
        self.state_type = state_type
        self.render_size = render_size
        self.antialias = bool(antialias)
        self.camera_config = camera_pose(condition)

        super().__init__(
            target_position="ignore",  # the stock random-about-z start; the goal is ours
            target_rotation="z",
            reward_type="dense",
            default_camera_config=self.camera_config,
            render_mode=render_mode,
            width=width,
            height=height,
        )
        EzPickle.__init__(
            self, state_type, condition, render_size, render_mode, width, height, antialias,
            image_mode, collision, normal_sign,
        )

        # The stock __init__ set the goal-aware space; ours is what the policy gets.
        self.observation_space = observation_space(state_type, 3)
        if uses_vision(state_type) and render_size != IMAGE_SIZE:
            self.observation_space["image"] = spaces.Box(
                0, 255, (render_size, render_size, 3), np.uint8
            )
        self._use_touch = uses_touch(state_type)
        self._use_vision = uses_vision(state_type)

        self._object_body = self.model.body("object").id
        self._object_qpos = self.model.jnt_qposadr[self.model.joint("object:joint").id]
        self._target_mocap = self.model.body_mocapid[self.model.body("target").id]
        self._link_of_body = {self.model.body(v.body).id: k for k, v in TACTILE_LINKS.items()}
        self._setup_touch()
        self._renderer: mujoco.Renderer | None = None
        self._camera: mujoco.MjvCamera | None = None
        if self._use_vision:
            self._setup_view()

    def _setup_touch(self) -> None:
        self._reader = TouchGridReader(self.model, SENSOR_NAMES, apply_symlog=False)
        self._canvas_index, self._canvas_src = self._build_canvas_index()
        # Which of the gathered values are normal forces: channel 2 of each sensor's (3, 3, 3).
        self._is_normal = (self._canvas_src // 9) % 3 == 2
        if not self._use_touch:  # nothing reads the sensors: skip their cost entirely
            self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR

    def _setup_view(self) -> None:
        """The policy's camera at this condition's pose; the forearm visual of the image mode."""
        faithful = self.image_mode == "release"
        size = RELEASE_RENDER_SIZE if faithful else self.render_size
        self._renderer = self._make_renderer(size, antialias=faithful or self.antialias)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._camera.distance = self.camera_config["distance"]
        self._camera.azimuth = self.camera_config["azimuth"]
        self._camera.elevation = self.camera_config["elevation"]
        self._camera.lookat[:] = self.camera_config["lookat"]
        self._scene_option = mujoco.MjvOption()
        self._scene_option.geomgroup[DETAIL_VIEW_GROUP if faithful else POLICY_VIEW_GROUP] = 1

    # ------------------------------------------------------------------ model and state
    def _initialize_simulation(self) -> None:
        """The stock loader, with our edited model in place of ``MjModel.from_xml_path``."""
        self.model = build_model(self.condition, self.collision)
        self.data = mujoco.MjData(self.model)
        self._model_names = self._utils.MujocoModelNames(self.model)
        self.model.vis.global_.offwidth = max(self.width, RELEASE_RENDER_SIZE)
        self.model.vis.global_.offheight = max(self.height, RELEASE_RENDER_SIZE)
        self._env_setup(initial_qpos=self.initial_qpos)
        self.initial_time = self.data.time
        self.initial_qpos = np.copy(self.data.qpos)
        self.initial_qvel = np.copy(self.data.qvel)

    def _make_renderer(self, size: int, antialias: bool) -> mujoco.Renderer:
        """One persistent renderer for the policy image.

        Its GL buffers are sized from the model's offscreen settings when it is created, so these
        are set for it alone and put back for the stock ``render()``, which builds its own context
        later. The faithful image keeps the model's 4x multisampling, as the release's render did;
        the fast one drops it unless ``antialias`` (it multiplies llvmpipe's frame time, README,
        Benchmarks).
        """
        quality, buffers = self.model.vis.quality, self.model.vis.global_
        stock = (quality.offsamples, buffers.offwidth, buffers.offheight)
        quality.offsamples = stock[0] if antialias else 0
        buffers.offwidth = buffers.offheight = size
        try:
            return CameraRenderer(self.model, height=size, width=size)
        finally:
            quality.offsamples, buffers.offwidth, buffers.offheight = stock

    def _build_canvas_index(self) -> tuple[np.ndarray, np.ndarray]:
        """Precompute where each sensor value lands on the 32x32 canvas.

        ``pack_maps`` is run once on the values' own indices, so the per-step packing is a single
        scatter that cannot disagree with the layout table.
        """
        n = len(SENSOR_NAMES)
        ids = np.arange(1, n * 27 + 1, dtype=np.float32).reshape(n, 3, 3, 3)
        maps = {key: ids[i] for i, key in enumerate(TACTILE_LINKS)}
        placed = pack_maps(maps, TACTILE_LAYOUT, (TACTILE_SIZE, TACTILE_SIZE)).ravel()
        dest = np.flatnonzero(placed)
        return dest, placed[dest].astype(np.int64) - 1

    def _reset_sim(self) -> bool:
        # The stock reset leaves solver warm-starts and controls from the last episode; clearing
        # them makes an episode a function of its seed alone.
        mujoco.mj_resetData(self.model, self.data)
        return super()._reset_sim()

    def _sample_goal(self) -> np.ndarray:
        position = self.data.qpos[self._object_qpos : self._object_qpos + 3]
        return np.concatenate([position, GOAL_QUAT])

    def _place_goal_block(self) -> None:
        self.data.mocap_pos[self._target_mocap] = self.goal[:3] + GOAL_IMAGE_OFFSET
        self.data.mocap_quat[self._target_mocap] = self.goal[3:]

    def _render_callback(self) -> None:
        """Before the stock ``render()``: only positions are needed, not a full forward pass."""
        self._place_goal_block()
        mujoco.mj_kinematics(self.model, self.data)

    def render(self) -> np.ndarray | None:
        """The stock high-resolution frame (figures, videos), with the detailed forearm."""
        if self.render_mode == "rgb_array":
            # gymnasium's renderer keeps its scene options on its (private) viewer object.
            viewer = self.mujoco_renderer._get_viewer(self.render_mode)
            viewer.vopt.geomgroup[DETAIL_VIEW_GROUP] = 1
        return super().render()

    def _mujoco_step(self, action: np.ndarray) -> None:
        """Step the physics; compute sensors only on the last substep, the one that is observed."""
        flags = self.model.opt.disableflags
        if self._use_touch:
            self.model.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_SENSOR
            mujoco.mj_step(self.model, self.data, nstep=self.n_substeps - 1)
            self.model.opt.disableflags = flags
            mujoco.mj_step(self.model, self.data)
        else:
            mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)

    # ------------------------------------------------------------------ task
    def _goal_distance(
        self, goal_a: np.ndarray, goal_b: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        d_rot = rotation_distance(goal_a[..., 3:], goal_b[..., 3:])
        return np.zeros_like(d_rot), d_rot

    def compute_reward(self, achieved_goal: np.ndarray, goal: np.ndarray, info: Any) -> np.ndarray:
        _, d_rot = self._goal_distance(achieved_goal, goal)
        return -d_rot + SUCCESS_BONUS * (d_rot < ROTATION_THRESHOLD)

    def _achieved_goal(self) -> np.ndarray:
        return self.data.qpos[self._object_qpos : self._object_qpos + 7].copy()

    def _info(self, achieved: np.ndarray) -> dict[str, Any]:
        d_rot = float(rotation_distance(achieved[3:], self.goal[3:]))
        return {"is_success": d_rot < ROTATION_THRESHOLD, "rotation_error": d_rot}

    def touching_links(self) -> set[str]:
        """Sensed links in contact with the block now (diagnostics: do the maps see contacts?)."""
        touching = set()
        for contact in self.data.contact[: self.data.ncon]:
            bodies = (self.model.geom_bodyid[contact.geom1], self.model.geom_bodyid[contact.geom2])
            if self._object_body in bodies:
                other = bodies[1] if bodies[0] == self._object_body else bodies[0]
                if other in self._link_of_body:
                    touching.add(self._link_of_body[other])
        return touching

    # ------------------------------------------------------------------ observation
    def tactile(self) -> np.ndarray:
        """The (3, 32, 32) symlog map of the last substep's contacts (normal sign: see above)."""
        values = self._reader.read(self.data).ravel()[self._canvas_src]
        if self.normal_sign == "release":
            values[self._is_normal] = -np.abs(values[self._is_normal])
        out = np.zeros(3 * TACTILE_SIZE * TACTILE_SIZE, dtype=np.float32)
        out[self._canvas_index] = symlog(values)
        return out.reshape(3, TACTILE_SIZE, TACTILE_SIZE)

    def image(self) -> np.ndarray:
        """The policy's frame of the current state: rendered, and area-resized in release mode."""
        self._renderer.update_scene(self.data, camera=self._camera, scene_option=self._scene_option)
        frame = self._renderer.render()
        if frame.shape[0] == self.render_size:
            return frame
        size = (self.render_size, self.render_size)
        return cv2.resize(frame, size, interpolation=cv2.INTER_AREA)

    def _observe(self) -> dict[str, np.ndarray]:
        obs = {}
        if self._use_vision:
            # Positions are those the last substep's contacts were computed at, so the image and
            # the touch map describe the same instant.
            obs["image"] = self.image()
        if self._use_touch:
            obs["tactile"] = self.tactile()
        return obs

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        # GoalEnv.reset insists on goal keys in the observation space; seed through gym.Env.
        gym.Env.reset(self, seed=seed)
        while not self._reset_sim():  # the stock retry: re-draw until the block lies on the palm
            pass
        self.goal = self._sample_goal().copy()
        self._place_goal_block()
        mujoco.mj_forward(self.model, self.data)
        return self._observe(), self._info(self._achieved_goal())

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape}, got {action.shape}"
            )
        self._set_action(np.clip(action, -1.0, 1.0))
        self._mujoco_step(action)
        self._step_callback()
        achieved = self._achieved_goal()
        info = self._info(achieved)
        reward = float(self.compute_reward(achieved, self.goal, info))
        return self._observe(), reward, False, False, info

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()
