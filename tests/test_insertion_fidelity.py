"""Insertion measured against the authors' release at one reference state (docs/fidelity.md#insertion).

The reference state: the square peg with a handle, the hole at (0.03, 0.02), the gripper's start at
(-0.05, 0.04), 32x32 pads, right after reset. The release's numbers below were measured by running
its own env (its XML, MuJoCo 3.1.6) at that state after its scripted grasp; each tolerance says
where ours stands and why it is as wide as it is.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from m3l.envs.insertion import InsertionEnv, grasp_height
from m3l.envs.insertion_scene import FINGERS

PLACEMENT = {"hole": (0.03, 0.02), "start": (-0.05, 0.04)}
HANDLES = ("square30", "round17", "round22")
# Release, per handle: normal force on each pad (N), the finger actuator's force, and the pads'
# centre above the peg's bottom after its scripted grasp (m).
RELEASE_PAD_FORCE = {"square30": 73.0, "round17": 106.0, "round22": 186.0}
RELEASE_ACTUATOR_FORCE = {"square30": 8.1, "round17": 11.8, "round22": 20.5}
RELEASE_GRASP_HEIGHT = {"square30": 0.0463, "round17": 0.0483, "round22": 0.0531}
FORCE_TOLERANCE = 0.20  # the bound; ours: -6% / -2% / +3%
# Release, square handle, right pad, raw touch_grid normal channel (N per taxel).
RELEASE_RAW_MEAN, RELEASE_RAW_MAX, RELEASE_ACTIVE = 0.0706, 0.300, 0.780
RELEASE_PEG_MASS = 0.108  # kg, square peg + square handle
# Release image at that state, one 64x64 frame, 0-255.
RELEASE_IMAGE_MEAN, RELEASE_IMAGE_STD = 119.0, 56.0
IMAGE_TOLERANCE = 0.05  # ours: -2.3% / -2.5% (116.3 / 54.6)
# Colours the release's camera-0 frame shows at every state (read off one of its frames, an
# episode's step 20): the floor's two checker tiles where both lights reach them, and the floor
# in the shadow of both lights.
RELEASE_FLOOR_TONES = {"bright tile": (104, 155, 207), "dark tile": (41, 84, 125), "shadow": (36, 54, 72)}


@pytest.fixture(scope="module")
def env():
    env = InsertionEnv(state_type="vision_and_touch", pad_resolution=32, pegs=["square"])
    yield env
    env.close()


def reference_reset(env: InsertionEnv, handle: str) -> dict:
    obs, _ = env.reset(seed=0, options={"peg": f"square/{handle}", **PLACEMENT})
    return obs


def contact_normal_force(env: InsertionEnv, body: int) -> float:
    """Summed normal force of every contact of ``body`` (N), from MuJoCo's contact solver."""
    total, wrench = 0.0, np.zeros(6)
    for i in range(env.data.ncon):
        contact = env.data.contact[i]
        if body in (env.model.geom_bodyid[contact.geom1], env.model.geom_bodyid[contact.geom2]):
            mujoco.mj_contactForce(env.model, env.data, i, wrench)
            total += wrench[0]
    return total


def raw_normal(env: InsertionEnv, side: str) -> np.ndarray:
    """The raw (not symlogged) normal channel of one pad's touch_grid, N per taxel."""
    normal_rows = {"right": 2, "left": 5}  # the reader's (shear x, shear y, normal) per pad
    return env.data.sensordata[env.tactile_reader.index[normal_rows[side]]]


@pytest.mark.parametrize("handle", HANDLES)
def test_pad_force_is_the_releases(env, handle):
    """The release's finger drive on our gripper gives the release's grip on every handle."""
    reference_reset(env, handle)
    actuator = float(env.data.actuator("act_fingers").force[0])
    forces = [contact_normal_force(env, body) for body in env.ids.pad_bodies]
    print(f"{handle}: actuator {actuator:.2f} (release {RELEASE_ACTUATOR_FORCE[handle]}), "
          f"pads {forces[0]:.1f} / {forces[1]:.1f} N (release {RELEASE_PAD_FORCE[handle]})")
    assert actuator == pytest.approx(RELEASE_ACTUATOR_FORCE[handle], rel=FORCE_TOLERANCE)
    for side, force in zip(FINGERS, forces):
        assert force == pytest.approx(RELEASE_PAD_FORCE[handle], rel=FORCE_TOLERANCE), side
        # touch_grid sums the contact forces into its bins, so nothing falls outside its view.
        assert raw_normal(env, side).sum() == pytest.approx(force, rel=0.02), side


@pytest.mark.parametrize("handle", HANDLES)
def test_grasp_height_is_the_releases(env, handle):
    reference_reset(env, handle)
    pads = np.mean([env.data.xpos[b] for b in env.ids.pad_bodies], axis=0)
    height = pads[2] - env.peg_position[2]
    assert grasp_height(f"square/{handle}") == RELEASE_GRASP_HEIGHT[handle]
    # The grip settles within 0.2 mm of where the grasp placed it (the release's numbers are mm).
    assert height == pytest.approx(RELEASE_GRASP_HEIGHT[handle], abs=2e-4)


