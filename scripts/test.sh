#!/usr/bin/env bash
# Install what the tests need (scripts/setup.sh dev,ray) and run the test suite.
# Extra arguments go to pytest, e.g. scripts/test.sh -k head  or  scripts/test.sh -m slow
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh dev,ray
export WANDB_MODE=offline WANDB_SILENT=true
exec .venv/bin/python -m pytest "$@"
