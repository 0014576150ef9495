"""Checkpoints that a killed run can always resume from, and that evaluation can load alone.

A checkpoint is written to a temp file in the same directory, fsynced, then ``os.replace``d into
``step_<N>.pt``: a kill leaves either the old set of files or the new one, never a truncated
``step_<N>.pt``. Loading validates format, completeness and the step count, and resumption falls
back to the previous checkpoint when the newest one is unreadable (docs/pitfalls.md#atomic-writes).
What a checkpoint holds is taken from the learner and put back into it here as well
(:func:`capture`, :func:`restore`), beside the checks of what was taken.

Checkpoints are shared (a cluster's results tree, a colleague's run), and unpickling runs whatever
a pickle names, so files are read with ``torch.load(weights_only=True)``: tensors, numbers,
strings and containers only. The few other objects a resume needs (numpy RNG states and running
statistics, gymnasium spaces) are written as tagged dicts of tensors and rebuilt on load;
:func:`save_checkpoint` refuses anything else, so every file it writes is one it can read.
Files of the older ``m3l-checkpoint-v1`` format pickled those objects; ``python -m
m3l.runs.checkpoint --upgrade-trusted PATH...`` rewrites ones you trust.

A file that a safe load refuses is told apart from one that is no checkpoint at all: only a
well-formed torch archive whose pickle parses can be a legacy file, and only such a file is sent
to ``--upgrade-trusted``; anything else (text, a truncated copy, an empty file) is reported as
"corrupt or not a checkpoint". ``python -m m3l.checkpoint`` exits 4 when a file cannot be
upgraded (the code ``m3l.run`` and ``m3l.evaluation.evaluate`` use for a run that cannot be evaluated).
"""

from __future__ import annotations

import argparse
import datetime
import io
import pickle
import pickletools
import random
import sys
import warnings
import zipfile
from collections import OrderedDict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from gymnasium import spaces

from m3l.atomic import atomic_write_bytes, make_dirs
from m3l.methods import get_method
from m3l.models.network import NetworkConfig
from m3l.models.policy import M3LPolicy
from m3l.runs.rundir import STEP_RE, RunDir
from m3l.spec.schema import RunConfig, resolve_stored
from m3l.spec.schema import config_hash as compute_hash

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecNormalize

    from m3l.algo import PPOMAE

FORMAT = "m3l-checkpoint-v2"
LEGACY_FORMAT = "m3l-checkpoint-v1"  # pickled numpy arrays and spaces: loadable only when trusted
REQUIRED = ("format", "config", "config_hash", "num_timesteps", "policy", "optimizers", "vecnormalize",
            "rng", "spaces", "complete")
EXIT_UNUSABLE = 4  # a checkpoint that cannot be read or upgraded; m3l.run and m3l.evaluation.evaluate use it too


class CheckpointError(RuntimeError):
    pass


# --- a payload of tensors, numbers, strings and containers ----------------------------------------

_ARRAY, _SPACE = "__m3l_ndarray__", "__m3l_space__"
_PLAIN = (torch.Tensor, int, float, str, bytes, bool, type(None), torch.Size, torch.dtype)


