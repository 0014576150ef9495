"""TensorBoard and W&B around training: one TensorBoard run per run directory, resumes included;
W&B only on request, named and resumed by run directory, never changing a run's config hash."""

from __future__ import annotations

import os
import subprocess
import sys
import types
from pathlib import Path

import pytest
import yaml
from conftest import TINY_MODEL

from m3l.run import main as run_main
from m3l.runs.checkpoint import list_checkpoints
from m3l.runs.train import train_run
from m3l.spec.load import parse_spec
from m3l.spec.schema import SpecError

HERE = Path(__file__).parent

SPEC = {
    "experiment": "track", "tasks": ["fake"], "methods": ["m3l"], "seeds": [0],
    "train": {"n_envs": 1, "rollout": 64, "batch_size": 32, "n_epochs": 1, "total_steps": 128,
              "checkpoint_every": 64, "torch_threads": 1},
    "model": TINY_MODEL, "env": {"max_episode_steps": 25, "vec_env": "dummy"},
}


def spec_with(**extra):
    return parse_spec({**SPEC, **extra})


def train_then_resume(cfg, run_dir: Path, **kwargs) -> None:
    """Train to the end, then redo the last iteration as a requeued job would."""
    train_run(cfg, run_dir, progress=False, **kwargs)
    os.remove(list_checkpoints(run_dir)[-1])
    os.remove(run_dir / "done.json")
    train_run(cfg, run_dir, progress=False, **kwargs)


def scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_tensorboard_by_default_one_run_across_resumes(tmp_path):
    cfg = spec_with().runs()[0]
    run_dir = cfg.run_dir(tmp_path)
    train_then_resume(cfg, run_dir)
    events = sorted(p.name for p in run_dir.rglob("events.out.tfevents.*"))
    assert len(events) == 2 and all((run_dir / e).exists() for e in events)  # in the run dir, no PPO_1/
    logged = scalars(run_dir)
    for tag in ("train/rep_loss", "train/rec_image", "train/rec_tactile", "train/pg_loss",
                "rollout/ep_rew_mean", "rollout/success_rate", "time/fps"):
        assert tag in logged, sorted(logged)
    # the redone iteration (step 128) replaces the one logged before the "kill": one point per step
    assert [step for step, _ in logged["time/fps"]] == [64, 128]
    assert [step for step, _ in logged["train/rep_loss"]] == [64, 128]


def test_tensorboard_can_be_switched_off(tmp_path):
    spec = spec_with(logging={"tensorboard": False})
    cfg = spec.runs()[0]
    train_run(cfg, cfg.run_dir(tmp_path), progress=False, logging=spec.logging)
    assert not list(cfg.run_dir(tmp_path).rglob("events.out.tfevents.*"))


