# Sourced by setup.sh, test.sh and smoke_dag.sh: which Python they all use. PYTHON= wins; then an
# active virtual environment; then the repository's .venv (what setup.sh creates); then python3.
# Its bin/ goes first on PATH, so snakemake (and the tests that look for it) come from the same
# environment. Expects the current directory to be the repository root.
if [ -z "${PYTHON:-}" ]; then
  if [ -n "${VIRTUAL_ENV:-}" ]; then PYTHON="$VIRTUAL_ENV/bin/python"
  elif [ -x .venv/bin/python ]; then PYTHON="$PWD/.venv/bin/python"
  else PYTHON=python3
  fi
fi
PATH="$("$PYTHON" -c 'import os, sys; print(os.path.dirname(sys.executable))'):$PATH"
export PYTHON PATH
