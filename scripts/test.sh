#!/usr/bin/env bash
# The test command of the README and of CI.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
PYTHON=${PYTHON:-python3}
"$PYTHON" -m pytest -q "$@"
