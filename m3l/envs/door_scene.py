"""The door's scene: robosuite's latched ``Door`` with a Panda, compiled with the release's values.

Built on the robosuite 1.5.2 wheel by subclassing (``Door``, ``Panda``, ``Robotiq85Gripper``, OSC
pose controller); nothing is vendored. :class:`TactileDoor` owns what the model is made of and how
the hand is driven; the task (reward, termination, conditions) lives in :mod:`m3l.envs.door`, the
pads and sensors in :mod:`m3l.envs.door_pads`. What differs from stock robosuite:

* the release's fixed arm pose and door hinge values (docs/fidelity.md#door);
* the gripper closes as in the release, 0.01 of its command range per physics substep (robosuite
  1.5.2: 0.2 per control step, set once per step), so it takes the first 4 control steps;
* the handle's collision box rebuilt as a box-shaped mesh in a body welded to the latch
  (``_rebuild_handle_collision``; docs/pitfalls.md#box-box-contacts);
* textures read as linear colour, as MuJoCo 3.1 (the release's) did
  (docs/fidelity.md#door-rendering);
* explicit collision flags: native CCD and multi-CCD off (docs/pitfalls.md#mujoco-version-drift);
* sensors evaluated in the last physics substep of a control step only, the one whose reading
  the observation takes (``_pre_action``): the same observations, 24 fewer sensor passes per step;
* the arm's OSC torques computed in one pass (:mod:`m3l.envs.door_control`), robosuite's to 1e-9;
* optionally (``meshes="low_poly"``), the visual meshes simplified by vertex clustering
  (:mod:`m3l.envs.door_meshes`), the physics untouched.
"""

from __future__ import annotations

import itertools
import math
from collections import OrderedDict
from typing import Any

import mujoco
import numpy as np
from robosuite.controllers import load_composite_controller_config
from robosuite.environments.manipulation.door import Door
from robosuite.utils.binding_utils import MjSim

from m3l.envs.door_control import ArmOSC
from m3l.envs.door_meshes import MESHES, use_low_poly_visuals
from m3l.envs.door_pads import Robotiq85TactileGripper

# The release's fixed arm configuration: the open gripper straddles the handle
# (docs/fidelity.md#door).
INITIAL_QPOS = (-0.073, 0.016, -0.392, -2.502, 0.240, 2.676, 0.189)
TRAIN_DOOR_XY = (0.07, 0.00)
RELEASE_YAW_RANGE = (-math.pi / 2 - 0.25, -math.pi / 2)
DOOR_YAW = sum(RELEASE_YAW_RANGE) / 2
GRIP_SPEED = 0.01  # of the [-1, 1] gripper command per physics substep (the release's)
SENSORS_OFF = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
# What the rebuilt handle geom keeps from robosuite's box (everything but its shape's encoding).
HANDLE_GEOM_ATTRIBUTES = (
    "pos", "quat", "friction", "condim", "contype", "conaffinity", "priority", "solref", "solimp",
    "solmix", "margin", "gap", "group", "rgba", "material",
)  # fmt: skip


