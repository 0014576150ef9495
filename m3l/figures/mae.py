"""Fig. 10 (appendix F): MAE reconstructions of vision and touch from a trained M3L checkpoint.

    python -m m3l.figures.mae CHECKPOINT [--out figures/mae_reconstruction.pdf] [--samples 4]

Rows 1-3: image (original, masked, reconstruction); rows 4-6: touch, the same three. Columns are
observations from a short rollout of the checkpoint's own policy in its train condition, taken at
evenly spaced steps so that contact and no-contact frames both appear. Only the newest of the k
stacked frames is drawn (the MAE reconstructs all k). As in the paper, the mask acts on CNN
features, not pixels: the "masked" row greys out the input region under each masked token (an
8x8 grid: 8x8-pixel image patches, 4x4-taxel tactile patches). Touch is shown as the normal
(pressure) channel of each sensor side by side, in the model's input scale ((symlog + 1) / 2),
with one colour scale per column shared by its three rows.

The reconstruction uses the checkpoint's own MAE modules and its training-time mask counts
(e.g. 60 of 64 image tokens and 61 of 64 per sensor at 95 %) with a fixed seed.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.figure import Figure

from m3l.models.encoder import IMAGE_PATCH, TACTILE_PATCH, TOKENS_PER_STREAM, unpatchify


@torch.no_grad()
def reconstruct(mae: Any, inputs: dict[str, torch.Tensor], seed: int = 0) -> dict[str, dict[str, torch.Tensor]]:
    """Per stream: ``target`` and ``reconstruction`` (B, C, H, W) and ``masked`` (B, 64) bool,
    from the same masking, attention groups and decoder as the training loss (``MAE.predict``)."""
    generator = torch.Generator().manual_seed(seed)
    preds, masked = mae.predict(inputs, generator=generator)
    out: dict[str, dict[str, torch.Tensor]] = {}
    for name, pred in preds.items():
        target = inputs[name]
        c, size = target.shape[1], target.shape[-1]
        patch = IMAGE_PATCH if name == "image" else TACTILE_PATCH
        flags = torch.zeros(pred.shape[0], TOKENS_PER_STREAM, dtype=torch.bool)
        flags.scatter_(1, masked[name], True)
        out[name] = {"target": target, "reconstruction": unpatchify(pred, patch, c, size), "masked": flags}
    return out


def _mask_image(x: np.ndarray, masked: np.ndarray, patch: int, fill: float) -> np.ndarray:
    """Grey out the region under every masked token of an (H, W[, C]) array."""
    out = x.copy()
    grid = x.shape[0] // patch
    for t in np.flatnonzero(masked):
        r, c = divmod(int(t), grid)
        out[r * patch:(r + 1) * patch, c * patch:(c + 1) * patch] = fill
    return out


def collect_observations(policy: Any, cfg: Any, samples: int, steps: int | None = None,
                         seed: int = 0) -> list[dict[str, np.ndarray]]:
    """``samples`` frame-stacked observations at evenly spaced steps of one policy rollout."""
    from m3l.envs.factory import make_env  # noqa: PLC0415

    env = make_env(cfg.task, cfg, seed, "train")
    try:
        obs, _ = env.reset(seed=seed)
        horizon = steps or (cfg.env.max_episode_steps or 60)
        keep = set(np.linspace(0, horizon - 1, samples).round().astype(int).tolist())
        frames = []
        for t in range(horizon):
            if t in keep:
                frames.append({k: np.array(v) for k, v in obs.items()})
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                obs, _ = env.reset()
        while len(frames) < samples:
            frames.append(frames[-1])
        return frames[:samples]
    finally:
        env.close()


def mae_figure(recon: dict[str, dict[str, torch.Tensor]], frame_stack: int) -> Figure:
    """The 6-row grid from :func:`reconstruct`'s output (rows 4-6 absent without touch)."""
    image = recon["image"]
    tactile = sorted(s for s in recon if s != "image")
    b = image["target"].shape[0]
    rows = 3 + (3 if tactile else 0)
    fig = Figure(figsize=(1.9 * b, 1.7 * rows), layout="constrained")
    axes = fig.subplots(rows, b, squeeze=False)
    newest = slice(3 * (frame_stack - 1), 3 * frame_stack)
    labels = ("original", "masked", "reconstruction")
    for j in range(b):
        orig = image["target"][j, newest].permute(1, 2, 0).numpy().clip(0, 1)
        rec = image["reconstruction"][j, newest].permute(1, 2, 0).numpy().clip(0, 1)
        masked = _mask_image(orig, image["masked"][j].numpy(), IMAGE_PATCH, 0.5)
        for i, pic in enumerate((orig, masked, rec)):
            axes[i, j].imshow(pic, interpolation="nearest")
        if tactile:
            normal = 3 * (frame_stack - 1) + 2  # channel (shear x, shear y, normal) of the newest frame
            o = np.concatenate([recon[s]["target"][j, normal].numpy() for s in tactile], axis=1)
            r = np.concatenate([recon[s]["reconstruction"][j, normal].numpy() for s in tactile], axis=1)
            m = np.concatenate([_mask_image(recon[s]["target"][j, normal].numpy(), recon[s]["masked"][j].numpy(),
                                            TACTILE_PATCH, np.nan) for s in tactile], axis=1)
            lo, hi = float(np.nanmin([o.min(), r.min()])), float(np.nanmax([o.max(), r.max()]))
            hi = hi if hi > lo else lo + 1e-6
            cmap = _cmap()
            for i, pic in enumerate((o, m, r)):
                ax = axes[3 + i, j]
                ax.imshow(pic, cmap=cmap, vmin=lo, vmax=hi, interpolation="nearest")
                for k in range(1, len(tactile)):  # separator between sensors
                    ax.axvline(k * pic.shape[0] - 0.5, color="white", linewidth=1)
    for i in range(rows):
        modality = "image" if i < 3 else "touch"
        axes[i, 0].set_ylabel(f"{modality}\n{labels[i % 3]}", fontsize=8)
        for ax in axes[i]:
            ax.set_xticks([])
            ax.set_yticks([])
    if tactile:
        axes[3, 0].set_title("")
    fig.suptitle("MAE reconstructions (newest frame; touch: normal channel, sensors side by side)",
                 fontsize=9)
    return fig


def _cmap():
    import matplotlib  # noqa: PLC0415

    return matplotlib.colormaps["magma"].with_extremes(bad="0.5")  # masked taxels grey, like the image's


def mae_reconstruction(checkpoint: str | Path, out: str | Path, samples: int = 4, seed: int = 0) -> Path:
    """Load ``checkpoint``, roll its policy out, reconstruct, save the PDF; returns its path."""
    from m3l.figures.results import save_pdf  # noqa: PLC0415
    from m3l.runs.checkpoint import load_policy  # noqa: PLC0415

    policy, cfg = load_policy(checkpoint)
    frames = collect_observations(policy, cfg, samples, seed=seed)
    batch = {k: torch.as_tensor(np.stack([f[k] for f in frames])) for k in frames[0]}
    inputs = policy.mae.encoder.split_obs(batch)
    recon = reconstruct(policy.mae, inputs, seed)
    fig = mae_figure(recon, cfg.train.frame_stack)
    fig.text(0.5, -0.01, f"{cfg.run_id}, checkpoint {Path(checkpoint).name}", ha="center", fontsize=7)
    return save_pdf(fig, out)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--out", type=Path, default=Path("figures/mae_reconstruction.pdf"))
    parser.add_argument("--samples", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    print(mae_reconstruction(args.checkpoint, args.out, args.samples, args.seed))


if __name__ == "__main__":
    main()
