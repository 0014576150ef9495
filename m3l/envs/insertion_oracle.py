"""A scripted insertion policy that reads only the public ``info``: proof that every hole fits.

Align above the hole, then descend. It commands absolute base targets like a learned policy:
the base target is the desired peg position plus the current base-to-peg offset, rate-limited.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from m3l.envs.insertion import ACTION_RANGES

HOVER_HEIGHT = 0.035  # peg bottom above the hole floor while aligning (walls are 26 mm tall)
ALIGN_TOLERANCE = 7e-4  # m, well inside the 1.25 mm clearance
BACK_OUT_ERROR = 1.5e-3  # m: past the clearance the peg rests on the rim; inside it, keep pressing
MAX_COMMAND_STEP = 0.004  # m per step: slow enough that the grip never slips


class InsertionOracle:
    def __init__(self) -> None:
        self.command: np.ndarray | None = None

    def reset(self) -> None:
        self.command = None

    def __call__(self, info: dict[str, Any]) -> np.ndarray:
        peg, target, gripper = info["peg_pos"], info["target_pos"], info["gripper_pos"]
        error_xy = np.linalg.norm((target - peg)[:2])
        desired = target.copy()
        if error_xy > BACK_OUT_ERROR and peg[2] - target[2] < HOVER_HEIGHT - 0.01:
            desired = np.array([peg[0], peg[1], target[2] + HOVER_HEIGHT])  # back out first
        elif error_xy > ALIGN_TOLERANCE:
            desired[2] = target[2] + HOVER_HEIGHT
        else:
            desired[2] = target[2] - 0.01  # press down into the hole
        goal = desired + (gripper - np.array([0, 0, 0.3])) - peg
        if self.command is None:
            self.command = gripper - np.array([0, 0, 0.3])
        self.command = self.command + np.clip(goal - self.command, -MAX_COMMAND_STEP, MAX_COMMAND_STEP)
        lo, hi = ACTION_RANGES[:, 0], ACTION_RANGES[:, 1]
        return (2 * (self.command - lo) / (hi - lo) - 1).astype(np.float32).clip(-1, 1)
