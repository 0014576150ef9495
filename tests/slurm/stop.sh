#!/usr/bin/env bash
# Stop the daemons of the cluster in STATE_DIR: each by the pid in its own pid file (never by
# name, so another cluster on the machine survives); SIGKILL after 10 s. Idempotent.
set -uo pipefail
STATE_DIR=$1
HERE=$(cd "$(dirname "$0")" && pwd)
[ -f "$STATE_DIR/slurm.conf" ] && source "$HERE/env.sh" "$STATE_DIR"
# Cancel leftover jobs first so that slurmd does not leave job steps behind.
# slurmstepd and the job's processes outlive slurmd, so wait (up to 20 s) until the queue is empty.
if [ -n "${SLURM_CONF:-}" ] && [ -f "$STATE_DIR/run/slurmctld.pid" ]; then
  timeout 10 squeue -h -o %A 2>/dev/null | xargs -r timeout 10 scancel --quiet 2>/dev/null
  for _ in $(seq 40); do
    [ -z "$(timeout 10 squeue -h -t all -o '%T' 2>/dev/null | grep -v -E 'COMPLETED|CANCELLED|FAILED|TIMEOUT')" ] && break
    sleep 0.5
  done
fi
# A zombie counts as stopped (its reaper may be slow in containers); kill -0 would say alive.
alive() { local st; st=$(ps -o stat= -p "$1" 2>/dev/null) && [ -n "$st" ] && [ "${st#Z}" = "$st" ]; }
for name in slurmd slurmctld munged watchdog; do
  pidfile="$STATE_DIR/run/$name.pid"
  [ -f "$pidfile" ] || continue
  pid=$(cat "$pidfile")
  if [ "$pid" = "$$" ] || [ "$pid" = "$PPID" ]; then rm -f "$pidfile"; continue; fi  # the watchdog (us)
  if [ -n "$pid" ] && alive "$pid"; then
    kill "$pid" 2>/dev/null
    for _ in $(seq 100); do alive "$pid" || break; sleep 0.1; done
    alive "$pid" && kill -9 "$pid" 2>/dev/null
  fi
  rm -f "$pidfile"
done
exit 0
