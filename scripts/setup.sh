#!/usr/bin/env bash
# One-command set-up on a fresh Debian/Ubuntu machine: system libraries for headless MuJoCo
# rendering, a virtual environment, the pinned stack from requirements.lock, the package itself,
# and (unless --install-only) the main job at its smallest default.
#
# The environment: PYTHON=/path/to/python, or an active virtual env, is used as it is; otherwise
# setup creates (or reuses) .venv in the repository with python3.11, and test.sh and smoke_dag.sh
# pick that .venv up by themselves (scripts/_python.sh).
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
need_apt=()
for lib in libEGL.so.1 libGL.so.1; do
  # grep without -q reads all of ldconfig's output: no SIGPIPE under pipefail
  ldconfig -p | grep -F "$lib" >/dev/null || need_apt+=(libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri)
done

if [ -z "${PYTHON:-}" ] && [ -z "${VIRTUAL_ENV:-}" ] && [ ! -x .venv/bin/python ]; then
  BASE=$(command -v python3.11 || command -v python3)
  "$BASE" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || {
    echo "setup: needs Python 3.11 (the lock's version), found $("$BASE" --version)" >&2; exit 1; }
  # Debian ships venv's ensurepip separately
  "$BASE" -c 'import ensurepip' 2>/dev/null || need_apt+=(python3-venv)
fi
if [ ${#need_apt[@]} -gt 0 ]; then
  $SUDO apt-get update -qq && $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi
if [ -n "${BASE:-}" ]; then
  "$BASE" -m venv .venv
  echo "setup: created .venv (scripts/test.sh uses it; or: source .venv/bin/activate)"
fi
source scripts/_python.sh

# Exactly the locked stack, then the package without resolving anything again. A CUDA build of
# torch==2.13.0 installed beforehand satisfies the lock's torch==2.13.0 and is kept.
"$PYTHON" -m pip install -q -r requirements.lock
"$PYTHON" -m pip install -q --no-deps -e .
"$PYTHON" -m pip check

if [ "${1:-}" != "--install-only" ]; then
  # The main job at its smallest default: the smoke reproduction, every task x method through
  # train -> evaluate -> aggregate -> figures (4-10 minutes on 2 cores).
  bash scripts/smoke_dag.sh
fi
