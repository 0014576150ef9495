"""Evaluation (``python -m m3l.run SPEC --stage eval``): rows, provenance and clear errors."""

from __future__ import annotations

import csv
import hashlib
import json

import pytest
import yaml

from m3l.evaluation import evaluate as ev
from m3l.evaluation import protocol
from m3l.run import main as run_main
from m3l.runs.train import train_run
from m3l.spec.load import load_spec

TINY_TRAIN = dict(n_envs=2, rollout=32, batch_size=16, n_epochs=1, total_steps=64, checkpoint_every=32,
                  torch_threads=1)


def write_spec(tmp_path, tiny_model, name="spec.yaml", **extra):
    data = dict(experiment="evaltest", tasks=["fake"], methods=["m3l"], seeds=[0],
                train=TINY_TRAIN, model=tiny_model, env=dict(vec_env="dummy", max_episode_steps=12),
                eval=dict(checkpoints=4, episodes=3, conditions=["test", "train"]))
    data.update(extra)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One tiny fake run, trained once for the module: 2 checkpoints (steps 32 and 64)."""
    from conftest import TINY_MODEL  # noqa: PLC0415

    tmp = tmp_path_factory.mktemp("eval")
    spec_path = write_spec(tmp, dict(TINY_MODEL))
    spec = load_spec(spec_path)
    cfg = spec.runs()[0]
    run_dir = cfg.run_dir(tmp / "results")
    train_run(cfg, run_dir, progress=False)
    return spec_path, spec, cfg, run_dir, tmp / "results"


def read_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_bad_spec_path_is_a_clear_error(tmp_path, capsys):
    missing = tmp_path / "no_such_spec.yaml"
    assert run_main([str(missing), "--stage", "eval"]) == 2
    assert f"spec file {missing} does not exist" in capsys.readouterr().err
    assert ev.main([str(missing)]) == 2


def test_run_without_checkpoints_is_named(tmp_path, tiny_model, capsys):
    spec_path = write_spec(tmp_path, tiny_model, seeds=[0, 1])
    code = run_main([str(spec_path), "--stage", "eval", "--results-root", str(tmp_path / "results")])
    err = capsys.readouterr().err
    assert code != 0
    assert "run fake/m3l/seed0: no run directory" in err and "fake/m3l/seed1" in err
    cfg = load_spec(spec_path).runs()[0]
    (cfg.run_dir(tmp_path / "results") / "checkpoints").mkdir(parents=True)
    with pytest.raises(ev.EvalError, match=r"run fake/m3l/seed0: no checkpoints in .*checkpoints"):
        ev.evaluate_run(cfg, cfg.run_dir(tmp_path / "results"))


def test_evaluation_writes_one_row_per_episode_and_provenance(trained, capsys):
    spec_path, spec, cfg, run_dir, root = trained
    assert run_main([str(spec_path), "--stage", "eval", "--results-root", str(root)]) == 0
    rows = read_rows(run_dir / "eval.csv")
    # 2 checkpoints (fewer than the 4 asked for) x 2 conditions x 3 episodes
    assert len(rows) == 12
    assert set(ev.COLUMNS) <= set(rows[0])
    assert {(r["checkpoint_step"], r["condition"]) for r in rows} == {
        (s, c) for s in ("32", "64") for c in ("test", "train")}
    assert {r["task"] for r in rows} == {"fake"} and {r["method"] for r in rows} == {"m3l"}
    assert {r["deterministic"] for r in rows} == {"True"} and {r["frame_stack"] for r in rows} == {"4"}
    assert all(int(r["length"]) > 0 and r["success"] in ("True", "False") for r in rows)

    prov = json.loads((run_dir / "eval.json").read_text())
    assert prov["config_hash"] == cfg.config_hash() and prov["spec_hash"] == ev.spec_hash(spec)
    assert prov["eval"]["deterministic"] is True and prov["eval"]["episodes"] == 3
    assert prov["train_precision"] == {"amp": cfg.train.amp} and prov["eval_precision"] == "fp32"
    assert set(prov["git"]) >= {"commit", "dirty"}
    assert prov["packages"]["torch"] and prov["packages"]["stable-baselines3"]
    for entry in prov["checkpoints"]:
        digest = hashlib.sha256((run_dir / entry["file"]).read_bytes()).hexdigest()
        assert entry["sha256"] == digest
    assert [c["step"] for c in prov["checkpoints"]] == [32, 64]


def test_episodes_are_common_random_numbers(trained):
    _, spec, cfg, run_dir, _ = trained
    # Seeds depend on (base, run seed, condition, episode), never on method or checkpoint.
    assert protocol.episode_seed(1, 0, "test", 2) == protocol.episode_seed(1, 0, "test", 2)
    assert protocol.episode_seed(1, 0, "test", 2) != protocol.episode_seed(1, 0, "train", 2)
    assert protocol.episode_seed(1, 0, "test", 2) != protocol.episode_seed(1, 1, "test", 2)
    # Deterministic evaluation of the same checkpoints is exactly repeatable.
    out = ev.evaluate_run(cfg, run_dir, ev.EvalConfig(checkpoints=1, episodes=2, conditions=["test"]))
    first = read_rows(out)
    again = read_rows(ev.evaluate_run(cfg, run_dir, ev.EvalConfig(checkpoints=1, episodes=2, conditions=["test"])))
    assert [r["return"] for r in first] == [r["return"] for r in again]
    assert {r["checkpoint_step"] for r in first} == {"64"}  # the last one


def test_videos_show_the_episodes_that_eval_csv_counts(trained, tmp_path):
    """A video and the eval.csv row of the same checkpoint, condition and episode come from one
    episode loop with one seed: the same return (to the last bit), success and length."""
    import shutil

    _, _, cfg, run_dir, _ = trained
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    eval_cfg = ev.EvalConfig(checkpoints=4, episodes=2, conditions=["test", "train"])
    rows = read_rows(ev.evaluate_run(cfg, copy, eval_cfg))
    videos = read_rows(ev.record_run_videos(cfg, copy, eval_cfg, episodes=2))
    key = ("checkpoint_step", "condition", "episode")
    assert [tuple(v[k] for k in key) for v in videos] == [tuple(r[k] for k in key) for r in rows]
    fields = ("episode_seed", "return", "success", "length")
    assert [tuple(v[k] for k in fields) for v in videos] == [tuple(r[k] for k in fields) for r in rows]
    assert len({r["return"] for r in rows}) > 1  # distinct episodes, not one value repeated
    assert all(int(v["frames"]) == int(v["length"]) + 1 and (copy / v["file"]).is_file() for v in videos)


def test_unfinished_or_stale_runs_are_refused(trained, tmp_path):
    _, spec, cfg, run_dir, _ = trained
    done = run_dir / "done.json"
    saved = done.read_text()
    done.unlink()
    try:
        with pytest.raises(ev.EvalError, match="fake/m3l/seed0: training has not finished"):
            ev.evaluate_run(cfg, run_dir)
        assert ev.evaluate_run(cfg, run_dir, ev.EvalConfig(checkpoints=1, episodes=1, conditions=["train"],
                                                           require_done=False)).exists()
    finally:
        done.write_text(saved)
    other = cfg.model_copy(update={"seed": 7})  # a config the checkpoints were not trained with
    with pytest.raises(ev.EvalError, match="was trained with config"):
        ev.evaluate_run(other, run_dir, ev.EvalConfig(checkpoints=1, episodes=1))


def test_eval_block_is_validated(tmp_path, tiny_model):
    from m3l.spec.schema import SpecError  # noqa: PLC0415

    with pytest.raises(SpecError, match="eval"):
        load_spec(write_spec(tmp_path, tiny_model, eval=dict(episodes=0)))
    with pytest.raises(SpecError, match="eval"):
        load_spec(write_spec(tmp_path, tiny_model, eval=dict(conditions=["test", "test"])))
    spec = load_spec(write_spec(tmp_path, tiny_model, eval=dict(episodes=5)))
    assert spec.eval.episodes == 5 and spec.eval.checkpoints == 4 and spec.eval.deterministic
    # the eval block never enters a run's resolved config (changing it must not retrain)
    assert "eval" not in spec.runs()[0].to_dict()


def test_changed_config_archives_the_old_run_when_asked(tmp_path, tiny_model, capsys):
    spec_path = write_spec(tmp_path, tiny_model)
    root = tmp_path / "results"
    assert run_main([str(spec_path), "--results-root", str(root), "--no-progress"]) == 0
    changed = write_spec(tmp_path, tiny_model, train={**TINY_TRAIN, "n_epochs": 2})
    assert run_main([str(changed), "--results-root", str(root), "--no-progress"]) == 3  # refused
    assert "differing fields: train.n_epochs" in capsys.readouterr().err
    assert run_main([str(changed), "--results-root", str(root), "--no-progress", "--archive-stale"]) == 0
    method_dir = root / "evaltest" / "fake" / "m3l"
    assert len(list(method_dir.glob("seed0.stale-*"))) == 1
    assert yaml.safe_load((method_dir / "seed0" / "config.yaml").read_text())["train"]["n_epochs"] == 2


def test_evaluation_announces_records_and_checks_its_device(trained, tmp_path, monkeypatch, capsys):
    import torch

    _, _, cfg, run_dir, root = trained
    ev.evaluate_run(cfg, run_dir, ev.EvalConfig(checkpoints=1, episodes=1, conditions=["test"]))
    assert "fake/m3l/seed0: evaluating on cpu [eval.device: cpu]; torch " in capsys.readouterr().err
    prov = json.loads((run_dir / "eval.json").read_text())
    assert prov["device"]["device"] == "cpu" and prov["device"]["precision"] == "fp32"
    assert prov["device"]["torch"] == str(torch.__version__) and prov["device"]["threads"] == 1

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    on_gpu = write_spec(tmp_path, cfg.model.model_dump(), eval={"checkpoints": 1, "episodes": 1, "device": "cuda"})
    before = (run_dir / "eval.json").read_text()
    for command in (lambda: run_main([str(on_gpu), "--stage", "eval", "--results-root", str(root)]),
                    lambda: ev.main([str(on_gpu), "--results-root", str(root)])):
        assert command() == 2
        assert "eval.device is 'cuda'" in capsys.readouterr().err
    assert (run_dir / "eval.json").read_text() == before  # nothing was evaluated on the CPU instead


def test_a_corrupt_checkpoint_gives_one_message_and_one_exit_code_from_both_commands(trained, tmp_path, capsys):
    import shutil

    spec_path, _, cfg, run_dir, root = trained
    copy_root = tmp_path / "results"
    copy = cfg.run_dir(copy_root)
    shutil.copytree(run_dir, copy)
    (copy / "checkpoints" / "step_64.pt").write_text("not a checkpoint, a text file\n")
    for command in (lambda: run_main([str(spec_path), "--stage", "eval", "--results-root", str(copy_root)]),
                    lambda: ev.main([str(spec_path), "--results-root", str(copy_root)])):
        assert command() == ev.EXIT_EVAL == 4
        err = capsys.readouterr().err
        assert "run fake/m3l/seed0:" in err and "step_64.pt: unreadable: corrupt or not a checkpoint" in err
        assert "upgrade-trusted" not in err and "Traceback" not in err


def test_ctrl_c_during_evaluation_exits_130_with_nothing_half_written(trained, monkeypatch, capsys):
    spec_path, _, _, run_dir, root = trained
    before = {name: (run_dir / name).read_bytes() for name in (ev.EVAL_FILE, ev.PROVENANCE_FILE)
              if (run_dir / name).exists()}

    def ctrl_c(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(protocol, "play_episode", ctrl_c)
    for command in (lambda: run_main([str(spec_path), "--stage", "eval", "--results-root", str(root)]),
                    lambda: ev.main([str(spec_path), "--results-root", str(root)])):
        assert command() == 130
        assert capsys.readouterr().err.rstrip().endswith(ev.INTERRUPTED)
    assert {name: (run_dir / name).read_bytes() for name in before} == before
    assert not [p for p in run_dir.iterdir() if ".tmp." in p.name]


def test_git_state_names_the_changed_files_whole(tmp_path) -> None:
    """git's porcelain lines start with a status column that is a space for unstaged changes; the
    recorded file names must not lose their first letter to it."""
    import subprocess  # noqa: PLC0415

    def git(*args: str) -> None:
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "model.py").write_text("a\n")
    (tmp_path / "spec.yaml").write_text("b\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "x")
    clean = ev.git_state(tmp_path)
    assert clean["dirty"] is False and clean["dirty_files"] is None and len(clean["commit"]) == 40
    (tmp_path / "model.py").write_text("changed\n")  # unstaged: " M model.py"
    (tmp_path / "spec.yaml").write_text("changed\n")
    git("add", "spec.yaml")  # staged: "M  spec.yaml"
    dirty = ev.git_state(tmp_path)
    assert dirty["dirty"] is True and dirty["dirty_files"] == ["model.py", "spec.yaml"]
