"""docs/evidence/README.md's table is the committed evidence, rebuilt from its files."""

from __future__ import annotations

import json

import yaml
from conftest import load_script


def test_committed_table_is_up_to_date():
    assert load_script("evidence_table").main(["--check"]) == 0, \
        "run python scripts/evidence_table.py and commit README.md"


def test_table_rows_come_from_the_files(tmp_path):
    run = tmp_path / "exp" / "door_m3l_seed0"
    run.mkdir(parents=True)
    (tmp_path / "exp" / "machine.json").write_text(json.dumps(
        {"cpu_model": "Test CPU", "cores": 2, "flags": {"amx_tile": True}}))
    (run / "config.yaml").write_text(yaml.safe_dump(
        {"task": "door", "method": "m3l", "variant": None, "model": {"dim": 64, "depth": 2}}))
    (run / "train_log.csv").write_text(  # a log from before the per-rollout counts: 4 episodes a row
        "env_steps,episode_return,episode_length,success_rate\n1200,5.0,300,0.0\n2400,7.5,300,0.25\n")
    (run / "eval.csv").write_text("condition,success,return\n" + "train,True,300\ntrain,False,10\n"
                                  "test,False,5\ntest,False,7\n")
    (tmp_path / "shows.yaml").write_text("exp/door_m3l_seed0: it opens the door\n")
    table = load_script("evidence_table").table(tmp_path, tmp_path / "shows.yaml")
    line = table.splitlines()[2]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[1:] == ["door", "m3l", "2,400", "dim 64, depth 2", "2-core Test CPU (AMX)", "?", "5 -> 7.5", "25%", "~1",
                         "50% of 2, 155", "0% of 2, 6", "it opens the door"]


def test_training_successes_are_counted_where_the_log_counts_them():
    """Exact from the per-rollout counts; estimated (marked ~) from sb3's window otherwise: one
    success in a full 100-episode window over 10 rows of 10 episodes adds up to one."""
    import pandas as pd

    successes = load_script("evidence_table").training_successes
    counted = pd.DataFrame({"env_steps": [100, 200], "episode_length": [10, 10], "success_rate": [0.0, 0.01],
                            "episodes": [10, 10], "successes": [0, 1]})
    assert successes(counted) == "1 of 20"
    window = pd.DataFrame({"env_steps": range(1000, 2100, 100), "episode_length": 10.0,
                           "success_rate": [0.0] + [0.01] * 10})
    assert successes(window) == "~1"
    assert successes(counted.drop(columns=["episodes", "successes", "episode_length"])) == "n/a"


def test_seeds_table_shows_mean_and_se_over_seeds_and_the_look(tmp_path):
    """One row per summary.csv row: seeds, mean +- s.e., the look diagnostics; an experiment
    aggregated before the look was measured says n/a rather than a number."""
    (tmp_path / "new").mkdir()
    (tmp_path / "new" / "summary.csv").write_text(
        "task,method,variant,condition,n_seeds,success_mean,success_se,return_mean,return_se,"
        "feature_spread_mean,feature_spread_se,action_spread_mean,action_spread_se,value_ev_mean,"
        "value_ev_se,probe_r2_mean,probe_r2_se,open_loop_seeds\n"
        "hand,m3l,remedy,test,3,0.5,0.125,101.5,20.25,0.061,0.004,0.31,0.05,0.12,0.03,0.8,0.1,1\n")
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "summary.csv").write_text(
        "task,method,condition,n_seeds,success_mean,success_se,return_mean,return_se\n"
        "door,vision_only,train,1,0.0,,46.2,\n")
    lines = load_script("evidence_table").seeds_table(tmp_path).splitlines()
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    assert cells[0] == ["[`new`](new/)", "hand", "m3l (remedy)", "test", "3", "50% ± 12%", "102 ± 20.2",
                        "0.061 ± 0.004", "0.31 ± 0.05", "0.12 ± 0.03", "0.8 ± 0.1", "1"]
    assert cells[1] == ["[`old`](old/)", "door", "vision_only", "train", "1", "0%", "46.2",
                        "n/a", "n/a", "n/a", "n/a", "n/a"]


def test_env_column_names_the_env_a_run_was_evaluated_on(tmp_path):
    """A run evaluated before its task's env matched the release is marked "earlier", one after it
    "release-matched": the numbers of the two do not compare."""
    evidence = load_script("evidence_table")
    run = tmp_path / "run"
    run.mkdir()
    for commit, expected in (("69f2c0b", "earlier"), (evidence.RELEASE_MATCHED_SINCE["door"], "release-matched"),
                             ("0" * 40, "?")):
        (run / "eval.json").write_text(json.dumps({"git": {"commit": commit}}))
        assert evidence.env_version(run, "door") == expected, commit
    assert evidence.env_version(run, "not_a_task") == "?"


def test_collect_evidence_copies_the_small_files_of_finished_and_aggregated_runs(tmp_path):
    """Per finished run its logs, eval rows and config (never a checkpoint, nor a run in training); per experiment the report's
    tables, claims and figures where they exist; the spec, the command and the machine."""
    spec_file = tmp_path / "exp.yaml"
    spec_file.write_text(yaml.safe_dump({"experiment": "exp", "tasks": ["hand"], "methods": ["m3l"], "seeds": [0, 1]}))
    results, figures, out = tmp_path / "results", tmp_path / "figures", tmp_path / "out"
    run = results / "exp" / "hand" / "m3l" / "seed0"
    (run / "checkpoints").mkdir(parents=True)
    for name in ("train_log.csv", "eval.csv", "eval.json", "config.yaml", "checkpoints/step_10.pt", "done.json"):
        (run / name).write_text(name)
    training = results / "exp" / "hand" / "m3l" / "seed1"  # still training: not evidence yet
    training.mkdir(parents=True)
    (training / "train_log.csv").write_text("env_steps\n")
    for name in ("summary.csv", "look.csv", "claims.md"):
        (results / "exp" / name).write_text(name)
    (figures / "exp").mkdir(parents=True)
    for name in ("look.pdf", "learning_curves.png", "baselines.pdf"):
        (figures / "exp" / name).write_text(name)
    collect = load_script("collect_evidence")
    assert collect.main([str(spec_file), str(out), "--results-root", str(results), "--figures-dir", str(figures),
                         "--command", "python -m m3l.run exp.yaml --stage all"]) == 0
    copied = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert copied == ["claims.md", "command.txt", "exp.yaml", "hand_m3l_seed0/config.yaml", "hand_m3l_seed0/eval.csv",
                      "hand_m3l_seed0/eval.json", "hand_m3l_seed0/train_log.csv", "learning_curves.png",
                      "look.csv", "look.pdf", "machine.json", "summary.csv"]
    assert json.loads((out / "machine.json").read_text())["cores"] >= 1
