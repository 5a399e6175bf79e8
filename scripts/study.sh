#!/usr/bin/env bash
# The paper study on one 2-core CPU (docs/results.md): the comparison of the four paper
# backbones on the three tasks (3 seeds) and the scalability study (self-attention trained with
# n = 4, 8, 16, 5 seeds; tested on n = 4 ... 64). Both sweeps resume where they stopped.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export WANDB_MODE="${WANDB_MODE:-offline}"
lemurs=.venv/bin/lemurs
$lemurs sweep configs/sweeps/results_comparison.yaml --sweep-dir sweeps/results_comparison
$lemurs sweep configs/sweeps/results_scalability.yaml --sweep-dir sweeps/results_scalability
$lemurs evaluate --scalability sweeps/results_scalability --robots 4 8 16 32 64 --trials 3 --out docs/results/scalability
# the committed artefacts: slim copies of the comparison runs, and the figures and tables
.venv/bin/python scripts/slim_runs.py sweeps/results_comparison docs/results/comparison
$lemurs compare docs/results/comparison --out docs/results/comparison
