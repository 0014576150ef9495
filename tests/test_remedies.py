"""The model block's remedies for blind features (m3l/models/remedies.py): each changes what it
claims, and unset, the network, its random draws and the run's config are the paper's."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import TINY_MODEL
from fakes import FakeVisuoTactileEnv
from test_models import batch

from m3l.envs import frame_stack
from m3l.evaluation.look import relative_spread
from m3l.models.network import NetworkConfig
from m3l.models.policy import M3LPolicy
from m3l.spec.load import parse_spec
from m3l.spec.schema import REMEDY_KEYS, SpecError

ENV = frame_stack(FakeVisuoTactileEnv(), 2)


def policy(seed=0, **model):
    torch.manual_seed(seed)
    network = NetworkConfig({**TINY_MODEL, **model})
    return M3LPolicy(ENV.observation_space, ENV.action_space, lambda _: 1e-4, network=network)


def features(p, obs):
    with torch.no_grad():
        return p.extract_features(obs, p.features_extractor)


def spec(**model):
    return parse_spec({"experiment": "r", "tasks": ["fake"], "methods": ["m3l"], "seeds": [0],
                       "model": {**TINY_MODEL, **model}})


def test_unset_remedies_are_the_paper_network_and_config():
    base, unset = policy(), policy(**dict.fromkeys(REMEDY_KEYS))
    assert base.state_dict().keys() == unset.state_dict().keys()
    assert all(torch.equal(v, unset.state_dict()[k]) for k, v in base.state_dict().items())
    cfg = spec().runs()[0]
    assert not set(REMEDY_KEYS) & set(cfg.to_dict()["model"])  # out of config.yaml and the hash
    remedied = spec(feature_norm="running").runs()[0]
    assert remedied.to_dict()["model"]["feature_norm"] == "running"
    assert remedied.config_hash() != cfg.config_hash()


def test_a_misspelt_remedy_names_the_field():
    with pytest.raises(SpecError, match="feature_norm"):
        spec(feature_norm="batch")
    with pytest.raises(SpecError, match="conv_scale"):
        spec(conv_scale=-1.0)


def test_running_feature_norm_standardises_with_statistics_it_does_not_differentiate():
    obs = batch(ENV, n=64)
    raw = features(policy(), obs)
    p = policy(feature_norm="running")
    norm = p.features_extractor.norm
    assert torch.equal(features(p, obs), raw)  # untracked: the identity, mean 0 and variance 1
    norm.tracking = True
    assert torch.equal(features(p, obs), raw)  # fixed while gathering: the rollout's states wait
    norm.tracking = False
    norm.commit()
    out = features(p, obs)
    assert out.mean(0).abs().max() < 1e-3 and (out.std(0, unbiased=False) - 1).abs().max() < 0.05
    assert relative_spread(raw.numpy()) < 0.1 and relative_spread(out.numpy()) > 1.0
    assert {"features_extractor.norm.mean", "features_extractor.norm.var"} <= set(p.state_dict())
    assert not any(b.requires_grad for b in norm.buffers())
    assert torch.allclose(p.features_extractor.pooled(out), raw, rtol=1e-5, atol=1e-6)  # what look measures
    before = norm.mean.clone()
    p.evaluate_actions(obs, torch.zeros(64, 3))[0].sum().backward()  # an update: statistics fixed
    assert torch.equal(norm.mean, before)


def test_running_norm_merges_batches_as_one():
    from m3l.models.remedies import RunningNorm

    x = torch.randn(300, 4) * torch.tensor([1.0, 2.0, 0.1, 5.0]) + 3.0
    norm = RunningNorm(4, window=10_000)
    for part in x.split(70):
        norm.update(part)
    assert torch.allclose(norm.mean, x.mean(0), atol=1e-5)
    assert torch.allclose(norm.var, x.var(0, unbiased=False), rtol=1e-4)


def test_conv_scale_multiplies_the_early_conv_outputs_and_learns():
    obs = batch(ENV, n=4)
    base, scaled = policy(), policy(conv_scale=10.0)  # the same seed: the same weights, plus the scale
    encoders = [p.features_extractor.encoder for p in (base, scaled)]
    with torch.no_grad():
        t0, t1 = (e.tokenize(e.split_obs(obs))["image"] for e in encoders)
    shift = encoders[0].modality.weight[0] + encoders[0].pos
    assert torch.allclose(t1 - shift, 10.0 * (t0 - shift), atol=1e-5)
    scaled.evaluate_actions(obs, torch.zeros(4, 3))[0].sum().backward()
    assert encoders[1].conv_scale.grad is not None and encoders[1].conv_scale.grad != 0


def _tiny_learner(feature_norm: str, n_epochs: int = 2):
    """A learner on the fake env, set up for rollouts and updates called by hand."""
    from m3l.runs.train import build_model, make_training_env

    cfg = parse_spec({"experiment": "r", "tasks": ["fake"], "methods": ["m3l"], "seeds": [0],
                      "train": {"n_envs": 2, "rollout": 32, "batch_size": 16, "n_epochs": n_epochs, "total_steps": 96,
                                "checkpoint_every": 32, "torch_threads": 1},
                      "model": {**TINY_MODEL, "feature_norm": feature_norm},
                      "env": {"vec_env": "dummy", "max_episode_steps": 12}}).runs()[0]
    env = make_training_env(cfg)
    model = build_model(cfg, env)
    _, callback = model._setup_learn(cfg.train.total_steps, None)
    return env, model, callback


@pytest.mark.parametrize("feature_norm", ["running", "reference", "reference_grad"])
def test_each_update_sees_the_statistics_its_rollout_acted_with(feature_norm):
    """PPO's ratio must start at 1: the buffer's log-probabilities, recomputed before the update,
    are the rollout's own. The rollout's states join the statistics only after the update."""
    env, model, callback = _tiny_learner(feature_norm, n_epochs=1)
    norm = model.policy.features_extractor.norm
    counts = []
    for _ in range(3):
        assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
        data = next(model.rollout_buffer.get(None))
        model.policy.set_training_mode(True)
        with torch.no_grad():
            _, log_prob, _ = model.policy.evaluate_actions(data.observations, data.actions)
        assert torch.allclose(log_prob, data.old_log_prob, atol=1e-5), (log_prob - data.old_log_prob).abs().max()
        counts.append(float(norm.count))
        model.train()
    if feature_norm == "running":  # each rollout's states (and sb3's bootstrap forwards) merged after its update
        assert counts[0] == 0 and counts[0] < counts[1] < counts[2]
    else:  # the identity until the first update, then the reference states
        assert counts == [0, 32, 32]
    env.close()


def test_the_learner_tracks_the_norm_during_rollouts_only(tmp_path):
    from m3l.runs.checkpoint import list_checkpoints, load_policy
    from m3l.runs.train import train_run

    cfg = parse_spec({"experiment": "r", "tasks": ["fake"], "methods": ["m3l"], "seeds": [0],
                      "train": {"n_envs": 2, "rollout": 32, "batch_size": 16, "n_epochs": 1, "total_steps": 64,
                                "checkpoint_every": 32, "torch_threads": 1},
                      "model": {**TINY_MODEL, "feature_norm": "running"},
                      "env": {"vec_env": "dummy", "max_episode_steps": 12}}).runs()[0]
    train_run(cfg, tmp_path / "run", progress=False)
    first, last = (load_policy(path)[0].features_extractor.norm for path in list_checkpoints(tmp_path / "run"))
    assert 0 < float(first.count) < float(last.count)  # each rollout's states, and more of them
    assert not last.tracking  # a loaded policy evaluates with fixed statistics


def test_reference_norm_cancels_a_drift_common_to_all_states_at_once():
    """The reference states pass through the weights as they are now, so a shift of every
    state's pooled features (here: the policy layer's closing LayerNorm bias) cancels in the very
    next forward; the statistics are re-measured only when the weights changed."""
    from m3l.models.remedies import ReferenceNorm

    env, model, callback = _tiny_learner("reference")
    extractor = model.policy.features_extractor
    norm = extractor.norm
    assert isinstance(norm, ReferenceNorm) and not bool(norm.captured)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
    assert torch.equal(norm.mean, torch.zeros_like(norm.mean))  # the identity during the first rollout
    model.train()
    assert bool(norm.captured)
    obs = model.rollout_buffer._get_samples(np.arange(0, 32, 2)).observations
    reference = features(model.policy, norm.reference())
    assert reference.mean(0).abs().max() < 1e-3 and (reference.std(0, unbiased=False) - 1).abs().max() < 1e-2
    before, key = features(model.policy, obs), norm.measured_at
    stats_before = norm.mean.clone(), norm.var.clone()
    features(model.policy, obs)
    assert norm.measured_at == key  # same weights: not measured again
    with torch.no_grad():
        extractor.policy_transformers[0].norm.bias.add_(1.0)  # every state's features move by 1
    after = features(model.policy, obs)
    assert norm.measured_at != key
    # float32 keeps the shifted features (about 1 in size) to ~1.2e-7, and standardising divides
    # that rounding by their std (2e-4 here): the cancellation is exact to a few eps / std
    rounding = 4 * torch.finfo(torch.float32).eps / torch.sqrt(norm.var + norm.eps).min()
    assert torch.allclose(after, before, atol=float(rounding)), ((after - before).abs().max(), rounding)
    # statistics fixed before the shift (a running norm within an update) see it whole
    mean, var = stats_before
    stale = (extractor.pooled(after) - mean) / torch.sqrt(var + norm.eps)
    assert (stale - before).abs().min() > 10
    env.close()


def test_only_reference_grad_leaves_the_features_scale_and_offset_without_gradient():
    """The policy layer's closing LayerNorm sets each pooled feature's scale (weight) and offset
    (bias). Standardised by statistics that are differentiated, the heads' input does not depend
    on either, so the policy gradient cannot shrink the spread for free; standardised by
    statistics held fixed, it does, and it can (the collapse ReferenceGradNorm answers). Both
    give the same numbers: only the gradient differs."""
    obs, reference, actions = batch(ENV, n=16), batch(ENV, n=32, seed=1), torch.randn(16, 3)
    grads, out = {}, {}
    for feature_norm in ("reference", "reference_grad"):
        p = policy(feature_norm=feature_norm, conv_scale=20.0)  # the same seed: the same weights
        extractor = p.features_extractor
        extractor.norm.capture(reference)
        p.evaluate_actions(obs, actions)[0].sum().backward()
        closing = extractor.policy_transformers[0].norm
        grads[feature_norm] = max(float(closing.weight.grad.abs().max()), float(closing.bias.grad.abs().max()))
        with torch.no_grad():
            out[feature_norm] = p.extract_features(obs, extractor)
        if feature_norm == "reference_grad":  # re-measured through changed weights, with or without grad
            measured = extractor.norm.mean.clone()
            with torch.no_grad():
                closing.bias.add_(1.0)
            p.evaluate_actions(obs, actions)
            assert torch.allclose(extractor.norm.mean, measured + 1.0, atol=1e-5)
    # float32 keeps features of ~0.6 to ~6e-8, which standardising by a std of ~1e-3 turns into
    # ~1e-4 of a gradient that is ~1e3 without the statistics' gradient: the ratio is ~1e-5
    assert grads["reference"] > 10 and grads["reference_grad"] < 1e-4 * grads["reference"], grads
    assert torch.allclose(out["reference"], out["reference_grad"], atol=1e-5)
