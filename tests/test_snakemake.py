"""The Snakemake DAG end to end on a tiny spec (fake tasks, so no physics), and its rerun rules."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
WITH_FAKES = REPO / "tests" / "with_fakes.py"

pytestmark = pytest.mark.skipif(shutil.which("snakemake") is None, reason="snakemake not installed")


def snakemake(workdir: Path, spec: Path, *targets: str, dry: bool = False, cores: str | None = "2") -> str:
    """``cores=None``: no --cores, as the README's command (the workflow profile sets them)."""
    # targets before --config: --config takes every following word as key=value
    cmd = ["snakemake", *targets, "-s", str(REPO / "Snakefile"), "--directory", str(workdir),
           *(["--cores", cores] if cores else []), "--config", f"spec={spec}", "results_root=results", "figures_dir=figs",
           f"launcher={sys.executable} {WITH_FAKES}", f"preload={WITH_FAKES}"]
    if dry:
        cmd.append("--dry-run")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-6000:]
    return out


def planned(out: str) -> dict[str, int]:
    """rule -> number of jobs from a dry run's job-stats table."""
    if "Nothing to be done" in out:
        return {}
    table = out.split("Job stats:")[1].split("\n\n")[0]
    return {m[1]: int(m[2]) for m in re.finditer(r"^(\w+)\s+(\d+)\s*$", table, re.M) if m[1] != "total"}


@pytest.fixture(scope="module")
def dag(tmp_path_factory):
    from conftest import TINY_MODEL  # noqa: PLC0415

    tmp = tmp_path_factory.mktemp("dag")
    # 2 + 2 runs: every rule runs, at the smallest size that still has two methods and two k
    main = dict(experiment="dag", tasks=["fake"], methods=["m3l", "end_to_end"], seeds=[0],
                train=dict(n_envs=2, rollout=32, batch_size=16, n_epochs=1, total_steps=64,
                           checkpoint_every=32, torch_threads=1),
                model=dict(TINY_MODEL), env=dict(vec_env="dummy", max_episode_steps=10),
                eval=dict(checkpoints=2, episodes=2),
                report=dict(frame_stack_spec="fs.yaml", env_figures=["envs", "inhand_tactile"], bootstrap_reps=20,
                            curve_bins=5, mae=dict(samples=2)))
    (tmp / "main.yaml").write_text(yaml.safe_dump(main))
    (tmp / "fs.yaml").write_text(yaml.safe_dump(dict(
        include="main.yaml", experiment="dag_fs", methods=["m3l"], seeds=[0],
        variants={"k1": {"train": {"frame_stack": 1}}, "k4": {"train": {"frame_stack": 4}}},
        report=dict(frame_stack_spec=None, env_figures=[]))))
    work = tmp / "work"
    work.mkdir()
    out = snakemake(work, tmp / "main.yaml", "all")
    return tmp, work, out


def test_dag_builds_every_figure_and_table(dag):
    tmp, work, _ = dag
    for name in ("generalization", "baselines", "frame_stack", "mae_reconstruction", "envs"):
        data = (work / "figs" / "dag" / f"{name}.pdf").read_bytes()  # <figures_dir>/<experiment>/
        assert data.startswith(b"%PDF-") and b"%%EOF" in data[-64:], name
    assert not (work / "figs" / "dag" / "inhand_tactile.pdf").exists()  # the hand is not a task here
    # `all` puts the configured experiment's figures at the bare paths too, as copies
    bare = sorted(p.name for p in (work / "figs").glob("*.pdf"))
    assert bare == sorted(p.name for p in (work / "figs" / "dag").glob("*.pdf")) and "generalization.pdf" in bare
    for name in bare:
        assert (work / "figs" / name).read_bytes() == (work / "figs" / "dag" / name).read_bytes(), name
    summary = pd.read_csv(work / "results" / "dag" / "summary.csv")
    assert set(zip(summary["task"], summary["method"], summary["condition"])) == {
        ("fake", m, c) for m in ("m3l", "end_to_end") for c in ("test", "train")}
    assert (work / "results" / "dag" / "claims.md").is_file()
    assert (work / "results" / "dag_fs" / "fake" / "m3l" / "k1" / "seed0" / "eval.json").is_file()
    # checkpoints are not declared outputs, so they survive; the sentinel marks the end
    run = work / "results" / "dag" / "fake" / "m3l" / "seed0"
    assert (run / "done.json").is_file() and len(list((run / "checkpoints").glob("step_*.pt"))) == 2


