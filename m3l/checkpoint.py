"""Checkpoints that a killed run can always resume from, and that evaluation can load alone.

A checkpoint is written to a temp file in the same directory, fsynced, then ``os.replace``d into
``step_<N>.pt``: a kill leaves either the old set of files or the new one, never a truncated
``step_<N>.pt``. Loading validates format, completeness and the step count, and resumption falls
back to the previous checkpoint when the newest one is unreadable (ECOSYSTEM: SB3 writes in place).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Any

import torch
from gymnasium import spaces

from m3l.atomic import atomic_write_bytes
from m3l.config import RunConfig
from m3l.methods import get_method
from m3l.models.policy import M3LPolicy

FORMAT = "m3l-checkpoint-v1"
REQUIRED = ("format", "config", "config_hash", "num_timesteps", "policy", "optimizers", "vecnormalize",
            "rng", "spaces", "complete")
STEP_RE = re.compile(r"^step_(\d+)\.pt$")


class CheckpointError(RuntimeError):
    pass


def checkpoint_path(run_dir: str | Path, step: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"step_{step}.pt"


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {**payload, "format": FORMAT, "complete": True}
    missing = [k for k in REQUIRED if k not in payload]
    if missing:
        raise CheckpointError(f"checkpoint payload lacks {missing}")
    atomic_write_bytes(path, lambda f: torch.save(payload, f))
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load and validate; raises CheckpointError on anything a resume could not use."""
    path = Path(path)
    try:
        # Our own files: they hold numpy RNG states and gymnasium spaces, not only tensors.
        payload = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as err:  # truncated zip, bad pickle, missing file
        raise CheckpointError(f"{path}: unreadable ({type(err).__name__}: {err})") from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an {FORMAT} file")
    missing = [k for k in REQUIRED if k not in payload]
    if missing or payload.get("complete") is not True:
        raise CheckpointError(f"{path}: incomplete checkpoint (missing {missing})")
    match = STEP_RE.match(path.name)
    if match and int(match.group(1)) != payload["num_timesteps"]:
        raise CheckpointError(f"{path}: file name says step {match.group(1)}, content {payload['num_timesteps']}")
    return payload


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    """Checkpoints of a run, oldest first (evaluation takes the last 4)."""
    folder = Path(run_dir) / "checkpoints"
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := STEP_RE.match(p.name))]
    return [p for _, p in sorted(found)]


def latest_valid_checkpoint(run_dir: str | Path, config_hash: str | None = None) -> tuple[Path, dict] | None:
    """Newest checkpoint that loads and belongs to ``config_hash``; skipped ones are warned about."""
    for path in reversed(list_checkpoints(run_dir)):
        try:
            payload = load_checkpoint(path)
        except CheckpointError as err:
            warnings.warn(f"skipping invalid checkpoint: {err}", stacklevel=2)
            continue
        if config_hash is not None and payload["config_hash"] != config_hash:
            warnings.warn(f"skipping {path}: made from another config", stacklevel=2)
            continue
        return path, payload
    return None


def policy_kwargs(cfg: RunConfig) -> dict[str, Any]:
    """Policy constructor kwargs from a run config: training and loading build the same net."""
    method = get_method(cfg.method)
    return {
        "model": cfg.model.model_dump(), "policy_streams": method.policy_streams, "attention": method.attention,
        "mask_ratio": cfg.train.mask_ratio, "beta_tactile": cfg.train.beta_tactile, "loss_on": cfg.train.rec_loss,
    }


def build_policy(cfg: RunConfig, observation_space: spaces.Dict, action_space: spaces.Space) -> M3LPolicy:
    """The policy alone (evaluation); lr is irrelevant there, so a constant schedule."""
    return M3LPolicy(observation_space, action_space, lambda _: cfg.train.learning_rate, **policy_kwargs(cfg))


def load_policy(path: str | Path, device: str | torch.device = "cpu") -> tuple[M3LPolicy, RunConfig]:
    """(policy in eval mode, RunConfig) from a checkpoint, for evaluation without the trainer.

    The policy is an sb3 ActorCriticPolicy: ``policy.predict(obs, deterministic=...)`` works on
    frame-stacked observations from :func:`m3l.envfactory.make_env`; ``policy.mae`` holds the MAE.
    """
    payload = load_checkpoint(path, map_location=device)
    cfg = RunConfig.model_validate(payload["config"])
    policy = build_policy(cfg, payload["spaces"]["observation"], payload["spaces"]["action"]).to(device)
    policy.load_state_dict(payload["policy"])
    policy.set_training_mode(False)
    return policy, cfg
