#!/usr/bin/env bash
# Start munged, slurmctld and slurmd for the cluster in STATE_DIR (from configure.sh) and wait
# until its node accepts jobs. On failure: exit 1 with the daemons' logs on stderr.
set -euo pipefail
STATE_DIR=$(cd "$1" && pwd)
HERE=$(cd "$(dirname "$0")" && pwd)
source "$HERE/env.sh" "$STATE_DIR"
TIMEOUT=${START_TIMEOUT:-60}
fail() {
  echo "start.sh: $*" >&2
  for f in "$STATE_DIR"/log/*.log; do echo "--- $f" >&2; tail -n 30 "$f" >&2 || true; done
  exit 1
}
munged --socket="$STATE_DIR/munge/munge.socket" --key-file="$STATE_DIR/munge/munge.key" \
  --pid-file="$STATE_DIR/run/munged.pid" --log-file="$STATE_DIR/log/munged.log" \
  --seed-file="$STATE_DIR/munge/munge.seed" --force 2>>"$STATE_DIR/log/munged.log" \
  || fail "munged did not start"
for _ in $(seq 50); do [ -S "$STATE_DIR/munge/munge.socket" ] && break; sleep 0.1; done
munge -n --socket="$STATE_DIR/munge/munge.socket" | unmunge --socket="$STATE_DIR/munge/munge.socket" >/dev/null \
  || fail "munge round trip failed"
# -i: ignore state left by an earlier run of this dir; -c: clear the job queue.
slurmctld -c -i -f "$SLURM_CONF" 2>>"$STATE_DIR/log/slurmctld.log" || fail "slurmctld did not start"
slurmd -N m3l-node -f "$SLURM_CONF" 2>>"$STATE_DIR/log/slurmd.log" || fail "slurmd did not start"
deadline=$(( $(date +%s) + TIMEOUT ))
while :; do
  state=$(sinfo -h -N -n m3l-node -o %T 2>/dev/null || true)
  case "$state" in idle|idle\*|mixed|allocated) break ;; esac
  if [ "$(date +%s)" -gt "$deadline" ]; then fail "node not ready after ${TIMEOUT}s (state '$state')"; fi
  # ReturnToService=2 should do this; an explicit resume covers a node left DOWN by an old state.
  case "$state" in down*|drain*) scontrol update nodename=m3l-node state=resume 2>/dev/null || true ;; esac
  sleep 1
done
# WATCH_PID: stop the cluster when that process dies (a test runner killed without its teardown).
if [ -n "${WATCH_PID:-}" ]; then
  setsid bash -c "while kill -0 $WATCH_PID 2>/dev/null; do sleep 5; done; bash '$HERE/stop.sh' '$STATE_DIR'" \
    >/dev/null 2>&1 < /dev/null &
  echo $! > "$STATE_DIR/run/watchdog.pid"
fi
echo "slurm up: $STATE_DIR ($(sinfo -h -o '%P %D %c %T'))"
