"""m3l/Door-v0 against the release's measured numbers.

See docs/fidelity.md#door-as-the-release-measures for the table of both.

The release was rebuilt and run for this project (its MuJoCo 3.1.6 and XML) on a reference run:
door at (0.07, 0) with yaw -1.696 rad, 10 zero actions, then 40 actions drawn from U(-0.3, 0.3)
with seed 0; the numbers are means over steps 10-50 per pad (right / left). Our random sequence
is not the release's (another generator), so the tolerances below are a factor or a number of
points, stated at each assertion with the release's value. The env runs at the release's 31 x 31
pad boxes, vision and touch, as a user would run it.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest
from conftest import door_floor_pixels

from m3l.envs.door import DoorEnv
from m3l.envs.tactile import TouchGridReader

REFERENCE_POSE = (0.07, 0.0, -1.696)
SIDES = ("right", "left")
# The release's reference run, means over steps 10-50: (right, left).
RELEASE = {
    "normal": (27.9, 5.5),  # N, summed raw normal channel
    "contact": (32.4, 7.6),  # N, summed normal contact force on the pad's boxes
    "active": (0.010, 0.002),  # fraction of taxels with normal > 0
    "max_normal": (7.8, 2.9),  # N, the largest taxel
    "shear": (20.4, 6.0),  # N, summed |shear x| + |shear y|
}
RELEASE_SENSED_RIGHT = 0.86  # right sensor's normal / its pad's contact force
RELEASE_LARGEST_NORMAL = 136.0  # N, one pad's summed normal, largest over random episodes
RELEASE_IMAGE = (132.0, 77.0)  # first frame, mean / std over all pixels (0-255)


class ReferenceDoor(DoorEnv):
    """The door at the reference pose, whatever the seed."""

    def _sample_door_pose(self):
        return REFERENCE_POSE


def pad_record(env: DoorEnv, raw: TouchGridReader, pads: dict) -> dict:
    """Per pad: touch read-out (raw, before symlog) and the contact forces on its boxes."""
    maps, force = raw.read(env.data), np.zeros(6)
    record = {}
    for k, side in enumerate(SIDES):
        shear_x, shear_y, normal = maps[3 * k : 3 * k + 3]
        contact, count = 0.0, 0
        for i, c in enumerate(env.data.contact):
            if (
                env.model.geom_bodyid[c.geom1] == pads[side]
                or env.model.geom_bodyid[c.geom2] == pads[side]
            ):
                mujoco.mj_contactForce(env.model, env.data, i, force)
                contact, count = contact + force[0], count + 1
        record[side] = {
            "normal": float(normal.sum()),
            "contact": contact,
            "contacts": count,
            "active": float((normal > 0).mean()),
            "max_normal": float(normal.max()),
            "shear": float(np.abs(shear_x).sum() + np.abs(shear_y).sum()),
        }
    return record


def pad_bodies(env: DoorEnv) -> dict:
    gripper = env.sim_env.robots[0].gripper["right"]
    return {side: env.model.body(gripper.pad_body(side)).id for side in SIDES}


@pytest.fixture(scope="module")
def reference_run():
    env = ReferenceDoor(state_type="vision_and_touch")
    try:
        raw = TouchGridReader(env.model, env.sim_env.tactile_sensors, apply_symlog=False)
        pads = pad_bodies(env)
        obs, info = env.reset(seed=0)
        first = {"image": obs["image"], "tactile": obs["tactile"], "info": info}
        first["pads"] = pad_record(env, raw, pads)
        actions = np.concatenate(
            [np.zeros((10, 6)), np.random.default_rng(0).uniform(-0.3, 0.3, (40, 6))]
        )
        records, handle = [], [info["handle_angle"]]
        for step, action in enumerate(actions, start=1):
            _, _, terminated, truncated, info = env.step(action.astype(np.float32))
            assert not (terminated or truncated), f"the reference run ended at step {step}"
            records.append(pad_record(env, raw, pads))
            handle.append(info["handle_angle"])
        means = {
            side: {key: np.mean([r[side][key] for r in records[9:]]) for key in records[0][side]}
            for side in SIDES
        }
        yield {"first": first, "means": means, "handle": np.array(handle), "env": env}
    finally:
        env.close()


def test_start_is_open_without_contact(reference_run):
    """Release: the first observation has the hand open around the handle, no contact, handle 0."""
    first = reference_run["first"]
    assert first["info"]["handle_angle"] == 0.0
    assert all(first["pads"][side]["contacts"] == 0 for side in SIDES)
    np.testing.assert_array_equal(first["tactile"], 0.0)


@pytest.mark.parametrize("side", SIDES)
def test_pad_forces_within_a_factor_of_the_releases(reference_run, side):
    """Contact force on the boxes and the sensed normal: within 1.5x (right) / 2x (left).

    The left pad meets the handle late and lightly, so its means hang on fewer steps and vary
    more with the action sequence: hence the wider factor. Ours measured 31.0 / 11.2 N contact and
    30.2 / 8.5 N sensed (docs/fidelity.md#door-as-the-release-measures).
    """
    k, factor = SIDES.index(side), (1.5, 2.0)[SIDES.index(side)]
    means = reference_run["means"][side]
    for key in ("contact", "normal"):
        assert RELEASE[key][k] / factor <= means[key] <= RELEASE[key][k] * factor, (key, means[key])


def test_right_sensor_reports_most_of_its_pads_contact_force(reference_run):
    """Release: 86%; tolerance +-15 points (ours: 98%). The old pad's sensor reported 29%."""
    means = reference_run["means"]["right"]
    ratio = means["normal"] / means["contact"]
    assert abs(ratio - RELEASE_SENSED_RIGHT) <= 0.15, ratio


@pytest.mark.parametrize("side", SIDES)
def test_taxel_statistics_within_a_factor_of_the_releases(reference_run, side):
    """Active fraction, largest taxel: within 2x; summed shear within 2.5x (ours: 22.3 / 10.8 N)."""
    k = SIDES.index(side)
    means = reference_run["means"][side]
    for key, factor in (("active", 2.0), ("max_normal", 2.0), ("shear", 2.5)):
        assert RELEASE[key][k] / factor <= means[key] <= RELEASE[key][k] * factor, (key, means[key])


def test_the_grip_turns_the_handle(reference_run):
    """Release: the handle reaches +0.217 rad; ours (another action sequence) 0.14. Within 2x."""
    assert 0.217 / 2 <= reference_run["handle"].max() <= 0.217 * 2


def test_first_frame_statistics_and_grey_floor(reference_run):
    """Release: mean / std 132 / 77 (4x multisampling, light grey floor); tolerance +-6 levels.

    With the textures decoded as sRGB (MuJoCo >= 3.2's default) the floor renders brown and the
    frame's mean falls to 113: the floor's pixels are checked to be grey as well.
    """
    image = reference_run["first"]["image"].astype(float)
    assert abs(image.mean() - RELEASE_IMAGE[0]) <= 6 and abs(image.std() - RELEASE_IMAGE[1]) <= 6
    env = reference_run["env"]
    env.reset(seed=0)
    floor = door_floor_pixels(env)
    colour = env._render_image()[floor].astype(float).mean(axis=0)
    assert floor.mean() > 0.2 and colour.min() > 150 and colour.max() - colour.min() < 20, colour


def test_pad_readings_stay_at_the_releases_scale():
    """Release: 136 N at most on one pad over random episodes; bound: 2x that.

    The old pads pressed into the opposite finger when the fingers closed past the handle and read
    1e4-1e5 N there. Ours over 3 episodes of U(-1, 1) actions and a hand pulled off the handle,
    fingers then fully closed: 142 N at most, every reading a contact with the handle (another
    action sequence than the release's, hence the factor).
    """
    env = DoorEnv(state_type="touch")
    raw = TouchGridReader(env.model, env.sim_env.tactile_sensors, apply_symlog=False)
    largest, rng = 0.0, np.random.default_rng(1)
    try:
        for episode in range(3):
            env.reset(seed=episode)
            for _ in range(40):
                _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 6).astype(np.float32))
                largest = max(largest, raw.read(env.data).reshape(2, 3, -1)[:, 2].sum(-1).max())
                if terminated or truncated:
                    break
        env.reset(seed=0)
        for _ in range(30):  # pull straight back off the handle, fingers closing on nothing
            env.sim_env.step(np.array([-1, 0, 1, 0, 0, 0, 1.0]))
            largest = max(largest, raw.read(env.data).reshape(2, 3, -1)[:, 2].sum(-1).max())
        assert env.sim_env.handle_distance > 0.1 and env.sim_env.grip_command == 1.0
    finally:
        env.close()
    assert 0.0 < largest < 2 * RELEASE_LARGEST_NORMAL, largest
