"""CameraRenderer leaves the touch_grid plugin's taxel boxes out of the scene, and nothing else."""

from __future__ import annotations

import mujoco
import numpy as np

from m3l.envs.door import DoorEnv
from m3l.envs.hand import HandRotateEnv
from m3l.envs.insertion import InsertionEnv
from m3l.envs.rendering import CameraRenderer


def _pressed_insertion() -> InsertionEnv:
    env = InsertionEnv(pad_resolution=32, pegs=["square/square30"])
    env.reset(seed=0)
    for _ in range(15):
        env.step(np.array([0.0, 0.0, -1.0]))
    return env


def _frames(model, data, camera, option, size=64):
    stock, ours = mujoco.Renderer(model, size, size), CameraRenderer(model, size, size)
    try:
        stock.update_scene(data, camera=camera, scene_option=option)
        ours.update_scene(data, camera=camera, scene_option=option)
        decor = sum(stock.scene.geoms[i].category == mujoco.mjtCatBit.mjCAT_DECOR for i in range(stock.scene.ngeom))
        return stock.render(), ours.render(), stock.scene.ngeom, ours.scene.ngeom, decor
    finally:
        stock.close()
        ours.close()


def test_insertion_frames_are_bit_identical_without_the_taxel_boxes():
    env = _pressed_insertion()
    try:
        assert env.tactile_reader.read(env.data).any(), "the pads must be in contact for this test to mean anything"
        for camera in [env.camera, -1]:  # the policy's camera, and a free camera looking at the whole scene
            stock, ours, n_stock, n_ours, decor = _frames(env.model, env.data, camera, env._scene_option)
            assert decor > 1000, "touch_grid no longer draws its taxels: CameraRenderer may be unnecessary"
            assert n_ours == n_stock - decor
            if camera == env.camera:
                np.testing.assert_array_equal(ours, stock)
            else:
                # The floor's reflection shows the pads from below, where one taxel box's corner
                # pokes out of the fingertip mesh: 1 pixel of the free camera's frame (measured).
                differs = np.any(ours != stock, axis=-1)
                assert differs.sum() <= 2, f"{differs.sum()} pixels differ on the free camera"
    finally:
        env.close()


def test_camera_renderer_keeps_model_geoms_that_the_option_shows():
    """Geom groups still decide what is drawn: hiding the peg's group changes the frame."""
    env = _pressed_insertion()
    try:
        hidden = mujoco.MjvOption()
        hidden.geomgroup[:] = 0
        _, shown, _, n_shown, _ = _frames(env.model, env.data, env.camera, env._scene_option)
        _, blank, _, n_hidden, _ = _frames(env.model, env.data, env.camera, hidden)
        assert n_hidden < n_shown
        assert (shown != blank).any()
    finally:
        env.close()


def _rollout_images(make_env, steps=5):
    env = make_env()
    try:
        obs, _ = env.reset(seed=0)
        images = [obs["image"]]
        for _ in range(steps):
            obs, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
            images.append(obs["image"])
        return np.stack(images)
    finally:
        env.close()


def test_door_observations_unchanged(monkeypatch):
    ours = _rollout_images(DoorEnv)
    monkeypatch.setattr(CameraRenderer, "update_scene", mujoco.Renderer.update_scene)
    stock = _rollout_images(DoorEnv)
    assert ours.std() > 0
    np.testing.assert_array_equal(ours, stock)


def test_hand_loses_only_the_taxel_boxes_that_poked_through_the_skin(monkeypatch):
    """The hand's 3x3 boxes are drawn at the contacts, which lie on the links' convex hulls, a
    little proud of the visual skin: with the stock renderer 10-14 pixels of a 64x64 frame (of
    4096) showed them; a camera would not. Every other pixel is unchanged."""
    ours = _rollout_images(HandRotateEnv)
    monkeypatch.setattr(CameraRenderer, "update_scene", mujoco.Renderer.update_scene)
    stock = _rollout_images(HandRotateEnv)
    changed = (ours != stock).any(-1).sum(axis=(1, 2))
    assert ours.std() > 0
    assert changed.max() <= 20, f"pixels changed per frame: {changed}"
