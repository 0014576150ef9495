"""A privileged scripted policy for ``m3l/Door-v0``: turn the handle, then pull the door open.

It reads the simulator (the latch's and the hinge's Jacobians), so it is a test oracle and a figure
generator, not a baseline. Each step it moves the hand the way the grasped point of the handle
would move if the mechanism turned at a chosen rate, plus a correction that keeps the hand on the
point it grasped at reset: first the handle (the bolt clears the frame past ~1.3 rad), then, with
the handle held down, the door.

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
        pull_after: float = 1.3,  # rad of handle turn before pulling: the bolt is clear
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
        door, m, d = env.sim_env.door, env.model, env.data
        self._latch = m.body(door.latch_body).id
        self._latch_dof = m.joint(door.joints[1]).dofadr[0]
        self._hinge_dof = m.joint(door.joints[0]).dofadr[0]
        self._grip = env.sim_env.robots[0].eef_site_id["right"]
        # The grasped point in the latch frame, so it can be followed as the mechanism moves.
        offset = d.site_xpos[self._grip] - d.xpos[self._latch]
        self._grasp_local = d.xmat[self._latch].reshape(3, 3).T @ offset

    def act(self, env: DoorEnv) -> np.ndarray:
        env = env.unwrapped
        m, d = env.model, env.data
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
