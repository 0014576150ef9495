# The experiment DAG: train -> evaluate -> aggregate -> claims / figures.
#
#   snakemake figures/generalization.pdf                    # one figure of the default spec (the smoke)
#   snakemake all                                           # every figure and table of it
#   snakemake all --config spec=experiments/paper.yaml      # the paper (needs GPUs / a cluster)
#   snakemake figures/smoke/generalization.pdf              # a figure named by its experiment
#   snakemake videos --config spec=experiments/smoke.yaml   # MP4s of evaluated policies
#
# Local runs use every core (profiles/default/config.yaml, which Snakemake reads for this
# workflow by itself); --cores N sets another number.
#
# Figures: each experiment's go to <figures_dir>/<experiment>/<name>.pdf. The bare path
# <figures_dir>/<name>.pdf (figures/generalization.pdf; `all` builds them too) is a copy of the
# CONFIGURED experiment's figure: switching --config spec= to another experiment rebuilds it,
# also where a file of the other experiment is already there
# (docs/pitfalls.md#snakemake-bare-figure-paths). Every invocation names the experiment it plans.
#
# Targets go before --config: it takes every following word as a key=value pair, so Snakemake 9
# reads "--config spec=... all" as two config entries and no target.
#
# Config keys (all optional):
#   spec          the experiment spec (default experiments/smoke.yaml). Its report.frame_stack_spec
#                 (experiments/framestack.yaml for the paper, smoke_framestack.yaml for the smoke)
#                 is pulled in too: frame_stack.pdf and claim (e) are drawn from its runs.
#   results_root  where run directories live (default results/ -> results/<experiment>/...)
#   figures_dir   the parent of the PDFs' folder (default: the spec's report.figures_dir, i.e.
#                 figures/): each experiment's figures go to <figures_dir>/<experiment>/, so that
#                 one experiment's figure never stands in for another's target
#   launcher      how to start a Python module (default "<this interpreter> -m"; tests add fake
#                 tasks with "python tests/with_fakes.py")
#   preload       a Python file executed before the spec is read (tests: registers fake tasks;
#                 your own tasks and methods belong in the spec's plugins: list instead)
#   video_episodes  episodes per checkpoint and condition for the videos target (default 1)
#
# Reliability (docs/pitfalls.md#snakemake-output-deletion,
# docs/pitfalls.md#snakemake-rerun-triggers):
# * A train job declares only its run's done.json, which m3l.runs.train writes atomically after the
#   last checkpoint. Checkpoints and train_log.csv live beside it, undeclared, so Snakemake never
#   deletes them: an interrupted job leaves no done.json, and rerunning the DAG (with
#   --rerun-incomplete on clusters) resumes from the newest valid checkpoint.
# * The spec file is NOT an input of any job (its mtime would rerun everything). Each job gets
#   the hash of exactly what it depends on through params: train the run's resolved config,
#   evaluate that plus the eval block, aggregate/figures the report block. Snakemake's params
#   rerun trigger then reruns only the jobs an edit affects. A train job whose config changed
#   moves the old run directory aside (<dir>.stale-<time>, m3l.run --archive-stale) and starts
#   afresh; it never mixes two configs in one run.
import os
import re
import runpy
import sys
from pathlib import Path

if config.get("preload"):
    runpy.run_path(config["preload"])

from m3l.atomic import atomic_write_bytes
from m3l.catalog import RESULT_FIGURE_TABLES, TABLES
from m3l.figures import report as rp
from m3l.runs.rundir import RunDir
from m3l.spec.load import load_spec


def _spec_path(value):
    path = Path(value)
    if not path.is_absolute() and not path.exists():
        path = Path(workflow.basedir) / path
    if not path.is_file():
        raise ValueError(f"config spec={value}: no such spec file")
    return path.resolve()


