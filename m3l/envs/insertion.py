"""Tactile peg insertion, ``m3l/Insertion-v0`` (paper section 5.1, appendix D;
docs/fidelity.md#insertion).

A floating Robotiq 2F-85 holds a peg by its handle and must put it into the matching hole.
Actions are absolute x/y/z targets of the gripper base; the wrist yaw and the grip are fixed.

Pegs are named ``<section>/<handle>``: sections ``square triangle horizontal vertical trapezoidal
rhombus`` (training) and ``rectangle v_shape`` (test), handles ``round17 square30 round22``
(cylinders of r 17.3 / 22.5 mm, a 30 mm square). The training condition draws from the 18
combinations of the paper; the test condition from the two unseen sections with every handle.

Reset is a state copy, not a scripted grasp: for each peg the grasp is simulated once (fingers
close on a floating peg, then gravity is switched on and the grip settles) and the settled state
is cached; a reset translates that state to the new start. Physics is translation invariant away
from the floor, so this is exactly the state a scripted grasp would reach, in microseconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from shapely.affinity import scale
from shapely.geometry import Polygon, box

from m3l.catalog import CONDITIONS, IMAGE_SIZE, STATE_TYPES
from m3l.envs.common import (
    check_choice,
    observation_space,
    uses_touch,
    uses_vision,
)
from m3l.envs.insertion_scene import (
    BASE_KP,
    FINGERS,
    GROUP_INACTIVE,
    GROUP_VISIBLE,
    HANDLES,
    LOOKS,
    PAD_HALF_THICKNESS,
    PAD_HEIGHT,
    PAD_WIDTH,
    PEG_HEIGHT,
    WORLD_CONAFFINITY,
    WORLD_CONTYPE,
    build_spec,
    scene_ids,
)
from m3l.envs.rendering import CameraRenderer
from m3l.envs.shapes import PEG_SECTIONS
from m3l.envs.tactile import TouchGridReader

TRAIN_SECTIONS = ("square", "triangle", "horizontal", "vertical", "trapezoidal", "rhombus")
TEST_SECTIONS = ("rectangle", "v_shape")
ALL_PEGS = tuple(f"{s}/{h}" for s in PEG_SECTIONS for h in HANDLES)
CONDITION_PEGS = {
    "train": tuple(f"{s}/{h}" for s in TRAIN_SECTIONS for h in HANDLES),
    "test": tuple(f"{s}/{h}" for s in TEST_SECTIONS for h in HANDLES),
}
PAD_RESOLUTIONS = (4, 8, 16, 32)

# Absolute base targets, metres; z is relative to the base's rest height (0.3 m)
# (docs/fidelity.md#insertion).
ACTION_RANGES = np.array([[-0.2, 0.2], [-0.2, 0.2], [-0.12, 0.3]])
SUBSTEPS = 3  # physics steps per action (the release's skip_frame 2): 6 ms
SUCCESS_DISTANCE = 4e-3
SUCCESS_REWARD = 1000.0
START_RANGE = 0.1  # gripper start x, y ~ U[-0.1, 0.1] (the release)
# hole x, y ~ U[0, 0.05): one-sided, as the release (docs/fidelity.md#insertion)
HOLE_OFFSET_RANGE = (0.0, 0.05)
# Pad centre above the peg bottom after the release's scripted grasp, per handle: its pads ride
# an arc as they close, so the wider the handle, the higher they sit (docs/fidelity.md#insertion).
GRASP_HEIGHTS = {"square30": 0.0463, "round17": 0.0483, "round22": 0.0531}
SHOULDER_CLEARANCE = 5e-4  # pad bottom above a peg section that is wider than its handle
PEG_DENSITY = 2000.0  # kg/m^3: the release's pegs carry mass twice (visual and collision geoms)

FINGER_COMMAND = 200.0  # the release's fixed gripping command (ctrl range 0-255)


def resolve_pegs(pegs: Sequence[str]) -> tuple[str, ...]:
    """Expand ``section`` to every handle and check ``section/handle`` names."""
    resolved: list[str] = []
    for peg in pegs:
        if "/" not in peg:
            check_choice("pegs entry", peg, PEG_SECTIONS)
            resolved.extend(f"{peg}/{h}" for h in HANDLES)
        else:
            check_choice("pegs entry", peg, ALL_PEGS)
            resolved.append(peg)
    if not resolved:
        raise ValueError("pegs must name at least one peg, e.g. ['square'] or ['v_shape/round17']")
    return tuple(dict.fromkeys(resolved))


@dataclass(frozen=True)
class GraspState:
    """A settled grasp with the base at the origin of its slide joints."""

    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    qacc_warmstart: np.ndarray


class InsertionEnv(gym.Env):
    """Peg insertion with two 32x32x3 tactile pads and the release's 64x64 camera 0."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1 / (0.002 * SUBSTEPS))}  # noqa: RUF012

    def __init__(
        self,
        state_type: str = "vision_and_touch",
        condition: str = "train",
        pegs: Sequence[str] | None = None,
        pad_resolution: int = 32,
        render_mode: str | None = None,
        camera: str = "close_oblique",
        start_range: float = START_RANGE,
        hole_offset_range: Sequence[float] = HOLE_OFFSET_RANGE,
        look: str = "release",
    ):
        """``start_range`` and ``hole_offset_range`` default to the paper's (release's) placement.

        They exist for curricula and for the CI learning test, which places the hole under the
        gripper's start (``start_range=0, hole_offset_range=(0, 0)``): gripper x, y ~
        U[-start_range, start_range], hole x, y ~ U[lo, hi). Any other value is an easier (or
        harder) task than the paper's and is recorded as such in the run's config.

        ``look="fast"``: no shadows, floor reflection or multisampling, a cheaper frame with the
        same camera and scene; ``"coarse_shadows"``: a coarser shadow map (shadow edges move).
        """
        self.state_type = check_choice("state_type", state_type, STATE_TYPES)
        self.condition = check_choice("condition", condition, CONDITIONS)
        self.pad_resolution = check_choice("pad_resolution", pad_resolution, PAD_RESOLUTIONS)
        self.render_mode = check_choice("render_mode", render_mode, (None, "rgb_array"))
        self.pegs = resolve_pegs(pegs) if pegs is not None else CONDITION_PEGS[condition]
        self.start_range, self.hole_offset_range = _check_placement(start_range, hole_offset_range)

        self.look = check_choice("look", look, LOOKS)
        self.model = build_spec(pad_resolution, ACTION_RANGES, look).compile()
        self.data = mujoco.MjData(self.model)
        self.ids = scene_ids(self.model)
        self.camera = check_choice("camera", camera, [self.model.camera(i).name for i in range(self.model.ncam)])
        self.tactile_reader = TouchGridReader(self.model, [f"touch_{f}" for f in FINGERS])
        self._renderers: dict[int, mujoco.Renderer] = {}
        self._scene_option = mujoco.MjvOption()
        self._scene_option.geomgroup[:] = 0
        self._scene_option.geomgroup[:3] = 1  # peg, hole, visual meshes; never the pad boxes
        self._scene_option.sitegroup[:] = 0  # robosuite's marker sites

        self.observation_space = observation_space(self.state_type, 3 * len(FINGERS))
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.peg: str | None = None
        self.target = np.zeros(3)

    # ------------------------------------------------------------------ scene selection
    def _activate(self, peg: str) -> None:
        """Switch on the geoms of one peg, its handle and its hole; park the others."""
        section, handle = peg.split("/")
        m, ids = self.model, self.ids
        for name, geoms in ids.peg_geoms.items():
            self._set_active(geoms, name == section)
        for name, geom in ids.handle_geoms.items():
            self._set_active(np.array([geom]), name == handle)
        for name, geoms in ids.hole_geoms.items():
            self._set_active(geoms, name == section)
        mass, inertia, ipos, iquat = _peg_inertia(section, handle)
        m.body_mass[ids.peg_body] = mass
        m.body_inertia[ids.peg_body] = inertia
        m.body_ipos[ids.peg_body] = ipos
        m.body_iquat[ids.peg_body] = iquat

    def _set_active(self, geoms: np.ndarray, active: bool) -> None:
        self.model.geom_contype[geoms] = WORLD_CONTYPE if active else 0
        self.model.geom_conaffinity[geoms] = WORLD_CONAFFINITY if active else 0
        self.model.geom_group[geoms] = GROUP_VISIBLE if active else GROUP_INACTIVE

    def _grasp(self, peg: str) -> GraspState:
        """The settled grasp of ``peg``, simulated on first use and shared by every env."""
        key = (self.pad_resolution, peg)
        if key not in _GRASP_CACHE:
            _GRASP_CACHE[key] = self._simulate_grasp(peg)
        return _GRASP_CACHE[key]

    def _simulate_grasp(self, peg: str) -> GraspState:
        """Close on a floating peg, then switch gravity on and let the grip settle.

        The fingers are first placed kinematically 1 mm short of the handle, so the simulation
        only covers the contact itself (0.3 s instead of the release's 2 s scripted approach).
        """
        m, d, ids = self.model, self.data, self.ids
        mujoco.mj_resetData(m, d)
        m.body_pos[ids.hole_body] = [1.0, 1.0, 0.0]  # out of the way, for a reproducible cache
        d.qpos[ids.finger_qpos] = ids.finger_coef * self._driver_angle_for_gap(_handle_half_width(peg) + 1e-3)
        mujoco.mj_forward(m, d)
        pads = np.mean([d.xpos[b] for b in ids.pad_bodies], axis=0)
        d.qpos[ids.peg_qpos : ids.peg_qpos + 3] = pads - np.array([0, 0, grasp_height(peg)])
        d.qpos[ids.peg_qpos + 3 : ids.peg_qpos + 7] = [1, 0, 0, 0]
        d.ctrl[:3] = 0.0
        d.ctrl[3] = FINGER_COMMAND
        gravity = m.opt.gravity.copy()
        m.opt.gravity[:] = 0
        mujoco.mj_step(m, d, nstep=40)  # 0.08 s: contact and the grip force build up
        # Lower base and peg by the servo's static sag under the peg's weight (m g / kp), so that
        # gravity finds the grasp in equilibrium instead of sinking for the next half second.
        sag = m.body_mass[ids.peg_body] * np.linalg.norm(gravity) / BASE_KP
        d.qpos[ids.base_qpos[2]] -= sag
        d.qpos[ids.peg_qpos + 2] -= sag
        m.opt.gravity[:] = gravity
        mujoco.mj_step(m, d, nstep=40)  # 0.08 s under gravity: the peg settles in the pads
        # A reset adds the start offset to the base, the peg and the base targets, so every
        # episode starts from this equilibrium.
        return GraspState(d.qpos.copy(), d.qvel.copy(), d.ctrl.copy(), d.qacc_warmstart.copy())

    def _driver_angle_for_gap(self, half_gap: float) -> float:
        """Driver joint angle at which each pad face is ``half_gap`` from the gripper axis."""
        m, ids = self.model, self.ids
        probe = mujoco.MjData(m)
        angles = np.linspace(0.0, 0.8, 161)
        gaps = []
        for q in angles:
            probe.qpos[ids.finger_qpos] = ids.finger_coef * q
            mujoco.mj_kinematics(m, probe)
            right, left = (probe.xpos[b] for b in ids.pad_bodies)
            gaps.append(np.linalg.norm((right - left)[:2]) / 2 - PAD_HALF_THICKNESS)
        return float(np.interp(half_gap, gaps[::-1], angles[::-1]))

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        if "peg" in options:
            peg = resolve_pegs([options["peg"]])[0]
        else:
            peg = self.pegs[self.np_random.integers(len(self.pegs))]
        if peg != self.peg:
            self._activate(peg)
            self.peg = peg
        grasp = self._grasp(peg)
        # Draw both before applying either option, so a fixed hole leaves the start's draw as it was.
        hole = self.np_random.uniform(*self.hole_offset_range, size=2)
        start = np.array([*self.np_random.uniform(-self.start_range, self.start_range, size=2), 0.0])
        hole = _option_xy(options, "hole", hole)
        start[:2] = _option_xy(options, "start", start[:2])

        m, d, ids = self.model, self.data, self.ids
        mujoco.mj_resetData(m, d)
        d.qpos[:] = grasp.qpos
        d.qvel[:] = grasp.qvel
        d.qacc_warmstart[:] = grasp.qacc_warmstart
        d.qpos[ids.base_qpos] += start
        d.qpos[ids.peg_qpos : ids.peg_qpos + 3] += start
        d.ctrl[:] = grasp.ctrl
        d.ctrl[:3] += start
        m.body_pos[ids.hole_body] = [hole[0], hole[1], 0.0]
        self.target = np.array([hole[0], hole[1], 0.0])
        mujoco.mj_forward(m, d)
        return self._observation(), self._info()

    def step(self, action: np.ndarray):
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        lo, hi = ACTION_RANGES[:, 0], ACTION_RANGES[:, 1]
        self.data.ctrl[:3] = lo + (action + 1.0) / 2.0 * (hi - lo)
        mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS)
        distance = float(np.linalg.norm(self.peg_position - self.target))
        success = distance < SUCCESS_DISTANCE
        reward = SUCCESS_REWARD if success else -float(np.log(100.0 * distance + 1.0))
        return self._observation(), reward, success, False, self._info(success)

    @property
    def peg_position(self) -> np.ndarray:
        """Free-joint position of the peg: the centre of its bottom face."""
        return self.data.qpos[self.ids.peg_qpos : self.ids.peg_qpos + 3].copy()

    def _info(self, success: bool = False) -> dict[str, Any]:
        return {
            "is_success": bool(success),
            "peg": self.peg,
            "peg_pos": self.peg_position,
            "target_pos": self.target.copy(),
            "gripper_pos": self.data.xpos[self.ids.base_body].copy(),
        }

    def _observation(self) -> dict[str, np.ndarray]:
        obs: dict[str, np.ndarray] = {}
        if uses_vision(self.state_type):
            obs["image"] = self.render_image(IMAGE_SIZE)
        if uses_touch(self.state_type):
            obs["tactile"] = self.tactile_reader.read(self.data)
        return obs

    def render_image(self, size: int = IMAGE_SIZE, camera: str | None = None) -> np.ndarray:
        """An upright uint8 RGB frame; one renderer per size, created on first use only."""
        renderer = self._renderers.get(size)
        if renderer is None:
            renderer = self._renderers[size] = CameraRenderer(self.model, size, size)
        renderer.update_scene(self.data, camera=camera or self.camera, scene_option=self._scene_option)
        return renderer.render()

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array":
            return self.render_image(480)
        return None

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()


