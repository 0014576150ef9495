"""The insertion env: API contract, physics, tactile signal, solvability, and a physics golden."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from shapely.geometry import Polygon, box

import m3l.envs  # noqa: F401  (registers the tasks)
from m3l.envs import frame_stack
from m3l.envs.insertion import ALL_PEGS, CONDITION_PEGS, InsertionEnv
from m3l.envs.insertion_oracle import InsertionOracle
from m3l.envs.shapes import (
    PEG_SECTIONS,
    covers_without_overlap,
    hole_wall_pieces,
    min_clearance,
    peg_pieces,
)

PAD = 8  # CI pads; the sensors still output 32x32


@pytest.fixture(scope="module")
def touch_env():
    env = InsertionEnv(state_type="touch", pad_resolution=PAD)
    yield env
    env.close()


def run_oracle(env: InsertionEnv, peg: str, seed: int) -> tuple[bool, dict]:
    _, info = env.reset(seed=seed, options={"peg": peg})
    oracle = InsertionOracle()
    for _ in range(300):
        _, _, terminated, truncated, info = env.step(oracle(info))
        if terminated or truncated:
            break
    return terminated, info


@pytest.mark.parametrize("state_type", ["vision", "touch", "vision_and_touch"])
def test_env_checker_and_spaces(state_type):
    env = gym.make("m3l/Insertion-v0", state_type=state_type, pad_resolution=PAD)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=1)
    expected = {"vision": {"image"}, "touch": {"tactile"}, "vision_and_touch": {"image", "tactile"}}
    assert set(obs) == expected[state_type]
    if "image" in obs:
        assert obs["image"].dtype == np.uint8 and obs["image"].shape == (64, 64, 3)
        assert obs["image"].std() > 5, "the camera sees a blank frame"
    if "tactile" in obs:
        assert obs["tactile"].dtype == np.float32 and obs["tactile"].shape == (6, 32, 32)
    assert env.action_space.shape == (3,)
    assert env.spec.max_episode_steps == 300
    assert {"is_success", "peg_pos", "target_pos"} <= set(info)
    env.close()


def test_touch_only_never_creates_a_gl_context(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("touch-only env built a renderer")

    monkeypatch.setattr(mujoco, "Renderer", refuse)
    env = InsertionEnv(state_type="touch", pad_resolution=PAD)
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())


def test_same_seed_and_actions_give_identical_rollouts():
    def rollout():
        env = InsertionEnv(state_type="vision_and_touch", pad_resolution=PAD)
        obs, _ = env.reset(seed=7)
        actions = np.random.default_rng(0).uniform(-1, 1, (25, 3))
        frames, rewards = [obs], []
        for a in actions:
            obs, r, *_ = env.step(a)
            frames.append(obs)
            rewards.append(r)
        env.close()
        return frames, rewards

    (f1, r1), (f2, r2) = rollout(), rollout()
    assert r1 == r2
    for a, b in zip(f1, f2):
        np.testing.assert_array_equal(a["image"], b["image"])
        np.testing.assert_array_equal(a["tactile"], b["tactile"])


def test_different_seeds_randomise_peg_hole_and_start(touch_env):
    infos = [touch_env.reset(seed=s)[1] for s in range(6)]
    assert len({i["peg"] for i in infos}) > 1
    assert len({tuple(i["target_pos"]) for i in infos}) == 6
    starts = np.array([i["gripper_pos"][:2] for i in infos])
    assert np.all(np.abs(starts) <= 0.1 + 1e-3) and np.ptp(starts, axis=0).min() > 0.01
    for i in infos:
        assert np.all((0 <= i["target_pos"][:2]) & (i["target_pos"][:2] < 0.05))


def test_peg_is_grasped_and_does_not_slip(touch_env):
    obs, info = touch_env.reset(seed=2, options={"peg": "horizontal/round22"})
    assert obs["tactile"][2].sum() > 0 and obs["tactile"][5].sum() > 0, "both pads must touch the handle"
    assert (obs["tactile"][2] >= 0).all(), "pressure is non-negative on every taxel"
    offset = info["peg_pos"] - info["gripper_pos"]
    hold = (2 * (info["gripper_pos"] - [0, 0, 0.3] - [-0.2, -0.2, -0.12]) / [0.4, 0.4, 0.42] - 1)
    for _ in range(30):
        obs, _, _, _, info = touch_env.step(hold)
    drift = np.abs(info["peg_pos"] - info["gripper_pos"] - offset).max()
    assert drift < 5e-4, f"peg slipped {drift * 1e3:.2f} mm in the grip while holding still"
    assert info["peg_pos"][2] > 0.05, "peg fell"


def test_tactile_changes_when_the_peg_presses_on_the_rim(touch_env):
    _, info = touch_env.reset(seed=4, options={"peg": "square/square30"})
    hanging = touch_env.step(np.zeros(3))[0]["tactile"].copy()
    # Put the peg 8 mm off the hole and push down: it lands on the wall top.
    target = info["target_pos"] + [0.008, 0.0, 0.0]
    offset = info["gripper_pos"] - [0, 0, 0.3] - info["peg_pos"]
    command = target + offset + [0, 0, 0.04]
    for z in np.linspace(0.04, -0.02, 40):
        goal = target + offset + [0, 0, z]
        obs, _, _, _, info = touch_env.step(2 * (goal - [-0.2, -0.2, -0.12]) / [0.4, 0.4, 0.42] - 1)
    for _ in range(20):
        obs, _, _, _, info = touch_env.step(2 * (goal - [-0.2, -0.2, -0.12]) / [0.4, 0.4, 0.42] - 1)
    assert info["peg_pos"][2] > 0.02, "the walls must stop a misaligned peg"
    pressed = obs["tactile"]
    assert np.abs(pressed - hanging).sum() > 0.1 * np.abs(hanging).sum()
    # Pushing the peg up into the pads shears them along the finger: the shear map changes.
    assert not np.allclose(pressed[:2], hanging[:2], atol=1e-3)
    del command


@pytest.mark.parametrize("peg", CONDITION_PEGS["train"] + ("rectangle", "v_shape"))
def test_oracle_inserts_every_peg(touch_env, peg):
    pegs = [peg] if "/" in peg else [f"{peg}/{h}" for h in ("round17", "square30", "round22")]
    results = [run_oracle(touch_env, p, seed)[0] for seed, p in enumerate(pegs * (2 if "/" not in peg else 1))]
    assert np.mean(results) >= 0.9, f"{peg}: {results}"


def test_success_reward_and_termination(touch_env):
    terminated, info = run_oracle(touch_env, "rhombus/round17", seed=11)
    assert terminated and info["is_success"]
    assert np.linalg.norm(info["peg_pos"] - info["target_pos"]) < 4e-3
    touch_env.reset(seed=0)
    _, reward, terminated, truncated, _ = touch_env.step(np.zeros(3))
    distance = np.linalg.norm(touch_env.peg_position - touch_env.target)
    assert reward == pytest.approx(-np.log(100 * distance + 1)) and not terminated and not truncated


def test_time_limit_truncates_at_300():
    env = gym.make("m3l/Insertion-v0", state_type="touch", pad_resolution=4)
    env.reset(seed=0)
    for t in range(300):
        _, _, terminated, truncated, _ = env.step(np.array([0.0, 0.0, 1.0]))
        assert not terminated
    assert truncated


def test_conditions_and_peg_override():
    assert len(CONDITION_PEGS["train"]) == 18
    assert {p.split("/")[0] for p in CONDITION_PEGS["test"]} == {"rectangle", "v_shape"}
    assert not set(CONDITION_PEGS["train"]) & set(CONDITION_PEGS["test"])
    env = InsertionEnv(state_type="touch", condition="test", pad_resolution=4)
    assert {env.reset(seed=s)[1]["peg"].split("/")[0] for s in range(8)} <= {"rectangle", "v_shape"}
    env = InsertionEnv(state_type="touch", pegs=["v_shape/round22"], pad_resolution=4)
    assert env.reset(seed=0)[1]["peg"] == "v_shape/round22"
    assert len(InsertionEnv(state_type="touch", pegs=["triangle"], pad_resolution=4).pegs) == 3


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"state_type": "sound"}, "state_type='sound' is not valid; choose one of ['vision', 'touch', 'vision_and_touch']"),
        ({"condition": "val"}, "condition='val' is not valid; choose one of ['train', 'test']"),
        ({"pad_resolution": 7}, "pad_resolution=7 is not valid; choose one of [4, 8, 16, 32]"),
        ({"pegs": ["star"]}, "pegs entry='star' is not valid"),
        ({"pegs": ["square/round99"]}, "pegs entry='square/round99' is not valid"),
        ({"pegs": []}, "pegs must name at least one peg"),
    ],
)
def test_bad_arguments_name_the_allowed_values(kwargs, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        InsertionEnv(**{"state_type": "touch", **kwargs})


def test_frame_stack_keeps_oldest_first():
    env = frame_stack(InsertionEnv(state_type="vision_and_touch", pad_resolution=4), 4)
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (4, 64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["tactile"].shape == (4, 6, 32, 32)
    assert all(np.array_equal(obs["image"][0], obs["image"][k]) for k in range(4)), "reset pads with copies"
    new, *_ = env.step(np.array([1.0, 1.0, 1.0]))
    np.testing.assert_array_equal(new["image"][2], obs["image"][3])
    assert env.observation_space["image"].shape == (4, 64, 64, 3)
    with pytest.raises(ValueError, match="positive integer"):
        frame_stack(env, 0)


@pytest.mark.parametrize("section", list(PEG_SECTIONS))
def test_procedural_holes_fit_their_pegs(section):
    assert min_clearance(section) == pytest.approx(1.25, abs=1e-6)
    peg = Polygon(PEG_SECTIONS[section])
    assert covers_without_overlap(peg_pieces(section), peg)
    walls = hole_wall_pieces(section)
    slab = box(*Polygon(np.vstack(walls)).bounds).difference(peg.buffer(1.25, join_style="mitre", mitre_limit=20))
    assert covers_without_overlap(walls, slab)
    for piece in peg_pieces(section) + walls:
        poly = Polygon(piece)
        assert poly.convex_hull.area == pytest.approx(poly.area), "every collision piece is convex"


def test_v_shape_is_decomposed_so_its_notch_is_empty():
    from scipy.spatial import Delaunay

    assert len(peg_pieces("v_shape")) >= 2
    env = InsertionEnv(state_type="touch", pegs=["v_shape/round17"], pad_resolution=4)
    env.reset(seed=0)
    m, d = env.model, env.data

    def inside_piece(point: np.ndarray, geom: int) -> bool:
        mesh = m.geom_dataid[geom]
        verts = m.mesh_vert[m.mesh_vertadr[mesh] : m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
        local = d.geom_xmat[geom].reshape(3, 3).T @ (point - d.geom_xpos[geom])
        return bool(Delaunay(verts).find_simplex(local) >= 0)

    arm = env.peg_position + d.xmat[env.ids.peg_body].reshape(3, 3) @ [-0.012, 0.012, 0.015]
    notch = env.peg_position + d.xmat[env.ids.peg_body].reshape(3, 3) @ [0.0, 0.012, 0.015]
    pieces = env.ids.peg_geoms["v_shape"]
    assert any(inside_piece(arm, g) for g in pieces), "a point in the left arm is solid"
    assert not any(inside_piece(notch, g) for g in pieces), "a convexified V would fill its notch"


def test_golden_physics_after_reset():
    """Fails loudly when MuJoCo, the collision flags or the scene change the contact physics."""
    env = InsertionEnv(state_type="touch", pad_resolution=PAD, pegs=["square/round17"])
    obs, info = env.reset(seed=0)
    for _ in range(10):
        obs, _, _, _, info = env.step(np.zeros(3))
    assert env.data.ncon == GOLDEN["ncon"]
    assert float(obs["tactile"].sum()) == pytest.approx(GOLDEN["tactile_sum"], rel=1e-3)
    np.testing.assert_allclose(info["peg_pos"], GOLDEN["peg_pos"], atol=1e-5)


# Measured with mujoco 3.3.7, native CCD off, 8x8 pads: update only for an intended physics change.
# Changed deliberately (docs/fidelity.md#insertion): the finger linkage equalities became
# near-rigid (solimp 0.9999), so the pads no longer splay by 0.5-1.5 mrad and lie flat on the
# handle: more pad cells touch (ncon 22 -> 28) and the grip's pressure spreads (tactile sum
# 8.06 -> 8.64).
# Changed deliberately again (docs/pitfalls.md#stale-collision-tree): the peg's geoms moved to a
# jointless child body, so its collision tree is no longer stale after the inertia of the
# selected peg is set (contacts with the pads, walls and floor were being dropped): tactile sum
# 8.64 -> 8.68, the peg hangs 0.17 mm lower and 0.7 mm further along x after 10 steps.
# Changed deliberately a third time (docs/fidelity.md#insertion): the release's finger drive (104 N a
# pad on this handle instead of 5.4 N), its peg mass (x2) and its grasp height (48.3 mm instead of
# 49.7 mm): the pads press deeper, so ncon 28 -> 56 and the symlog sum 8.68 -> 79.4; the heavier
# peg hangs 4.7 mm lower on the base servo.
GOLDEN = {"ncon": 56, "tactile_sum": 79.377411, "peg_pos": [-0.07815357, -0.08212062, 0.11109892]}


def test_every_peg_name_resolves():
    assert len(ALL_PEGS) == 24


def test_oracle_at_the_default_32x32_pads():
    env = InsertionEnv(state_type="touch", pad_resolution=32)
    for seed, peg in enumerate(["trapezoidal/round22", "rectangle/square30", "v_shape/round17"]):
        success, info = run_oracle(env, peg, seed)
        assert success, f"{peg} at 32x32 pads: {info['peg_pos'] - info['target_pos']}"


def test_reset_starts_at_rest(touch_env):
    """The cached grasp is an equilibrium: nothing sinks or slides during the first steps."""
    _, info = touch_env.reset(seed=9, options={"peg": "horizontal/round22"})
    speed = np.linalg.norm(touch_env.data.qvel[touch_env.ids.peg_dof : touch_env.ids.peg_dof + 3])
    assert speed < 5e-3, f"peg moves at {speed * 1e3:.1f} mm/s right after reset"


def test_placement_options_move_the_hole_and_the_start():
    env = InsertionEnv(state_type="touch", pad_resolution=4, start_range=0.0, hole_offset_range=(0.0, 0.0))
    for seed in range(3):
        _, info = env.reset(seed=seed)
        np.testing.assert_allclose(info["target_pos"], 0.0)
        np.testing.assert_allclose(info["gripper_pos"][:2], 0.0, atol=1e-4)  # hole under the start
    env = InsertionEnv(state_type="touch", pad_resolution=4, start_range=0.02, hole_offset_range=[0.01, 0.02])
    infos = [env.reset(seed=s)[1] for s in range(6)]
    assert all(0.01 <= i["target_pos"][:2].min() and i["target_pos"][:2].max() < 0.02 for i in infos)
    assert all(np.abs(i["gripper_pos"][:2]).max() <= 0.02 + 1e-4 for i in infos)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"start_range": 0.5}, "start_range=0.5 must be a number in"),
        ({"start_range": "wide"}, "start_range='wide' must be a number in"),
        ({"hole_offset_range": [0.05]}, r"hole_offset_range=\[0.05\] must be two numbers"),
        ({"hole_offset_range": [0.05, 0.0]}, "must satisfy"),
    ],
)
def test_bad_placement_names_the_option(kwargs, message):
    with pytest.raises(ValueError, match=message):
        InsertionEnv(state_type="touch", pad_resolution=4, **kwargs)


def test_reset_options_place_the_hole_and_the_start():
    env = InsertionEnv(state_type="touch", pad_resolution=4, pegs=["square/square30"])
    _, drawn = env.reset(seed=3)
    _, info = env.reset(seed=3, options={"hole": (0.03, 0.02), "start": (-0.05, 0.04)})
    np.testing.assert_allclose(info["target_pos"], [0.03, 0.02, 0.0])
    np.testing.assert_allclose(info["gripper_pos"][:2], [-0.05, 0.04], atol=1e-4)
    _, hole_only = env.reset(seed=3, options={"hole": (0.0, 0.0)})
    np.testing.assert_allclose(hole_only["gripper_pos"], drawn["gripper_pos"])  # the start's draw is kept
    with pytest.raises(ValueError, match=r"reset option start=\(0.5, 0.0\) must be \(x, y\) in metres"):
        env.reset(seed=0, options={"start": (0.5, 0.0)})
    with pytest.raises(ValueError, match="reset option hole=0.03 must be"):
        env.reset(seed=0, options={"hole": 0.03})


def test_placement_options_come_from_the_spec():
    from m3l.envs.factory import env_kwargs
    from m3l.spec.load import parse_spec

    spec = parse_spec({"experiment": "x", "tasks": ["insertion"], "methods": ["m3l"], "seeds": [0],
                       "env": {"kwargs": {"start_range": 0.0, "hole_offset_range": [0.0, 0.0]}}})
    kwargs = env_kwargs("insertion", spec.runs()[0], "train")
    assert kwargs["start_range"] == 0.0 and kwargs["hole_offset_range"] == [0.0, 0.0]
