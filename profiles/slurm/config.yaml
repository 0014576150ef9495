# Snakemake profile: every rule runs as a SLURM job through snakemake-executor-plugin-slurm.
#
#   snakemake --profile profiles/slurm figures/generalization.pdf
#
# Requires snakemake-executor-plugin-slurm==2.6.1 (pyproject; 2.7+ requires numpy>=2, which
# robosuite's mink pin forbids). Site settings (account, partition, GPU type) go on the command
# line or in a copy of this file, e.g.
#   snakemake --profile profiles/slurm --default-resources slurm_account=abc slurm_partition=cpu \
#             --set-resources train:slurm_partition=gpu train:slurm_extra="'--gres=gpu:a100:1'"
# README "Running on a SLURM cluster" has the whole set-up; resuming a partly finished
# reproduction is the same command again.
executor: slurm
# On a cluster the default experiment is the paper's (the Snakefile alone defaults to the smoke
# spec); `--config spec=...` on the command line replaces this.
config:
  - spec=experiments/paper.yaml
jobs: 100                      # jobs in the queue at once (75 training runs + the ablation fit)
latency-wait: 120              # shared file systems publish outputs late
rerun-incomplete: true         # a job killed mid-way reruns (training then resumes, not restarts)
keep-going: true               # one failed seed must not stop the other runs
retries: 2                     # transient node failures; train is idempotent (resumes)
printshellcmds: true
show-failed-logs: true

# Preempted or node-failed jobs go back into the queue (sbatch --requeue). The requeued train job
# resumes from its newest checkpoint; the plugin has been seen to spawn such jobs twice, which the
# train rule survives (a run-directory lock, and resume-or-skip on start:
# docs/pitfalls.md#double-spawned-jobs).
slurm-requeue: true
# The first status check waits this long; later ones back off by 10 s up to 180 s.
slurm-init-seconds-before-status-checks: 40
# Status comes from sacct where slurmdbd exists (the plugin's default). Clusters without
# accounting: add `--slurm-status-command squeue` (needs MinJobAge >= 120 s, the default is 300).

default-resources:
  runtime: 60                  # minutes
  mem_mb: 4000
  cpus_per_task: 1

# Per rule (the rules of ./Snakefile: train, evaluate, aggregate, claims, figure; bare_figure, the
# copy to figures/<name>.pdf, is a local rule: it runs here, not as a job).
# `train` is one run (task x method x seed): the paper's n_envs = 8 env processes + the learner
# + 1 = 10 CPUs, one GPU for the update, 40 GB host memory (the release's paper-size rollout
# buffer and batch-512 activations needed 26-29 GB: docs/fidelity.md#rollout-buffer).
# `python -m m3l.run SPEC --dry-run` prints the
# estimated hours per run; a job that outlives `runtime` times out, Snakemake's `retries` rerun
# it, and it resumes from its newest checkpoint (train.checkpoint_every steps back at most).
set-resources:
  train:
    gpu: 1
    cpus_per_task: 10
    mem_mb: 40960
    runtime: 1440
  evaluate:
    cpus_per_task: 4           # episodes of 4 checkpoints x 2 conditions, rendering on CPU (EGL)
    mem_mb: 8000
    runtime: 240
  aggregate:
    cpus_per_task: 2           # bootstrap CIs over seeds
    mem_mb: 4000
    runtime: 30
  claims:
    cpus_per_task: 1
    mem_mb: 2000
    runtime: 15
  figure:
    cpus_per_task: 1
    mem_mb: 4000
    runtime: 30

set-threads:
  train: 10
  evaluate: 4
  aggregate: 2
