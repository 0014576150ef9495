#!/usr/bin/env bash
# One-command set-up: system libraries for headless MuJoCo rendering, the Python package, and
# (unless --install-only) the main job at its smallest default.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
for lib in libEGL.so.1 libGL.so.1; do
  # grep without -q reads all of ldconfig's output: no SIGPIPE under pipefail
  ldconfig -p | grep -F "$lib" >/dev/null || need_apt+=(libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri)
done
if [ ${#need_apt[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq && $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

PYTHON=${PYTHON:-python3}
# torch==2.13.0 is pinned in pyproject; on this kind of machine pip takes the local CPU wheel.
"$PYTHON" -m pip install -q -e ".[dev]"

if [ "${1:-}" != "--install-only" ]; then
  # The main job at its smallest default: the smoke reproduction, every task x method through
  # train -> evaluate -> aggregate -> figures (about 6 minutes on 2 cores).
  bash scripts/smoke_dag.sh
fi
