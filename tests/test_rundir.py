"""RunDir: the names of a run directory's files, the step in a checkpoint's name, and the listing."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from m3l.runs.rundir import RunDir


def test_every_file_of_a_run_is_named_under_its_directory():
    run = RunDir("results/x/fake/m3l/seed0")
    named = {
        "config": run.config, "train_log": run.train_log, "done": run.done, "eval_csv": run.eval_csv,
        "eval_json": run.eval_json, "checkpoints": run.checkpoints, "checkpoint": run.checkpoint(3_000_000),
        "videos": run.videos, "video_index": run.video_index, "video": run.video(64, "test", 1),
        "lock": run.lock, "wandb_id": run.wandb_id, "tensorboard": run.tensorboard,
    }
    assert {k: p.relative_to(run.path).as_posix() for k, p in named.items()} == {
        "config": "config.yaml", "train_log": "train_log.csv", "done": "done.json", "eval_csv": "eval.csv",
        "eval_json": "eval.json", "checkpoints": "checkpoints", "checkpoint": "checkpoints/step_3000000.pt",
        "videos": "videos", "video_index": "videos/index.csv", "video": "videos/step_64/test_ep1.mp4",
        "lock": ".train.lock", "wandb_id": "wandb_id", "tensorboard": ".",
    }
    assert run.archived("20240101-000000").as_posix() == "results/x/fake/m3l/seed0.stale-20240101-000000"


def test_the_class_names_are_the_layout_the_properties_use():
    """The Snakefile builds its patterns from the class names; they must say what the properties do."""
    run = RunDir("r")
    assert run.done == run.path / RunDir.DONE and run.eval_csv == run.path / RunDir.EVAL_CSV
    assert run.eval_json == run.path / RunDir.EVAL_JSON and run.video_index == run.path / RunDir.VIDEO_INDEX
    assert run.train_log == run.path / RunDir.TRAIN_LOG and run.config == run.path / RunDir.CONFIG


def test_a_run_dir_is_a_path_like_of_its_directory():
    run = RunDir(Path("a") / "b")
    assert os.fspath(run) == str(run) == os.path.join("a", "b")
    assert RunDir(run) == run == RunDir("a/b") and RunDir(run).path == Path("a/b")
    assert Path(run) / "x" == run.path / "x"


@pytest.mark.parametrize("step", [0, 32, 3_000_000])
def test_step_round_trip(step):
    run = RunDir("results/x")
    assert RunDir.step_of(run.checkpoint(step)) == step


@pytest.mark.parametrize("name", ["step_.pt", "step_12.pth", "ckpt_12.pt", ".step_12.pt.tmp.99", "step_-1.pt",
                                  "step_12"])
def test_a_name_that_is_no_checkpoint_is_a_clear_error(name):
    with pytest.raises(ValueError, match=r"not a checkpoint file name \(step_<N>\.pt\)"):
        RunDir.step_of(Path("results/x/checkpoints") / name)


def test_checkpoint_files_are_listed_by_step_not_by_name(tmp_path):
    run = RunDir(tmp_path)
    assert run.checkpoint_files() == [] and run.partial_writes() == []  # no checkpoints/ yet
    run.checkpoints.mkdir()
    for step in (1000, 32, 256):
        run.checkpoint(step).write_bytes(b"")
    (run.checkpoints / "notes.txt").write_text("")
    (run.checkpoints / ".step_2000.pt.tmp.123").write_bytes(b"")  # a kill during an atomic write
    assert [RunDir.step_of(p) for p in run.checkpoint_files()] == [32, 256, 1000]
    assert [p.name for p in run.partial_writes()] == [".step_2000.pt.tmp.123"]


def test_is_done_is_the_presence_of_done_json(tmp_path):
    run = RunDir(tmp_path)
    assert not run.is_done
    run.done.write_text("{}")
    assert run.is_done


def test_no_stage_spells_a_run_file_name_itself():
    """Every stage reaches a run's files through RunDir, so renaming one changes one line. A string
    constant equal to a layout name (or a path through one) anywhere in m3l/ but rundir.py, other
    than prose (docstrings, messages) or a JSON key, is a second copy of the layout."""
    import ast  # noqa: PLC0415
    from pathlib import Path  # noqa: PLC0415

    names = {RunDir.CONFIG, RunDir.TRAIN_LOG, RunDir.DONE, RunDir.EVAL_CSV, RunDir.EVAL_JSON,
             RunDir.CHECKPOINTS, RunDir.VIDEOS, RunDir.VIDEO_INDEX, RunDir.LOCK, RunDir.WANDB_ID}
    package = Path(__file__).resolve().parents[1] / "m3l"
    found = []
    for path in sorted(package.rglob("*.py")):
        if path.name == "rundir.py":
            continue
        tree = ast.parse(path.read_text())
        skip = {id(node.body[0].value) for node in ast.walk(tree)
                if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                and node.body and isinstance(node.body[0], ast.Expr)}
        skip |= {id(key) for node in ast.walk(tree) if isinstance(node, ast.Dict) for key in node.keys if key}
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
                if " " in node.value:  # prose: a help text or a message naming a file
                    continue
                if node.value in names or set(node.value.split("/")) & names:
                    found.append(f"{path.relative_to(package.parent)}:{node.lineno} {node.value!r}")
    assert not found, "run-directory names spelled outside m3l/runs/rundir.py:\n" + "\n".join(found)
