"""Options against blind policy features at small budgets (the ``model:`` block's remedy keys).

At initialisation the pooled policy features of the paper's network are nearly the same vector in
every state (their spread across states is ~1e-3 of their size, as in the authors' release): each
token is an early-conv output of ~0.05 per element plus a modality embedding (N(0, 1)) and sin-cos
positions of ~1, so less than 1% of it depends on the state, and the mean over the tokens shrinks
that further. The paper's 3e6 steps grow the representation out of it; budgets that fit a small
machine do not, and the policy stays open-loop (m3l.evaluation.look). Each option attacks one link
of that chain; every one is off by default, so the paper's network, its checkpoints and its config
hashes are unchanged (docs/evidence/look_probes/ has the probes that chose among them):

* ``feature_norm: running``: :class:`RunningNorm` on the pooled features, so that the heads see
  their variation across states at unit scale, however small it is next to their mean.
* ``feature_norm: reference``: :class:`ReferenceNorm`, statistics of a fixed set of reference
  states measured through the current weights at every minibatch, so that the drift cancels
  within an update too.
* ``feature_norm: reference_grad``: :class:`ReferenceGradNorm`, the same statistics with the
  gradient through them (batch normalisation's rule), so that the encoder cannot shrink the
  features' spread for free.
* ``conv_scale``: a learned scalar on the early-conv outputs, initialised at the given value, so
  that the state-dependent part of a token starts comparable to the embeddings.

Three more candidates were probed and dropped (docs/evidence/look_probes/): a smaller init of the
modality embedding (the sin-cos positions, not the embedding, dominate the token), attention
pooling with a learned query (at initialisation it is the mean, and 512 steps did not move it),
and statistics re-measured on each rollout after its update (``refit``: the policy looked, but
within each update the drift moved its standardised input so far that PPO's KL was 1.1-4.0).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

FEATURE_NORM_WINDOW = 4096
"""States over which :class:`RunningNorm`'s statistics average (past that, an exponential moving
average with this horizon): a few rollouts at the CPU scale, an eighth of one at the paper's, long
enough to be steady within an update, short enough to follow the encoder as it learns."""


class RunningNorm(nn.Module):
    """Centre and scale features by running per-dimension statistics, no gradient through them.

    The statistics are buffers (saved in checkpoints, moved with the module). While ``tracking``
    is on (the learner's rollouts) each batch's moments are gathered aside, and :meth:`commit`
    merges them after the update that follows the rollout: the normalisation is fixed during a
    rollout, during its update (the ratio of PPO's first minibatch is exactly 1) and in
    evaluation, and a checkpoint (saved after the update) holds what the next rollout uses. A
    normalisation that moved within the rollout would let the critic fit the drift of the
    statistics instead of the state (measured: docs/evidence/look_probes/). Until the first commit
    the statistics are mean 0, variance 1, the identity, so the first rollout is the paper's.
    The gradient reaches the encoder scaled by 1/std, which is the point: the state-dependent part
    of the features is what the heads learn on. ``eps`` is below the variances it meets (~1e-7 at
    initialisation) and above float32's rounding of features of size ~1, so a constant dimension
    stays finite.
    """

    gathers = True
    """Whether the learner's rollouts feed the statistics (``tracking``); :class:`ReferenceNorm`'s do not."""

    @classmethod
    def for_extractor(cls, dim: int, observation_space: Any) -> RunningNorm:
        """The norm an extractor with ``dim`` pooled features and this observation space builds."""
        return cls(dim)

    def __init__(self, dim: int, eps: float = 1e-10, window: int = FEATURE_NORM_WINDOW) -> None:
        super().__init__()
        self.eps, self.window, self.tracking = eps, window, False
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self._pending: list[torch.Tensor] = []

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge a batch's statistics now (Chan et al.'s parallel update, the count capped at
        ``window``); the first batch replaces the identity."""
        x = x.detach().float()
        b = x.shape[0]
        mean, var = x.mean(0), x.var(0, unbiased=False)
        n = float(self.count)
        w = b / (n + b)
        delta = mean - self.mean
        self.var.copy_((1 - w) * self.var + w * var + w * (1 - w) * delta ** 2 if n else var)
        self.mean.copy_(self.mean + w * delta if n else mean)
        self.count.fill_(min(n + b, self.window))

    @torch.no_grad()
    def commit(self) -> None:
        """Merge the batches gathered since the last commit, as one batch."""
        if self._pending:
            self.update(torch.cat(self._pending))
        self._pending = []

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.tracking:
            self._pending.append(x.detach().float().clone())
        return (x - self.mean) / torch.sqrt(self.var + self.eps)

    def undo(self, y: torch.Tensor) -> torch.Tensor:
        """The features before the norm (its statistics as they are now): what the look
        diagnostics measure, since standardised features have mean 0 and a spread of 1 by design."""
        return y * torch.sqrt(self.var + self.eps) + self.mean


REFERENCE_STATES = 32
"""States in :class:`ReferenceNorm`'s reference set: enough for per-dimension moments, few enough
that measuring them (a forward pass without gradient per minibatch) is a few % of an update at
the CPU scale's minibatches of 120 (``benchmarks/feature_norm_cost.py``: within its noise)."""


class ReferenceNorm(RunningNorm):
    """Centre and scale features by those of a fixed set of reference states under the current
    encoder (Salimans et al. 2016's virtual batch normalisation), no gradient through them.

    Why: on the door the pooled features of the same states moved between checkpoints 5 updates
    apart by 110-200x their spread across states, while their state-dependent part changed by
    0.4-0.7x of it (measured on cpu_door_look's vision-only remedy run): the drift is common to
    all states. A running norm counts that drift as variance (its std was 120-240x the spread,
    the heads saw a near-constant input); statistics re-measured once per update (the dropped
    ``refit``) follow it only between updates, and within an update the encoder's steps moved
    the heads' standardised input by many units (KL 1.1-4.0 per update). Measured through the
    current weights at every minibatch, the reference states carry the same common part as the
    batch, so it cancels, step by step.

    The reference states are taken from the first rollout, evenly spread over it, after the first
    update (:meth:`capture`); until then the norm is the identity and the first rollout is the
    paper's. They are buffers, so checkpoints and resumes carry them. The statistics are
    re-measured whenever the weights have changed since the last measurement (the extractor
    keys them on the parameters' versions); ``mean`` and ``var`` hold the latest, so
    :meth:`undo` and the look diagnostics work as for the other norms. Cost: a forward pass of
    the reference states per minibatch of an update, once per rollout and once per evaluated
    checkpoint, no backward.
    """

    gathers = False
    differentiates = False
    """Whether the gradient passes through the statistics (:class:`ReferenceGradNorm`)."""

    @classmethod
    def for_extractor(cls, dim: int, observation_space: Any) -> ReferenceNorm:
        return cls(dim, observation_space)

    def __init__(self, dim: int, observation_space: Any, size: int = REFERENCE_STATES, eps: float = 1e-10) -> None:
        super().__init__(dim, eps)
        self.size, self.keys = size, list(observation_space.spaces)
        for key, space in observation_space.spaces.items():
            self.register_buffer(f"reference_{key}", torch.zeros((size, *space.shape), dtype=_torch_dtype(space.dtype)))
        self.register_buffer("captured", torch.zeros((), dtype=torch.bool))
        self.measured_at: tuple | None = None

    def reference(self) -> dict[str, torch.Tensor]:
        return {key: getattr(self, f"reference_{key}") for key in self.keys}

    @torch.no_grad()
    def capture(self, obs: dict[str, torch.Tensor]) -> None:
        """Keep ``size`` of these states, evenly spread, as the reference set."""
        n = len(next(iter(obs.values())))
        rows = torch.linspace(0, n - 1, self.size).round().long()
        for key, value in self.reference().items():
            value.copy_(obs[key][rows].to(value.dtype))
        self.captured.fill_(True)
        self.measured_at = None

    @torch.no_grad()
    def fit(self, x: torch.Tensor) -> None:
        """The reference states' pooled features under the current weights become the statistics."""
        x = x.detach().float()
        self.mean.copy_(x.mean(0))
        self.var.copy_(x.var(0, unbiased=False))
        self.count.fill_(x.shape[0])


class ReferenceGradNorm(ReferenceNorm):
    """:class:`ReferenceNorm` with the gradient through the reference statistics while the
    learner differentiates, as batch normalisation's statistics are; rollouts, evaluation and
    the look diagnostics see the same numbers as ``reference``.

    Why: without it the standardised output is not invariant to the features' scale from the
    gradient's point of view. A policy that cannot yet use the state gains by making its input
    vary less (an action that does not wander with noise), so the gradient shrinks the features'
    spread across states; the next measurement rescales it to 1 and the gradient shrinks it again.
    Measured on insertion with ``reference`` (vision-only and M3L, seed 0): the spread fell from
    6e-3 of the features' size to 1e-4 in 17 updates and to 2-7e-6 afterwards, and the probe of
    the peg-to-hole offset lost it (R^2 < 0). Through the statistics, a change of any feature's
    scale or offset leaves the heads' input exactly as it was, so its gradient is zero and only
    changes of the features' pattern across states are learned. Cost: the reference states'
    forward pass gets a backward pass too, once per minibatch (32 states beside the minibatch's).
    """

    differentiates = True

    def standardise(self, x: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        """``x`` standardised by the reference features' moments, differentiably; the buffers
        keep a detached copy for :meth:`undo` and the look diagnostics."""
        reference = reference.float()
        mean, var = reference.mean(0), reference.var(0, unbiased=False)
        self.fit(reference)
        return (x - mean) / torch.sqrt(var + self.eps)


def _torch_dtype(dtype: Any) -> torch.dtype:
    return torch.from_numpy(np.zeros(0, dtype=dtype)).dtype


FEATURE_NORMS: dict[str, type[RunningNorm]] = {
    "running": RunningNorm, "reference": ReferenceNorm, "reference_grad": ReferenceGradNorm,
}
"""``model.feature_norm``'s values and the module each builds."""


__all__ = ["FEATURE_NORMS", "FEATURE_NORM_WINDOW", "REFERENCE_STATES", "ReferenceGradNorm", "ReferenceNorm",
           "RunningNorm"]
