# Source with the cluster's state dir: `source tests/slurm/env.sh STATE_DIR`.
# Points Slurm's client commands (sbatch, squeue, scontrol, srun) at the private cluster; its
# bin/ (an srun that keeps SLURM_CONF, see configure.sh) goes first on PATH.
export SLURM_CONF="$1/slurm.conf"
export PATH="$1/bin:$PATH"
case ":$PATH:" in *:/usr/sbin:*) ;; *) export PATH="$PATH:/usr/sbin" ;; esac