class TactileDoor(Door):
    """robosuite's latched Door with the release's start pose, gripper drive and (optional) pads.

    Only the pieces the gymnasium env needs are kept alive: no robosuite observables (they would
    be sampled on every one of the 25 substeps), no robosuite renderer, no model rebuild on reset.
    The door pose is chosen by the owner through ``door_pose`` before each ``reset``.
    """

    def __init__(self, pad_resolution: int | None = 31, meshes: str = "release", **kwargs: Any):
        if meshes not in MESHES:
            raise ValueError(f"meshes={meshes!r} is not valid; choose one of {list(MESHES)}")
        self.pad_resolution = pad_resolution
        self.meshes = meshes
        self.tactile_sensors: tuple[str, ...] = ()
        self.door_pose = (*TRAIN_DOOR_XY, DOOR_YAW)
        self.grip_command = 0.0
        self.touch_every_substep = False  # True: MuJoCo's default, for tests of the skip
        self.robosuite_control = False  # True: robosuite's Robot.control, for tests of the shortcut
        self._arm_osc: ArmOSC | None = None
        self._substep = 0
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
        """Compile through MjSpec so the pads, the look and explicit flags go into the model."""
        xml = xml_string if xml_string else self.model.get_xml()
        for processor in self._xml_processors:
            xml = processor(xml)
        spec = mujoco.MjSpec.from_string(xml)
        self._rebuild_handle_collision(spec)
        if self.pad_resolution:
            gripper: Robotiq85TactileGripper = self.robots[0].gripper["right"]
            self.tactile_sensors = gripper.attach_tactile_pads(spec, self.pad_resolution)
        # MuJoCo >= 3.2 decodes PNG textures as sRGB and linearises them when drawing, which turns
        # the light grey floor tiles brown; the release's MuJoCo 3.1 used the stored values as is.
        for texture in spec.textures:
            texture.colorspace = mujoco.mjtColorSpace.mjCOLORSPACE_LINEAR
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_NATIVECCD
        spec.option.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_MULTICCD)
        model = spec.compile()
        if self.meshes == "low_poly":  # needs the compiled meshes' frames, hence a second compile
            use_low_poly_visuals(spec, model)
            model = spec.compile()
        self.sim = MjSim(model)
        self.sim.forward()
        self.initialize_time(self.control_freq)

    def _rebuild_handle_collision(self, spec: mujoco.MjSpec) -> None:
        """Same handle, cheaper contacts: a box-shaped mesh in its own body welded to the latch.

        Two changes, neither of which moves the handle or its contact parameters:
        * A child body: MuJoCo's mid-phase then tests the pads' boxes against the handle alone
          instead of the latch's four-geom bounding-volume tree (handle, long spindle, bolt),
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

    # -- control -------------------------------------------------------------------------------
    def _pre_action(self, action: np.ndarray, policy_step: bool = False) -> None:
        """The arm's OSC torques; the gripper ramped per substep, as in the release.

        robosuite's ``Robot.control`` sets the OSC's goal on the policy step and runs it on every
        substep; around that it checks the action's length (which rebuilds the controller's action
        limits), runs the gripper's controller, whose command the ramp overwrites, and records
        proprioceptive histories for observables this env does not compute. Here robosuite sets
        the goal and :class:`ArmOSC` computes the torques of its ``run_controller`` in one pass
        (``tests/test_door.py`` compares them with robosuite's on recorded states).
        """
        self._substep = 0 if policy_step else self._substep + 1
        self._sensors_only_in_last_substep()
        robot = self.robots[0]
        if self.robosuite_control:
            robot.control(action, policy_step=policy_step)
        else:
            if policy_step:
                robot.composite_controller.update_state()
                robot.composite_controller.set_goal(action)
            if self._arm_osc is None:
                self._arm_osc = ArmOSC(
                    robot.part_controllers["right"], self.sim.model._model, self.sim.data._data
                )
            arm = robot._ref_actuators_indexes_dict["right"]
            low, high = self.sim.model.actuator_ctrlrange[arm].T
            self.sim.data.ctrl[arm] = np.clip(self._arm_osc.torques(), low, high)
        self.grip_command = float(
            np.clip(self.grip_command + GRIP_SPEED * np.sign(action[-1]), -1, 1)
        )
        actuators = robot._ref_actuators_indexes_dict[robot.get_gripper_name("right")]
        low, high = self.sim.model.actuator_ctrlrange[actuators].T
        self.sim.data.ctrl[actuators] = (high + low) / 2 + (high - low) / 2 * self.grip_command

    def _sensors_only_in_last_substep(self) -> None:
        """Switch sensors off for every substep but the last of a control step.

        With robosuite's lite physics a substep is ``mj_step1``, this call, then ``mj_step2``, and
        the touch grids are acceleration-stage sensors computed in ``mj_step2``. Only the last
        substep's reading survives to the observation, so the others are skipped; the flag is back
        on when the step returns, so a reset's ``mj_forward`` and any reader see live sensors.
        Sensors feed nothing back into the dynamics, and robosuite's controllers read the state,
        not sensors: the trajectory and the observations are unchanged (``tests/test_door.py``).
        """
        last = self._substep == round(self.control_timestep / self.model_timestep) - 1
        opt = self.sim.model._model.opt
        if last or self.touch_every_substep:
            opt.disableflags &= ~SENSORS_OFF
        else:
            opt.disableflags |= SENSORS_OFF

    def _reset_internal(self) -> None:
        x, y, yaw = self.door_pose
        sampler = self.placement_initializer
        sampler.x_range, sampler.y_range, sampler.rotation = (x, x), (y, y), yaw
        super()._reset_internal()
        self.grip_command = 0.0  # the middle of the range (ctrl 0.4), as the release's reset
        self._arm_osc = None  # robosuite's reset may rebuild the controllers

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

    def reward(self, action: np.ndarray | None = None) -> float:
        """Unused: :class:`m3l.envs.door.DoorEnv` computes the task's reward from the state."""
        return 0.0
