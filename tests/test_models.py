"""Model contracts: token and mask counts, embeddings, loss selection, gradient flow per method."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from fakes import FakeVisuoTactileEnv

from m3l.envs import frame_stack
from m3l.methods import METHODS, get_method
from m3l.models.encoder import MultimodalEncoder, attention_groups, patchify, sincos_2d, unpatchify
from m3l.models.mae import MAE, mask_counts
from m3l.models.network import NetworkConfig
from m3l.models.policy import M3LPolicy

TASK_SENSORS = {"insertion": 2, "door": 2, "hand": 1}


def make_policy(tiny_model, method="m3l", num_tactile=2, rec_loss="all", heads="shared", k=2):
    m = get_method(method)
    env = frame_stack(FakeVisuoTactileEnv(m.state_type, num_tactile=num_tactile), k)
    model = dict(tiny_model, actor_critic_layers=heads)
    network = NetworkConfig(model, policy_streams=m.policy_streams, attention=m.attention, rec_loss=rec_loss)
    policy = M3LPolicy(env.observation_space, env.action_space, lambda _: 1e-4, network=network)
    return policy, env


def batch(env, n=3, seed=0):
    rng = np.random.default_rng(seed)
    out = {}
    for key, space in env.observation_space.spaces.items():
        if key == "image":
            out[key] = torch.as_tensor(rng.integers(0, 256, (n, *space.shape), dtype=np.uint8))
        else:
            out[key] = torch.as_tensor(rng.normal(0, 0.5, (n, *space.shape)).astype(np.float32))
    return out


@pytest.mark.parametrize("task,method", [(t, m) for t in TASK_SENSORS for m in METHODS])
def test_token_and_mask_counts(tiny_model, task, method):
    m = get_method(method)
    sensors = TASK_SENSORS[task] if m.state_type == "vision_and_touch" else 0
    policy, env = make_policy(tiny_model, method, num_tactile=max(sensors, 1))
    mae = policy.mae
    assert mae.encoder.num_tactile == sensors
    counts = mae.counts
    expected = {0: {"image": 60}, 1: {"image": 60, "tactile0": 61}, 2: {"image": 60, "tactile0": 61, "tactile1": 61}}
    assert counts == expected[sensors]
    visible = sum(64 - c for c in counts.values())
    assert visible == {0: 4, 1: 7, 2: 10}[sensors]
    obs = batch(env)
    inputs = mae.encoder.split_obs(obs)
    tokens = mae.encoder.tokenize(inputs)
    assert all(t.shape == (3, 64, tiny_model["dim"]) for t in tokens.values())
    z = policy.features_extractor.encode({s: tokens[s] for s in policy.features_extractor.streams})
    n_policy_tokens = 64 if m.policy_streams == "image" else 64 * (1 + sensors)
    assert z.shape == (3, n_policy_tokens, tiny_model["dim"])


def test_mask_counts_match_release_arithmetic():
    assert mask_counts(3, 0.95) == {"image": 60, "tactile0": 61, "tactile1": 61}
    assert mask_counts(2, 0.95) == {"image": 60, "tactile0": 61}
    assert mask_counts(1, 0.95) == {"image": 60}
    assert mask_counts(3, 0.75) == {"image": 48, "tactile0": 48, "tactile1": 48}


def test_masks_differ_per_sample_and_stream(tiny_model):
    policy, env = make_policy(tiny_model)
    mae, obs = policy.mae, batch(env, n=4)
    seen = {}
    orig = torch.Tensor.argsort

    def spy(x, *a, **k):
        out = orig(x, *a, **k)
        seen.setdefault("orders", []).append(out)
        return out

    torch.Tensor.argsort = spy
    try:
        mae(mae.encoder.split_obs(obs), generator=torch.Generator().manual_seed(0))
    finally:
        torch.Tensor.argsort = orig
    orders = seen["orders"]
    assert len(orders) == 3  # one draw per stream
    for o in orders:
        assert o.shape == (4, 64)
        assert len({tuple(r[:10].tolist()) for r in o}) == 4  # per sample
    assert not torch.equal(orders[1], orders[2])  # per sensor


def test_sincos_table_layout():
    table = sincos_2d(8, 16)
    assert table.shape == (64, 16)
    r, q = 3, 5
    row = table[r * 8 + q]
    freqs = 10000 ** (-np.arange(0, 8, 2) / 8)
    assert np.allclose(row[0:8:2], np.sin(r * freqs), atol=1e-6)
    assert np.allclose(row[1:8:2], np.cos(r * freqs), atol=1e-6)
    assert np.allclose(row[8::2], np.sin(q * freqs), atol=1e-6)


def test_patchify_layout_row_col_channel():
    x = torch.arange(2 * 4 * 4, dtype=torch.float32).reshape(1, 2, 4, 4)
    p = patchify(x, 2)
    assert p.shape == (1, 4, 8)
    # patch (0, 1): rows 0-1, cols 2-3; values laid out (row, col, channel) with channel fastest.
    assert p[0, 1].tolist() == [2, 18, 3, 19, 6, 22, 7, 23]


@pytest.mark.parametrize("size,patch,channels", [(64, 8, 6), (32, 4, 3)])
def test_unpatchify_inverts_patchify(size, patch, channels):
    x = torch.randn(2, channels, size, size, generator=torch.Generator().manual_seed(0))
    for layout in (torch.contiguous_format, torch.channels_last):  # split_obs hands channels-last
        patches = patchify(x.contiguous(memory_format=layout), patch)
        assert patches.shape == (2, (size // patch) ** 2, patch * patch * channels)
        assert torch.equal(unpatchify(patches, patch, channels, size), x)


def test_attention_groups_keep_vision_and_touch_apart_only_per_modality():
    streams = ["image", "tactile0", "tactile1"]
    assert attention_groups(streams, "joint") == [streams]
    assert attention_groups(streams, "per_modality") == [["image"], ["tactile0", "tactile1"]]
    assert attention_groups(["image"], "per_modality") == [["image"]]
    with pytest.raises(ValueError, match="attention"):
        attention_groups(streams, "cross")


@pytest.mark.parametrize("method", sorted(METHODS))
def test_policy_and_mae_take_their_groups_from_the_method(tiny_model, method):
    m = get_method(method)
    policy, _ = make_policy(tiny_model, method)
    mae, extractor = policy.mae, policy.features_extractor
    assert mae.groups == attention_groups(mae.encoder.streams, m.attention)
    assert extractor.groups == attention_groups(extractor.streams, m.attention)
    # the policy's transformer layers keep the state-dict name that checkpoints store
    keys = policy.state_dict().keys()
    assert any(k.startswith("features_extractor.heads.0.blocks.0.") for k in keys)
    assert not any("policy_transformers" in k for k in keys)


def test_channel_stacking_frame_major():
    enc = MultimodalEncoder(num_tactile=2, frame_stack=2, dim=16, depth=1, heads=2, mlp_dim=16)
    image = torch.zeros(1, 2, 64, 64, 3, dtype=torch.uint8)
    image[0, 1, :, :, 2] = 255  # newest frame, blue
    tac = torch.zeros(1, 2, 6, 32, 32)
    tac[0, 1, 3 + 2] = 1.0  # newest frame, sensor 1, normal component
    inputs = enc.split_obs({"image": image, "tactile": tac})
    assert inputs["image"][0, :, 0, 0].tolist() == [0, 0, 0, 0, 0, 1]
    assert inputs["tactile1"][0, :, 0, 0].tolist() == [0.5, 0.5, 0.5, 0.5, 0.5, 1.0]
    assert inputs["tactile0"][0, :, 0, 0].tolist() == [0.5] * 6


def test_split_obs_is_channels_last_with_the_plain_values():
    """The convs' fast layout must not change a single input value or the channel order."""
    enc = MultimodalEncoder(num_tactile=2, frame_stack=3, dim=16, depth=1, heads=2, mlp_dim=16)
    g = torch.Generator().manual_seed(0)
    image = torch.randint(0, 256, (4, 3, 64, 64, 3), dtype=torch.uint8, generator=g)
    tac = torch.randn(4, 3, 6, 32, 32, generator=g)
    inputs = enc.split_obs({"image": image, "tactile": tac})
    plain_image = image.float().permute(0, 1, 4, 2, 3).reshape(4, 9, 64, 64) / 255.0
    plain_tac = ((tac + 1.0) / 2.0).reshape(4, 3, 2, 3, 32, 32)
    assert torch.equal(inputs["image"], plain_image)
    for s in range(2):
        assert torch.equal(inputs[f"tactile{s}"], plain_tac[:, :, s].reshape(4, 9, 32, 32))
    for x in inputs.values():
        assert x.is_contiguous(memory_format=torch.channels_last)
    # patchify reads either layout the same way
    assert torch.equal(patchify(inputs["image"], 8), patchify(plain_image.contiguous(), 8))
    # and the convs give the same features up to float summation order
    tokens, plain = enc.tokenize(inputs), enc.tokenize({k: v.contiguous() for k, v in inputs.items()})
    for name in tokens:
        torch.testing.assert_close(tokens[name], plain[name], rtol=1e-5, atol=1e-6)


