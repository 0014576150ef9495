"""The PPO policy: MAE encoder without masking -> transformer layer -> mean pool -> MLPs.

The MAE lives inside the features extractor so that ``policy.parameters()`` (and hence sb3's one
Adam optimizer and its gradient clipping) covers the whole model, as in the release
(docs/fidelity.md#policy).
"""

from __future__ import annotations

import contextlib
from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from m3l.models.encoder import MultimodalEncoder, Transformer, attention_groups
from m3l.models.mae import MAE
from m3l.models.network import NetworkConfig, resolve_part
from m3l.models.remedies import FEATURE_NORMS, ReferenceNorm


def _num_tactile(space: spaces.Dict) -> int:
    return space["tactile"].shape[1] // 3 if "tactile" in space.spaces else 0


def amp_context(
    device: torch.device | str, dtype: torch.dtype | None
) -> contextlib.AbstractContextManager:
    """Autocast to ``dtype`` on ``device`` (CPU or GPU alike); a no-op for fp32 (``None``), so
    the default path runs exactly the ops it ran before mixed precision existed."""
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=torch.device(device).type, dtype=dtype)


class M3LExtractor(BaseFeaturesExtractor):
    """Builds the MAE and the policy's transformer layer(s); outputs pooled features.

    ``actor_critic_layers="shared"``: one transformer layer for actor and critic (release),
    features (B, dim). ``"separate"``: one layer each (paper); features (B, 2*dim) =
    [actor | critic], which a :class:`SplitMlpExtractor` cuts apart, so sb3 still sees a single
    shared extractor and the MAE is built once.
    """

    def __init__(self, observation_space: spaces.Dict, network: NetworkConfig):
        model, dim = network.model, network.model["dim"]
        super().__init__(observation_space, features_dim=dim * (2 if network.separate_actor_critic else 1))
        frame_stack = observation_space["image"].shape[0]
        encoder = MultimodalEncoder(
            _num_tactile(observation_space), frame_stack, dim, model["depth"], model["heads"], model["mlp_dim"],
            network.conv_scale,
        )
        # The objective owns the encoder (its weights are "mae.encoder.*" in every checkpoint),
        # whichever objective the method names: the name is the paper's objective's.
        self.mae = resolve_part(network.objective, "objective")(encoder, network)
        if getattr(self.mae, "encoder", None) is not encoder:
            raise TypeError(f"the objective {network.objective!r} must keep the encoder it is given as "
                            "its .encoder (the policy reads it there; docs/extending.md#a-representation-objective)")
        layer = lambda: Transformer(dim, model["policy_layers"], model["heads"], model["mlp_dim"])
        # Registered as "heads": the name these weights carry in every checkpoint's state dict.
        self.add_module("heads", nn.ModuleList([layer(), layer()] if network.separate_actor_critic else [layer()]))
        self.streams = encoder.streams if network.policy_streams == "all" else ["image"]
        self.groups = attention_groups(self.streams, network.attention)
        # A remedy (m3l/models/remedies.py), built last: unset, it adds nothing to the state dict.
        norm = FEATURE_NORMS.get(network.feature_norm)
        self.norm = None if norm is None else norm.for_extractor(self.features_dim, observation_space)

    @property
    def policy_transformers(self) -> nn.ModuleList:
        """The actor-critic transformer layer(s) after the encoder: [shared] or [actor, critic]."""
        return self._modules["heads"]

    @property
    def encoder(self) -> MultimodalEncoder:
        return self.mae.encoder

    def encode(self, tokens: dict[str, torch.Tensor]) -> torch.Tensor:
        """Unmasked encoder output over the policy's streams, (B, N, dim), groups concatenated."""
        return torch.cat([self.encoder(torch.cat([tokens[s] for s in g], dim=1)) for g in self.groups], 1)

    def pooled_from_tokens(self, tokens: dict[str, torch.Tensor]) -> torch.Tensor:
        """The pooled features before a feature norm (what ``ReferenceNorm`` is measured on)."""
        z = self.encode(tokens)
        return torch.cat([layer(z).mean(dim=1) for layer in self.policy_transformers], dim=1)

    def features_from_tokens(self, tokens: dict[str, torch.Tensor]) -> torch.Tensor:
        features = self.pooled_from_tokens(tokens)
        if self.norm is None:
            return features
        if isinstance(self.norm, ReferenceNorm):
            if self.norm.differentiates and torch.is_grad_enabled() and bool(self.norm.captured):
                # the reference states through these weights, with the graph: the statistics'
                # gradient is the point (ReferenceGradNorm); measured, they serve no-grad calls too
                reference = self.pooled_from_tokens(self.reference_tokens())
                standardised = self.norm.standardise(features.float(), reference)
                self.norm.measured_at = self.parameter_versions()
                return standardised
            self.measure_reference()
        return self.norm(features.float())

    def reference_tokens(self) -> dict[str, torch.Tensor]:
        """A reference norm's states, tokenised for the policy's streams."""
        return self.encoder.tokenize(self.encoder.split_obs(self.norm.reference()), self.streams)

    def parameter_versions(self) -> tuple[int, ...]:
        """Changes whenever a weight does (an optimizer step or a load bumps its version)."""
        return tuple(p._version for p in self.parameters())

    def measure_reference(self) -> None:
        """A reference norm's statistics through the weights as they are now, unless they were
        measured through these very weights (the parameters' versions say so; an optimizer step
        or a load bumps them): once per rollout, per update step, per evaluated checkpoint."""
        norm = self.norm
        if not bool(norm.captured):
            return
        key = self.parameter_versions()
        if key == norm.measured_at:
            return
        with torch.no_grad():
            norm.fit(self.pooled_from_tokens(self.reference_tokens()))
        norm.measured_at = key

    def pooled(self, features: torch.Tensor) -> torch.Tensor:
        """The pooled features before a feature norm (``model.feature_norm``), from its output:
        what the encoder makes of the state, which the look diagnostics measure."""
        return features if self.norm is None else self.norm.undo(features)

    # Set through M3LPolicy.amp_dtype. Autocast lives here, in the one call that every sb3 path
    # (forward, predict_values, get_distribution, evaluate_actions) makes, and ends here too.
    amp_dtype: torch.dtype | None = None

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        with amp_context(self.encoder.pos.device, self.amp_dtype):
            inputs = self.encoder.split_obs(obs)
            features = self.features_from_tokens(self.encoder.tokenize(inputs, self.streams))
        return features.float()


