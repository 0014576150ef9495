"""scripts/feature_probe.py: the state-sensitivity check behind the CPU-scale insertion runs'
diagnosis (docs/evidence/cpu_insertion/), on a tiny run."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from conftest import load_script
from test_train import write_spec

from m3l.runs.checkpoint import list_checkpoints
from m3l.runs.train import train_run
from m3l.spec.load import parse_spec


def test_probe_reports_every_checkpoint_end(tmp_path, capsys):
    cfg = parse_spec(yaml.safe_load(write_spec(tmp_path / "spec.yaml", train={"total_steps": 256}).read_text())).runs()[0]
    train_run(cfg, tmp_path / "run", progress=False)
    probe = load_script("feature_probe")
    result = probe.probe(list_checkpoints(tmp_path / "run")[-1], episodes=1, steps=6)
    assert result["states"] == 6
    assert result["feature_variation"] > 0  # the fake env's observations change every step
    assert len(result["action_mean_std"]) == 3
    assert np.isnan(result["norm_scale"])  # no running norm in this model
    assert probe.main([str(tmp_path / "run"), "--episodes", "1", "--steps", "4"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split(":")[0] for line in lines] == ["step_128.pt", "step_256.pt"]


def test_probe_without_checkpoints_says_what_to_do(tmp_path):
    with pytest.raises(SystemExit, match="train the run first"):
        load_script("feature_probe").main([str(tmp_path)])


def test_ridge_probe_tells_a_carried_state_from_none():
    """R^2 near 1 when the state is a tiny linear direction of the features, near 0 when absent."""
    from m3l.evaluation.look import ridge_r2
    rng = np.random.default_rng(0)
    state = rng.normal(size=(400, 2))
    noise = rng.normal(size=(400, 16))
    carried = 1.0 + 1e-4 * (noise + np.c_[state, np.zeros((400, 14))] * 5)  # 1e-4 of the magnitude
    train = np.arange(400) % 2 == 0
    assert ridge_r2(carried, state, train) > 0.9
    assert ridge_r2(noise, state, train) < 0.1
    assert np.isnan(ridge_r2(noise, state, np.ones(400, bool)))


def test_probe_measures_a_running_norm_against_the_states_it_meets(tmp_path):
    """With ``feature_norm: running`` the features are those before the norm, and ``norm_scale``
    is the norm's std over their spread: a checkpoint whose norm variance is 100x (and whose mean
    is moved) gives 10x the scale and the same features (the standardised ones would change)."""
    from m3l.runs.checkpoint import load_checkpoint, save_checkpoint
    spec = write_spec(tmp_path / "spec.yaml", train={"total_steps": 256}, model={"feature_norm": "running"})
    train_run(parse_spec(yaml.safe_load(spec.read_text())).runs()[0], tmp_path / "run", progress=False)
    probe = load_script("feature_probe")
    last = list_checkpoints(tmp_path / "run")[-1]
    base = probe.probe(last, episodes=1, steps=8)
    assert np.isfinite(base["norm_scale"]) and base["norm_scale"] > 0
    payload = load_checkpoint(last)
    variances = [k for k in payload["policy"] if k.endswith("norm.var")]
    assert variances
    for key in variances:
        payload["policy"][key] = payload["policy"][key] * 100
        payload["policy"][key.replace(".var", ".mean")] += 3.0
    save_checkpoint(tmp_path / "wide.pt", payload)
    wide = probe.probe(tmp_path / "wide.pt", episodes=1, steps=8)
    assert wide["norm_scale"] == pytest.approx(10 * base["norm_scale"], rel=1e-3)
    assert wide["feature_variation"] == pytest.approx(base["feature_variation"], rel=1e-3)

