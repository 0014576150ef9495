# This workflow's own profile: Snakemake reads profiles/default/ next to the Snakefile by itself
# (its "workflow profile"), so that `snakemake figures/generalization.pdf` runs as written.
# Anything given on the command line wins (--cores 2); `--workflow-profile none` skips this file.
#
# Local runs: every core of this machine. With --profile profiles/slurm, SLURM schedules the jobs
# and each job's CPUs come from that profile's cpus_per_task; this only caps the thread count
# Snakemake records for a job, which no rule of ./Snakefile reads.
cores: all