def test_loss_scores_all_or_only_masked_patches():
    enc = MultimodalEncoder(num_tactile=0, frame_stack=1, dim=16, depth=1, heads=2, mlp_dim=16)
    pred, target = torch.zeros(2, 64, 5), torch.zeros(2, 64, 5)
    masked = torch.stack([torch.arange(60), torch.arange(4, 64)])
    pred[0, 60:] = 1.0  # error only on sample 0's visible patches
    pred[1, :4] = 1.0  # and sample 1's
    mae_all = MAE(enc, 16, 1, 2, 16, rec_loss="all")
    mae_masked = MAE(enc, 16, 1, 2, 16, rec_loss="masked")
    assert mae_masked._mse(pred, target, masked).item() == 0.0
    assert mae_all._mse(pred, target, masked).item() == pytest.approx(8 / 128)
    pred[0, 0] = 2.0  # now one masked patch of sample 0 is wrong
    assert mae_masked._mse(pred, target, masked).item() == pytest.approx(4 * 5 / (120 * 5))


def test_loss_weights_taxels_by_beta(tiny_model):
    policy, env = make_policy(tiny_model)
    mae = policy.mae
    g = lambda: torch.Generator().manual_seed(1)
    loss, stats = mae(mae.encoder.split_obs(batch(env)), generator=g())
    assert loss.item() == pytest.approx((stats["rec_image"] + 10 * stats["rec_tactile"]).item(), rel=1e-5)


