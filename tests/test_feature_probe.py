"""scripts/feature_probe.py: the state-sensitivity check of issue 10's diagnosis, on a tiny run."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import yaml
from test_train import write_spec

from m3l.checkpoint import list_checkpoints
from m3l.spec import parse_spec
from m3l.train import train_run

SCRIPT = Path(__file__).parent.parent / "scripts" / "feature_probe.py"


def load_script():
    spec = importlib.util.spec_from_file_location("feature_probe", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_probe_reports_every_checkpoint_end(tmp_path, capsys):
    cfg = parse_spec(yaml.safe_load(write_spec(tmp_path / "spec.yaml", train={"total_steps": 256}).read_text())).runs()[0]
    train_run(cfg, tmp_path / "run", progress=False)
    probe = load_script()
    result = probe.probe(list_checkpoints(tmp_path / "run")[-1], episodes=1, steps=6)
    assert result["states"] == 6
    assert result["feature_variation"] > 0  # the fake env's observations change every step
    assert len(result["action_mean_std"]) == 3
    assert probe.main([str(tmp_path / "run"), "--episodes", "1", "--steps", "4"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split(":")[0] for line in lines] == ["step_128.pt", "step_256.pt"]


def test_probe_without_checkpoints_says_what_to_do(tmp_path):
    with pytest.raises(SystemExit, match="train the run first"):
        load_script().main([str(tmp_path)])
