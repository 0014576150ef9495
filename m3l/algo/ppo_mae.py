"""PPO whose every minibatch also trains the MAE (docs/fidelity.md#update).

``update="joint"`` (release default, paper eq. 1): L = L_rep + L_PPO on the same minibatch, one
backward, global-norm clipping over all parameters, one Adam step. The CNNs run once per minibatch
and feed both losses; the release ran them twice on identical inputs, which gives the same
gradient at twice the CNN cost.

``update="separate"`` (the hand variant, paper n = 16): n MAE steps with their own Adam (no
clipping) on consecutive chunks of the minibatch, then one PPO step with the policy optimizer.

``amp_dtype=torch.bfloat16`` (``train.amp: bf16``) autocasts the CNNs, the encoder, the decoder
and the policy's transformer layer in the update and in the rollout forward, on CPU as on GPU;
weights, gradients and Adam stay fp32, and so do the MLP heads, the action distribution and the
losses (see :class:`M3LPolicy`). fp32 (``None``) is the default, for fidelity.

``compile=True`` wraps the encoder, the decoder and the policy's transformer layer(s) in
``torch.compile`` in place (state-dict keys unchanged). It is a benchmark switch, not a spec key:
where it was measured it paid a long compile for no gain (README, Benchmarks;
docs/fidelity.md#precision), so ``benchmarks/update_throughput.py`` keeps measuring it where it
might pay.

Every update also logs ``feature_spread`` (train_log.csv, TensorBoard's ``train/``): how much the
pooled policy features vary across each minibatch's states relative to their size, next to sb3's
``explained_variance`` of the critic; both near 0 mean an open-loop policy (m3l.evaluation.look).

``micro_batch`` splits a minibatch into chunks whose gradients accumulate before the one step.
Every loss term is a mean over samples with the same element count per sample, so weighting each
chunk by its share of the minibatch reproduces the full-batch gradient; only activation memory
shrinks. Advantages are normalised over the whole minibatch first, as sb3 does.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.utils import explained_variance

from m3l.models.policy import M3LPolicy, amp_context
from m3l.models.remedies import ReferenceNorm


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """torch's intra-op threads set to ``n`` for the block (None: unchanged), then restored."""
    if n is None:
        yield
        return
    before = th.get_num_threads()
    th.set_num_threads(n)
    try:
        yield
    finally:
        th.set_num_threads(before)


def feature_spread(features: th.Tensor) -> th.Tensor:
    """Std across the batch's states (mean over feature dims) over the mean |feature|: the
    training-time twin of the evaluation's ``feature_spread`` (m3l.evaluation.look), from the
    features the update computes anyway. Near 1e-3 the heads see one vector whatever the state."""
    f = features.float()
    return f.std(0, unbiased=False).mean() / (f.mean(0).abs().mean() + 1e-30)