# --- gradient flow (docs/fidelity.md#gradient-flow) ---------------------------------------------

def grad_groups(policy, loss):
    policy.zero_grad(set_to_none=True)
    loss.backward()
    fe, mae = policy.features_extractor, policy.mae
    groups = {
        "image_cnn": mae.encoder.image_cnn, "tactile_cnn": mae.encoder.tactile_cnn,
        "encoder_vit": mae.encoder.transformer, "mask_token": mae.mask_token, "decoder": mae.decoder,
        "dec_modality": mae.dec_modality, "to_pixels": mae.to_pixels, "to_taxels": mae.to_taxels,
        "policy_layer": fe.policy_transformers, "mlps": policy.mlp_extractor, "action_net": policy.action_net,
        "value_net": policy.value_net, "log_std": policy.log_std,
    }
    out = set()
    for name, part in groups.items():
        if part is None:
            continue
        params = [part] if isinstance(part, torch.nn.Parameter) else list(part.parameters())
        if any(p.grad is not None and p.grad.abs().sum() > 0 for p in params):
            out.add(name)
    emb = mae.encoder.modality.weight.grad
    if emb is not None:
        out |= {f"modality{i}" for i in range(emb.shape[0]) if emb[i].abs().sum() > 0}
    return out


def ppo_like_loss(policy, obs):
    values, log_prob, entropy = policy.evaluate_actions(obs, torch.zeros(obs["image"].shape[0], policy.action_space.shape[0]))
    return values.sum() + log_prob.sum() + entropy.sum()


