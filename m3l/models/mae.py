"""Masked autoencoder over vision and touch tokens (docs/fidelity.md#masking,
docs/fidelity.md#reconstruction-loss).

The mask is drawn on the CNN features, per sample and per stream, with fixed counts per stream
(stratified), so every sample keeps a few image tokens and a few tokens of every sensor.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from m3l.models.encoder import (
    GRID,
    IMAGE_PATCH,
    TACTILE_PATCH,
    TOKENS_PER_STREAM,
    MultimodalEncoder,
    Transformer,
    attention_groups,
    patchify,
    sincos_2d,
)
from m3l.models.network import NetworkConfig, RecLoss


def mask_counts(num_streams: int, ratio: float) -> dict[str, int]:
    """Masked tokens per stream, the release's arithmetic: 60 image / 61 per sensor at 95%.

    floor(ratio * N) tokens are masked in total; the image gets its proportional share (rounded
    down) and the sensors split the rest, so 192 tokens -> 60 + 61 + 61 (10 visible).
    """
    n = num_streams * TOKENS_PER_STREAM
    total = math.floor(ratio * n)
    image = math.floor(total * TOKENS_PER_STREAM / n)
    counts = {"image": image}
    if num_streams > 1:
        per_sensor = (total - image) // (num_streams - 1)
        counts.update({f"tactile{s}": per_sensor for s in range(num_streams - 1)})
    return counts


class MAE(nn.Module):
    """Encoder (shared with the policy) + decoder + pixel/taxel heads.

    ``rec_loss="all"`` scores every patch as the release's early-conv path does; ``"masked"`` scores
    only masked patches as in the MAE paper (docs/fidelity.md#reconstruction-loss). ``attention``
    sets :attr:`groups`, the streams encoded together (:func:`attention_groups`), which the
    training loss and the reconstruction figure both use.
    """

    def __init__(
        self,
        encoder: MultimodalEncoder,
        decoder_dim: int = 256,
        decoder_depth: int = 3,
        decoder_heads: int = 4,
        decoder_mlp_dim: int = 1024,
        mask_ratio: float = 0.95,
        beta_tactile: float = 10.0,
        rec_loss: RecLoss = "all",
        attention: str = "joint",
    ):
        super().__init__()
        self.encoder = encoder
        self.mask_ratio, self.beta_tactile, self.rec_loss = mask_ratio, beta_tactile, rec_loss
        self.groups = attention_groups(encoder.streams, attention)
        self.counts = mask_counts(len(encoder.streams), mask_ratio)
        d, k = decoder_dim, encoder.frame_stack
        self.enc_to_dec = nn.Identity() if d == encoder.dim else nn.Linear(encoder.dim, d)
        self.mask_token = nn.Parameter(torch.randn(d))
        self.dec_modality = nn.Embedding(1 + encoder.num_tactile, d)
        self.register_buffer("dec_pos", sincos_2d(GRID, d), persistent=False)
        self.decoder = Transformer(d, decoder_depth, decoder_heads, decoder_mlp_dim)
        self.to_pixels = nn.Linear(d, IMAGE_PATCH * IMAGE_PATCH * 3 * k)
        self.to_taxels = nn.Linear(d, TACTILE_PATCH * TACTILE_PATCH * 3 * k) if encoder.num_tactile else None

    def _decode_stream(self, name: str, visible: torch.Tensor, vis_idx: torch.Tensor) -> torch.Tensor:
        b = visible.shape[0]
        full = self.mask_token.expand(b, TOKENS_PER_STREAM, -1)
        full = full.scatter(1, vis_idx[..., None].expand(-1, -1, full.shape[-1]), visible)
        index = 0 if name == "image" else 1 + int(name[7:])
        return full + self.dec_modality.weight[index] + self.dec_pos

    def predict(
        self,
        inputs: dict[str, torch.Tensor],
        tokens: dict[str, torch.Tensor] | None = None,
        groups: list[list[str]] | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """Patch predictions and masked token indices per stream, under fresh random masks.

        ``tokens`` may be passed in when the caller already ran the CNNs on the same batch (the
        PPO loss of M3L uses the very same features); ``groups`` overrides :attr:`groups`, the
        streams that attend to each other (one group = M3L; image and touch apart = sequential).
        """
        enc = self.encoder
        streams = [s for s in enc.streams if s in inputs]
        if tokens is None:
            tokens = enc.tokenize(inputs, streams)
        groups = [[s for s in g if s in streams] for g in (self.groups if groups is None else groups)]
        b = next(iter(tokens.values())).shape[0]
        device = next(iter(tokens.values())).device

        masked_idx, preds = {}, {}
        for group in groups:
            if not group:
                continue
            visible, vis_idx = [], {}
            for name in group:
                order = torch.rand(b, TOKENS_PER_STREAM, device=device, generator=generator).argsort(1)
                m = self.counts[name]
                masked_idx[name], vis_idx[name] = order[:, :m], order[:, m:]
                tok = tokens[name]
                visible.append(tok.gather(1, vis_idx[name][..., None].expand(-1, -1, tok.shape[-1])))
            encoded = self.enc_to_dec(enc(torch.cat(visible, dim=1)))
            parts = encoded.split([vis_idx[n].shape[1] for n in group], dim=1)
            full = torch.cat([self._decode_stream(n, p, vis_idx[n]) for n, p in zip(group, parts)], 1)
            decoded = self.decoder(full).split(TOKENS_PER_STREAM, dim=1)
            for name, dec in zip(group, decoded):
                preds[name] = (self.to_pixels if name == "image" else self.to_taxels)(dec)
        return preds, masked_idx

    def forward(
        self,
        inputs: dict[str, torch.Tensor],
        tokens: dict[str, torch.Tensor] | None = None,
        groups: list[list[str]] | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Reconstruction loss MSE_pixels + beta_T * MSE_taxels over ``inputs``' streams."""
        preds, masked_idx = self.predict(inputs, tokens, groups, generator)
        streams = [s for s in self.encoder.streams if s in inputs]
        device = next(iter(preds.values())).device

        stats: dict[str, torch.Tensor] = {}
        loss = torch.zeros((), device=device)
        tactile = [s for s in streams if s != "image"]
        if "image" in streams:
            stats["rec_image"] = self._mse(preds["image"], patchify(inputs["image"], IMAGE_PATCH), masked_idx["image"])
            loss = loss + stats["rec_image"]
        if tactile:
            pred = torch.cat([preds[s] for s in tactile], dim=1)
            target = torch.cat([patchify(inputs[s], TACTILE_PATCH) for s in tactile], dim=1)
            # Indices into the concatenation: sensor s's patches sit at offset 64 * s.
            idx = torch.cat([masked_idx[s] + TOKENS_PER_STREAM * i for i, s in enumerate(tactile)], 1)
            stats["rec_tactile"] = self._mse(pred, target, idx)
            loss = loss + self.beta_tactile * stats["rec_tactile"]
        return loss, stats

    def _mse(self, pred: torch.Tensor, target: torch.Tensor, masked: torch.Tensor) -> torch.Tensor:
        if self.rec_loss == "masked":
            idx = masked[..., None].expand(-1, -1, pred.shape[-1])
            pred, target = pred.gather(1, idx), target.gather(1, idx)
        return F.mse_loss(pred, target)


def reconstruction_objective(encoder: MultimodalEncoder, network: NetworkConfig) -> MAE:
    """The paper's representation objective (every method's unless it names another): the MAE
    over ``encoder``, sized by the model block, masked and weighted by the train block."""
    model = network.model
    return MAE(encoder, model["decoder_dim"], model["decoder_depth"], model["decoder_heads"],
               model["decoder_mlp_dim"], network.mask_ratio, network.beta_tactile, network.rec_loss,
               network.attention)
