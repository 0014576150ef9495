#!/usr/bin/env bash
# Write a private one-node Slurm cluster into STATE_DIR (default: a new temp dir; printed on stdout).
#
# Everything lives in STATE_DIR: slurm.conf, a MUNGE key and socket, spool/state dirs, logs, pid
# files, on free TCP ports. The system's /etc/slurm and /etc/munge are never touched, so a real
# Slurm on the machine (or another test run) is unaffected. Clients find this cluster through
# SLURM_CONF=STATE_DIR/slurm.conf (see env.sh).
#
# Choices (and why):
# * NodeName=m3l-node with this machine's CPU count (CPUS overrides) and SlurmdParameters=
#   config_overrides: slurmd is started with -N m3l-node, so the host name does not matter.
# * ProctrackType=linuxproc, TaskPlugin=none, no cgroups: containers rarely allow cgroup control.
# * No slurmdbd: AccountingStorageType=none, JobAcctGatherType=none. Job status then comes from
#   squeue; MinJobAge=600 keeps finished jobs visible to it (the Snakemake plugin needs that, see
#   profiles/slurm/config.yaml), and sacct is not used.
# * AuthInfo cred_expire=10: a requeued job waits cred_expire seconds before it may start again
#   (slurm.conf(5)); the default 120 s would dominate the requeue test.
# * SchedulerParameters / intervals short, so that a test cluster reacts within seconds.
set -euo pipefail
STATE_DIR=${1:-$(mktemp -d /tmp/m3l-slurm.XXXXXX)}
mkdir -p "$STATE_DIR"/{spool/ctld,spool/d,log,run,munge}
STATE_DIR=$(cd "$STATE_DIR" && pwd)
CPUS=${CPUS:-$(nproc)}
MEM_MB=${MEM_MB:-$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 * 3 / 4 ))}
USER_NAME=$(id -un)

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1]); s.close()'; }
# Reconfiguring a dir keeps its ports: running daemons of that dir must stay reachable.
if [ -f "$STATE_DIR/slurm.conf" ]; then
  CTLD_PORT=${CTLD_PORT:-$(sed -n 's/^SlurmctldPort=//p' "$STATE_DIR/slurm.conf")}
  D_PORT=${D_PORT:-$(sed -n 's/^SlurmdPort=//p' "$STATE_DIR/slurm.conf")}
fi
CTLD_PORT=${CTLD_PORT:-$(free_port)}
D_PORT=${D_PORT:-$(free_port)}
while [ "$D_PORT" = "$CTLD_PORT" ]; do D_PORT=$(free_port); done

# MUNGE: a private key, readable only by us (munged refuses group/other-readable keys).
if [ ! -s "$STATE_DIR/munge/munge.key" ]; then
  dd if=/dev/urandom of="$STATE_DIR/munge/munge.key" bs=1 count=1024 status=none
fi
chmod 700 "$STATE_DIR/munge"
chmod 400 "$STATE_DIR/munge/munge.key"

cat > "$STATE_DIR/slurm.conf" <<CONF
# m3l test cluster (tests/slurm/configure.sh); one node, no accounting database.
ClusterName=m3ltest
SlurmctldHost=$(hostname -s)(127.0.0.1)
SlurmctldPort=$CTLD_PORT
SlurmdPort=$D_PORT
SlurmUser=$USER_NAME
SlurmdUser=$USER_NAME
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$STATE_DIR/munge/munge.socket,cred_expire=10
StateSaveLocation=$STATE_DIR/spool/ctld
SlurmdSpoolDir=$STATE_DIR/spool/d
SlurmctldPidFile=$STATE_DIR/run/slurmctld.pid
SlurmdPidFile=$STATE_DIR/run/slurmd.pid
SlurmctldLogFile=$STATE_DIR/log/slurmctld.log
SlurmdLogFile=$STATE_DIR/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SwitchType=switch/none
MpiDefault=none
ReturnToService=2
SlurmdParameters=config_overrides
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
SchedulerParameters=sched_interval=2,bf_interval=2
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
JobRequeue=1
MinJobAge=600
KillWait=10
InactiveLimit=0
SlurmctldTimeout=30
SlurmdTimeout=30
MessageTimeout=20
NodeName=m3l-node NodeAddr=127.0.0.1 CPUs=$CPUS RealMemory=$MEM_MB State=UNKNOWN
PartitionName=debug Nodes=m3l-node Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
CONF
# snakemake-executor-plugin-slurm-jobstep removes every SLURM_* variable (SLURM_CONF too) before
# its nested `srun`; on a real cluster srun then finds /etc/slurm or slurmd's configless cache.
# This private cluster has neither, so env.sh puts this srun first on PATH: it re-adds SLURM_CONF.
mkdir -p "$STATE_DIR/bin"
cat > "$STATE_DIR/bin/srun" <<WRAP
#!/bin/sh
export SLURM_CONF="$STATE_DIR/slurm.conf"
exec $(command -v srun) "\$@"
WRAP
chmod +x "$STATE_DIR/bin/srun"
echo "$STATE_DIR"