def _check_placement(start_range: float, hole_offset_range: Sequence[float]) -> tuple[float, tuple[float, float]]:
    """Placement ranges must keep the gripper inside its action box and the hole on the floor."""
    reach = float(ACTION_RANGES[0, 1])
    if not isinstance(start_range, (int, float)) or not 0 <= start_range <= reach / 2:
        raise ValueError(f"start_range={start_range!r} must be a number in [0, {reach / 2}] (m); the paper's is {START_RANGE}")
    try:
        lo, hi = (float(v) for v in hole_offset_range)
    except (TypeError, ValueError):
        raise ValueError(
            f"hole_offset_range={hole_offset_range!r} must be two numbers [lo, hi] (m); the paper's is {list(HOLE_OFFSET_RANGE)}"
        ) from None
    if not -reach / 2 <= lo <= hi <= reach / 2:
        raise ValueError(f"hole_offset_range={[lo, hi]} must satisfy {-reach / 2} <= lo <= hi <= {reach / 2} (m)")
    return float(start_range), (lo, hi)


_GRASP_CACHE: dict[tuple[int, str], GraspState] = {}
_INERTIA_CACHE: dict[tuple[str, str], tuple[float, np.ndarray, np.ndarray, np.ndarray]] = {}


def _option_xy(options: dict[str, Any], key: str, drawn: np.ndarray) -> np.ndarray:
    """``options[key]`` as an (x, y) in metres (a reference state, e.g. the fidelity tests'), else ``drawn``."""
    if key not in options:
        return drawn
    xy = np.asarray(options[key], dtype=float)
    if xy.shape != (2,) or not np.all(np.abs(xy) <= ACTION_RANGES[0, 1] / 2):
        raise ValueError(f"reset option {key}={options[key]!r} must be (x, y) in metres, each within +-{ACTION_RANGES[0, 1] / 2}")
    return xy


