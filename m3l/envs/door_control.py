"""The door arm's operational-space control in one pass over the MuJoCo state.

robosuite's ``OSC`` recomputes the same torques 25 times per control step through several layers
of Python (a state refresh, three Jacobian queries by name, two velocity queries that rebuild
those Jacobians, array copies): about a quarter of a touch-only door step. :class:`ArmOSC`
computes them from the model ids once resolved, with robosuite's own ``orientation_error``,
``opspace_matrices`` and ``nullspace_torques`` for the algebra, and leaves robosuite's controller
in the state its next ``set_goal`` expects. Where robosuite would compute from the state it
cached instead of the current one (the first step after a reset), robosuite computes. It covers
exactly the configuration the door uses (OSC_POSE, fixed impedance, base input frame, no
interpolator, uncoupled position and orientation), and refuses any other. ``tests/test_door.py`` checks the torques against
robosuite's on recorded states to 1e-9.
"""

from __future__ import annotations

import mujoco
import numpy as np
from robosuite.controllers.parts.arm.osc import OperationalSpaceController
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices, orientation_error


class ArmOSC:
    """robosuite's OSC_POSE torques for one arm of a fixed-base robot, computed in one pass."""

    def __init__(
        self, controller: OperationalSpaceController, model: mujoco.MjModel, data: mujoco.MjData
    ):
        supported = (
            controller.impedance_mode == "fixed"
            and controller.input_ref_frame == "base"
            and controller.interpolator_pos is None
            and controller.interpolator_ori is None
            and controller.uncoupling
            and controller.num_ref_sites == 1
        )
        if not supported:
            raise ValueError(
                "ArmOSC reproduces robosuite's OSC_POSE with fixed impedance, input_ref_frame="
                "'base', no interpolator and uncoupled position/orientation only; use robosuite's"
            )
        self.controller, self.model, self.data = controller, model, data
        self.site = model.site(controller.ref_name).id
        self.centre = model.site(f"{controller.naming_prefix}{controller.part_name}_center").id
        self.dofs = np.asarray(controller.qvel_index)
        self.joints = np.asarray(controller.qpos_index)
        self._jacp, self._jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        self._mass = np.zeros((model.nv, model.nv))

    def torques(self) -> np.ndarray:
        """The torques robosuite's ``run_controller`` returns for the current state and goal."""
        c, m, d = self.controller, self.model, self.data
        if not c.new_update:
            # robosuite then reuses the state it cached, not the current one (the first step after
            # a reset, whose ``update(force=True)`` ran before the arm was placed): let it.
            return c.run_controller()
        origin_pos, origin_ori = (
            d.site_xpos[self.centre].copy(),
            d.site_xmat[self.centre].reshape(3, 3).copy(),
        )
        c.update_origin(origin_pos, origin_ori)
        centre_vel = self._velocities(self.centre)
        jacp, jacr, ref_vel = self._jacobians(self.site)
        J_pos, J_ori = jacp[:, self.dofs], jacr[:, self.dofs]
        ref_ori = d.site_xmat[self.site].reshape(3, 3)

        position_error = origin_pos + np.dot(origin_ori, c.goal_pos) - d.site_xpos[self.site]
        ori_error = orientation_error(np.dot(origin_ori, c.goal_ori), ref_ori)
        force = np.multiply(position_error, c.kp[0:3]) + np.multiply(
            -(ref_vel[0] - centre_vel[0]), c.kd[0:3]
        )
        torque = np.multiply(ori_error, c.kp[3:6]) + np.multiply(
            -(ref_vel[1] - centre_vel[1]), c.kd[3:6]
        )

        mujoco.mj_fullM(m, self._mass, d.qM)
        mass = self._mass[self.dofs, :][:, self.dofs]
        J_full = np.vstack([J_pos, J_ori])
        _, lambda_pos, lambda_ori, nullspace = opspace_matrices(mass, J_full, J_pos, J_ori)
        wrench = np.concatenate([np.dot(lambda_pos, force), np.dot(lambda_ori, torque)])
        torques = np.dot(J_full.T, wrench) + d.qfrc_bias[self.dofs]
        torques += nullspace_torques(
            mass, nullspace, c.initial_joint, d.qpos[self.joints], d.qvel[self.dofs]
        )
        c.torques = torques
        c.new_update = True  # as robosuite's run_controller: the next set_goal refreshes its state
        return torques

    def _jacobians(self, site: int) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, site)
        qvel = self.data.qvel
        return self._jacp, self._jacr, (np.dot(self._jacp, qvel), np.dot(self._jacr, qvel))

    def _velocities(self, site: int) -> tuple[np.ndarray, np.ndarray]:
        return self._jacobians(site)[2]
