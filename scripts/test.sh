#!/usr/bin/env bash
# Install what the tests need (scripts/setup.sh dev,ray) and run the test suite.
# Extra arguments go to pytest, e.g. scripts/test.sh -k head  or  scripts/test.sh -m slow
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh dev,ray
export WANDB_MODE=offline WANDB_SILENT=true
# one torch thread unless asked otherwise (as the main job): on a 2-core machine a second thread
# spin-waits on the many tiny operations of the head and about doubles the suite's time; the
# tests that check two threads set them themselves
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
exec .venv/bin/python -m pytest "$@"
