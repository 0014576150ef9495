"""Spec validation: every kind of bad input fails at load with the offending field named."""

from __future__ import annotations

import pytest

from m3l.spec.load import diff_configs, load_spec, parse_spec
from m3l.spec.schema import SpecError

BASE = {"experiment": "e", "tasks": ["insertion"], "methods": ["m3l"], "seeds": [0]}


def spec(**changes):
    return parse_spec({**BASE, **changes})


def error(**changes) -> str:
    with pytest.raises(SpecError) as info:
        spec(**changes)
    return str(info.value)


def test_defaults_are_the_papers():
    cfg = spec().runs()[0]
    t, m = cfg.train, cfg.model
    assert (t.n_envs, t.rollout, t.batch_size, t.n_epochs, t.learning_rate) == (8, 32768, 512, 10, 1e-4)
    assert (t.gamma, t.gae_lambda, t.clip_range, t.ent_coef, t.vf_coef, t.max_grad_norm) == (0.99, 0.95, 0.2, 0, 0.5, 0.5)
    assert (t.mask_ratio, t.beta_tactile, t.frame_stack, t.total_steps, t.checkpoint_every) == (0.95, 10, 4, 3_000_000, 100_000)
    assert (t.rec_loss, t.update, m.actor_critic_layers) == ("all", "joint", "shared")  # release behaviour
    assert (m.dim, m.depth, m.heads, m.mlp_dim, m.decoder_depth, m.decoder_mlp_dim, m.policy_layers) == (256, 4, 4, 512, 3, 1024, 1)


def test_task_defaults_and_precedence():
    s = spec(tasks=["insertion", "door", "hand"])
    by_task = {r.task: r for r in s.runs()}
    assert by_task["door"].train.rollout == 4800 and by_task["insertion"].train.rollout == 32768
    assert by_task["hand"].train.update == "separate" and by_task["hand"].train.rep_steps == 16
    s = spec(tasks=["door", "hand"], train={"rollout": 256, "batch_size": 64},
             task_overrides={"hand": {"train": {"rollout": 512}}})
    by_task = {r.task: r for r in s.runs()}
    assert by_task["door"].train.rollout == 256  # the spec's explicit value beats the built-in default
    assert by_task["hand"].train.rollout == 512  # task_overrides beat both
    assert by_task["hand"].train.update == "separate"


def test_runs_ids_and_dirs(tmp_path):
    s = spec(tasks=["insertion", "door"], methods=["m3l", "end_to_end"], n_seeds=2, seeds=None)
    runs = s.runs()
    assert len(runs) == 8
    assert runs[0].run_id == "insertion/m3l/seed0"
    assert runs[-1].run_dir(tmp_path) == tmp_path / "e" / "door" / "end_to_end" / "seed1"
    assert len({r.config_hash() for r in runs}) == 8


