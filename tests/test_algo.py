"""The learner: the compact buffer is exact, the update variants do what they claim."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
from fakes import FakeVisuoTactileEnv
from gymnasium.wrappers import FrameStackObservation
from stable_baselines3.common.buffers import DictRolloutBuffer
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from m3l.algo import PPOMAE, CompactDictRolloutBuffer
from m3l.envs import frame_stack
from m3l.methods import get_method
from m3l.models.network import NetworkConfig
from m3l.models.policy import M3LPolicy


def vec_env(n=2, k=3, padding="reset", **kw):
    def thunk():
        return FrameStackObservation(FakeVisuoTactileEnv(**kw), stack_size=k, padding_type=padding)

    env = DummyVecEnv([thunk] * n)
    env.seed(0)
    return env


def fill_both(env, steps, buffers):
    obs = env.reset()
    starts = np.ones(env.num_envs, dtype=bool)
    for _ in range(steps):
        action = np.stack([env.action_space.sample() for _ in range(env.num_envs)])
        for b in buffers:
            b.add(obs, action, np.ones(env.num_envs), starts, torch.zeros(env.num_envs), torch.zeros(env.num_envs))
        obs, _, dones, _ = env.step(action)
        starts = dones
    for b in buffers:
        b.compute_returns_and_advantage(torch.zeros(env.num_envs), np.zeros(env.num_envs))


@pytest.mark.parametrize("steps", [5, 40])  # shorter and longer than an episode
def test_compact_buffer_is_exact(steps):
    env = vec_env()
    args = (steps, env.observation_space, env.action_space, "cpu", 0.95, 0.99, env.num_envs)
    ours, ref = CompactDictRolloutBuffer(*args, seed=0), DictRolloutBuffer(*args)
    fill_both(env, steps, [ours, ref])
    # second rollout: the pre-rollout history comes from the previous one
    ours.reset(), ref.reset()
    fill_both(env, steps, [ours, ref])
    idx = np.arange(steps * env.num_envs)
    list(ref.get(4)), list(ours.get(4))  # flatten both
    a, b = ours._get_samples(idx), ref._get_samples(idx)
    for key in b.observations:
        assert torch.equal(a.observations[key].float(), b.observations[key].float()), key
    assert a.observations["image"].dtype == torch.uint8
    for name in ("actions", "old_values", "old_log_prob", "advantages", "returns"):
        assert torch.equal(getattr(a, name), getattr(b, name))


def test_compact_buffer_refuses_other_stacking():
    env = vec_env(padding="zero")
    buf = CompactDictRolloutBuffer(8, env.observation_space, env.action_space, "cpu", n_envs=env.num_envs)
    with pytest.raises(ValueError, match="cannot rebuild"):
        fill_both(env, 8, [buf])


def test_compact_buffer_bytes_per_sample():
    obs = gym.spaces.Dict({
        "image": gym.spaces.Box(0, 255, (4, 64, 64, 3), np.uint8),
        "tactile": gym.spaces.Box(-np.inf, np.inf, (4, 6, 32, 32), np.float32),
    })
    act = gym.spaces.Box(-1, 1, (3,), np.float32)
    float32_layout = (4 * 64 * 64 * 3 + 4 * 6 * 32 * 32) * 4
    for dtype, limit in (("float32", 0.13), ("float16", 0.09)):
        buf = CompactDictRolloutBuffer(256, obs, act, "cpu", n_envs=8, tactile_dtype=dtype)
        per_sample = buf.nbytes() / (256 * 8)
        assert per_sample / float32_layout < limit


def test_buffer_shuffling_uses_its_own_generator():
    env = vec_env()
    make = lambda: CompactDictRolloutBuffer(8, env.observation_space, env.action_space, "cpu", n_envs=2, seed=3)
    b1, b2 = make(), make()
    fill_both(env, 8, [b1, b2])
    np.random.seed(0)
    s1 = next(b1.get(4)).actions
    np.random.seed(1)
    s2 = next(b2.get(4)).actions
    assert torch.equal(s1, s2)


# --- the update --------------------------------------------------------------------------------

def learner(tiny_model, method="m3l", n_steps=16, batch=16, env_kwargs=None, **kw):
    m = get_method(method)
    env_kwargs = env_kwargs or {}
    env = DummyVecEnv([lambda: frame_stack(FakeVisuoTactileEnv(m.state_type, **env_kwargs), 2)] * 2)
    algo = PPOMAE(
        M3LPolicy, env, n_steps=n_steps, batch_size=batch, n_epochs=1, seed=0, device="cpu",
        policy_kwargs={"network": NetworkConfig(tiny_model, policy_streams=m.policy_streams, attention=m.attention)},
        rollout_buffer_class=CompactDictRolloutBuffer, rollout_buffer_kwargs={"seed": 0},
        reconstruction=m.reconstruction, **kw,
    )
    algo.set_logger(configure(None, []))
    return algo


def collect(algo):
    _, cb = algo._setup_learn(10_000, None)
    algo.collect_rollouts(algo.env, cb, algo.rollout_buffer, algo.n_steps)


def changed(before, after, prefix):
    return any(not torch.equal(before[k], after[k]) for k in before if k.startswith(prefix))


@pytest.mark.parametrize("method", ["m3l", "end_to_end"])
def test_decoder_trains_only_with_reconstruction(tiny_model, method):
    algo = learner(tiny_model, method)
    collect(algo)
    before = copy.deepcopy(algo.policy.state_dict())
    algo.train()
    after = algo.policy.state_dict()
    assert changed(before, after, "features_extractor.mae.encoder.")
    assert changed(before, after, "action_net.")
    assert changed(before, after, "features_extractor.mae.decoder.") == get_method(method).reconstruction
    assert ("rep_loss" in algo.train_stats) == get_method(method).reconstruction


def test_hand_variant_takes_n_mae_steps_then_one_ppo_step(tiny_model):
    algo = learner(tiny_model, update="separate", rep_steps=4)
    collect(algo)
    calls = {"mae": 0, "ppo": 0}
    mae_step, ppo_step = algo.mae_optimizer.step, algo.policy.optimizer.step

    def count(name, fn):
        def wrapped(*a, **k):
            calls[name] += 1
            return fn(*a, **k)
        return wrapped

    algo.mae_optimizer.step = count("mae", mae_step)
    algo.policy.optimizer.step = count("ppo", ppo_step)
    algo.train()
    minibatches = 32 // 16
    assert calls == {"mae": 4 * minibatches, "ppo": minibatches}
    # the MAE optimizer covers the MAE only; the policy optimizer everything
    mae_ids = {id(p) for p in algo.policy.mae.parameters()}
    assert {id(p) for g in algo.mae_optimizer.param_groups for p in g["params"]} == mae_ids
    assert len(algo.policy.optimizer.param_groups[0]["params"]) == len(list(algo.policy.parameters()))


def test_micro_batches_give_the_full_batch_gradient(tiny_model):
    grads = []
    for micro in (None, 4):
        algo = learner(tiny_model, "end_to_end", micro_batch=micro)  # no masks: deterministic
        collect(algo)
        algo.policy.optimizer.step = lambda *a, **k: None
        algo.train()
        grads.append(torch.cat([p.grad.flatten() for p in algo.policy.parameters() if p.grad is not None]))
    assert torch.allclose(grads[0], grads[1], atol=1e-6, rtol=1e-4)


def test_shared_cnn_pass_gives_release_gradient(tiny_model):
    """One CNN pass feeding both losses == the release's two passes on the same batch."""
    grads = []
    for share in (True, False):
        algo = learner(tiny_model, "m3l")
        algo.share_cnn = share
        collect(algo)
        algo.policy.optimizer.step = lambda *a, **k: None
        algo.train()
        grads.append(torch.cat([p.grad.flatten() for p in algo.policy.parameters() if p.grad is not None]))
    assert torch.allclose(grads[0], grads[1], atol=1e-6, rtol=1e-4)


def test_bf16_autocast_update_runs(tiny_model):
    """The GPU benchmark's --bf16 path (autocast), exercised on CPU with a tiny model."""
    algo = learner(tiny_model, "m3l", amp_dtype=torch.bfloat16)
    collect(algo)
    algo.train()
    assert np.isfinite(algo.train_stats["rep_loss"]) and np.isfinite(algo.train_stats["pg_loss"])


@pytest.mark.parametrize("method", ["sequential", "m3l_vision_policy", "vision_only"])
def test_one_sensor_hand_shapes_train(tiny_model, method):
    """The hand's layout (1 tactile map, 20-D actions) with the n-step variant and paper heads."""
    model = dict(tiny_model, actor_critic_layers="separate")
    algo = learner(model, method, update="separate", rep_steps=4,
                   env_kwargs={"num_tactile": 1, "action_dim": 20})
    collect(algo)
    algo.train()
    assert np.isfinite(algo.train_stats["rep_loss"])
    assert algo.policy.action_space.shape == (20,)
