"""Videos of evaluated policies: frames composed as documented, MP4s that decode, the CLI on smoke."""

from __future__ import annotations

import csv
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from m3l.evaluation.episode import Episode
from m3l.evaluation.video import CAPTION_HEIGHT, SCALE, episode_frames, read_mp4, write_mp4

REPO = Path(__file__).resolve().parents[1]


def fake_episode(length: int, n_sensors: int | None) -> Episode:
    rng = np.random.default_rng(0)
    ep = Episode(success=True)
    for t in range(length + 1):
        ep.images.append(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8))
        if n_sensors:
            ep.tactile.append(rng.random((3 * n_sensors, 32, 32)).astype(np.float32))
        if t:
            ep.rewards.append(-1.0)
    return ep


@pytest.mark.parametrize("n_sensors,width", [(2, 64 * SCALE + 32 * SCALE), (1, 64 * SCALE + 32 * SCALE),
                                             (0, 64 * SCALE + 32 * SCALE)])
def test_frames_have_one_layout_per_task(n_sensors, width):
    frames = episode_frames(fake_episode(3, n_sensors), n_sensors, "fake/m3l/seed0")
    assert len(frames) == 4  # the reset observation, then one frame per step
    assert all(f.shape == (64 * SCALE + CAPTION_HEIGHT, width, 3) and f.dtype == np.uint8 for f in frames)
    camera = frames[0][:64 * SCALE, :64 * SCALE]
    assert (camera[::SCALE, ::SCALE] == fake_episode(3, n_sensors).images[0]).all()  # no resampling


def test_mp4_round_trip(tmp_path):
    frames = episode_frames(fake_episode(9, 2), 2, "fake/m3l/seed0")
    path = write_mp4(tmp_path / "a" / "ep.mp4", frames)
    back = read_mp4(path)
    assert back.shape == (10, *frames[0].shape)
    assert np.abs(back.astype(float) - np.stack(frames)).mean() < 30  # lossy, but the same picture
    assert [p.name for p in path.parent.iterdir()] == ["ep.mp4"]  # no temp file left


def test_video_cli_on_the_smoke_spec(tmp_path):
    """One smoke run, one checkpoint, one test episode: train, then ``m3l.evaluation.evaluate --video 1``."""
    from m3l.evaluation.evaluate import main as evaluate_main
    from m3l.run import main as run_main

    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml.safe_dump({
        "include": str(REPO / "experiments" / "smoke.yaml"), "experiment": "smoke_video",
        "tasks": ["insertion"], "methods": ["m3l"], "seeds": [0],
        "train": {"total_steps": 32}, "eval": {"checkpoints": 1, "conditions": ["test"]},
    }))
    root = tmp_path / "results"
    assert run_main([str(spec), "--results-root", str(root), "--no-progress"]) == 0
    assert evaluate_main([str(spec), "--results-root", str(root), "--video", "1"]) == 0
    run_dir = root / "smoke_video" / "insertion" / "m3l" / "seed0"
    with open(run_dir / "videos" / "index.csv", newline="") as f:
        (row,) = list(csv.DictReader(f))
    assert row["file"] == "videos/step_32/test_ep0.mp4" and row["condition"] == "test"
    length = int(row["length"])
    assert 1 <= length <= 16 and int(row["frames"]) == length + 1
    frames = read_mp4(run_dir / row["file"])
    assert frames.shape == (length + 1, 64 * SCALE + CAPTION_HEIGHT, 64 * SCALE + 32 * SCALE, 3)
    assert frames[:, :64 * SCALE, :64 * SCALE].std() > 1  # the camera view, not a blank panel
    assert not (run_dir / "eval.csv").exists()  # --video records; it does not redo the evaluation


@pytest.mark.skipif(shutil.which("snakemake") is None, reason="snakemake not installed")
def test_snakemake_videos_target(tmp_path):
    """``snakemake videos``: train, then one MP4 per checkpoint and condition of each run."""
    from conftest import TINY_MODEL

    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml.safe_dump({
        "experiment": "vid", "tasks": ["fake"], "methods": ["m3l"], "seeds": [0],
        "train": {"n_envs": 1, "rollout": 16, "batch_size": 16, "n_epochs": 1, "total_steps": 16,
                  "checkpoint_every": 16, "torch_threads": 1},
        "model": dict(TINY_MODEL), "env": {"vec_env": "dummy", "max_episode_steps": 5},
        "eval": {"checkpoints": 1, "conditions": ["test", "train"]}}))
    with_fakes = REPO / "tests" / "with_fakes.py"
    cmd = ["snakemake", "videos", "-s", str(REPO / "Snakefile"), "--directory", str(tmp_path), "--cores", "1",
           "--config", f"spec={spec}", "results_root=results", f"launcher={sys.executable} {with_fakes}",
           f"preload={with_fakes}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    videos = tmp_path / "results" / "vid" / "fake" / "m3l" / "seed0" / "videos"
    assert sorted(p.name for p in (videos / "step_16").iterdir()) == ["test_ep0.mp4", "train_ep0.mp4"]
    assert (videos / "index.csv").exists()
