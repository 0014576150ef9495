"""Tactile in-hand cube rotation, ``m3l/HandRotate-v0`` (paper section 5.3, appendix E).

The task is gymnasium-robotics' Shadow-hand block env (``MujocoHandBlockEnv``), subclassed, not
forked: the stock XML is loaded with ``MjSpec`` and edited in Python before compiling.

What the edits are, and why:

* **17 touch_grid sensors** (3x3, fov 90x90, 3 channels) on the distal, middle and proximal
  phalanges of the five fingers, the little-finger metacarpal and the palm, oriented as the
  release's (each looks into the palm side: -y for the fingers and the palm, -x for the thumb).
* **Phalanx sites 3 mm dorsal of the capsule axis.** The plugin only sees contacts in the
  hemisphere in front of its site. On the release's placements (on the stock capsule's axis) a
  fingertip poking the block with its end cap touches on that hemisphere's horizon or just behind
  it: in random play 11-26% of the distal contact steps gave an empty map. Moving each phalanx
  site 3 mm toward the back of the finger (still inside the capsule) puts the cap in view (0-3%
  empty) and loses only the dorsal surface. Palm and metacarpal sites are the release's.
* **The stock collision geometry is kept.** With it every hand-block contact in random play lands
  on a sensed body (the wrist, forearm and knuckles never touched the block), and the shape and
  dynamics stay gymnasium-robotics'. We tried two richer variants and dropped them: splitting the
  phalanx capsules into co-axial segments (+37% contacts, per-link lit taxels 1.0 -> 1.1) and
  palmar pads of 3x3 boxes (2.7x the contacts and dearer physics per step, lit 1.0 -> 1.5, and
  a flat pad puts most contacts in the middle column of a +-90 degree sensor). A rigid phalanx
  touches a rigid block at one or two points, so a 3x3 map lights about one taxel per link; the
  grid tells where on the hand and in which direction, not a pressure distribution.
* **Goal block as a mocap body.** The stock goal block is a free body that falls between renders
  and is put back with ``mj_forward`` before every frame. As a mocap body it stays where it is put
  at reset, so a frame needs no extra forward pass (``nq`` is 31, not the stock 38).
* **A cheaper policy image.** One persistent 64x64 renderer (no 480x480 render and resize), the
  release's free camera. On a software rasteriser (Mesa's llvmpipe) the frame cost is the hand's
  triangles: the 18.7k-triangle forearm mesh was a large share of it and, at 64x64, aliased into
  speckle, so the policy image draws the forearm's 906-triangle convex hull (the stock collision
  mesh) instead; ``render()`` keeps the detailed one. Multisampling is off by default (it
  multiplies the frame time on llvmpipe; edges are aliased); ``antialias=True`` restores the
  stock 4x.
* **Physics flags set explicitly** (native CCD off, multi-CCD off, impratio 0.1 as the release) so
  the contact set does not drift with MuJoCo's changing defaults
  (docs/pitfalls.md#mujoco-version-drift).

The policy sees the goal only through the image (the goal block drawn +0.15 m in x), so the
observation has no goal vector: ``image`` uint8 (64, 64, 3) and/or ``tactile`` float32 (3, 32, 32).

The task is one module because its model edits (sensor sites, goal mocap, forearm views), the
taxel canvas and the reward share the edited model's ids; split, each would reach into the others.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from gymnasium_robotics.envs.shadow_dexterous_hand.manipulate_block import (
    MANIPULATE_BLOCK_XML,
    MujocoHandBlockEnv,
)
from gymnasium_robotics.utils import rotations

from m3l.catalog import CONDITIONS, IMAGE_SIZE, STATE_TYPES, TACTILE_SIZE
from m3l.envs.common import (
    check_choice,
    observation_space,
    uses_touch,
    uses_vision,
)
from m3l.envs.rendering import CameraRenderer
from m3l.envs.tactile import TouchGridReader, add_touch_grid, pack_maps, symlog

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
TEST_MASS_SCALE = 2.0  # the paper's "double the mass of the cube" (0.0709 kg -> 0.1418 kg)

# Geom groups of the two forearm visuals (MuJoCo shows groups 0-2 by default; the stock hand uses
# 0 (floor, block), 1 (visual meshes), 2 (goal block) and 4 (collision geoms)).
POLICY_VIEW_GROUP = 3  # low-poly forearm, drawn only in the policy's 64x64 image
DETAIL_VIEW_GROUP = 5  # the stock 18.7k-triangle forearm, drawn only by ``render()``

TOUCH_FOV = (90.0, 90.0)  # the release's: the whole palmar hemisphere, 60 degrees per bin
TOUCH_GRID = (3, 3)
# How far each phalanx's sensor site sits toward the back of the finger from the capsule axis.
SITE_DORSAL_SHIFT = 0.003


@dataclass(frozen=True)
class TactileLink:
    """One sensed link: its body, its sensor site, which way the sensor looks, its canvas slot.

    ``site_pos`` is in the link body's frame (the release's; phalanges moved dorsally).
    ``palm_axis`` is the body axis whose negative side is the palm side: "y" for the fingers, the
    palm and the metacarpal, "x" for the thumb. ``canvas`` is the (row, col) of the map's top-left
    taxel on the 32x32 map.
    """

    body: str
    site_pos: tuple[float, float, float]
    palm_axis: str
    canvas: tuple[int, int]


def _site_pos(kind: str, z: float) -> tuple[float, float, float]:
    """The release's site height on the link, moved ``SITE_DORSAL_SHIFT`` toward the back."""
    return (SITE_DORSAL_SHIFT, 0.0, z) if kind == "thumb" else (0.0, SITE_DORSAL_SHIFT, z)