def _handle_half_width(peg: str) -> float:
    return HANDLES[peg.split("/")[1]][1]


def grasp_height(peg: str) -> float:
    """Height of the pads' centre above the peg's bottom in the settled grasp of ``peg``.

    The release's height for the handle (measured on the square peg), unless the section reaches
    under a pad (the triangle's apex, the vertical, the rhombus and the V across the fingers):
    there pads at that height would sit inside the section, and the release's closing pads must
    have stopped on its top face (our reading), so ours start just above it. A flat handle's face
    may be flush with the section's (the square peg under the square handle: one grip face); a
    round handle touches the pad on one line, so a section reaching that line already counts.
    """
    section, handle = peg.split("/")
    height = GRASP_HEIGHTS[handle]
    kind, half_width = HANDLES[handle]
    mm = 1e3 * np.array([PAD_WIDTH / 2, half_width, 2 * PAD_HALF_THICKNESS])
    reach = mm[1] + (1e-3 if kind == "box" else -0.1)  # mm from the axis where the pad begins
    pad = box(-mm[0], reach, mm[0], mm[1] + mm[2])  # one pad's footprint, mm (as the sections)
    outline = Polygon(PEG_SECTIONS[section])
    under_pad = outline.intersects(pad) or outline.intersects(scale(pad, yfact=-1, origin=(0, 0)))
    if under_pad:
        height = max(height, PEG_HEIGHT + PAD_HEIGHT / 2 + SHOULDER_CLEARANCE)
    return height


def _peg_inertia(section: str, handle: str) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Mass properties of one peg+handle, from a compiled model holding only that pair.

    The env's peg body holds every section and handle, so its compiled inertia is the sum of all
    of them; the selected pair's own properties replace it at reset.
    """
    key = (section, handle)
    if key not in _INERTIA_CACHE:
        from m3l.envs.insertion_scene import handle_prism
        from m3l.envs.shapes import peg_pieces, prism

        spec = mujoco.MjSpec()
        body = spec.worldbody.add_body(name="peg")
        body.add_freejoint()
        for k, piece in enumerate(peg_pieces(section)):
            mesh = spec.add_mesh(name=f"m{k}", uservert=prism(piece, 0, PEG_HEIGHT).ravel().tolist())
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name, density=PEG_DENSITY)
        mesh = spec.add_mesh(name="handle", uservert=handle_prism(handle).ravel().tolist())
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name, density=PEG_DENSITY)
        model = spec.compile()
        b = model.body("peg").id
        _INERTIA_CACHE[key] = (
            float(model.body_mass[b]),
            model.body_inertia[b].copy(),
            model.body_ipos[b].copy(),
            model.body_iquat[b].copy(),
        )
    return _INERTIA_CACHE[key]