class PPOMAE(PPO):
    """sb3 PPO with the MAE loss folded into ``train()``; rollouts are sb3's unchanged.

    ``mae_seed`` seeds the generator that draws the masks, kept apart from torch's global RNG
    (which samples actions) so that either can be checkpointed and restored on its own.
    """

    policy: M3LPolicy

    def __init__(
        self,
        policy: type[M3LPolicy] | str,
        env: Any,
        *,
        reconstruction: bool = True,
        update: str = "joint",
        rep_steps: int = 16,
        micro_batch: int | None = None,
        mae_seed: int = 0,
        amp_dtype: th.dtype | None = None,
        compile: bool = False,
        update_threads: int | None = None,
        **kwargs: Any,
    ):
        self.reconstruction, self.update, self.rep_steps = reconstruction, update, rep_steps
        self.update_threads = update_threads
        self.micro_batch, self.amp_dtype, self.compile = micro_batch, amp_dtype, compile
        self.mae_seed = mae_seed
        self.train_stats: dict[str, float] = {}
        self.share_cnn = True  # False re-runs the CNNs for the MAE loss, as the release did (benchmarks)
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        self.mae_optimizer = None
        if self.reconstruction and self.update == "separate":
            # The release's plain Adam (eps 1e-8) over the MAE only; it never clips.
            self.mae_optimizer = th.optim.Adam(self.policy.mae.parameters(), lr=self.lr_schedule(1))
        self.mae_generator = th.Generator(device=self.device).manual_seed(self.mae_seed)
        self.policy.amp_dtype = self.amp_dtype
        if self.compile:
            self.compile_modules()

    def compile_modules(self) -> None:
        """torch.compile the transformers (encoder, decoder, policy layers), where the FLOPs are.

        Module.compile() compiles in place, so parameter names (checkpoints) stay as they are.
        """
        self.compile = True
        extractor = self.policy.features_extractor
        for module in (extractor.mae.encoder.transformer, extractor.mae.decoder, *extractor.policy_transformers):
            module.compile()

    def _autocast(self) -> contextlib.AbstractContextManager:
        return amp_context(self.device, self.amp_dtype)

    def collect_rollouts(
        self, env: Any, callback: Any, rollout_buffer: Any, n_rollout_steps: int
    ) -> bool:
        """sb3's rollout under inference mode: the per-step forward (batch = n_envs) keeps no
        autograd bookkeeping at all (sb3 only disables gradients); bf16 where enabled comes from
        the policy's ``amp_dtype``. A running feature norm gathers the rollout's states here
        only; :meth:`train` merges them after the update."""
        norm = self.policy.features_extractor.norm  # model.feature_norm (m3l/models/remedies.py)
        if norm is not None:
            norm.tracking = norm.gathers
        try:
            with th.inference_mode():
                return super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
        finally:
            if norm is not None:
                norm.tracking = False

    def _rep_loss(self, obs: dict[str, th.Tensor], tokens: dict | None = None, inputs: dict | None = None):
        mae = self.policy.mae
        inputs = mae.encoder.split_obs(obs) if inputs is None else inputs
        return mae(inputs, tokens, generator=self.mae_generator)

    def _ppo_terms(self, values, log_prob, entropy, data, advantages, clip_range, clip_range_vf):
        ratio = th.exp(log_prob - data.old_log_prob)
        policy_loss = -th.min(advantages * ratio, advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)).mean()
        values = values.flatten()
        if clip_range_vf is not None:
            values = data.old_values + th.clamp(values - data.old_values, -clip_range_vf, clip_range_vf)
        value_loss = F.mse_loss(data.returns, values)
        entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
        loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
        with th.no_grad():
            log_ratio = log_prob - data.old_log_prob
            stats = {
                "pg_loss": policy_loss.detach(), "value_loss": value_loss.detach(), "entropy_loss": entropy_loss.detach(),
                "approx_kl": th.mean((th.exp(log_ratio) - 1) - log_ratio),
                "clip_fraction": th.mean((th.abs(ratio - 1) > clip_range).float()),
            }
        return loss, stats

    def _chunks(self, n: int, size: int | None) -> list[slice]:
        size = n if not size else size
        return [slice(i, min(i + size, n)) for i in range(0, n, size)]

    @property
    def joint_rep(self) -> bool:
        """Whether the MAE loss rides on the PPO step (joint schedule) rather than its own steps."""
        return self.reconstruction and self.update == "joint"

    def train(self) -> None:
        """sb3's update, the one override: per minibatch, the separate schedule's MAE steps (if
        any), then one clipped optimizer step on the PPO loss (plus the MAE loss when joint).
        ``update_threads`` applies here only: the env workers are idle during the update.

        A running feature norm merges the rollout's states only after the update: the update
        must see the policy that acted, so that PPO's ratio starts at exactly 1. Merged before it
        (as until 2026-12-20), each merge moved the normalisation between the rollout and its
        update; on the hand (cpu_hand_look, vision-only, seed 0) the first three updates' KL was
        5.1, 3.1 and 2.2 instead of 1.8, 0.24 and 0.05; later, when the statistics settle, the
        two orders clip alike (~45-51%, where the paper's network clips ~24% on the same env and
        seed: the remedy, not the schedule, doubles it). A reference norm keeps its reference
        states there, after the first update."""
        with torch_threads(self.update_threads):
            self._train_epochs()
            norm = self.policy.features_extractor.norm
            if isinstance(norm, ReferenceNorm):
                self._capture_reference(norm)
            elif norm is not None:
                norm.commit()

    def _capture_reference(self, norm: ReferenceNorm) -> None:
        """After the first update, ``model.feature_norm: reference`` keeps its reference states:
        evenly spread over the first rollout (env-major, as sb3 flattens it)."""
        if bool(norm.captured):
            return
        buffer = self.rollout_buffer
        rows = np.linspace(0, buffer.buffer_size * buffer.n_envs - 1, norm.size).round().astype(np.int64)
        norm.capture(buffer._get_samples(rows).observations)
        with self._autocast():
            self.policy.features_extractor.measure_reference()

    def _train_epochs(self) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.policy.optimizer] + ([self.mae_optimizer] if self.mae_optimizer else [])
        self._update_learning_rate(optimizers)
        clip_range = self.clip_range(self._current_progress_remaining)
        clip_range_vf = None if self.clip_range_vf is None else self.clip_range_vf(self._current_progress_remaining)

        sums: dict[str, list[float]] = {}
        continue_training = True
        for epoch in range(self.n_epochs):
            for data in self.rollout_buffer.get(self.batch_size):
                if self.mae_optimizer is not None:  # n representation steps, then PPO
                    self._separate_rep_steps(data, sums)
                batch_stats = self._minibatch_gradients(data, clip_range, clip_range_vf)
                self._accumulate(sums, batch_stats, 1.0)

                if self.target_kl is not None and batch_stats["approx_kl"] > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl")
                    break
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
            self._n_updates += 1
            if not continue_training:
                break
        self._record_train_stats(sums, clip_range)

    def _separate_rep_steps(self, data: Any, sums: dict[str, list[float]]) -> None:
        """The separate schedule: ``rep_steps`` MAE steps on consecutive chunks of the minibatch,
        with the MAE's own Adam, before the PPO step sees the batch."""
        for part in self._chunks(len(data.advantages), max(self.batch_size // self.rep_steps, 1)):
            self.mae_optimizer.zero_grad()
            with self._autocast():
                rep, rep_stats = self._rep_loss({k: v[part] for k, v in data.observations.items()})
            rep.backward()
            self.mae_optimizer.step()
            self._accumulate(sums, dict(rep_loss=rep.detach(), **rep_stats), 1.0)

    def _minibatch_gradients(self, data: Any, clip_range: float, clip_range_vf: float | None) -> dict[str, th.Tensor]:
        """Fresh gradients of one minibatch's loss, accumulated over its micro-batches (each
        weighted by its share); returns the minibatch's stats, weighted the same way."""
        n = len(data.advantages)
        actions = data.actions
        if isinstance(self.action_space, spaces.Discrete):
            actions = actions.long().flatten()
        advantages = data.advantages
        if self.normalize_advantage and n > 1:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)

        self.policy.optimizer.zero_grad()
        batch_stats: dict[str, th.Tensor] = {}
        for part in self._chunks(n, self.micro_batch):
            w = (part.stop - part.start) / n
            obs = {k: v[part] for k, v in data.observations.items()}
            sub = type(data)(obs, data.actions[part], data.old_values[part], data.old_log_prob[part],
                             advantages[part], data.returns[part])
            loss, stats = self._chunk_loss(sub, actions[part], clip_range, clip_range_vf)
            (w * loss).backward()
            for key, value in stats.items():
                batch_stats[key] = batch_stats.get(key, 0.0) + w * value.float()
        return batch_stats

    def _chunk_loss(self, sub: Any, actions: th.Tensor, clip_range: float,
                    clip_range_vf: float | None) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        """PPO loss of one micro-batch (``sub``, its advantages already normalised), plus the MAE
        loss under the joint schedule, both from one CNN pass."""
        policy, encoder = self.policy, self.policy.mae.encoder
        joint_rep = self.joint_rep
        # Streams the CNNs must see: the MAE's (all of the env's) when it trains on this batch.
        token_streams = encoder.streams if joint_rep else policy.features_extractor.streams
        with self._autocast():  # the heavy part; heads and losses below in fp32
            inputs = encoder.split_obs(sub.observations)
            tokens = encoder.tokenize(inputs, token_streams)
            features = policy.features_extractor.features_from_tokens(tokens)
            if joint_rep:
                shared = tokens if self.share_cnn else None
                rep, rep_stats = self._rep_loss(sub.observations, shared, inputs)
        values, log_prob, entropy = policy.evaluate_features(features, actions)
        loss, stats = self._ppo_terms(values, log_prob, entropy, sub, sub.advantages, clip_range, clip_range_vf)
        stats["feature_spread"] = feature_spread(policy.features_extractor.pooled(features.detach()))
        if joint_rep:
            loss = loss + rep.float()
            stats.update(rep_loss=rep.detach(), **rep_stats)
        return loss, stats

    def _record_train_stats(self, sums: dict[str, list[float]], clip_range: float) -> None:
        """Means over the update's minibatches, plus sb3's end-of-update figures, to the logger
        and to ``train_stats``."""
        stats = {k: float(np.mean(v)) for k, v in sums.items()}
        stats["explained_variance"] = float(
            explained_variance(self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten())
        )
        stats["std"] = th.exp(self.policy.log_std).mean().item()
        stats["clip_range"] = float(clip_range)
        self.train_stats = stats
        for key, value in stats.items():
            self.logger.record(f"train/{key}", value)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")

    @staticmethod
    def _accumulate(sums: dict[str, list[float]], stats: dict[str, Any], scale: float) -> None:
        for key, value in stats.items():
            sums.setdefault(key, []).append(float(value.detach() if th.is_tensor(value) else value) * scale)
