"""What is on disk, as every stage sees it: ``--dry-run``'s state column and cost block, and the
report's refusal to aggregate a run trained from another config."""

from __future__ import annotations

import shutil

import pytest
import yaml
from conftest import TINY_MODEL

from m3l.figures import report as rp
from m3l.run import main as run_main
from m3l.runs import cost
from m3l.runs.state import RunState
from m3l.spec.load import parse_spec
from m3l.spec.schema import SlurmConfig

TRAIN = dict(n_envs=2, rollout=32, batch_size=16, n_epochs=1, total_steps=64, checkpoint_every=32,
             torch_threads=1)


def write(path, **changes):
    spec = dict(experiment="st", tasks=["fake"], methods=["m3l"], seeds=[0, 1], train=dict(TRAIN),
                model=dict(TINY_MODEL), env=dict(vec_env="dummy", max_episode_steps=12),
                eval=dict(checkpoints=2, episodes=1), report=dict(env_figures=[], bootstrap_reps=20,
                                                                  curve_bins=5))
    for key, value in changes.items():
        spec[key] = {**spec[key], **value} if isinstance(value, dict) else value
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Two finished, evaluated runs of 64 steps (checkpoints at 32 and 64); tests copy them."""
    tmp = tmp_path_factory.mktemp("state")
    spec, root = write(tmp / "spec.yaml"), tmp / "results"
    assert run_main([str(spec), "--stage", "all", "--results-root", str(root), "--no-progress"]) == 0
    return root


def dry_run(spec, root, capsys) -> tuple[dict[str, str], str]:
    assert run_main([str(spec), "--dry-run", "--results-root", str(root)]) == 0
    captured = capsys.readouterr()
    states = {line.split("\t")[0]: line.split("\t")[2] for line in captured.out.strip().splitlines()}
    return states, captured.err


def test_dry_run_tells_done_partial_todo_and_stale(trained, tmp_path, capsys):
    root = tmp_path / "results"
    shutil.copytree(trained, root)
    run1 = root / "st" / "fake" / "m3l" / "seed1"
    (run1 / "done.json").unlink()  # killed after its first checkpoint
    (run1 / "checkpoints" / "step_64.pt").unlink()
    # what the trainer records beside the config (the device used) binds nothing: still done
    assert "devices_used" in yaml.safe_load((root / "st" / "fake" / "m3l" / "seed0" / "config.yaml").read_text())
    spec = write(tmp_path / "spec.yaml", seeds=[0, 1, 2])
    states, err = dry_run(spec, root, capsys)
    assert states == {"fake/m3l/seed0": "done", "fake/m3l/seed1": "partial (32/64 steps)",
                      "fake/m3l/seed2": "todo"}
    # the estimate pays for the 32 steps seed1 has left and the 64 of seed2, nothing for seed0
    assert "cost: 2 run(s) to train (1 done, 1 partial: only the steps left), 96 env steps" in err

    other = write(tmp_path / "other.yaml", train={"batch_size": 32})
    states, err = dry_run(other, root, capsys)
    assert states == {"fake/m3l/seed0": "stale (differs: train.batch_size)",
                      "fake/m3l/seed1": "stale (differs: train.batch_size)"}
    assert "cost: 2 run(s) to train (0 done, 2 stale: in full), 128 env steps" in err


def test_a_partial_run_costs_only_the_steps_it_has_left():
    runs = parse_spec({"experiment": "paper", "tasks": ["insertion"], "methods": ["m3l"], "seeds": [0]}).runs()
    full = cost.run_cost(runs[0], SlurmConfig())
    quarter = cost.run_cost(runs[0], SlurmConfig(), steps_done=3 * runs[0].train.total_steps // 4)
    assert quarter.env_steps == runs[0].train.total_steps // 4
    assert quarter.wall_h == pytest.approx(full.wall_h / 4)
    text = cost.format_estimate(runs, SlurmConfig(), states={runs[0].run_id: RunState(
        "partial", steps=3 * runs[0].train.total_steps // 4, total=runs[0].train.total_steps)})
    assert f"{runs[0].train.total_steps // 4:,} env steps" in text


def test_aggregation_refuses_a_run_of_another_config(trained, tmp_path, capsys):
    root = tmp_path / "results"
    shutil.copytree(trained, root)
    spec = write(tmp_path / "spec.yaml")
    assert rp.main([str(spec), "--results-root", str(root), "--stage", "aggregate"]) == 0
    capsys.readouterr()
    summary = root / "st" / "summary.csv"
    summary.write_text("old table\n")

    other = write(tmp_path / "other.yaml", train={"batch_size": 32})
    assert rp.main([str(other), "--results-root", str(root), "--stage", "aggregate"]) == 2
    err = capsys.readouterr().err
    assert "fake/m3l/seed0" in err and "fake/m3l/seed1" in err
    assert "stale (differs: train.batch_size)" in err  # the dry run's words
    assert summary.read_text() == "old table\n"  # nothing was written