class SplitMlpExtractor(nn.Module):
    """sb3's MlpExtractor contract (forward / forward_actor / forward_critic, latent dims), with
    the actor and critic reading their own slice of the features when their layers are separate."""

    def __init__(self, dim: int, split: bool, pi: list[int], vf: list[int], activation: type[nn.Module]):
        super().__init__()
        self.dim, self.split = dim, split

        def mlp(sizes: list[int]) -> nn.Sequential:
            layers, last = [], dim
            for size in sizes:
                layers += [nn.Linear(last, size), activation()]
                last = size
            return nn.Sequential(*layers)

        self.policy_net, self.value_net = mlp(pi), mlp(vf)
        self.latent_dim_pi = pi[-1] if pi else dim
        self.latent_dim_vf = vf[-1] if vf else dim

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        return self.policy_net(features[:, : self.dim] if self.split else features)

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        return self.value_net(features[:, self.dim :] if self.split else features)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)


class M3LPolicy(ActorCriticPolicy):
    """ActorCriticPolicy with the M3L extractor; PyTorch default init (the release forces
    ``ortho_init=False``) and no image scaling by sb3 (the extractor divides by 255 itself).

    ``amp_dtype`` (set by the learner, never saved: a loaded policy evaluates in fp32) autocasts
    the features extractor, where nearly all the FLOPs are; the MLP heads, the action distribution
    and the losses stay fp32, since PPO's probability ratios are where bf16 rounding would show."""

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        lr_schedule: Any,
        network: NetworkConfig,
        **kwargs: Any,
    ):
        self.network = network
        model = network.model
        extractor = resolve_part(network.extractor, "extractor")
        if not (isinstance(extractor, type) and issubclass(extractor, M3LExtractor)):
            raise TypeError(f"the method's extractor {network.extractor!r} must be a subclass of "
                            "m3l.models.policy.M3LExtractor (the learner calls its streams, encode and "
                            "features_from_tokens; docs/extending.md#a-policy-features-extractor)")
        kwargs.setdefault("net_arch", {"pi": list(model["net_arch"]), "vf": list(model["net_arch"])})
        kwargs.setdefault("activation_fn", nn.Tanh)
        kwargs.setdefault("log_std_init", model.get("log_std_init", 0.0))
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            ortho_init=False,
            features_extractor_class=extractor,
            features_extractor_kwargs={"network": network},
            share_features_extractor=True,
            normalize_images=False,
            **kwargs,
        )

    def _build_mlp_extractor(self) -> None:
        net = self.network
        self.mlp_extractor = SplitMlpExtractor(
            net.model["dim"], net.separate_actor_critic, self.net_arch["pi"], self.net_arch["vf"], self.activation_fn
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(network=self.network)
        for key in ("features_extractor_class", "features_extractor_kwargs", "ortho_init", "normalize_images"):
            data.pop(key, None)
        return data

    @property
    def mae(self) -> MAE:
        return self.features_extractor.mae

    @property
    def amp_dtype(self) -> torch.dtype | None:
        return self.features_extractor.amp_dtype

    @amp_dtype.setter
    def amp_dtype(self, dtype: torch.dtype | None) -> None:
        self.features_extractor.amp_dtype = dtype

    def evaluate_features(
        self, features: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``evaluate_actions`` past the extractor, in fp32 whatever precision made ``features``."""
        latent_pi, latent_vf = self.mlp_extractor(features.float())
        distribution = self._get_action_dist_from_latent(latent_pi)
        return self.value_net(latent_vf), distribution.log_prob(actions), distribution.entropy()

    def evaluate_tokens(
        self, tokens: dict[str, torch.Tensor], actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``evaluate_actions`` from precomputed tokens, so that the MAE and PPO losses of one
        minibatch share a single CNN pass (same gradients as two passes, half the CNN cost)."""
        return self.evaluate_features(self.features_extractor.features_from_tokens(tokens), actions)
