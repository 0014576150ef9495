"""Plugins from a user's own project: a scratch directory outside the repository holds the plugin
file and the spec, and the harness's commands run there (docs/extending.md)."""

from __future__ import annotations

import csv
import hashlib
import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from conftest import TINY_MODEL

from m3l import catalog, methods, plugins
from m3l.run import main as run_main
from m3l.runs.state import run_state
from m3l.runs.train import prepare_run_dir, stored_config_differences
from m3l.spec.load import load_spec
from m3l.spec.schema import SpecError

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "tactile_press.py"
TINY_TRAIN = dict(n_envs=1, rollout=8, batch_size=8, n_epochs=1, total_steps=8, checkpoint_every=8,
                  torch_threads=1)


@pytest.fixture(autouse=True)
def registries():
    """Each test imports its plugins into a fresh copy of the tables, as a fresh process would."""
    saved = [(d, dict(d)) for d in (catalog.TASK_TABLE, catalog.TASK_TITLES, methods.METHODS, methods.ORIGINS,
                                   plugins._LOADED)]
    records, gym_ids = set(plugins._RECORDS), set(gym.registry)
    yield
    for table, copy in saved:
        table.clear()
        table.update(copy)
    plugins._RECORDS.clear()
    plugins._RECORDS.update(records)
    for env_id in set(gym.registry) - gym_ids:
        del gym.registry[env_id]


def project(tmp_path: Path, plugin: str | None = None, **spec) -> Path:
    """A user's project: ``plugin.py`` (the text given, else the example's) and ``spec.yaml``."""
    root = tmp_path / "my_project"
    root.mkdir(exist_ok=True)
    (root / "plugin.py").write_text(EXAMPLE.read_text() if plugin is None else textwrap.dedent(plugin))
    data = dict(plugins=["plugin.py"], experiment="mine", tasks=["tactile_press"], methods=["m3l_contrastive"],
                seeds=[0], train=TINY_TRAIN, model=dict(TINY_MODEL),
                env=dict(vec_env="dummy", max_episode_steps=4), eval=dict(checkpoints=1, episodes=1))
    data.update(spec)
    (root / "spec.yaml").write_text(yaml.safe_dump(data))
    return root / "spec.yaml"


def test_a_plugin_task_and_method_train_and_evaluate_from_a_scratch_project(tmp_path, monkeypatch):
    """Env workers in their own processes (forkserver) import the plugin too, and its file is the
    run's identity: config.yaml records its source hash."""
    spec = project(tmp_path, env=dict(vec_env="subproc", max_episode_steps=4),
                   train=dict(TINY_TRAIN, n_envs=2), methods=["m3l", "m3l_contrastive"])
    monkeypatch.chdir(tmp_path)
    assert run_main([str(spec), "--stage", "all", "--no-progress"]) == 0
    digest = hashlib.sha256(b"\0".join([b"plugin.py", (spec.parent / "plugin.py").read_bytes(), b""]))
    for method in ("m3l", "m3l_contrastive"):
        run = tmp_path / "results" / "mine" / "tactile_press" / method / "seed0"
        assert json.loads((run / "done.json").read_text())["env_steps"] == 8
        assert yaml.safe_load((run / "config.yaml").read_text())["plugins"] == {"plugin.py": digest.hexdigest()[:16]}
        with open(run / "eval.csv", newline="") as f:
            assert sorted(r["condition"] for r in csv.DictReader(f)) == ["test", "train"]
        with open(run / "train_log.csv", newline="") as f:
            (row,) = csv.DictReader(f)
        assert float(row["rep_loss"]) > 0  # the objective trained: InfoNCE or the reconstruction
        # the MAE's own terms are logged only where the MAE is the objective
        assert (row["rec_image"] == "nan") == (method == "m3l_contrastive")


def test_the_conditions_and_success_key_come_from_the_registration(tmp_path):
    from m3l.envs.factory import make_env  # noqa: PLC0415

    spec = load_spec(project(tmp_path))
    cfg = spec.runs()[0]
    stiffness = {}
    for condition in ("train", "test"):
        env = make_env("tactile_press", cfg, 0, condition)
        stiffness[condition] = env.reset(seed=1)[1]["stiffness"]
        info = env.step(env.action_space.sample())[4]
        assert info["is_success"] == info["pressed"]  # the declared success key, where sb3 reads it
        env.close()
    assert 100 <= stiffness["train"] < 400 <= stiffness["test"] < 1000


