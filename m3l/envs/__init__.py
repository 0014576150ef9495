"""The three visuo-tactile tasks, registered with gymnasium on import.

``gymnasium.make("m3l/Insertion-v0", state_type="vision_and_touch", condition="test")``
"""

import os

# Headless machines (CI, cluster nodes) have no display: MuJoCo must render through EGL there.
# The one place MUJOCO_GL is set: mujoco reads it once, when it is imported (and robosuite and
# gymnasium-robotics import mujoco), so everything that renders imports m3l.envs before mujoco
# (docs/pitfalls.md#headless-rendering). A user's value, or a display, is left to MuJoCo.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

from m3l.envs.notices import silence  # noqa: E402

silence()  # before robosuite or gymnasium-robotics is imported

from gymnasium.envs.registration import register  # noqa: E402

from m3l.catalog import TASK_TABLE  # noqa: E402
from m3l.envs.wrappers import frame_stack  # noqa: E402

# The ids are the task table's (m3l.catalog.TASK_TABLE); entry points and time limits the envs'.
for _task, _entry_point, _limit in (("insertion", "m3l.envs.insertion:InsertionEnv", 300),
                                    ("door", "m3l.envs.door:DoorEnv", 300),
                                    ("hand", "m3l.envs.hand:HandRotateEnv", 100)):
    register(id=TASK_TABLE[_task].env_id, entry_point=_entry_point, max_episode_steps=_limit)

__all__ = ["frame_stack"]
