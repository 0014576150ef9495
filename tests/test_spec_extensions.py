"""Spec features the experiment files rely on: include, variants, eval and report blocks."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from m3l.spec.load import load_spec
from m3l.spec.schema import SpecError

REPO = Path(__file__).resolve().parents[1]


def write(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


BASE = dict(experiment="base", tasks=["fake"], methods=["m3l", "vision_only"], seeds=[0, 1],
            train=dict(n_envs=2, rollout=32, batch_size=16, total_steps=64, checkpoint_every=32),
            eval=dict(episodes=3), report=dict(frame_stack_spec="x.yaml", bootstrap_reps=10))


def test_include_merges_mappings_and_replaces_the_rest(tmp_path):
    write(tmp_path / "base.yaml", BASE)
    spec = load_spec(write(tmp_path / "top.yaml", dict(
        include="base.yaml", experiment="top", methods=["m3l"], train=dict(n_epochs=2),
        report=dict(frame_stack_spec=None))))
    assert spec.experiment == "top" and spec.methods == ["m3l"] and spec.seed_list == [0, 1]
    assert spec.train.n_epochs == 2 and spec.train.rollout == 32  # merged key by key
    assert spec.eval.episodes == 3
    assert spec.report.frame_stack_spec is None and spec.report.bootstrap_reps == 10  # null = default


def test_include_errors_name_the_file(tmp_path):
    with pytest.raises(SpecError, match=r"nope\.yaml does not exist \(included from .*top\.yaml\)"):
        load_spec(write(tmp_path / "top.yaml", dict(include="nope.yaml", **BASE)))
    write(tmp_path / "a.yaml", dict(include="b.yaml"))
    write(tmp_path / "b.yaml", dict(include="a.yaml"))
    with pytest.raises(SpecError, match="include cycle"):
        load_spec(tmp_path / "a.yaml")
    with pytest.raises(SpecError, match="does not exist"):
        load_spec(tmp_path / "missing.yaml")


def test_variants_add_an_axis_without_touching_variant_free_runs(tmp_path):
    plain = load_spec(write(tmp_path / "plain.yaml", BASE))
    swept = load_spec(write(tmp_path / "swept.yaml", dict(
        BASE, variants={"k1": {"train": {"frame_stack": 1}}, "k4": {}})))
    assert [r.run_id for r in plain.runs()][:2] == ["fake/m3l/seed0", "fake/m3l/seed1"]
    assert "variant" not in plain.runs()[0].to_dict()
    runs = swept.runs()
    assert len(runs) == 2 * 2 * 2
    assert runs[0].run_id == "fake/m3l/k1/seed0" and runs[0].train.frame_stack == 1
    assert runs[0].run_dir("r") == Path("r/base/fake/m3l/k1/seed0")
    k4 = next(r for r in runs if r.variant == "k4")
    assert k4.train.frame_stack == 4 and k4.config_hash() != plain.runs()[0].config_hash()
    with pytest.raises(SpecError, match="variants"):
        load_spec(write(tmp_path / "bad.yaml", dict(BASE, variants={"seedy": {}})))
    with pytest.raises(SpecError, match=r"variants\.k0\.train"):
        load_spec(write(tmp_path / "bad2.yaml", dict(BASE, variants={"k0": {"train": {"frame_stack": 0}}})))


@pytest.mark.parametrize("name,runs", [("paper.yaml", 75), ("framestack.yaml", 15), ("smoke.yaml", 30),
                                       ("smoke_framestack.yaml", 2)])
def test_experiment_specs_load(name, runs):
    spec = load_spec(REPO / "experiments" / name)
    assert len(spec.runs()) == runs


def test_paper_spec_has_the_papers_settings():
    spec = load_spec(REPO / "experiments" / "paper.yaml")
    assert spec.seed_list == [0, 1, 2, 3, 4] and spec.eval.checkpoints == 4 and spec.eval.episodes == 25
    door, hand, ins = (spec.resolve(t, "m3l", 0) for t in ("door", "hand", "insertion"))
    assert (ins.train.rollout, door.train.rollout, hand.train.rollout) == (32768, 4800, 32768)
    assert hand.train.update == "separate" and hand.train.rep_steps == 16 and ins.train.update == "joint"
    for cfg in (door, hand, ins):
        t = cfg.train
        assert (t.n_envs, t.batch_size, t.n_epochs, t.learning_rate, t.mask_ratio, t.beta_tactile) == (
            8, 512, 10, 1e-4, 0.95, 10.0)
        assert (t.total_steps, t.checkpoint_every, t.frame_stack) == (3_000_000, 100_000, 4)
    fs = load_spec(REPO / "experiments" / "framestack.yaml")
    assert sorted({r.train.frame_stack for r in fs.runs()}) == [1, 2, 4]
    assert all(r.train.rollout == 32768 for r in fs.runs())