def test_the_example_task_feels_stiffness(tmp_path):
    """The same press gives a stiff (test) block a larger normal force than a soft (train) one, and
    the tactile map carries it: touch tells how far to press."""
    from m3l.envs.factory import make_env  # noqa: PLC0415

    cfg = load_spec(project(tmp_path)).runs()[0]
    felt, forces = {}, {}
    for condition in ("train", "test"):
        env = make_env("tactile_press", cfg, 0, condition).unwrapped
        env.reset(seed=2)
        for _ in range(14):  # 5.6 cm down: past contact (2.7 cm) into the block
            obs, *_, info = env.step(np.array([-1.0], np.float32))
        felt[condition], forces[condition] = float(obs["tactile"][2].sum()), info["force"]
        env.close()
    assert 0 < forces["train"] < forces["test"] and 0 < felt["train"] < felt["test"]


def test_plugin_identity_enters_the_hash_only_when_a_spec_names_plugins(tmp_path):
    """Without plugins a run config has no such key (every pinned hash stands); an edited plugin
    is another identity, and the runs of the old one are stale."""
    base = dict(experiment="mine", tasks=["insertion"], methods=["m3l"], seeds=[0])
    plain = tmp_path / "plain.yaml"
    plain.write_text(yaml.safe_dump(base))
    (cfg_plain,) = load_spec(plain).runs()
    assert "plugins" not in cfg_plain.to_dict()
    hashes = {}
    for version in ("a", "b"):  # two checkouts of a project, the second with the plugin edited
        folder = tmp_path / version
        folder.mkdir()
        (folder / "helpers.py").write_text(f"# version {version}\nSCALE = 1.0\n")
        (folder / "spec.yaml").write_text(yaml.safe_dump(dict(base, plugins=["helpers.py"])))
        (hashes[version],) = load_spec(folder / "spec.yaml").runs()
    assert len({cfg_plain.config_hash(), hashes["a"].config_hash(), hashes["b"].config_hash()}) == 3
    run_dir = prepare_run_dir(hashes["a"], tmp_path / "run")
    assert stored_config_differences(hashes["b"], run_dir) == ["plugins.helpers.py"]
    assert run_state(hashes["b"], run_dir).status == "stale"


def test_a_slurm_job_imports_the_plugins_of_its_run_and_refuses_an_edited_one(tmp_path):
    """What launch() hands each job: the plugins' records, imported in the job before its config."""
    from m3l.runs.launch import TrainJob  # noqa: PLC0415

    spec = load_spec(project(tmp_path))
    (cfg, *_) = spec.runs()
    (record,) = [p.to_dict() for p in plugins.loaded(cfg.plugins)]
    assert record["location"] == str(tmp_path / "my_project" / "plugin.py") and record["name"] == "plugin.py"
    plugins._LOADED.clear()  # as in the job's fresh interpreter...
    del catalog.TASK_TABLE["tactile_press"], methods.METHODS["m3l_contrastive"]
    plugins.ensure([record])  # ...which gets its tasks and methods back from the record alone
    assert "tactile_press" in catalog.TASK_TABLE and "m3l_contrastive" in methods.METHODS
    with pytest.raises(plugins.PluginError, match="'plugin.py' changed since its run was configured"):
        TrainJob()(cfg.to_dict(), str(tmp_path / "run"), None, [dict(record, digest="0" * 16)])
    assert not (tmp_path / "run").exists()


def test_an_import_path_plugin_is_hashed_over_its_whole_package(tmp_path, monkeypatch):
    """``plugins: [my_lab]`` imports an installed (here: on sys.path) package; its identity covers
    every module of it, so an edit of a module its __init__ merely imports still counts."""
    monkeypatch.syspath_prepend(str(tmp_path))
    digests = {}
    for name, gain in (("my_lab_a", 1.0), ("my_lab_b", 2.0)):  # one package, before and after an edit
        package = tmp_path / name
        package.mkdir()
        (package / "__init__.py").write_text("from . import tasks  # noqa: F401\n")
        (package / "tasks.py").write_text(f"GAIN = {gain}\n")
        spec = tmp_path / f"{name}.yaml"
        spec.write_text(yaml.safe_dump(dict(plugins=[name], experiment="mine", tasks=["insertion"], methods=["m3l"])))
        digests[name] = load_spec(spec).runs()[0].plugins[name]
        assert sys.modules[name].tasks.GAIN == gain
    assert digests["my_lab_a"] != digests["my_lab_b"]


