"""The door's ``meshes="low_poly"`` picture: cheaper, close to the release's, physics untouched.

8 x 8 pads, as tests/test_door.py, so the two envs build in seconds.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import pytest

import m3l.envs  # noqa: F401  (registers the tasks)
from m3l.envs.door import DoorEnv
from m3l.envs.door_meshes import MESHES, cluster, scene_mesh_faces, visual_mesh_geoms

RES = 8
STEPS = 12


@pytest.fixture(scope="module")
def pair():
    release = DoorEnv(state_type="vision_and_touch", pad_resolution=RES)
    low = DoorEnv(state_type="vision_and_touch", pad_resolution=RES, meshes="low_poly")
    yield release, low
    release.close()
    low.close()


@pytest.fixture(scope="module")
def rollout(pair):
    """Both envs under the same actions from the same seed: observations and states per step."""
    release, low = pair
    actions = np.random.default_rng(3).uniform(-0.5, 0.5, (STEPS, 6)).astype(np.float32)
    steps = [(release.reset(seed=5)[0], low.reset(seed=5)[0], release.data.qpos.copy(),
              low.data.qpos.copy())]  # fmt: skip
    for action in actions:
        a, b = release.step(action)[0], low.step(action)[0]
        steps.append((a, b, release.data.qpos.copy(), low.data.qpos.copy()))
    return steps


def test_physics_model_is_the_releases(pair):
    release, low = pair
    a, b = release.model, low.model
    assert a.ngeom == b.ngeom and a.nbody == b.nbody
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "dof_damping",
                  "geom_contype", "geom_conaffinity", "geom_type", "geom_bodyid"):  # fmt: skip
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    colliding = (a.geom_contype | a.geom_conaffinity) > 0
    for field in ("geom_size", "geom_pos", "geom_quat", "geom_friction", "geom_dataid",
                  "geom_rbound"):  # fmt: skip
        assert np.array_equal(getattr(a, field)[colliding], getattr(b, field)[colliding]), field
    # the visual geoms the option changed draw new meshes; the release's model has none of them
    changed = [g for g in visual_mesh_geoms(b) if b.geom_dataid[g] >= a.nmesh]
    assert len(changed) > 50
    assert not any(a.mesh(i).name.endswith("_lowpoly") for i in range(a.nmesh))


def test_trajectory_and_touch_are_bit_identical(rollout):
    for a, b, qa, qb in rollout:
        assert np.array_equal(qa, qb)
        assert np.array_equal(a["tactile"], b["tactile"])
    assert np.abs(rollout[-1][2] - rollout[0][2]).max() > 1e-3  # the arm did move


def test_low_poly_frame_is_valid_close_and_cheaper(pair, rollout):
    for a, b, _, _ in rollout:
        assert b["image"].shape == (64, 64, 3) and b["image"].dtype == np.uint8
        assert b["image"].std() > 20  # a scene, not a blank buffer
        diff = np.abs(a["image"].astype(int) - b["image"].astype(int))
        assert 0 < diff.mean() < 8  # another picture, of the same scene
    faces = [scene_mesh_faces(env._renderer.scene, env.model) for env in pair]
    assert faces[0] > 150_000 and faces[1] < faces[0] / 10, faces


def test_release_frame_draws_the_release_meshes(pair):
    release, _ = pair
    drawn = release._renderer.scene
    faces = scene_mesh_faces(drawn, release.model)
    visual = sum(int(release.model.mesh_facenum[release.model.geom_dataid[g]])
                 for g in visual_mesh_geoms(release.model))  # fmt: skip
    assert faces > 0.8 * visual  # the camera sees most of the arm and the pedestal


def test_cluster_keeps_the_shape_within_a_cell():
    # a 10 cm cube, each face a 20 x 20 grid of quads: 2400 vertices, 4800 triangles
    grid = np.linspace(-0.05, 0.05, 21)
    u, v = (x.ravel() for x in np.meshgrid(grid, grid))
    points, faces = [], []
    quads = [(i * 21 + j, i * 21 + j + 1, (i + 1) * 21 + j + 1, (i + 1) * 21 + j)
             for i in range(20) for j in range(20)]  # fmt: skip
    for axis in range(3):
        for side in (-0.05, 0.05):
            face = np.insert(np.stack([u, v], 1), axis, side, axis=1)
            base = sum(len(p) for p in points)
            points.append(face)
            faces += [(base + a, base + b, base + c) for a, b, c, d in quads]
            faces += [(base + a, base + c, base + d) for a, b, c, d in quads]
    vertices, faces = np.concatenate(points), np.array(faces)
    small, tri = cluster(vertices, faces, cell=0.02)
    assert len(tri) < len(faces) / 10 and tri.max() < len(small)
    assert np.abs(small).max() <= 0.05 + 1e-12 and np.abs(small).max() > 0.05 - 0.02
    # a cell finer than the vertex spacing changes nothing but the vertex order
    same, same_tri = cluster(vertices + 0.0025, faces, cell=0.001)
    assert len(same_tri) == len(faces) and len(same) == len(np.unique(vertices, axis=0))


def test_option_through_the_registry_and_bad_value():
    env = gym.make("m3l/Door-v0", state_type="touch", pad_resolution=RES, meshes="low_poly")
    assert env.unwrapped.meshes == "low_poly"
    env.close()
    with pytest.raises(ValueError, match="meshes") as err:
        DoorEnv(state_type="touch", pad_resolution=RES, meshes="hulls")
    assert str(list(MESHES)) in str(err.value)
