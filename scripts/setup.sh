#!/usr/bin/env bash
# Create (or reuse) the project's virtual environment in .venv and install lemurs into it
# with the pinned, reproducible versions of constraints.txt (torch 2.13.0, CPU build).
# Usage: scripts/setup.sh [EXTRAS]   e.g. scripts/setup.sh dev,ray
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-}"
python="${PYTHON:-python3.11}"
command -v "$python" >/dev/null 2>&1 || python=python3
if [ ! -x .venv/bin/python ]; then
  "$python" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
# torch first, pinned, so that nothing pulls another (CUDA) build in its place
.venv/bin/python -m pip install --quiet -c constraints.txt torch
target="."
[ -n "$extras" ] && target=".[$extras]"
.venv/bin/python -m pip install --quiet -c constraints.txt -e "$target"