def errors(spec: Path, capsys, *args: str) -> tuple[int, str]:
    code = run_main([str(spec), "--results-root", str(spec.parent / "results"), "--no-progress", *args])
    return code, capsys.readouterr().err


def test_a_missing_module_is_named_without_a_traceback(tmp_path, capsys):
    code, err = errors(project(tmp_path, plugins=["my_lab.no_such_plugin"]), capsys, "--dry-run")
    assert code == 2 and "Traceback" not in err
    assert "no module named 'my_lab.no_such_plugin'" in err and "pip install -e ." in err
    code, err = errors(project(tmp_path, plugins=["nowhere.py"]), capsys, "--dry-run")
    assert code == 2 and "no such file" in err and str(tmp_path / "my_project" / "nowhere.py") in err


def test_a_failing_plugin_shows_its_traceback_once_then_one_line(tmp_path, capsys):
    spec = project(tmp_path, plugin="""
        from m3l.catalog import register_task
        register_task("half_done", env_id="x/Half-v0", action_dim=1,
                      observation_shapes={"image": (64, 64, 3), "tactile": (3, 32, 32)})
        raise RuntimeError("stiffness table missing")
    """, tasks=["half_done"])
    code, err = errors(spec, capsys)
    assert code == 2 and err.count("Traceback") == 1 and 'plugin.py", line 5' in err
    assert err.strip().splitlines()[-1] == ("error: " + str(spec) + ": plugins: 'plugin.py' failed to import "
                                            "(RuntimeError: stiffness table missing); its traceback is above: fix "
                                            "it, or take it out of the spec's plugins list")
    assert "half_done" not in catalog.TASK_TABLE  # what it registered before failing is undone
    assert not (spec.parent / "results").exists()


@pytest.mark.parametrize("kind,registration,message", [
    ("task", 'register_task("insertion", factory=dict, action_dim=1, observation_shapes=SHAPES)',
     "task 'insertion' is registered twice (first by the harness, again by plugin.py)"),
    ("method", 'register_method(Method("m3l", "vision_and_touch", True, "all", "joint"))',
     "method 'm3l' is registered twice (first by the harness, again by plugin.py)"),
    ("part", 'register_method(Method("m3l_broken", "vision_and_touch", True, "all", "joint", objective=None))',
     "method 'm3l_broken': its objective is missing or not a callable"),
    ("shapes", 'register_task("flat", factory=dict, action_dim=1, observation_shapes={"image": (32, 32, 3)})',
     "observation_shapes= must be {'image': (64, 64, 3), 'tactile': (3 * sensors, 32, 32)}"),
])
def test_bad_registrations_are_refused_at_import(tmp_path, capsys, kind, registration, message):
    spec = project(tmp_path, plugin=f"""
        from m3l.catalog import register_task
        from m3l.methods import Method, register_method
        SHAPES = {{"image": (64, 64, 3), "tactile": (3, 32, 32)}}
        {registration}
    """, tasks=["insertion"], methods=["m3l"])
    code, err = errors(spec, capsys, "--dry-run")
    assert code == 2 and message in err and "RegistrationError" in err
    with pytest.raises(SpecError, match="failed to import"):  # the same from a spec loaded in code
        load_spec(spec)


TASK_PLUGIN = """
    import numpy as np, gymnasium as gym
    from gymnasium import spaces
    from m3l.catalog import register_task
    from m3l.methods import Method, register_method
    from m3l.models.policy import M3LExtractor

    class Touchy(gym.Env):
        def __init__(self, state_type="vision_and_touch", condition="train", sensors=1):
            self.sensors = sensors
            self.observation_space = spaces.Dict({{
                "image": spaces.Box(0, 255, (64, 64, 3), np.uint8),
                "tactile": spaces.Box(-np.inf, np.inf, (3 * sensors, 32, 32), np.float32)}})
            self.action_space = spaces.Box(-1, 1, (2,), np.float32)
        def obs(self):
            return {{"image": np.zeros((64, 64, 3), np.uint8), "tactile": np.zeros((3 * self.sensors, 32, 32), np.float32)}}
        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return self.obs(), {{}}
        def step(self, action):
            return self.obs(), 0.0, False, False, {{}}

    class MaxPool(M3LExtractor):
        def features_from_tokens(self, tokens):
            z = self.encode(tokens)
            return {features}

    class Forgetful:
        def __init__(self, encoder, network):
            pass

    register_task("touchy", factory=Touchy, action_dim=2, default_kwargs={{"sensors": {sensors}}},
                  observation_shapes={{"image": (64, 64, 3), "tactile": (3, 32, 32)}})
    register_method(Method("maxpool", "vision_and_touch", True, "all", "joint", extractor=MaxPool))
    register_method(Method("forgetful", "vision_and_touch", True, "all", "joint", objective=Forgetful))
"""
GOOD_FEATURES = "self.policy_transformers[0](z).amax(dim=1)"


