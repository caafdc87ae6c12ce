#!/usr/bin/env bash
# Create .venv with Python 3.12 and install tracepolicy with the measured stack, constraints.txt
# (idempotent, ~3 min fresh).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for c in python3.12 python; do
    if command -v "$c" >/dev/null && "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))'; then PY=$c; break; fi
  done
fi
[ -n "$PY" ] || { echo "setup: Python 3.12 is required (pyenv: the repo's .python-version selects 3.12)" >&2; exit 1; }
if [ ! -x .venv/bin/python ]; then "$PY" -m venv .venv; fi
stamp=.venv/.tracepolicy-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ constraints.txt -nt "$stamp" ]; then
  # The stack (torch's CUDA build and its nvidia wheels) takes ~8 GB in .venv; say so before pip runs out of room.
  free_gb=$(df -Pk . | awk 'NR == 2 {print int($4 / 1048576)}')
  if [ "$free_gb" -lt 10 ]; then
    echo "setup: only ${free_gb} GB free on $(df -P . | awk 'NR == 2 {print $6}'); installing needs ~8 GB (~10 with pip's temporary files)" >&2
  fi
  .venv/bin/python -m pip install -q --upgrade pip
  # constraints.txt: the versions the documented results were measured with (a result moves with them).
  .venv/bin/python -m pip install -q -c constraints.txt -e '.[dev]'
  touch "$stamp"
fi
