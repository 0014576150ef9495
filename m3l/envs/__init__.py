"""The three visuo-tactile tasks, registered with gymnasium on import.

``gymnasium.make("m3l/Insertion-v0", state_type="vision_and_touch", condition="test")``
"""

from gymnasium.envs.registration import register

from m3l.envs.wrappers import frame_stack

register(id="m3l/Insertion-v0", entry_point="m3l.envs.insertion:InsertionEnv", max_episode_steps=300)
register(id="m3l/Door-v0", entry_point="m3l.envs.door:DoorEnv", max_episode_steps=300)
register(id="m3l/HandRotate-v0", entry_point="m3l.envs.hand:HandRotateEnv", max_episode_steps=100)

TASKS = {"insertion": "m3l/Insertion-v0", "door": "m3l/Door-v0", "hand": "m3l/HandRotate-v0"}

__all__ = ["TASKS", "frame_stack"]