def _encode(obj: Any, where: str = "payload") -> Any:
    """``obj`` with numpy values and gymnasium spaces as tagged dicts; unchanged objects are kept
    as they are (state dicts keep their ``_metadata``)."""
    if isinstance(obj, np.ndarray | np.generic):  # first: np.float64 is also a float
        arr = np.asarray(obj)
        if arr.dtype.kind not in "biuf":
            raise CheckpointError(f"{where}: a numpy array of dtype {arr.dtype} cannot be stored safely")
        return {_ARRAY: torch.from_numpy(np.array(arr, order="C", copy=True)), "dtype": arr.dtype.str,
                "scalar": isinstance(obj, np.generic)}
    if isinstance(obj, _PLAIN):
        return obj
    if isinstance(obj, spaces.Box):
        return {_SPACE: "Box", "low": _encode(obj.low), "high": _encode(obj.high), "dtype": obj.dtype.str}
    if isinstance(obj, spaces.Discrete):
        return {_SPACE: "Discrete", "n": int(obj.n), "start": int(obj.start)}
    if isinstance(obj, spaces.Dict):
        return {_SPACE: "Dict", "spaces": {k: _encode(v, f"{where}.{k}") for k, v in obj.spaces.items()}}
    if isinstance(obj, dict):
        items = {k: _encode(v, f"{where}.{k}") for k, v in obj.items()}
        if all(items[k] is v for k, v in obj.items()):
            return obj
        return OrderedDict(items) if isinstance(obj, OrderedDict) else items
    if isinstance(obj, list | tuple):
        seq = [_encode(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        if all(a is b for a, b in zip(seq, obj, strict=True)):
            return obj
        return type(obj)(seq) if type(obj) in (list, tuple) else tuple(seq)
    raise CheckpointError(f"{where}: a {type(obj).__module__}.{type(obj).__qualname__} cannot be stored "
                          "safely (tensors, numbers, strings, containers, numpy arrays and Box/Discrete/"
                          "Dict spaces only)")


def _decode(obj: Any) -> Any:
    if isinstance(obj, dict):
        if _ARRAY in obj:
            arr = obj[_ARRAY].numpy().astype(np.dtype(obj["dtype"]), copy=True)
            return arr[()] if obj["scalar"] else arr
        if _SPACE in obj:
            kind = obj[_SPACE]
            if kind == "Box":
                low, high = _decode(obj["low"]), _decode(obj["high"])
                return spaces.Box(low, high, low.shape, np.dtype(obj["dtype"]))
            if kind == "Discrete":
                return spaces.Discrete(obj["n"], start=obj["start"])
            if kind == "Dict":
                return spaces.Dict({k: _decode(v) for k, v in obj["spaces"].items()})
            raise CheckpointError(f"unknown space kind {kind!r}")
        items = {k: _decode(v) for k, v in obj.items()}
        if all(items[k] is v for k, v in obj.items()):
            return obj
        return OrderedDict(items) if isinstance(obj, OrderedDict) else items
    if isinstance(obj, list | tuple):
        seq = [_decode(v) for v in obj]
        return obj if all(a is b for a, b in zip(seq, obj, strict=True)) else type(obj)(seq)
    return obj


def checkpoint_path(run_dir: str | Path, step: int) -> Path:
    return RunDir(run_dir).checkpoint(step)


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically. It is serialised in memory first, so that its size
    is known: a full disk is then named with the free space and the size needed
    (:class:`m3l.atomic.WriteFailed`), not as torch's zip writer's ``unexpected pos``."""
    path = Path(path)
    make_dirs(path.parent)
    payload = {**payload, "format": FORMAT, "complete": True}
    missing = [k for k in REQUIRED if k not in payload]
    if missing:
        raise CheckpointError(f"checkpoint payload lacks {missing}")
    buffer = io.BytesIO()
    torch.save(_encode(payload), buffer)
    data = buffer.getbuffer()
    atomic_write_bytes(path, lambda f: f.write(data), size=data.nbytes)
    return path


def _archive_globals(path: Path) -> list[str]:
    """The classes and callables named by the pickle of a torch archive, read without unpickling.

    Raises CheckpointError when ``path`` is not a whole torch archive with a parseable pickle:
    such a file is damaged or something else, and no loader, trusted or not, can read it.
    """
    def corrupt(why: str) -> CheckpointError:
        return CheckpointError(f"{path}: unreadable: corrupt or not a checkpoint ({why})")

    if not path.is_file():
        raise CheckpointError(f"{path}: no such file")
    try:
        with zipfile.ZipFile(path) as archive:
            pickles = [n for n in archive.namelist() if n.rsplit("/", 1)[-1] == "data.pkl"]
            if len(pickles) != 1:
                raise corrupt("a zip archive, but not one written by torch.save")
            data = archive.read(pickles[0])
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError) as err:
        raise corrupt(f"not a whole zip archive as torch.save writes: {err}") from err
    names, strings = [], []
    try:
        for opcode, arg, _ in pickletools.genops(data):
            if opcode.name == "GLOBAL":
                names.append(arg.replace(" ", "."))
            elif opcode.name == "STACK_GLOBAL" and len(strings) >= 2:
                names.append(f"{strings[-2]}.{strings[-1]}")
            elif isinstance(arg, str):
                strings.append(arg)
    except Exception as err:  # genops raises ValueError and others on damaged data
        raise corrupt(f"its pickle is damaged: {err}") from err
    return names


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load and validate; raises CheckpointError on anything a resume could not use."""
    path = Path(path)
    try:
        # weights_only: a pickle that names any other callable or class is refused, never run
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # truncated zip, bad or unsafe pickle, missing file
        names = _archive_globals(path)  # raises "corrupt or not a checkpoint" for non-archives
        if not isinstance(err, pickle.UnpicklingError):
            raise CheckpointError(f"{path}: unreadable: corrupt or not a checkpoint "
                                  f"({type(err).__name__}: {err})") from err
        foreign = sorted({n for n in names if n.split(".")[0] not in ("torch", "collections", "_codecs")})
        named = f" ({', '.join(foreign[:6])}{', ...' if len(foreign) > 6 else ''})" if foreign else ""
        raise CheckpointError(
            f"{path}: unreadable: it names objects a safe load refuses{named}. A {LEGACY_FORMAT} file "
            "of your own can be rewritten with: python -m m3l.checkpoint --upgrade-trusted PATH") from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an {FORMAT} file")
    payload = _decode(payload)
    missing = [k for k in REQUIRED if k not in payload]
    if missing or payload.get("complete") is not True:
        raise CheckpointError(f"{path}: incomplete checkpoint (missing {missing})")
    match = STEP_RE.match(path.name)
    if match and int(match.group(1)) != payload["num_timesteps"]:
        raise CheckpointError(f"{path}: file name says step {match.group(1)}, content {payload['num_timesteps']}")
    return payload


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    """Checkpoints of a run, oldest first (evaluation takes the last 4)."""
    return RunDir(run_dir).checkpoint_files()


def latest_valid_checkpoint(run_dir: str | Path, config_hash: str | None = None) -> tuple[Path, dict] | None:
    """Newest checkpoint that loads and belongs to ``config_hash``; skipped ones are warned about."""
    for path in reversed(list_checkpoints(run_dir)):
        try:
            payload = load_checkpoint(path)
        except CheckpointError as err:
            warnings.warn(f"skipping invalid checkpoint: {err}", stacklevel=2)
            continue
        if config_hash is not None and compute_hash(resolve_stored(payload["config"])) != config_hash:
            warnings.warn(f"skipping {path}: made from another config", stacklevel=2)
            continue
        return path, payload
    return None


# --- the learning state of a run <-> a payload ---------------------------------------------------------

def capture(model: PPOMAE, env: VecNormalize, cfg: RunConfig, iteration: int) -> dict[str, Any]:
    """Everything a resume needs, taken between an update and the next rollout (the rollout buffer
    is empty then): weights, optimizers, VecNormalize's statistics, every RNG, the counters."""
    rng = {
        "python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
        "mae": model.mae_generator.get_state(), "buffer": model.rollout_buffer.rng.bit_generator.state,
    }
    if torch.cuda.is_available():
        rng["cuda"] = torch.cuda.get_rng_state_all()
    return {
        "config": cfg.to_dict(), "config_hash": cfg.config_hash(), "num_timesteps": int(model.num_timesteps),
        "n_updates": int(model._n_updates), "iteration": iteration, "episode_num": int(model._episode_num),
        "policy": model.policy.state_dict(),
        "optimizers": {
            "policy": model.policy.optimizer.state_dict(),
            "mae": model.mae_optimizer.state_dict() if model.mae_optimizer is not None else None,
        },
        "vecnormalize": {"ret_rms": vars(env.ret_rms).copy(), "obs_rms": env.__dict__.get("obs_rms"),
                         "training": env.training},
        "rng": rng,
        "spaces": {"observation": model.observation_space, "action": model.action_space},
        "saved_at": datetime.datetime.now(datetime.UTC).isoformat(),
    }


def restore(model: PPOMAE, env: VecNormalize, payload: dict[str, Any]) -> int:
    """Put a loaded payload back into a freshly built learner and its env; returns the iteration."""
    model.policy.load_state_dict(payload["policy"])
    model.policy.optimizer.load_state_dict(payload["optimizers"]["policy"])
    if model.mae_optimizer is not None:
        model.mae_optimizer.load_state_dict(payload["optimizers"]["mae"])
    vars(env.ret_rms).update(payload["vecnormalize"]["ret_rms"])
    if payload["vecnormalize"]["obs_rms"] is not None:
        env.obs_rms = payload["vecnormalize"]["obs_rms"]
    model.num_timesteps = payload["num_timesteps"]
    model._n_updates = payload["n_updates"]
    model._episode_num = payload["episode_num"]
    rng = payload["rng"]
    random.setstate(rng["python"])
    np.random.set_state(rng["numpy"])
    torch.set_rng_state(rng["torch"])
    if "cuda" in rng and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(rng["cuda"])
    model.mae_generator.set_state(rng["mae"])
    model.rollout_buffer.rng.bit_generator.state = rng["buffer"]
    return payload["iteration"]


def policy_kwargs(cfg: RunConfig) -> dict[str, Any]:
    """Policy constructor kwargs from a run config: training and loading build the same net."""
    method = get_method(cfg.method)
    return {"network": NetworkConfig(
        model=cfg.model.model_dump(), policy_streams=method.policy_streams, attention=method.attention,
        mask_ratio=cfg.train.mask_ratio, beta_tactile=cfg.train.beta_tactile, rec_loss=cfg.train.rec_loss,
        objective=method.objective, extractor=method.extractor,
    )}


def build_policy(cfg: RunConfig, observation_space: spaces.Dict, action_space: spaces.Space) -> M3LPolicy:
    """The policy alone (evaluation); lr is irrelevant there, so a constant schedule."""
    return M3LPolicy(observation_space, action_space, lambda _: cfg.train.learning_rate, **policy_kwargs(cfg))


def load_policy(path: str | Path, device: str | torch.device = "cpu") -> tuple[M3LPolicy, RunConfig]:
    """(policy in eval mode, RunConfig) from a checkpoint, for evaluation without the trainer.

    The policy is an sb3 ActorCriticPolicy: ``policy.predict(obs, deterministic=...)`` works on
    frame-stacked observations from :func:`m3l.envs.factory.make_env`; ``policy.mae`` holds the MAE.
    """
    payload = load_checkpoint(path, map_location=device)
    try:
        cfg = RunConfig.model_validate(payload["config"])
    except ValueError as err:
        raise CheckpointError(f"{path}: its config is not one this version accepts: {err}") from err
    policy = build_policy(cfg, payload["spaces"]["observation"], payload["spaces"]["action"]).to(device)
    try:
        policy.load_state_dict(payload["policy"])
    except RuntimeError as err:
        raise CheckpointError(f"{path}: its weights do not fit the network its config builds: {err}") from err
    policy.set_training_mode(False)
    return policy, cfg


def upgrade_trusted(path: str | Path) -> Path:
    """Rewrite a :data:`LEGACY_FORMAT` checkpoint as a safe one. This unpickles the file, which can
    run code: call it only on files you wrote yourself."""
    path = Path(path)
    _archive_globals(path)  # a damaged file or another kind of file is no legacy checkpoint
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # any failure of a full unpickle means: not readable
        raise CheckpointError(f"{path}: unreadable even as a trusted pickle ({type(err).__name__}: {err})") from err
    if not isinstance(payload, dict) or payload.get("format") != LEGACY_FORMAT:
        raise CheckpointError(f"{path}: not an {LEGACY_FORMAT} file")
    save_checkpoint(path, {k: v for k, v in payload.items() if k not in ("format", "complete")})
    load_checkpoint(path)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m m3l.checkpoint", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--upgrade-trusted", nargs="+", type=Path, required=True, metavar="PATH",
                        help=f"{LEGACY_FORMAT} files or run directories to rewrite (unpickles them)")
    args = parser.parse_args(argv)
    failed = 0
    for target in args.upgrade_trusted:
        for path in list_checkpoints(target) if target.is_dir() else [target]:
            try:
                print(upgrade_trusted(path))
            except CheckpointError as err:
                print(f"error: {err}", file=sys.stderr)
                failed += 1
    return EXIT_UNUSABLE if failed else 0


if __name__ == "__main__":
    sys.exit(main())
