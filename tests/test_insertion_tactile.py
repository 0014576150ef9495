"""The insertion pads' taxel maps after reset, 32x32 pads, every handle
(docs/fidelity.md#insertion).

The pads must lie flat on the handle: a flat face lights a patch over the whole overlap, a
cylinder a line along the pad, and both fingers read the same. The overlap is computed from the
scene constants, not measured, so a grasp that drifts up or down the handle fails here too.
"""

from __future__ import annotations

import numpy as np
import pytest

from m3l.envs.insertion import ACTION_RANGES, InsertionEnv, grasp_height
from m3l.envs.insertion_scene import HANDLE_HEIGHT, PAD_HEIGHT, PEG_HEIGHT, WALL_HEIGHT

PAD = 32
SEEDS = (0, 1, 2)
NORMAL = {"right": 2, "left": 5}  # obs["tactile"]: (shear x, shear y, normal) per pad, right first


def handle_overlap_fraction(handle: str) -> float:
    """Fraction of the pad's height that the handle covers, from the grasp height.

    The pad centre sits grasp_height() above the peg bottom; the handle spans
    [PEG_HEIGHT, PEG_HEIGHT + HANDLE_HEIGHT] above it (the square peg under the square handle
    also touches the pad's lowest rows; that is not counted here).
    """
    height = grasp_height(f"square/{handle}")
    pad_lo, pad_hi = height - PAD_HEIGHT / 2, height + PAD_HEIGHT / 2
    lo, hi = max(pad_lo, PEG_HEIGHT), min(pad_hi, PEG_HEIGHT + HANDLE_HEIGHT)
    return max(hi - lo, 0.0) / PAD_HEIGHT


def unsymlog(x: np.ndarray) -> np.ndarray:
    """Invert the read-out's symlog: the taxel forces in newtons."""
    return np.sign(x) * np.expm1(np.abs(x))


@pytest.fixture(scope="module")
def env():
    env = InsertionEnv(state_type="touch", pad_resolution=PAD, pegs=["square"])
    yield env
    env.close()


def reset_maps(env: InsertionEnv, handle: str, seed: int) -> np.ndarray:
    obs, _ = env.reset(seed=seed, options={"peg": f"square/{handle}"})
    return obs["tactile"]


@pytest.mark.parametrize("handle", ["square30", "round17", "round22"])
def test_overlap_is_most_of_the_pad(handle):
    """Sanity of the geometry the thresholds below are relative to (19.5-26.6 of 32 rows)."""
    assert 0.6 < handle_overlap_fraction(handle) <= 1.0


@pytest.mark.parametrize("seed", SEEDS)
def test_flat_handle_lights_the_overlapping_pad_area(env, seed):
    tactile = reset_maps(env, "square30", seed)
    overlap_taxels = handle_overlap_fraction("square30") * PAD * PAD
    for side, channel in NORMAL.items():
        lit = int(np.count_nonzero(tactile[channel]))
        print(f"square30 seed {seed} {side}: {lit} taxels lit of {overlap_taxels:.0f} overlapping")
        assert lit >= 0.6 * overlap_taxels, f"{side} pad: {lit} of {overlap_taxels:.0f} taxels lit"


@pytest.mark.parametrize("handle", ["round17", "round22"])
@pytest.mark.parametrize("seed", SEEDS)
def test_cylinder_gives_a_contact_line_along_the_pad(env, handle, seed):
    tactile = reset_maps(env, handle, seed)
    overlap_rows = handle_overlap_fraction(handle) * PAD
    for side, channel in NORMAL.items():
        rows = np.flatnonzero(np.any(tactile[channel] != 0, axis=1))
        assert rows.size, f"{side} pad does not touch {handle}"
        span = rows.max() - rows.min() + 1
        print(
            f"{handle} seed {seed} {side}: rows {rows.min()}-{rows.max()} ({span} of {overlap_rows:.1f})"
        )
        assert span >= 0.75 * overlap_rows, (
            f"{side} pad: a line over {span} rows of {overlap_rows:.1f}"
        )