PPO_COMMON = {"policy_layer", "mlps", "action_net", "value_net", "log_std", "encoder_vit", "image_cnn", "modality0"}
REP_COMMON = {"image_cnn", "encoder_vit", "modality0", "mask_token", "decoder", "dec_modality", "to_pixels"}
TOUCH_REP = {"tactile_cnn", "modality1", "modality2", "to_taxels"}

EXPECTED = {  # method -> (from L_PPO, from L_rep)
    "m3l": (PPO_COMMON | {"tactile_cnn", "modality1", "modality2"}, REP_COMMON | TOUCH_REP),
    "sequential": (PPO_COMMON | {"tactile_cnn", "modality1", "modality2"}, REP_COMMON | TOUCH_REP),
    "m3l_vision_policy": (PPO_COMMON, REP_COMMON | TOUCH_REP),
    "vision_only": (PPO_COMMON, REP_COMMON),
    "end_to_end": (PPO_COMMON | {"tactile_cnn", "modality1", "modality2"}, set()),
}


@pytest.mark.parametrize("method", sorted(METHODS))
def test_gradient_flow_per_method(tiny_model, method):
    policy, env = make_policy(tiny_model, method)
    obs = batch(env)
    want_ppo, want_rep = EXPECTED[method]
    assert grad_groups(policy, ppo_like_loss(policy, obs)) == want_ppo
    if get_method(method).reconstruction:
        mae = policy.mae
        groups = [["image"], ["tactile0", "tactile1"]] if method == "sequential" else None
        rep, _ = mae(mae.encoder.split_obs(obs), groups=groups)
        assert grad_groups(policy, rep) == want_rep


def test_separate_actor_critic_layers(tiny_model):
    policy, env = make_policy(tiny_model, heads="separate")
    assert len(policy.features_extractor.policy_transformers) == 2
    obs = batch(env)
    values = policy.predict_values(obs)
    policy.zero_grad()
    values.sum().backward()
    actor, critic = policy.features_extractor.policy_transformers
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in actor.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in critic.parameters())


def test_sequential_keeps_modalities_apart(tiny_model):
    policy, env = make_policy(tiny_model, "sequential")
    fe, mae = policy.features_extractor, policy.mae
    obs = batch(env)
    perturbed = dict(obs, tactile=obs["tactile"] + torch.randn_like(obs["tactile"]))
    with torch.no_grad():
        z1 = fe.encode(mae.encoder.tokenize(mae.encoder.split_obs(obs)))
        z2 = fe.encode(mae.encoder.tokenize(mae.encoder.split_obs(perturbed)))
        assert torch.equal(z1[:, :64], z2[:, :64])  # visual token encodings unchanged
        assert not torch.allclose(z1[:, 64:], z2[:, 64:])
        groups = [["image"], ["tactile0", "tactile1"]]
        _, s1 = mae(mae.encoder.split_obs(obs), groups=groups, generator=torch.Generator().manual_seed(0))
        _, s2 = mae(mae.encoder.split_obs(perturbed), groups=groups, generator=torch.Generator().manual_seed(0))
        assert s1["rec_image"] == s2["rec_image"]
    # and M3L does mix them (the test would be vacuous otherwise)
    policy, env = make_policy(tiny_model, "m3l")
    fe, mae = policy.features_extractor, policy.mae
    with torch.no_grad():
        z1 = fe.encode(mae.encoder.tokenize(mae.encoder.split_obs(obs)))
        z2 = fe.encode(mae.encoder.tokenize(mae.encoder.split_obs(perturbed)))
    assert not torch.allclose(z1[:, :64], z2[:, :64])


def test_paper_size_parameter_counts():
    enc = MultimodalEncoder(2, 4)
    mae = MAE(enc)
    count = lambda m: sum(p.numel() for p in m.parameters())
    assert math.isclose(count(enc.transformer), 2.11e6, rel_tol=0.01)
    assert math.isclose(count(mae.decoder), 2.37e6, rel_tol=0.01)
    assert math.isclose(count(enc.image_cnn), 203e3, rel_tol=0.01)
    assert math.isclose(count(enc.tactile_cnn), 146e3, rel_tol=0.01)