SPEC_PATH = _spec_path(config.get("spec", "experiments/smoke.yaml"))
ROOT = str(config.get("results_root", "results")).rstrip("/")
LAUNCH = config.get("launcher", f"{sys.executable} -m")
VIDEO_EPISODES = int(config.get("video_episodes", 1))
SPEC = load_spec(SPEC_PATH)  # imports the spec's plugins first, as each job's command does (docs/extending.md)
FIG_PARENT = str(config.get("figures_dir") or SPEC.report.figures_dir).rstrip("/")
FIG = str(rp.figures_dir(SPEC, FIG_PARENT))  # <parent>/<experiment>, as m3l.figures.report writes it
MAIN = SPEC.experiment

FS_PATH = rp.frame_stack_spec_path(SPEC, SPEC_PATH)
SPECS = {MAIN: (SPEC_PATH, SPEC)}
if FS_PATH is not None:
    _fs = load_spec(FS_PATH)
    if _fs.experiment in SPECS:
        raise ValueError(f"{FS_PATH}: the frame-stack spec must use another experiment name than {MAIN}")
    SPECS[_fs.experiment] = (FS_PATH, _fs)
FS_EXP = list(SPECS)[-1]

# run key "<experiment>/<task>/<method>/[<variant>/]seed<k>" -> (spec path, run config, eval hash)
RUNS = {}
for _exp, (_path, _spec) in SPECS.items():
    _eval_hash = _spec.eval.config_hash()
    for _cfg in _spec.runs():
        RUNS[os.path.relpath(_cfg.run_dir(ROOT), ROOT)] = (str(_path), _cfg, _eval_hash)

FIGURES = rp.figure_names(SPEC)
MAE_RUN = rp.mae_run(SPEC)
if workflow.is_main_process:  # not again in every cluster job's own Snakemake
    print(f"m3l: experiment {MAIN} (spec {SPEC_PATH}): {FIG_PARENT}/<figure>.pdf is a copy of "
          f"{FIG}/<figure>.pdf; runs in {ROOT}/{MAIN}/", file=sys.stderr)


def run_dirs(exp):
    return [k for k, (_, cfg, _) in RUNS.items() if cfg.experiment == exp]


def tables(exp):
    return [f"{ROOT}/{exp}/{name}" for name in TABLES]


def figure_inputs(wildcards):
    """The tables of m3l.catalog.RESULT_FIGURE_TABLES (the frame-stack experiment's for
    frame_stack); the MAE figure reads its run; env figures depend on code only."""
    name = wildcards.name
    if name == "mae_reconstruction":
        return [] if MAE_RUN is None else [str(RunDir(MAE_RUN.run_dir(ROOT)).done)]
    exp = FS_EXP if name == "frame_stack" else MAIN
    return [f"{ROOT}/{exp}/{table}" for table in RESULT_FIGURE_TABLES.get(name, ())]


wildcard_constraints:
    run="|".join(re.escape(k) for k in RUNS),
    exp="|".join(re.escape(e) for e in SPECS),
    name="|".join(re.escape(n) for n in FIGURES),


localrules:
    bare_figure,


rule all:
    input:
        [f"{FIG}/{name}.pdf" for name in FIGURES],
        [f"{FIG_PARENT}/{name}.pdf" for name in FIGURES],
        f"{ROOT}/{MAIN}/claims.md",
        [t for exp in SPECS for t in tables(exp)],


rule train:
    output:
        f"{ROOT}/{{run}}/{RunDir.DONE}",
    params:
        config_hash=lambda w: RUNS[w.run][1].config_hash(),
        spec=lambda w: RUNS[w.run][0],
        run_id=lambda w: RUNS[w.run][1].run_id,
        launch=LAUNCH,
        root=ROOT,
    threads: 1
    log:  # outside the run directory, which --archive-stale may move away mid-job
        f"{ROOT}/logs/{{run}}/train.log",
    shell:
        "{params.launch} m3l.run {params.spec} --run {params.run_id} --results-root {params.root} "
        "--no-progress --archive-stale --yes > {log} 2>&1"  # --yes: the DAG chose where it runs, not the cost guard


