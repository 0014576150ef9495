#!/usr/bin/env bash
# One command for the first GPU node of a new allocation, before a cluster campaign: does the
# whole path work on this node, and what will the paper cost here? At most 8 minutes on one GPU.
#
#   bash scripts/gpu_check.sh [--cpu] [--calibration-dir DIR]
#
#   1. prints the GPU, its driver, torch, CUDA and cuDNN, the CPU and the cores this job may use;
#   2. python -m m3l.calibrate experiments/paper.yaml --device cuda: one minibatch update at the
#      paper's model and batch in fp32 and bf16, the rollout forward, env steps/s of one process
#      and of n_envs processes on this node's cores -> DIR/<this node's fingerprint>.json
#      (default DIR: calibration/);
#   3. trains a few paper-size rollouts on the GPU through python -m m3l.run (door x M3L: the
#      paper's rollout of 4800 env steps, 8 envs, batch 512, 10 epochs, the 256 x 4 model) in a
#      temporary results root, times it end to end and removes it;
#   4. prints what it measured as a table, then the estimate for each task's run and for the
#      whole paper from that file next to the built-in constants, and the trained run's time
#      against its own estimate. The end-to-end time goes into the same file.
#
# The file is what the cost model reads: `python -m m3l.run SPEC --dry-run` on this node picks it
# up by its fingerprint; for the cluster's jobs set `slurm.calibration: <the file>` in the spec
# (README, "Cost before you launch"). Running it again adds to the same file.
#
# --cpu: the same sequence at tiny sizes on the CPU (insertion x M3L, a 16-wide model, 8x8 pads,
# 32-step rollouts) in under 3 minutes, so that a test keeps the script working
# (tests/test_gpu_check.py); its figures describe only those tiny runs.
# Without CUDA and without --cpu it exits 3 with one line, before it has created anything.
# GPU_CHECK_SECONDS (timing budget per constant) and GPU_CHECK_ROLLOUTS (how many rollouts are
# trained) change the sizes of the run; by default 2 s and 2 rollouts on the GPU.
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
MODE=gpu
CAL_DIR="$REPO/calibration"  # where python -m m3l.run on this node looks for its fingerprint's file
while [ $# -gt 0 ]; do
  case "$1" in
    --cpu) MODE=cpu ;;
    --calibration-dir) CAL_DIR="$(realpath -m "${2:?--calibration-dir needs a folder}")"; shift ;;
    -h|--help) sed -n '2,28p' "$0"; exit 0 ;;
    *) echo "gpu_check: unknown argument $1 (options: --cpu, --calibration-dir DIR)" >&2; exit 2 ;;
  esac
  shift
done
cd "$REPO" && source scripts/_python.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}"

if [ "$MODE" = gpu ]; then
  "$PYTHON" scripts/gpu_check.py require-cuda || exit 3
fi

SPEC=experiments/paper.yaml
if [ "$MODE" = gpu ]; then
  DEVICE=cuda RUN=door/m3l/seed0 ROLLOUT=4800 BUDGET="${GPU_CHECK_SECONDS:-2}"
  ROLLOUTS="${GPU_CHECK_ROLLOUTS:-2}"
  SET=(train.device=cuda)  # the paper as it stands; a run that would not use the GPU fails
else
  DEVICE=cpu RUN=insertion/m3l/seed0 ROLLOUT=32 BUDGET="${GPU_CHECK_SECONDS:-0.3}"  # CPU_ROLLOUT there
  ROLLOUTS="${GPU_CHECK_ROLLOUTS:-2}"
  OVERRIDES="$("$PYTHON" scripts/gpu_check.py cpu-overrides)"  # the tiny sizes, one KEY=VALUE a line
  mapfile -t SET <<< "$OVERRIDES"
fi
STEPS=$((ROLLOUTS * ROLLOUT))
WORK="$(mktemp -d "${TMPDIR:-/tmp}/m3l-gpu-check.XXXXXX")"
trap 'rm -rf "$WORK"' EXIT
# what the children would leave in the temp dir goes with it: sb3's logger folders, torch's
# compile cache (TMPDIR itself stays: multiprocessing's socket paths must stay short)
export SB3_LOGDIR="$WORK/sb3" TORCHINDUCTOR_CACHE_DIR="$WORK/inductor"
start=$(date +%s)

echo "== 1/4 this node"
"$PYTHON" scripts/gpu_check.py versions

echo "== 2/4 calibration: python -m m3l.calibrate $SPEC --device $DEVICE"
CAL_FILE="$("$PYTHON" -m m3l.calibrate "$SPEC" "${SET[@]}" --device "$DEVICE" --seconds "$BUDGET" \
  --calibration-dir "$CAL_DIR")"

echo "== 3/4 training: $ROLLOUTS rollout(s) of $RUN through python -m m3l.run, in $WORK"
TRAIN=("${SET[@]}" train.total_steps=$STEPS train.checkpoint_every=$ROLLOUT)
t0=$(date +%s.%N)
"$PYTHON" -m m3l.run "$SPEC" "${TRAIN[@]}" --run "$RUN" --results-root "$WORK/results" --no-progress --yes \
  --calibration "$CAL_FILE"
t1=$(date +%s.%N)

echo "== 4/4 what was measured, and what the paper costs on this node"
"$PYTHON" scripts/gpu_check.py report --calibration "$CAL_FILE" --spec "$SPEC" --run "$RUN" \
  --run-dir "$WORK/results" --wall "$(awk "BEGIN { print $t1 - $t0 }")" --train "${TRAIN[@]}" -- "${SET[@]}"
rm -rf "$WORK/results"
LIMIT=$([ "$MODE" = gpu ] && echo "480 s on one GPU" || echo "180 s for --cpu")
echo "gpu_check: done in $(( $(date +%s) - start )) s (its budget: $LIMIT); calibration file: $CAL_FILE"
