#!/usr/bin/env bash
# Regenerate requirements.lock: resolve pyproject.toml's ranges (with the dev extra) in a
# throwaway virtual environment and freeze every installed package, transitive ones included.
#
#   bash scripts/lock.sh            (PYTHON=python3.11 by default: the lock is for 3.11, Linux x86-64)
#
# pip, not uv or poetry: pip takes the local CPU wheel of torch==2.13.0 on these machines, where
# the others would resolve the multi-GB CUDA build. The lock names torch without its local label
# (torch==2.13.0, not 2.13.0+cpu), so a CUDA build of the same version satisfies it.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null || PYTHON=python3
"$PYTHON" -c 'import sys; assert sys.version_info[:2] == (3, 11), f"the lock is for Python 3.11, not {sys.version}"'

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$PYTHON" -m venv "$tmp/venv"
"$tmp/venv/bin/python" -m pip install -q -e ".[dev]"
"$tmp/venv/bin/python" -m pip check

{
  echo "# requirements.lock: every package of \`pip install -e .[dev]\`, pinned. Regenerate with"
  echo "# \`bash scripts/lock.sh\`; see the README (Versions). Python $("$tmp/venv/bin/python" -c \
    'import platform; print(platform.python_version(), platform.system(), platform.machine())'),"
  echo "# resolved $(date -u +%Y-%m-%d) by pip $("$tmp/venv/bin/python" -m pip --version | cut -d' ' -f2)."
  "$tmp/venv/bin/python" -m pip freeze --exclude-editable | sed -E 's/^torch==([^+]+)\+.*/torch==\1/'
} > requirements.lock.tmp
mv requirements.lock.tmp requirements.lock
echo "wrote requirements.lock ($(grep -vc '^#' requirements.lock) packages)"