@pytest.mark.parametrize("handle", ["square30", "round17", "round22"])
@pytest.mark.parametrize("seed", SEEDS)
def test_left_and_right_pads_agree(env, handle, seed):
    tactile = reset_maps(env, handle, seed)
    right, left = tactile[NORMAL["right"]], tactile[NORMAL["left"]]
    area = np.count_nonzero(right), np.count_nonzero(left)
    force = unsymlog(right).sum(), unsymlog(left).sum()
    print(f"{handle} seed {seed}: area {area}, normal force {force[0]:.3f} / {force[1]:.3f} N")
    assert min(area) > 0
    assert abs(area[0] - area[1]) <= 0.2 * max(area), f"active taxels right/left {area}"
    assert abs(force[0] - force[1]) <= 0.2 * max(force), f"normal force right/left {force}"


def command_for(peg_goal: np.ndarray, servo_offset: np.ndarray) -> np.ndarray:
    """The action putting the base target where the peg bottom should go (absolute targets)."""
    lo, hi = ACTION_RANGES[:, 0], ACTION_RANGES[:, 1]
    return 2 * (peg_goal + servo_offset - lo) / (hi - lo) - 1


def drive(env: InsertionEnv, goal: np.ndarray, servo_offset: np.ndarray, steps: int) -> dict:
    """Move the peg bottom towards ``goal`` at 2 mm per step, then hold there."""
    peg = env.peg_position
    for _ in range(steps):
        peg = peg + np.clip(goal - peg, -2e-3, 2e-3)
        obs, _, _, _, info = env.step(command_for(peg, servo_offset))
    return {"tactile": obs["tactile"], **info}


@pytest.mark.parametrize("handle", ["square30", "round17", "round22"])
def test_pressing_the_peg_on_the_wall_top_reverses_the_along_finger_shear(env, handle):
    """Hanging, the peg's weight drags each pad down its finger; pressed, the wall pushes it up.

    The along-finger shear is channel 1 (right) / 4 (left): each pad's touch site looks along
    its pad's +y, so the site's y axis is the pad's -z, world up on both fingers. Hanging, the
    force-weighted shear (the sum over taxels, in newtons) is negative on both pads. A gentle
    press must turn it positive on both pads: 8 mm off the hole (more than the 1.25 mm
    clearance) the peg lands on the wall top, and the base target 20 mm below the contact makes
    the servo (100 N/m) push 2 N down, more than the peg's weight (1.06-1.47 N), so the pads
    must hold the peg up against ~0.5-0.9 N of push; their friction (0.9 x 69-191 N a pad) keeps
    the grip. A press shallower than m g / kp (10.6-14.7 mm) only unloads the pads, without
    reversing.
    """
    _, info = env.reset(seed=0, options={"peg": f"square/{handle}"})
    # The base servo sits m g / kp below its target: command relative to the target, not the base.
    servo_offset = env.data.ctrl[:3] - info["peg_pos"]
    over_wall = info["target_pos"] + [0.008, 0.0, 0.0]
    drive(env, np.array([*over_wall[:2], info["peg_pos"][2]]), servo_offset, 90)
    hanging = drive(env, over_wall + [0, 0, WALL_HEIGHT + 0.003], servo_offset, 80)
    pressed = drive(env, over_wall + [0, 0, WALL_HEIGHT - 0.020], servo_offset, 60)
    shear = {}
    for name, state in (("hanging", hanging), ("pressed", pressed)):
        forces = unsymlog(state["tactile"])
        shear[name] = forces[1].sum(), forces[4].sum()
        normal = forces[2].sum(), forces[5].sum()
        print(
            f"{handle} {name}: peg z {state['peg_pos'][2] * 1e3:.1f} mm, along-finger shear "
            f"{shear[name][0]:+.3f} / {shear[name][1]:+.3f} N, normal {normal[0]:.2f} / {normal[1]:.2f} N"
        )
    assert pressed["peg_pos"][2] > WALL_HEIGHT - 1e-3, (
        "the wall top must stop a peg 8 mm off the hole"
    )
    for k, side in enumerate(NORMAL):
        assert shear["hanging"][k] < 0, f"{side} pad: a hanging peg must drag the pad down"
        assert shear["pressed"][k] > 0, f"{side} pad: a pressed peg must push the pad up"