rule evaluate:
    input:
        f"{ROOT}/{{run}}/{RunDir.DONE}",
    output:
        f"{ROOT}/{{run}}/{RunDir.EVAL_CSV}",
        f"{ROOT}/{{run}}/{RunDir.EVAL_JSON}",
    params:
        config_hash=lambda w: RUNS[w.run][1].config_hash(),
        eval_hash=lambda w: RUNS[w.run][2],
        spec=lambda w: RUNS[w.run][0],
        run_id=lambda w: RUNS[w.run][1].run_id,
        launch=LAUNCH,
        root=ROOT,
    threads: 1
    log:
        f"{ROOT}/logs/{{run}}/eval.log",
    shell:
        "{params.launch} m3l.run {params.spec} --stage eval --run {params.run_id} "
        "--results-root {params.root} > {log} 2>&1"


rule aggregate:
    input:
        lambda w: [f"{ROOT}/{r}/{RunDir.EVAL_CSV}" for r in run_dirs(w.exp)],
    output:
        [f"{ROOT}/{{exp}}/{name}" for name in TABLES],
    params:
        spec=lambda w: SPECS[w.exp][0],
        report_hash=lambda w: SPECS[w.exp][1].report.config_hash(),
        launch=LAUNCH,
        root=ROOT,
    shell:
        "{params.launch} m3l.report {params.spec} --stage aggregate --results-root {params.root}"


rule claims:
    input:
        tables(MAIN),
        tables(FS_EXP),
    output:
        f"{ROOT}/{MAIN}/claims.md",
    params:
        spec=str(SPEC_PATH),
        launch=LAUNCH,
        root=ROOT,
    shell:
        "{params.launch} m3l.report {params.spec} --stage claims --results-root {params.root}"


rule figure:
    input:
        figure_inputs,
    output:
        f"{FIG}/{{name}}.pdf",
    params:
        spec=str(SPEC_PATH),
        report_hash=SPEC.report.config_hash(),
        launch=LAUNCH,
        root=ROOT,
        fig=FIG_PARENT,
    shell:
        "{params.launch} m3l.report {params.spec} --stage figures --figure {wildcards.name} "
        "--results-root {params.root} --figures-dir {params.fig}"


# <figures_dir>/<name>.pdf: the configured experiment's figure. The experiment is a param and its
# figure the input, so Snakemake's params and input rerun triggers (on by default) replace a copy
# made for another experiment, whatever the files' times; a file Snakemake has no record of (a
# hand copy, one from before this rule) is replaced too. A copy, not a link: the PDF stays valid
# wherever it is sent.
rule bare_figure:
    input:
        f"{FIG}/{{name}}.pdf",
    output:
        f"{FIG_PARENT}/{{name}}.pdf",
    params:
        experiment=MAIN,
    message:
        "{output}: experiment {params.experiment}'s figure, copied from {input}"
    run:
        data = Path(input[0]).read_bytes()
        atomic_write_bytes(output[0], lambda f: f.write(data))


# Not part of `all`: MP4s of the evaluated checkpoints of every run of the main spec (m3l.evaluation.video),
# videos/index.csv last; rerun when the run's config or the eval block changes.
rule videos:
    input:
        [f"{ROOT}/{r}/{RunDir.VIDEO_INDEX}" for r in run_dirs(MAIN)],


rule video:
    input:
        f"{ROOT}/{{run}}/{RunDir.DONE}",
    output:
        f"{ROOT}/{{run}}/{RunDir.VIDEO_INDEX}",
    params:
        config_hash=lambda w: RUNS[w.run][1].config_hash(),
        eval_hash=lambda w: RUNS[w.run][2],
        episodes=VIDEO_EPISODES,
        spec=lambda w: RUNS[w.run][0],
        run_id=lambda w: RUNS[w.run][1].run_id,
        launch=LAUNCH,
        root=ROOT,
    threads: 1
    log:
        f"{ROOT}/logs/{{run}}/video.log",
    shell:
        "{params.launch} m3l.evaluate {params.spec} --run {params.run_id} --results-root {params.root} "
        "--video {params.episodes} > {log} 2>&1"