def test_a_custom_extractor_is_the_policys(tmp_path):
    from m3l.envs.factory import make_env  # noqa: PLC0415
    from m3l.runs.checkpoint import build_policy  # noqa: PLC0415
    from m3l.runs.preflight import check_plugin_runs  # noqa: PLC0415

    spec = load_spec(project(tmp_path, TASK_PLUGIN.format(sensors=1, features=GOOD_FEATURES), tasks=["touchy"],
                             methods=["maxpool"]))
    check_plugin_runs(spec.runs())
    env = make_env("touchy", spec.runs()[0], 0)
    policy = build_policy(spec.runs()[0], env.observation_space, env.action_space)
    assert type(policy.features_extractor).__name__ == "MaxPool"


@pytest.mark.parametrize("sensors,method,features,message", [
    (2, "maxpool", GOOD_FEATURES, ("declares tactile (3, 32, 32) float32, but its first reset returned tactile "
                                   "(6, 32, 32) float32")),
    (1, "forgetful", GOOD_FEATURES, "must keep the encoder it is given as its .encoder"),
    (1, "maxpool", "z", "its extractor returned features of shape (2, 128, 16), not (batch, features_dim=16)"),
])
def test_plugin_mistakes_found_only_by_building_fail_before_any_run_directory(tmp_path, capsys, sensors, method,
                                                                             features, message):
    spec = project(tmp_path, TASK_PLUGIN.format(sensors=sensors, features=features), tasks=["touchy"],
                   methods=[method])
    for args in (("--dry-run",), ()):
        code, err = errors(spec, capsys, *args)
        assert code == 2 and message in err, err
    assert not (spec.parent / "results").exists()


@pytest.mark.skipif(shutil.which("snakemake") is None, reason="snakemake not installed")
def test_the_example_spec_runs_through_the_dag(tmp_path):
    """examples/press_smoke.yaml at its tiniest (one seed, 8 env steps per run) through every rule:
    train -> evaluate -> aggregate -> claims -> figures, the plugin imported by each job."""
    for name in ("tactile_press.py", "press_smoke.yaml"):
        shutil.copy(REPO / "examples" / name, tmp_path / name)
    spec = yaml.safe_load((tmp_path / "press_smoke.yaml").read_text())
    spec.update(seeds=[0], train=TINY_TRAIN, eval=dict(checkpoints=1, episodes=1))
    spec["env"]["max_episode_steps"] = 4
    (tmp_path / "press_smoke.yaml").write_text(yaml.safe_dump(spec))
    cmd = ["snakemake", "all", "-s", str(REPO / "Snakefile"), "--directory", str(tmp_path / "work"), "--cores", "2",
           "--config", f"spec={tmp_path / 'press_smoke.yaml'}", "results_root=results", "figures_dir=figs",
           f"launcher={sys.executable} -m"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-6000:]
    work = tmp_path / "work"
    summary = (work / "results" / "press_smoke" / "summary.csv").read_text()
    for method in ("m3l", "m3l_contrastive"):
        assert f"tactile_press,{method}" in summary
    for figure in ("learning_curves", "generalization", "envs"):
        assert (work / "figs" / "press_smoke" / f"{figure}.pdf").read_bytes().startswith(b"%PDF-")


def test_the_mae_figure_of_a_method_without_reconstruction_says_why(tmp_path):
    from m3l.figures.report import ReportError, make_figure  # noqa: PLC0415

    spec_path = project(tmp_path, report=dict(mae=dict(method="m3l_contrastive")))
    with pytest.raises(ReportError, match="'m3l_contrastive' trains another objective than the MAE's"):
        make_figure("mae_reconstruction", load_spec(spec_path), spec_path, tmp_path / "results", tmp_path / "figs")
