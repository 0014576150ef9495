#!/usr/bin/env bash
# The test command of the README and of CI: the whole suite with the environment that setup.sh
# made (PYTHON=, an active virtual env, or .venv: see scripts/_python.sh). -rs prints why a
# test skipped (the real-SLURM tests skip only where Slurm cannot be installed); --durations
# lists the 25 slowest, so that a CI log shows where its minutes went.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
source scripts/_python.sh
"$PYTHON" -m pytest -q -rs --durations=25 "$@"
