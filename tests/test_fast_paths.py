"""The fast learner paths (bf16 autocast, inference-mode rollouts) against the fp32 path.

bf16 changes the arithmetic, so it is held to fidelity bounds rather than equality: one update's
gradient points where fp32's does (cosine >= 0.99 for every part of the model), and a short run's
losses follow fp32's. Inference-mode rollouts change nothing: bit-identical to sb3's no_grad ones.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from fakes import FakeVisuoTactileEnv
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from m3l.algo import PPOMAE, CompactDictRolloutBuffer
from m3l.envs import frame_stack
from m3l.models.network import NetworkConfig
from m3l.models.policy import M3LPolicy

# Small but not degenerate: bf16's 8-bit mantissa is judged on dot products of realistic length.
SMALL_MODEL = {"dim": 32, "depth": 2, "heads": 2, "mlp_dim": 64, "decoder_dim": 32,
               "decoder_depth": 1, "decoder_heads": 2, "decoder_mlp_dim": 64, "policy_layers": 1,
               "net_arch": [32, 32]}

# Parameter groups by name prefix, in the order of the model's data flow.
GROUPS = {
    "image_cnn": "features_extractor.mae.encoder.image_cnn.",
    "tactile_cnn": "features_extractor.mae.encoder.tactile_cnn.",
    "encoder": "features_extractor.mae.encoder.transformer.",
    "decoder": "features_extractor.mae.decoder.",
    "rec_heads": "features_extractor.mae.to_",
    "policy_layer": "features_extractor.heads.",
    "mlp": "mlp_extractor.",
    "action": "action_net.",
    "value": "value_net.",
}


def make_learner(amp_dtype: torch.dtype | None, n_steps: int = 32, batch: int = 64, **kw) -> PPOMAE:
    env = DummyVecEnv([lambda: frame_stack(FakeVisuoTactileEnv(), 2)] * 2)
    env.seed(0)
    algo = PPOMAE(
        M3LPolicy, env, n_steps=n_steps, batch_size=batch, n_epochs=1, seed=0, device="cpu",
        policy_kwargs={"network": NetworkConfig(SMALL_MODEL)}, rollout_buffer_class=CompactDictRolloutBuffer,
        rollout_buffer_kwargs={"seed": 0}, amp_dtype=amp_dtype, **kw,
    )
    algo.set_logger(configure(None, []))
    return algo


def collect(algo: PPOMAE) -> None:
    _, callback = algo._setup_learn(10_000, None)
    algo.collect_rollouts(algo.env, callback, algo.rollout_buffer, algo.n_steps)


def gradients(algo: PPOMAE, amp_dtype: torch.dtype | None) -> dict[str, torch.Tensor]:
    """One update's gradient at ``amp_dtype`` on the current buffer, weights left untouched."""
    rng_state = algo.rollout_buffer.rng.bit_generator.state
    mask_state = algo.mae_generator.get_state()
    algo.amp_dtype = algo.policy.amp_dtype = amp_dtype
    step = algo.policy.optimizer.step
    algo.policy.optimizer.step = lambda *a, **k: None
    try:
        algo.train()
    finally:
        algo.policy.optimizer.step = step
        algo.rollout_buffer.rng.bit_generator.state = rng_state  # same minibatch order next time
        algo.mae_generator.set_state(mask_state)  # and the same masks
    named = dict(algo.policy.named_parameters())
    return {group: torch.cat([p.grad.flatten() for n, p in named.items() if n.startswith(prefix)])
            for group, prefix in GROUPS.items()}


def test_bf16_update_gradient_matches_fp32():
    algo = make_learner(None)
    collect(algo)
    fp32, bf16 = gradients(algo, None), gradients(algo, torch.bfloat16)
    assert torch.equal(fp32["value"], gradients(algo, None)["value"])  # repeatable comparison
    for group in GROUPS:
        cos = torch.nn.functional.cosine_similarity(fp32[group], bf16[group], dim=0).item()
        assert cos >= 0.99, f"{group}: cosine {cos:.4f}"


def test_bf16_training_losses_track_fp32():
    """Four collect+update iterations from the same seed: same envs, masks and minibatches."""
    logs = {}
    for dtype in (None, torch.bfloat16):
        algo = make_learner(dtype, n_steps=32, batch=32)
        _, callback = algo._setup_learn(10_000, None)
        rows = []
        for _ in range(4):
            algo.collect_rollouts(algo.env, callback, algo.rollout_buffer, algo.n_steps)
            algo.train()
            rows.append([algo.train_stats[k] for k in ("rep_loss", "value_loss", "approx_kl")])
        logs[dtype] = np.array(rows)
    fp32, bf16 = logs[None], logs[torch.bfloat16]
    np.testing.assert_allclose(bf16[:, 0], fp32[:, 0], rtol=0.02)  # reconstruction loss
    np.testing.assert_allclose(bf16[:, 1], fp32[:, 1], rtol=0.05)  # value loss
    assert np.all(bf16[:, 2] < 0.05) and np.all(fp32[:, 2] < 0.05)  # neither policy blows up


@pytest.mark.parametrize("amp_dtype", [None, torch.bfloat16])
def test_inference_mode_rollout_is_sb3s_rollout(amp_dtype):
    """The rollout under inference mode stores exactly what sb3's no_grad rollout stores."""
    from stable_baselines3 import PPO

    buffers = []
    for override in (True, False):
        algo = make_learner(amp_dtype, n_steps=8)
        if not override:  # sb3's own collect_rollouts, under no_grad only
            algo.collect_rollouts = lambda *a, _algo=algo: PPO.collect_rollouts(_algo, *a)
        collect(algo)
        buffers.append(algo.rollout_buffer)
    for name in ("actions", "values", "log_probs", "returns"):
        assert np.array_equal(getattr(buffers[0], name), getattr(buffers[1], name)), name
    assert buffers[0].values.dtype == np.float32


def test_rollout_forward_is_bf16_where_enabled():
    algo = make_learner(torch.bfloat16, n_steps=4)
    seen = []
    layer = algo.policy.features_extractor.policy_transformers[0].blocks[0].mlp[0]  # a Linear of the policy layer
    hook = layer.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    collect(algo)
    hook.remove()
    assert seen and set(seen) == {torch.bfloat16}
    assert algo.rollout_buffer.values.dtype == np.float32  # heads and what the buffer stores: fp32