def _tactile_links() -> dict[str, TactileLink]:
    """The release's 17 sensors and layout (docs/fidelity.md#hand): rows distal 8, middle 11,
    proximal 14; metacarpal and palm below; columns little, ring, middle, fore finger, thumb from
    left to right."""
    columns = {"lf": 2, "rf": 8, "mf": 14, "ff": 20, "th": 27}
    rows = {"distal": 8, "middle": 11, "proximal": 14}
    site_z = {
        "finger": {"proximal": 0.022, "middle": 0.0125, "distal": 0.017},
        "thumb": {"proximal": 0.02, "middle": 0.014, "distal": 0.02},
    }
    links = {}
    for f in ("ff", "mf", "rf", "lf", "th"):
        kind = "thumb" if f == "th" else "finger"
        for phalanx in ("distal", "middle", "proximal"):
            links[f"{f}{phalanx}"] = TactileLink(
                body=f"robot0:{f}{phalanx}",
                site_pos=_site_pos(kind, site_z[kind][phalanx]),
                palm_axis="x" if f == "th" else "y",
                canvas=(rows[phalanx], columns[f]),
            )
    links["lfmetacarpal"] = TactileLink("robot0:lfmetacarpal", (-0.016, 0.0, 0.012), "y", (17, 2))
    links["palm"] = TactileLink("robot0:palm", (0.0, 0.0, 0.05), "y", (20, 14))
    return links


TACTILE_LINKS: dict[str, TactileLink] = _tactile_links()
TACTILE_LAYOUT: dict[str, tuple[int, int]] = {k: v.canvas for k, v in TACTILE_LINKS.items()}
SENSOR_NAMES: tuple[str, ...] = tuple(f"touch:{k}" for k in TACTILE_LINKS)


def site_quat(link: TactileLink) -> np.ndarray:
    """Orientation of a link's sensor site; the sensor looks along the site's -z.

    The site's +z is the link's dorsal axis (+y fingers, +x thumb), so the sensor looks into the
    palm side. This is the minimal rotation from z, as the release's ``zaxis``, so finger sites keep
    the body's x axis (map columns run across the finger) and thumb sites keep its y axis.
    """
    if link.palm_axis == "y":  # -90 degrees about x: z -> +y
        return np.array([np.cos(-np.pi / 4), np.sin(-np.pi / 4), 0.0, 0.0])
    return np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])  # +90 about y: z -> +x


def camera_pose(condition: str) -> dict[str, Any]:
    """The free camera for ``condition``: the release's pose, orbited slightly for "test"."""
    check_choice("condition", condition, CONDITIONS)
    pose = dict(TRAIN_CAMERA)
    if condition == "test":
        for key, delta in TEST_CAMERA_DELTA.items():
            pose[key] = pose[key] + delta
    pose["lookat"] = np.array(pose["lookat"], dtype=np.float64)
    return pose


