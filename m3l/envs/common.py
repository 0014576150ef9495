"""Pieces every m3l task shares: argument checking and the observation-space contract.

All three tasks expose the same observation dict so that the learner never special-cases a task:
``image`` uint8 (64, 64, 3) and ``tactile`` float32 (C, 32, 32), the keys selected by ``state_type``.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
from gymnasium import spaces

from m3l.catalog import IMAGE_SIZE, STATE_TYPES, TACTILE_SIZE


def check_choice(name: str, value: Any, allowed: Iterable[Any]) -> Any:
    """Reject a value outside ``allowed`` with a message that names the argument and the fix."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise ValueError(f"{name}={value!r} is not valid; choose one of {list(allowed)}")
    return value


def uses_vision(state_type: str) -> bool:
    return state_type in ("vision", "vision_and_touch")


def uses_touch(state_type: str) -> bool:
    return state_type in ("touch", "vision_and_touch")


def observation_space(state_type: str, tactile_channels: int) -> spaces.Dict:
    """The Dict space of one (unstacked) observation for ``state_type``.

    Tactile values are symlog-compressed forces: unbounded in principle, so the Box is infinite.
    """
    check_choice("state_type", state_type, STATE_TYPES)
    keys: dict[str, spaces.Space] = {}
    if uses_vision(state_type):
        keys["image"] = spaces.Box(0, 255, (IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8)
    if uses_touch(state_type):
        keys["tactile"] = spaces.Box(
            -np.inf, np.inf, (tactile_channels, TACTILE_SIZE, TACTILE_SIZE), np.float32
        )
    return spaces.Dict(keys)