def test_yaml_scientific_notation(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("experiment: e\ntasks: [insertion]\nmethods: [m3l]\nseeds: [0]\n"
                    "train: {learning_rate: 3e-4, total_steps: 3e6}\n")
    cfg = load_spec(path).runs()[0]
    assert cfg.train.learning_rate == 3e-4 and cfg.train.total_steps == 3_000_000


@pytest.mark.parametrize("changes,field", [
    ({"typo": 1}, "typo"),
    ({"train": {"batchsize": 64}}, "train.batchsize"),
    ({"model": {"dims": 64}}, "model.dims"),
    ({"env": {"pads": 8}}, "env.pads"),
    ({"task_overrides": {"door": {"trian": {}}}}, "task_overrides.door.trian"),
])
def test_unknown_keys(changes, field):
    msg = error(**changes)
    assert field in msg and "Extra inputs are not permitted" in msg


@pytest.mark.parametrize("changes,field", [
    ({"train": {"n_envs": "8"}}, "train.n_envs"),
    ({"train": {"learning_rate": "fast"}}, "train.learning_rate"),
    ({"train": {"total_steps": 2.5}}, "train.total_steps"),
    ({"model": {"net_arch": 256}}, "model.net_arch"),
    ({"seeds": "0"}, "seeds"),
    ({"tasks": "insertion"}, "tasks"),
])
def test_wrong_types(changes, field):
    assert field in error(**changes)


@pytest.mark.parametrize("changes,words", [
    ({"tasks": ["insertoin"]}, ["tasks", "insertoin"]),
    ({"methods": ["m4l"]}, ["methods", "m4l"]),
    ({"task_overrides": {"drawer": {}}}, ["task_overrides", "drawer"]),
    ({"tasks": []}, ["tasks"]),
])
def test_unknown_tasks_and_methods(changes, words):
    msg = error(**changes)
    assert all(w in msg for w in words)


@pytest.mark.parametrize("changes,words", [
    ({"train": {"batch_size": 1024, "rollout": 512}}, ["train.batch_size", "larger than train.rollout"]),
    ({"train": {"rollout": 100, "n_envs": 8}}, ["train.rollout", "multiple of train.n_envs"]),
    ({"train": {"mask_ratio": 1.0}}, ["train.mask_ratio"]),
    ({"train": {"n_envs": 0}}, ["train.n_envs"]),
    ({"train": {"gamma": 1.5}}, ["train.gamma"]),
    ({"train": {"checkpoint_every": 10, "total_steps": 5}}, ["train.checkpoint_every"]),
    ({"model": {"dim": 30, "heads": 4}}, ["model.dim", "model.heads"]),
    ({"env": {"pad_resolution": 16}}, ["env.pad_resolution"]),
    ({"train": {"rec_loss": "some"}}, ["train.rec_loss"]),
    ({"seeds": [0], "n_seeds": 3}, ["seeds", "n_seeds"]),
    ({"seeds": [-1]}, ["seeds"]),
    ({"experiment": "a/b"}, ["experiment"]),
    ({"tasks": ["door"], "task_overrides": {"door": {"train": {"batch_size": 9000}}}},
     ["task_overrides.door.train", "batch_size"]),
])
def test_impossible_values(changes, words):
    msg = error(**changes)
    assert all(w in msg for w in words), msg


def test_diff_configs_names_fields():
    a = spec().runs()[0].to_dict()
    b = spec(train={"learning_rate": 3e-4}, model={"depth": 2}).runs()[0].to_dict()
    assert diff_configs(a, b) == ["model.depth", "train.learning_rate"]


def _spec_file(tmp_path):
    path = tmp_path / "spec.yaml"
    path.write_text("experiment: o\ntasks: [insertion]\nmethods: [m3l]\nseeds: [0]\n"
                    "train: {total_steps: 2048, checkpoint_every: 1024}\n")
    return path


def test_command_line_overrides_set_dotted_keys_through_the_schema(tmp_path):
    s = load_spec(_spec_file(tmp_path), ["train.total_steps=4096", "seeds=[0, 3]", "train.learning_rate=1e-3",
                                         "env.kwargs.start_range=0.0", "train.device=cpu"])
    runs = s.runs()
    assert [r.seed for r in runs] == [0, 3]
    assert runs[0].train.total_steps == 4096 and runs[0].train.learning_rate == 1e-3
    assert runs[0].train.checkpoint_every == 1024  # untouched keys keep the file's value
    assert runs[0].env.kwargs == {"start_range": 0.0} and runs[0].train.device == "cpu"
    # an override is the same as writing the key into the file: same resolved config, same hash
    written = tmp_path / "written.yaml"
    written.write_text(_spec_file(tmp_path).read_text().replace("total_steps: 2048", "total_steps: 4096"))
    assert load_spec(written).runs()[0].config_hash() == load_spec(_spec_file(tmp_path), ["train.total_steps=4096"]).runs()[0].config_hash()


def test_command_line_overrides_win_over_task_overrides_and_variants(tmp_path):
    """A key typed on the command line reaches every run, also those whose variant or task override
    sets it; keys the command line does not name keep each variant's value."""
    path = tmp_path / "spec.yaml"
    path.write_text("experiment: o\ntasks: [insertion, door]\nmethods: [m3l]\nseeds: [0]\n"
                    "train: {total_steps: 2048, checkpoint_every: 1024, rollout: 1024, batch_size: 64}\n"
                    "model: {depth: 2}\n"
                    "task_overrides: {door: {train: {rollout: 512}}}\n"
                    "variants: {paper: {}, remedy: {model: {conv_scale: 20.0, feature_norm: running}}}\n")
    before = {(r.task, r.variant): r for r in load_spec(path).runs()}
    assert before["insertion", "remedy"].model.feature_norm == "running"
    assert before["door", "paper"].train.rollout == 512
    after = {(r.task, r.variant): r for r in load_spec(path, ["model.feature_norm=reference", "train.rollout=256"]).runs()}
    assert {r.model.feature_norm for r in after.values()} == {"reference"}
    assert {r.train.rollout for r in after.values()} == {256}
    assert after["door", "remedy"].model.conv_scale == 20.0 and after["door", "paper"].model.conv_scale is None
    # a mapping reaches a variant key by key: the rest of its block stays
    mapped = {(r.task, r.variant): r for r in load_spec(path, ["model={feature_norm: reference}"]).runs()}
    assert mapped["insertion", "remedy"].model.feature_norm == "reference"
    assert mapped["insertion", "remedy"].model.conv_scale == 20.0
    assert {r.model.depth for r in mapped.values()} == {2}  # and into the spec's own block the same way
    # addressing one variant still changes that variant only
    one = {r.variant: r for r in load_spec(path, ["variants.remedy.model.feature_norm=reference"]).runs()
           if r.task == "insertion"}
    assert one["remedy"].model.feature_norm == "reference" and one["paper"].model.feature_norm is None


@pytest.mark.parametrize("override, words", [
    ("train.total_step=5", "train.total_step: Extra inputs are not permitted; did you mean train.total_steps?"),
    ("eval.episode=3", "did you mean eval.episodes?"),
    ("trian.lr=1", "did you mean train?"),
    ("train.total_steps=abc", "train.total_steps: Input should be a valid integer"),
    ("train.total_steps", "write KEY=VALUE"),
    ("train.total_steps.x=1", "train.total_steps is 2048, not a mapping"),
    ("train.total_steps=1000", "checkpoint_every is larger than train.total_steps"),
])
def test_bad_overrides_name_the_field(tmp_path, override, words):
    with pytest.raises(SpecError) as err:
        load_spec(_spec_file(tmp_path), [override])
    assert words in str(err.value)


def test_every_command_takes_overrides_and_every_flag_has_help(tmp_path, capsys, monkeypatch):
    """run --dry-run, evaluate and report read overrides the same way, and errors exit 2."""
    import argparse

    from m3l import run
    from m3l.evaluation import evaluate
    from m3l.figures import report

    spec = _spec_file(tmp_path)
    assert run.main([str(spec), "--dry-run", "train.total_steps=4096", "seeds=[5]",
                     "--results-root", str(tmp_path / "r")]) == 0
    out = capsys.readouterr()
    assert out.out.startswith("insertion/m3l/seed5\t") and "4,096 env steps" in out.err
    for main in (run.main, evaluate.main, report.main):
        assert main([str(spec), "train.total_step=1", "--results-root", str(tmp_path / "r")]) == 2
        assert "did you mean train.total_steps?" in capsys.readouterr().err

    parsers = []

    def grab(self, *args, **kwargs):
        parsers.append(self)
        raise SystemExit(0)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_intermixed_args", grab)
    for main in (run.main, evaluate.main, report.main):
        with pytest.raises(SystemExit):
            main([])
    for parser in parsers:
        undocumented = [a.dest for a in parser._actions if not a.help]
        assert not undocumented, f"{parser.prog}: {undocumented} have no help text"
    assert "mae_reconstruction" in parsers[2].format_help() and "inhand_tactile" in parsers[2].format_help()
    assert "cost" in parsers[0].format_help()
