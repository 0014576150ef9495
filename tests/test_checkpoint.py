"""Checkpoints load without unpickling code: a shared file that names a callable is refused.

Resuming and evaluating from real checkpoints is covered end to end in tests/test_train.py.
"""

from __future__ import annotations

import random
import warnings
from collections import OrderedDict
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from m3l.runs.checkpoint import (
    FORMAT,
    LEGACY_FORMAT,
    REQUIRED,
    CheckpointError,
    checkpoint_path,
    latest_valid_checkpoint,
    load_checkpoint,
    load_policy,
    save_checkpoint,
    upgrade_trusted,
)
from m3l.runs.checkpoint import main as checkpoint_main


def _payload(**extra: object) -> dict:
    """A payload with every kind of value a training checkpoint holds, but no network."""
    obs = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (64, 64, 3), np.uint8),
                           "tactile": gym.spaces.Box(-np.inf, np.inf, (6, 32, 32), np.float32)})
    state = OrderedDict(w=torch.randn(3, 2))
    state._metadata = OrderedDict({"": {"version": 1}})  # what nn.Module.state_dict attaches
    return {
        "config": {"task": "fake"}, "config_hash": "0" * 16, "num_timesteps": 64, "iteration": 1,
        "policy": state, "optimizers": {"policy": {"state": {0: {"step": torch.tensor(3.0)}}}, "mae": None},
        "vecnormalize": {"ret_rms": {"mean": np.zeros(()), "var": np.ones(()), "count": np.float64(5.0)},
                         "obs_rms": None, "training": True},
        "rng": {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
                "buffer": np.random.default_rng(7).bit_generator.state},
        "spaces": {"observation": obs, "action": gym.spaces.Box(-1, 1, (3,), np.float32)},
        **extra,
    }


def test_round_trip_restores_every_value(tmp_path: Path) -> None:
    original = _payload()
    loaded = load_checkpoint(save_checkpoint(checkpoint_path(tmp_path, 64), original))
    assert loaded["format"] == FORMAT
    assert loaded["spaces"]["observation"] == original["spaces"]["observation"]
    assert loaded["spaces"]["action"] == original["spaces"]["action"]
    assert loaded["rng"]["python"] == original["rng"]["python"]
    assert loaded["rng"]["buffer"] == original["rng"]["buffer"]
    kind, key, *rest = loaded["rng"]["numpy"]
    assert kind == "MT19937" and key.dtype == np.uint32
    np.testing.assert_array_equal(key, original["rng"]["numpy"][1])
    assert tuple(rest) == tuple(original["rng"]["numpy"][2:])
    rms = loaded["vecnormalize"]["ret_rms"]
    assert rms["mean"].shape == () and rms["mean"].dtype == np.float64
    assert isinstance(rms["count"], np.float64) and rms["count"] == 5.0
    assert torch.equal(loaded["policy"]["w"], original["policy"]["w"])
    assert loaded["policy"]._metadata == {"": {"version": 1}}


def test_what_a_safe_load_could_not_read_is_refused_at_save(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"payload\.extra.*cannot be stored safely"):
        save_checkpoint(checkpoint_path(tmp_path, 64), _payload(extra=Path("x")))
    assert not checkpoint_path(tmp_path, 64).exists()


class _RunsCode:
    """Unpickling this calls exec, which writes the marker file: a stand-in for any payload."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return exec, (f"open({str(self.marker)!r}, 'w').write('ran')",)


def test_a_checkpoint_that_carries_code_is_refused_and_runs_nothing(tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    path = checkpoint_path(tmp_path / "run", 64)
    path.parent.mkdir(parents=True)
    crafted = {**_payload(), "format": FORMAT, "complete": True}
    crafted["vecnormalize"] = {"ret_rms": _RunsCode(marker), "obs_rms": None, "training": True}
    torch.save(crafted, path)

    with pytest.raises(CheckpointError, match="unreadable"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError):
        load_policy(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert latest_valid_checkpoint(tmp_path / "run") is None
    assert not marker.exists()

    # the file really carries code: an unsafe load would have run it
    torch.load(path, weights_only=False)
    assert marker.read_text() == "ran"


def test_a_legacy_checkpoint_is_refused_until_upgraded(tmp_path: Path) -> None:
    path = checkpoint_path(tmp_path, 64)
    path.parent.mkdir(parents=True)
    torch.save({**_payload(), "format": LEGACY_FORMAT, "complete": True}, path)  # pickled numpy/spaces
    with pytest.raises(CheckpointError, match="upgrade-trusted"):
        load_checkpoint(path)
    upgrade_trusted(path)
    loaded = load_checkpoint(path)
    assert set(REQUIRED) <= set(loaded) and loaded["num_timesteps"] == 64
    assert loaded["spaces"]["action"] == gym.spaces.Box(-1, 1, (3,), np.float32)


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
@pytest.mark.parametrize("content", [b"this is not a checkpoint\njust some text\n", b"", b"\x80\x04K\x01."])
def test_what_is_no_checkpoint_is_called_corrupt_and_never_sent_to_upgrade(tmp_path: Path, capsys,
                                                                           content: bytes) -> None:
    """Text, an empty file or a bare pickle is no legacy checkpoint: --upgrade-trusted cannot help."""
    path = checkpoint_path(tmp_path, 64)
    path.parent.mkdir(parents=True)
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match="corrupt or not a checkpoint") as err:
        load_checkpoint(path)
    assert "upgrade-trusted" not in str(err.value)
    with pytest.raises(CheckpointError, match="corrupt or not a checkpoint"):
        upgrade_trusted(path)
    assert checkpoint_main(["--upgrade-trusted", str(path)]) == 4
    out = capsys.readouterr().err
    assert out.startswith("error: ") and "corrupt or not a checkpoint" in out and "Traceback" not in out
    assert path.read_bytes() == content


def test_a_truncated_checkpoint_is_corrupt_but_a_legacy_one_names_what_is_refused(tmp_path: Path) -> None:
    path = save_checkpoint(checkpoint_path(tmp_path, 64), _payload())
    path.write_bytes(path.read_bytes()[:2000])
    with pytest.raises(CheckpointError, match="corrupt or not a checkpoint"):
        load_checkpoint(path)
    legacy = checkpoint_path(tmp_path, 128)
    torch.save({**_payload(num_timesteps=128), "format": LEGACY_FORMAT, "complete": True}, legacy)
    with pytest.raises(CheckpointError, match=r"safe load refuses \(.*numpy.*\)\..*--upgrade-trusted") as err:
        load_checkpoint(legacy)
    assert "corrupt" not in str(err.value)
    assert checkpoint_main(["--upgrade-trusted", str(legacy)]) == 0
    assert load_checkpoint(legacy)["num_timesteps"] == 128
