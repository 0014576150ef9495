"""The multimodal encoder shared by the MAE and the policy (docs/fidelity.md#encoder).

Every modality becomes an 8x8 grid of tokens through its own small CNN; all tactile sensors share
one CNN and are told apart only by their learned modality embedding. Tokens are masked *after* the
CNN (early-convolution masking), which is why tokenisation and the transformer are separate calls.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from m3l.catalog import IMAGE_SIZE, TACTILE_SIZE

GRID = 8
IMAGE_PATCH, TACTILE_PATCH = IMAGE_SIZE // GRID, TACTILE_SIZE // GRID
TOKENS_PER_STREAM = GRID * GRID


def sincos_2d(grid: int, dim: int) -> torch.Tensor:
    """Fixed 2D sin-cos table (grid*grid, dim), rows of the grid flattened row-major.

    First half of the channels encodes the row, second half the column; within each half the
    channels interleave sin and cos of frequencies 10000^(-2j/(dim/2)) (docs/fidelity.md#encoder).
    """
    if dim % 4:
        raise ValueError(f"sin-cos embedding needs dim divisible by 4, got {dim}")
    half = dim // 2
    freqs = 10000.0 ** (-torch.arange(0, half, 2, dtype=torch.float64) / half)
    pos = torch.arange(grid, dtype=torch.float64)[:, None] * freqs  # (grid, half/2)
    code = torch.stack([pos.sin(), pos.cos()], dim=-1).flatten(1)  # interleaved, (grid, half)
    rows = code[:, None, :].expand(grid, grid, half)
    cols = code[None, :, :].expand(grid, grid, half)
    return torch.cat([rows, cols], dim=-1).reshape(grid * grid, dim).float()


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not divisible by heads {heads}")
        self.num_heads = heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=False)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        # unbind, then transpose each: the backward stacks the three gradients straight into the
        # (b, n, 3d) layout of qkv's output; permuting first made it stack, then copy once more.
        qkv = self.qkv(x).view(b, n, 3, self.num_heads, d // self.num_heads)
        q, k, v = (t.transpose(1, 2) for t in qkv.unbind(2))
        out = F.scaled_dot_product_attention(q, k, v)  # = softmax(q k^T / sqrt(d_head)) v, fused
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class Block(nn.Module):
    """Pre-norm transformer block: the residual stream is never normalised, only branch inputs."""

    def __init__(self, dim: int, heads: int, mlp_dim: int):
        super().__init__()
        self.norm1, self.attn = nn.LayerNorm(dim), Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_dim), nn.GELU(), nn.Linear(mlp_dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class Transformer(nn.Module):
    """A stack of pre-norm blocks closed by a LayerNorm (the release's vit-pytorch layout)."""

    def __init__(self, dim: int, depth: int, heads: int, mlp_dim: int):
        super().__init__()
        self.blocks = nn.ModuleList(Block(dim, heads, mlp_dim) for _ in range(depth))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for block in self.blocks:
            x = block(x)
        return self.norm(x)


def early_cnn(in_channels: int, dim: int, tactile: bool) -> nn.Sequential:
    """64x64 images or 32x32 taxel maps to an 8x8 grid of dim-channel features.

    The tactile CNN's third conv keeps the resolution (k3 s1) because its input is half the size;
    widths scale with dim (dim/8, dim/4, dim/2) so that tiny test models stay tiny.
    """
    w1, w2, w3 = max(dim // 8, 1), max(dim // 4, 1), max(dim // 2, 1)
    third = nn.Conv2d(w2, w3, 3, 1, 1) if tactile else nn.Conv2d(w2, w3, 4, 2, 1)
    return nn.Sequential(
        nn.Conv2d(in_channels, w1, 4, 2, 1), nn.ReLU(),
        nn.Conv2d(w1, w2, 4, 2, 1), nn.ReLU(),
        third, nn.ReLU(),
        nn.Conv2d(w3, dim, 1),
    )


def patchify(x: torch.Tensor, patch: int) -> torch.Tensor:
    """(B, C, H, W) -> (B, patches, patch*patch*C), patches row-major, channel fastest inside."""
    b, c, h, w = x.shape
    # Through the (B, H, W, C) view: free for the channels-last inputs of split_obs, and the
    # copy below then reads runs of C contiguous values instead of gathering every channel.
    x = x.permute(0, 2, 3, 1).reshape(b, h // patch, patch, w // patch, patch, c)
    return x.permute(0, 1, 3, 2, 4, 5).reshape(b, (h // patch) * (w // patch), patch * patch * c)


def unpatchify(x: torch.Tensor, patch: int, channels: int, size: int) -> torch.Tensor:
    """Inverse of :func:`patchify` for square inputs: (B, P, p*p*C) -> (B, C, H, W)."""
    b, g = x.shape[0], size // patch
    return x.reshape(b, g, g, patch, patch, channels).permute(0, 5, 1, 3, 2, 4).reshape(b, channels, size, size)


def attention_groups(streams: list[str], attention: str) -> list[list[str]]:
    """The streams that go through one transformer call together, in token order.

    ``"joint"``: all of ``streams`` in one call (M3L); ``"per_modality"``: the image, then the
    tactile streams, so that vision and touch never attend to each other (``sequential``; see
    m3l/methods.py). A modality absent from ``streams`` gets no group.
    """
    if attention == "joint":
        return [list(streams)]
    if attention != "per_modality":
        raise ValueError(f"unknown attention {attention!r}; choose 'joint' or 'per_modality'")
    tactile = [s for s in streams if s != "image"]
    return [g for g in (["image"] if "image" in streams else [], tactile) if g]


class MultimodalEncoder(nn.Module):
    """Early CNNs + positional/modality embeddings + ViT over whichever streams it is handed.

    Streams are named ``image`` and ``tactile0..S-1``; callers choose which streams go through one
    transformer call together, which is how the ``sequential`` baseline keeps modalities apart.
    """

    def __init__(
        self,
        num_tactile: int,
        frame_stack: int,
        dim: int = 256,
        depth: int = 4,
        heads: int = 4,
        mlp_dim: int = 512,
        conv_scale: float | None = None,
    ):
        super().__init__()
        self.num_tactile, self.frame_stack, self.dim = num_tactile, frame_stack, dim
        channels = 3 * frame_stack
        self.image_cnn = early_cnn(channels, dim, tactile=False)
        self.tactile_cnn = early_cnn(channels, dim, tactile=True) if num_tactile else None
        self.modality = nn.Embedding(1 + num_tactile, dim)
        self.register_buffer("pos", sincos_2d(GRID, dim), persistent=False)
        self.transformer = Transformer(dim, depth, heads, mlp_dim)
        # A remedy (m3l/models/remedies.py), made after every default init and drawing no random
        # number, so that unset the parameters and the state dict are the paper's network's.
        self.conv_scale = None if conv_scale is None else nn.Parameter(torch.tensor(float(conv_scale)))

    @property
    def streams(self) -> list[str]:
        return ["image"] + [f"tactile{s}" for s in range(self.num_tactile)]

    def split_obs(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Frame-stacked env observations -> normalised channel-stacked inputs per stream.

        Images arrive as 0..255 (uint8 storage); taxels as symlog forces, mapped by (x+1)/2 as in
        the release's loader (docs/fidelity.md#observations). Channel index = 3 * frame + component.

        The inputs are laid out channels-last ((B, H, W, C) in memory, shape (B, C, H, W)): the
        image arrives that way, so the layout costs one copy as before, and oneDNN's convolutions
        (the backward of the first one above all) run faster on it (README, Benchmarks). Values are
        unchanged; only the order of the convolutions' float sums differs.
        """
        image = obs["image"]
        b, k = image.shape[:2]
        # (B, k, H, W, 3) -> (B, H, W, k, 3) -> (B, H, W, 3k), viewed as (B, 3k, H, W)
        image = image.permute(0, 2, 3, 1, 4).reshape(b, IMAGE_SIZE, IMAGE_SIZE, 3 * k).permute(0, 3, 1, 2)
        out = {"image": image.float() / 255.0}
        if self.num_tactile and "tactile" in obs:
            tac = obs["tactile"].reshape(b, k, self.num_tactile, 3, TACTILE_SIZE, TACTILE_SIZE)
            # (S, B, H, W, k, 3): each sensor's maps channels-last, as the image, one block each
            tac = (tac.permute(2, 0, 4, 5, 1, 3).contiguous().float() + 1.0) / 2.0
            for s in range(self.num_tactile):
                out[f"tactile{s}"] = tac[s].reshape(b, TACTILE_SIZE, TACTILE_SIZE, 3 * k).permute(0, 3, 1, 2)
        return out

    def tokenize(self, inputs: dict[str, torch.Tensor], streams: list[str] | None = None) -> dict[str, torch.Tensor]:
        """Per stream (B, 64, dim): conv features + modality embedding + 2D sin-cos position."""
        streams = self.streams if streams is None else streams
        tokens = {}
        tactile = [s for s in streams if s != "image"]
        if "image" in streams:
            feat = self._scaled(self.image_cnn(inputs["image"]).flatten(2).transpose(1, 2))
            tokens["image"] = feat + self.modality.weight[0] + self.pos
        if tactile:
            # One batched call: the CNN is shared across sensors, so stacking them is free.
            x = torch.cat([inputs[s] for s in tactile], dim=0)
            feats = self._scaled(self.tactile_cnn(x).flatten(2).transpose(1, 2)).chunk(len(tactile), dim=0)
            for name, feat in zip(tactile, feats):
                tokens[name] = feat + self.modality.weight[1 + int(name[7:])] + self.pos
        return tokens

    def _scaled(self, feat: torch.Tensor) -> torch.Tensor:
        """The early-conv outputs times the learned ``conv_scale`` where that option is on."""
        return feat if self.conv_scale is None else feat * self.conv_scale

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.transformer(tokens)


def count_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


__all__ = [
    "GRID", "IMAGE_PATCH", "TACTILE_PATCH", "TOKENS_PER_STREAM", "MultimodalEncoder", "Transformer",
    "attention_groups", "count_params", "early_cnn", "patchify", "sincos_2d", "unpatchify",
]
