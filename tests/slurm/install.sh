#!/usr/bin/env bash
# Install Debian's Slurm (slurmctld, slurmd, client commands) and MUNGE when they are missing.
# Exit 0: installed or already there. Exit 3: cannot install here (not root, no apt-get): the
# pytest wrapper turns that into a skip; any other failure is an error.
set -euo pipefail
have() { command -v "$1" >/dev/null 2>&1; }
missing=()
for bin in munged slurmctld slurmd sbatch squeue scontrol; do
  have "$bin" || PATH="$PATH:/usr/sbin" have "$bin" || missing+=("$bin")
done
[ ${#missing[@]} -eq 0 ] && exit 0
echo "missing: ${missing[*]}; installing slurm-wlm and munge" >&2
if ! have apt-get; then echo "no apt-get: cannot install Slurm here" >&2; exit 3; fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
  if have sudo && sudo -n true 2>/dev/null; then SUDO="sudo -n"; else
    echo "not root and no password-less sudo: cannot install Slurm here" >&2; exit 3; fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
# The packages' postinst may start the system's own munge/slurm services where an init system
# runs; ours use their own key, socket, config and ports, so the two never meet.
$SUDO apt-get install -y -qq slurm-wlm munge >/dev/null