def build_model(condition: str = "train") -> mujoco.MjModel:
    """Compile the stock block scene with the tactile sites and sensors and the test changes."""
    check_choice("condition", condition, CONDITIONS)
    import gymnasium_robotics

    path = os.path.join(
        os.path.dirname(gymnasium_robotics.__file__), "envs", "assets", MANIPULATE_BLOCK_XML
    )
    spec = mujoco.MjSpec.from_file(path)

    spec.option.impratio = 0.1
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_NATIVECCD
    spec.option.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_MULTICCD)

    for key, link in TACTILE_LINKS.items():
        site = f"touch:{key}"
        spec.body(link.body).add_site(
            name=site, pos=link.site_pos, quat=site_quat(link), size=[0.002] * 3, group=5
        )
        add_touch_grid(spec, site=site, name=site, size=TOUCH_GRID, fov=TOUCH_FOV)

    # The policy's image draws the forearm with its 906-triangle collision hull instead of the
    # 18.7k-triangle visual mesh: on llvmpipe that mesh alone is a large share of the frame time,
    # and at 64x64 its details only alias into speckle. ``render()`` (figures) still draws the
    # detailed one.
    detailed = spec.geom("robot0:V_forearm")
    detailed.group = DETAIL_VIEW_GROUP
    lowpoly = spec.body("robot0:forearm").add_geom(
        name="m3l:V_forearm_lowpoly",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname="robot0:forearm_cvx",
        pos=list(detailed.pos),
        material=detailed.material,
        contype=0,
        conaffinity=0,
        mass=0.0,
        group=POLICY_VIEW_GROUP,
    )
    lowpoly.alt.type = detailed.alt.type  # the stock XML poses it with euler angles
    lowpoly.alt.euler = detailed.alt.euler

    # Goal block: mocap instead of a free body, so it stays put without a forward pass per frame.
    target = spec.body("target")
    spec.delete(spec.joint("target:joint"))
    target.mocap = True

    if condition == "test":
        spec.geom("object").density *= TEST_MASS_SCALE
    return spec.compile()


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
    ) -> None:
        check_choice("state_type", state_type, STATE_TYPES)
        self.condition = check_choice("condition", condition, CONDITIONS)
        check_choice("render_mode", render_mode, (None, "rgb_array"))
        if not isinstance(render_size, int) or isinstance(render_size, bool) or render_size < 1:
            raise ValueError(f"render_size must be a positive integer, got {render_size!r}")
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
            self, state_type, condition, render_size, render_mode, width, height, antialias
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

        self._reader = TouchGridReader(self.model, SENSOR_NAMES, apply_symlog=False)
        self._canvas_index, self._canvas_src = self._build_canvas_index()
        if not self._use_touch:  # nothing reads the sensors: skip their cost entirely
            self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR

        self._renderer: mujoco.Renderer | None = None
        self._camera: mujoco.MjvCamera | None = None
        if self._use_vision:
            self._setup_view(render_size, antialias)

    def _setup_view(self, render_size: int, antialias: bool) -> None:
        """The policy's camera at this condition's pose, drawing the low-poly forearm (group 3)."""
        self._renderer = self._make_renderer(render_size, antialias)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._camera.distance = self.camera_config["distance"]
        self._camera.azimuth = self.camera_config["azimuth"]
        self._camera.elevation = self.camera_config["elevation"]
        self._camera.lookat[:] = self.camera_config["lookat"]
        self._scene_option = mujoco.MjvOption()
        self._scene_option.geomgroup[POLICY_VIEW_GROUP] = 1

    # ------------------------------------------------------------------ model and state
    def _initialize_simulation(self) -> None:
        """The stock loader, with our edited model in place of ``MjModel.from_xml_path``."""
        self.model = build_model(self.condition)
        self.data = mujoco.MjData(self.model)
        self._model_names = self._utils.MujocoModelNames(self.model)
        self.model.vis.global_.offwidth = self.width
        self.model.vis.global_.offheight = self.height
        self._env_setup(initial_qpos=self.initial_qpos)
        self.initial_time = self.data.time
        self.initial_qpos = np.copy(self.data.qpos)
        self.initial_qvel = np.copy(self.data.qvel)

    def _make_renderer(self, size: int, antialias: bool) -> mujoco.Renderer:
        """One persistent renderer at the observation size (no 480x480 render and resize).

        Its GL buffers are sized from the model's offscreen settings when it is created, so these
        are set to the observation size for it alone and put back for the stock 480x480
        ``render()``, which builds its own context later. Multisampling multiplies llvmpipe's
        frame time (README, Benchmarks), so it is off by default (the image statistics differ:
        edges are aliased); ``antialias=True`` keeps the stock 4x.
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
        """The (3, 32, 32) symlog map of the last substep's contacts."""
        out = np.zeros(3 * TACTILE_SIZE * TACTILE_SIZE, dtype=np.float32)
        out[self._canvas_index] = symlog(self._reader.read(self.data).ravel()[self._canvas_src])
        return out.reshape(3, TACTILE_SIZE, TACTILE_SIZE)

    def _observe(self) -> dict[str, np.ndarray]:
        obs = {}
        if self._use_vision:
            # Positions are those the last substep's contacts were computed at, so the image and
            # the touch map describe the same instant.
            self._renderer.update_scene(
                self.data, camera=self._camera, scene_option=self._scene_option
            )
            obs["image"] = self._renderer.render()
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
