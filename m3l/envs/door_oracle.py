"""A privileged scripted policy for ``m3l/Door-v0``: turn the handle, then pull the door open.

It reads the simulator (the latch's and the hinge's Jacobians), so it is a test oracle and a figure
generator, not a baseline. While the gripper closes (the first 4 steps of an episode) it slides
the hand so that the handle's centre comes between the fingertips (the release's arm pose leaves
it ~1 cm off, at the palm end of the pads). Then each step it moves the hand the way the grasped
point of the handle would move if the mechanism turned at a chosen rate, plus a correction that
keeps the hand on that point: first the handle, then, from 1 rad of handle turn on, the door as
well (the bolt clears the frame at ~1.3 rad; pulling earlier drags it clear as the handle turns).

Only the hand's position is commanded. The pinch lets the handle pivot between the pads; turning
the wrist with the handle as well made the grasp slip in our trials.
"""

from __future__ import annotations

import mujoco
import numpy as np

from m3l.envs.door import OSC_POS_SCALE, DoorEnv


class DoorOracle:
    """Call ``reset(env)`` after every ``env.reset`` and ``act(env)`` before every step."""

    def __init__(
        self,
        handle_target: float = 1.5,  # rad, the latch's range ends at 1.57
        turn_rate: float = 0.2,  # rad per step asked of the handle (the arm achieves less)
        pull_after: float = 1.0,  # rad of handle turn before pulling (the bolt clears at ~1.3)
        pull_rate: float = 0.1,  # rad per step asked of the door
        hold_gain: float = 0.5,  # fraction of the drift off the grasped point corrected per step
    ):
        self.handle_target = handle_target
        self.turn_rate = turn_rate
        self.pull_after = pull_after
        self.pull_rate = pull_rate
        self.hold_gain = hold_gain

    def reset(self, env: DoorEnv) -> None:
        env = env.unwrapped
        door, m = env.sim_env.door, env.model
        self._latch = m.body(door.latch_body).id
        self._latch_dof = m.joint(door.joints[1]).dofadr[0]
        self._hinge_dof = m.joint(door.joints[0]).dofadr[0]
        self._grip = env.sim_env.robots[0].eef_site_id["right"]
        self._grasp_local: np.ndarray | None = None

    def act(self, env: DoorEnv) -> np.ndarray:
        env = env.unwrapped
        m, d = env.model, env.data
        if env.sim_env.grip_command < 1.0:
            return self._centre(env)
        if self._grasp_local is None:
            # The grasped point in the latch frame, so it can be followed as the mechanism moves.
            offset = d.site_xpos[self._grip] - d.xpos[self._latch]
            self._grasp_local = d.xmat[self._latch].reshape(3, 3).T @ offset
        target = d.xpos[self._latch] + d.xmat[self._latch].reshape(3, 3) @ self._grasp_local
        jacp = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jacp, None, target, self._latch)

        handle = env.sim_env.handle_angle
        rates = np.zeros(m.nv)
        rates[self._latch_dof] = np.clip(self.handle_target - handle, 0.0, self.turn_rate)
        rates[self._hinge_dof] = self.pull_rate if handle > self.pull_after else 0.0
        move = jacp @ rates + self.hold_gain * (target - d.site_xpos[self._grip])
        action = np.zeros(6, np.float32)
        action[:3] = np.clip(move / OSC_POS_SCALE, -1.0, 1.0)
        return action

    def _centre(self, env: DoorEnv) -> np.ndarray:
        """Move the hand until the handle's centre lies midway between the fingertips."""
        m, d = env.model, env.data
        prefix = env.sim_env.robots[0].gripper["right"].naming_prefix
        tips = [m.geom(f"{prefix}{side}_fingertip_collision").id for side in ("right", "left")]
        right, left = d.geom_xpos[tips]
        across = (right - left) / np.linalg.norm(right - left)
        along = d.geom_xmat[tips[0]].reshape(3, 3)[:, 2]  # the finger's direction
        offset = (
            d.geom_xpos[m.geom(env.sim_env.door.naming_prefix + "handle").id] - (right + left) / 2
        )
        action = np.zeros(6, np.float32)
        move = (across @ offset) * across + (along @ offset) * along
        action[:3] = np.clip(move / OSC_POS_SCALE, -1.0, 1.0)
        return action