def test_taxels_and_mass_at_the_reference_state(env):
    """Raw normal per taxel and the active fraction on the square handle, both pads.

    Mean: ours -5% (0.0673), the same total force over the same taxels. Peak and active
    fraction differ by design: our pads lie flat on the handle (the linkage is closed rigidly,
    docs/fidelity.md#insertion), so the load spreads over the whole 32.5 mm of pad that the peg and
    handle cover (87% of the taxels, peak 0.15 N); the release's pads press less of their face
    harder (78%, peak 0.30 N). The bounds hold ours to that picture: peak 0.4-1.5x the
    release's, active within 0.1 of it.
    """
    reference_reset(env, "square30")
    assert env.model.body_mass[env.ids.peg_body] == pytest.approx(RELEASE_PEG_MASS, rel=0.01)
    for side in FINGERS:
        raw = raw_normal(env, side)
        active = float(np.mean(raw > 0))
        print(f"{side}: raw mean {raw.mean():.4f} max {raw.max():.3f} active {active:.3f}")
        assert raw.mean() == pytest.approx(RELEASE_RAW_MEAN, rel=0.20), side
        assert 0.4 * RELEASE_RAW_MAX <= raw.max() <= 1.5 * RELEASE_RAW_MAX, side
        assert active == pytest.approx(RELEASE_ACTIVE, abs=0.10), side


def test_image_statistics_at_the_reference_state(env):
    """The release's camera 0 and scene: mean and spread of one frame within 5% of the release's.

    Both of the release's lights cast shadows (MJCF's default); when our fill light did not, its
    light was clipped together with the headlight's, and the frame had mean 99 / std 48
    (docs/pitfalls.md#light-passes).
    """
    image = reference_reset(env, "square30")["image"].astype(float)
    print(f"image mean {image.mean():.1f} std {image.std():.1f}")
    assert image.mean() == pytest.approx(RELEASE_IMAGE_MEAN, rel=IMAGE_TOLERANCE)
    assert image.std() == pytest.approx(RELEASE_IMAGE_STD, rel=IMAGE_TOLERANCE)


def test_floor_tones_are_the_releases(env):
    """The lit checker tiles and the doubly shadowed floor have the release's colours, to 3 levels.

    With the fill light in the headlight's pass, no pixel had the lit bright tile's colour (they
    were 1.22x darker) and the two shadows never overlapped.
    """
    pixels = reference_reset(env, "square30")["image"].reshape(-1, 3).astype(int)
    for tone, rgb in RELEASE_FLOOR_TONES.items():
        matches = int(np.sum(np.abs(pixels - rgb).max(axis=1) <= 3))
        print(f"{tone} {rgb}: {matches} pixels")
        assert matches >= 50, f"the release's {tone} colour {rgb} is missing from the frame"


def test_peg_colour_is_the_releases(env):
    """The peg and handle are the release's yellow, red = green and blue 1/8 of them (rgba 0.8,
    0.8, 0.1): in the release's frames every yellow pixel has red = green; ours had 0.95 / 0.75."""
    pixels = reference_reset(env, "square30")["image"].reshape(-1, 3).astype(int)
    yellow = pixels[pixels[:, 0] > pixels[:, 2] + 60]
    assert len(yellow) > 60, "the peg and its handle must show in camera 0's frame"
    assert np.median(np.abs(yellow[:, 0] - yellow[:, 1])) <= 1
    assert np.median(yellow[:, 2] / yellow[:, 0]) == pytest.approx(0.125, abs=0.01)


def test_fast_look_is_the_same_picture_without_the_costly_passes():
    """``look="fast"``: same camera and scene, no shadow, reflection or multisampling."""
    frames = {}
    for look in ("release", "fast"):
        env = InsertionEnv(state_type="vision", pad_resolution=4, pegs=["square"], look=look)
        frames[look] = reference_reset(env, "square30")["image"].astype(int)
        env.close()
    # Peg and handle: yellow by hue, not brightness (the fast frame is darker everywhere). The
    # masks agree to IoU 0.79; the rest is the peg's own shading, which the shadow pass changes.
    yellow = {look: f[..., 0] > 2 * f[..., 2] + 20 for look, f in frames.items()}
    overlap = np.sum(yellow["release"] & yellow["fast"]) / np.sum(yellow["release"] | yellow["fast"])
    assert yellow["release"].sum() > 60, "the peg and its handle must show in camera 0's frame"
    assert overlap > 0.75, f"the peg sits elsewhere in the fast frame (IoU {overlap:.2f})"
    # MuJoCo lights the scene brighter in its shadow passes than without them (mean 118 vs 71)
    assert frames["fast"].mean() < frames["release"].mean() - 10, "the fast look has no shadow pass"
    with pytest.raises(ValueError, match=r"look='pretty' is not valid; choose one of \['release', 'coarse_shadows', 'fast'\]"):
        InsertionEnv(state_type="vision", pad_resolution=4, look="pretty")


def test_coarse_shadows_move_only_shadow_edges():
    """``look="coarse_shadows"``: the release's passes with 1024 shadow maps for MuJoCo's 4096
    (docs/fidelity.md#rendering: 99.5% of the pixels identical over 30 random steps, 3.6x cheaper
    frames). At the reference state nearly every pixel must be the release look's own."""
    frames, sizes = {}, {}
    for look in ("release", "coarse_shadows"):
        env = InsertionEnv(state_type="vision", pad_resolution=4, pegs=["square"], look=look)
        frames[look] = reference_reset(env, "square30")["image"].astype(int)
        sizes[look] = env.model.vis.quality.shadowsize
        env.close()
    assert sizes == {"release": 4096, "coarse_shadows": 1024}
    diff = np.abs(frames["coarse_shadows"] - frames["release"]).max(axis=-1)
    assert (diff == 0).mean() > 0.98, f"{100 * (diff > 0).mean():.1f}% of the pixels changed"
    assert diff.mean() < 1.0


def test_other_cameras_stay_available_by_name(env):
    reference_reset(env, "square30")
    assert env.camera == "close_oblique"
    for camera in ("oblique", "overview"):
        assert env.render_image(64, camera=camera).std() > 5, camera
    with pytest.raises(ValueError, match="camera='top' is not valid"):
        InsertionEnv(state_type="vision", pad_resolution=4, camera="top")