def test_logging_block_is_validated_and_never_changes_the_run(monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", FakeWandb())  # installed or not, parsing is the same
    plain = spec_with()
    logged = spec_with(logging={"tensorboard": False, "wandb": {"project": "m3l", "entity": "lab",
                                                                "mode": "offline", "tags": ["a"]}})
    assert plain.logging.wandb is None and plain.logging.tensorboard
    assert logged.runs()[0].config_hash() == plain.runs()[0].config_hash()
    assert "logging" not in logged.runs()[0].to_dict()
    with pytest.raises(SpecError, match="logging.wandb.mode"):
        spec_with(logging={"wandb": {"project": "m3l", "mode": "sometimes"}})
    with pytest.raises(SpecError, match="logging.wandb.projet"):
        spec_with(logging={"wandb": {"projet": "m3l"}})


def test_wandb_block_without_wandb_fails_when_the_spec_loads(tmp_path, monkeypatch):
    """Not hours later in the first run's logger, after its directory was made."""
    monkeypatch.setitem(sys.modules, "wandb", None)  # import wandb -> ImportError, as when absent
    with pytest.raises(SpecError, match=r"logging.wandb.*pip install wandb"):
        spec_with(logging={"wandb": {"project": "m3l"}})
    spec_file = tmp_path / "spec.yaml"
    spec_file.write_text(yaml.safe_dump({"experiment": "w", "tasks": ["insertion"], "methods": ["m3l"],
                                         "seeds": [0], "logging": {"wandb": {"project": "m3l"}}}))
    for argv in ([str(spec_file), "--dry-run"], [str(spec_file), "--results-root", str(tmp_path / "results")]):
        assert run_main(argv) == 2
    assert not (tmp_path / "results").exists()


class FakeWandb(types.ModuleType):
    """Stands in for the wandb package: records init kwargs and logged rows."""

    def __init__(self) -> None:
        super().__init__("wandb")
        self.inits: list[dict] = []
        self.logged: list[tuple[int, dict]] = []
        self.finished = 0

    def init(self, **kwargs):
        self.inits.append(kwargs)
        module = self

        class Run:
            def log(self, data, step):
                module.logged.append((step, data))

            def finish(self):
                module.finished += 1

        return Run()


def test_wandb_run_named_and_resumed_by_run_directory(tmp_path, monkeypatch):
    fake = FakeWandb()
    monkeypatch.setitem(sys.modules, "wandb", fake)
    monkeypatch.delenv("WANDB_MODE", raising=False)
    spec = spec_with(logging={"wandb": {"project": "m3l", "entity": "lab", "mode": "offline"}})
    cfg = spec.runs()[0]
    run_dir = cfg.run_dir(tmp_path)
    train_then_resume(cfg, run_dir, logging=spec.logging)
    first, second = fake.inits
    assert first["name"] == "fake/m3l/seed0" and first["group"] == "track" and first["project"] == "m3l"
    assert first["entity"] == "lab" and first["mode"] == "offline" and first["resume"] == "allow"
    assert first["id"] == second["id"] == (run_dir / "wandb_id").read_text().strip()
    assert first["config"]["config_hash"] == cfg.config_hash() and first["dir"] == str(run_dir)
    assert fake.finished == 2
    assert [step for step, _ in fake.logged] == [64, 128, 128]  # W&B itself drops the repeated step
    assert {"train/rep_loss", "rollout/success_rate", "time/fps"} <= set(fake.logged[0][1])
    # WANDB_MODE wins over the spec; another run directory is another W&B run
    monkeypatch.setenv("WANDB_MODE", "disabled")
    other = cfg.run_dir(tmp_path / "elsewhere")
    train_run(cfg, other, progress=False, logging=spec.logging)
    assert "mode" not in fake.inits[-1] and fake.inits[-1]["id"] != first["id"]


def test_wandb_is_never_imported_when_off(tmp_path):
    spec = {**SPEC, "train": {**SPEC["train"], "total_steps": 64}}
    code = "\n".join([
        f"import sys; sys.path.insert(0, {str(HERE)!r})",
        "import fakes; fakes.register_fake_tasks()",
        "from m3l.spec.load import parse_spec; from m3l.runs.train import train_run; import m3l.run, m3l.evaluation.evaluate",
        f"spec = parse_spec({spec!r})",
        f"cfg = spec.runs()[0]; train_run(cfg, cfg.run_dir({str(tmp_path)!r}), progress=False, logging=spec.logging)",
        "assert 'wandb' not in sys.modules, 'wandb imported'",
    ])
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True,
                         timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr[-3000:]


def test_real_wandb_offline_resumes_the_same_run(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    spec = spec_with(logging={"wandb": {"project": "m3l-test"}})
    cfg = spec.runs()[0]
    run_dir = cfg.run_dir(tmp_path)
    train_then_resume(cfg, run_dir, logging=spec.logging)
    run_id = (run_dir / "wandb_id").read_text().strip()
    offline = sorted((run_dir / "wandb").glob("offline-run-*"))
    assert len(offline) == 2 and all(p.name.endswith(run_id) for p in offline)
    assert all(list(p.glob("run-*.wandb")) for p in offline)