def test_nothing_to_do_then_only_affected_jobs_rerun(dag):
    tmp, work, _ = dag
    assert planned(snakemake(work, tmp / "main.yaml", "all", dry=True)) == {}
    # Editing the eval block reruns evaluation and what follows it, never training.
    spec = yaml.safe_load((tmp / "main.yaml").read_text())
    spec["eval"]["episodes"] = 3
    (tmp / "main.yaml").write_text(yaml.safe_dump(spec))
    jobs = planned(snakemake(work, tmp / "main.yaml", "all", dry=True))
    assert "train" not in jobs
    # 2 main runs; the frame-stack spec includes main.yaml, so its 2 runs' eval block changed too
    assert jobs["evaluate"] == 4 and jobs["aggregate"] == 2
    # One figure target builds that figure and only what it needs.
    jobs = planned(snakemake(work, tmp / "main.yaml", "figs/dag/generalization.pdf", dry=True))
    assert set(jobs) == {"evaluate", "aggregate", "figure"} and jobs["evaluate"] == 2


def test_another_experiments_figure_never_stands_in(dag):
    """An experiment with the same report block but no results of its own has no figures yet:
    its target plans its whole DAG instead of finding the other experiment's PDF."""
    tmp, work, _ = dag
    (tmp / "other.yaml").write_text(yaml.safe_dump(dict(include="main.yaml", experiment="dag_other")))
    jobs = planned(snakemake(work, tmp / "other.yaml", "figs/dag_other/generalization.pdf", dry=True))
    assert jobs.get("train") == 2 and jobs.get("figure") == 1, jobs
    assert (work / "figs" / "dag" / "generalization.pdf").is_file()


def test_interrupted_training_resumes_from_its_checkpoints(dag):
    tmp, work, _ = dag
    run = work / "results" / "dag" / "fake" / "end_to_end" / "seed0"
    (run / "done.json").unlink()  # as if killed after its last checkpoint, before the sentinel
    (run / "checkpoints" / "step_64.pt").unlink()  # ... or even before the last checkpoint
    snakemake(work, tmp / "main.yaml", str(Path("results") / "dag" / "fake" / "end_to_end" / "seed0" / "done.json"))
    import json  # noqa: PLC0415

    done = json.loads((run / "done.json").read_text())
    assert done["resumed_from"].endswith("step_32.pt") and done["env_steps"] == 64


def test_bare_figure_path_follows_the_configured_spec(dag):
    """``figs/generalization.pdf`` (the card's ``figures/generalization.pdf``) is the configured
    experiment's: switching the spec replaces the copy, also when the other experiment's figure is
    older than it, so that no file time could tell; the dry run names the experiment."""
    tmp, work, _ = dag
    bare = work / "figs" / "generalization.pdf"
    specs = {}
    for exp, method in (("dag_a", "m3l"), ("dag_b", "end_to_end")):  # two methods: two different PDFs
        specs[exp] = tmp / f"{exp}.yaml"
        specs[exp].write_text(yaml.safe_dump({"include": "main.yaml", "experiment": exp, "methods": [method]}))

    def own(exp: str) -> bytes:
        return (work / "figs" / exp / "generalization.pdf").read_bytes()

    out = snakemake(work, specs["dag_a"], "figs/generalization.pdf", dry=True)
    assert planned(out)["train"] == 1 and "experiment dag_a's figure" in out, out[-3000:]
    snakemake(work, specs["dag_a"], "figs/generalization.pdf")
    assert bare.read_bytes() == own("dag_a")
    assert planned(snakemake(work, specs["dag_a"], "figs/generalization.pdf", dry=True)) == {}

    # another experiment: its runs are planned and trained, and the bare path becomes its figure
    out = snakemake(work, specs["dag_b"], "figs/generalization.pdf", dry=True)
    assert planned(out)["train"] == 1 and "experiment dag_b's figure" in out
    snakemake(work, specs["dag_b"], "figs/generalization.pdf")
    assert bare.read_bytes() == own("dag_b") != own("dag_a")

    # back: dag_a's figure is up to date and older than the copy; only the copy is redone
    assert (work / "figs" / "dag_a" / "generalization.pdf").stat().st_mtime < bare.stat().st_mtime
    out = snakemake(work, specs["dag_a"], "figs/generalization.pdf", dry=True)
    assert planned(out) == {"bare_figure": 1} and "experiment dag_a's figure" in out
    assert "m3l: experiment dag_a" in out  # the first line of every invocation names it too
    out = snakemake(work, specs["dag_a"], "figs/generalization.pdf", cores=None)  # as the README types it
    assert "workflow specific profile" in out and bare.read_bytes() == own("dag_a")


def test_readme_and_ci_run_the_cards_commands_as_written():
    """The README's first lines show the two commands of the design card, beside the set-up; CI
    starts the smoke reproduction with the first, as a command, not in a comment."""
    head = (REPO / "README.md").read_text().splitlines()[:25]
    for command in ("snakemake figures/generalization.pdf", "python -m m3l.run spec.yaml",
                    "bash scripts/setup.sh", "bash scripts/test.sh"):
        assert any(line.startswith(command + " ") or line == command for line in head), command
    ci = [line.split("#")[0].strip() for line in (REPO / ".ci" / "run").read_text().splitlines()]
    assert "snakemake figures/generalization.pdf" in ci
