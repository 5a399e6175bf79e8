#!/usr/bin/env bash
# The CPU-sized studies behind docs/results.md on one 2-core CPU: the interaction ratio of the
# quickstart recipe on the three tasks (3 seeds, 4 to 128 robots), what the matched head can
# represent of the swapping experts, the comparison of the four paper backbones on the three tasks
# (3 seeds) and the scalability study (self-attention trained with n = 4, 8, 16; tested on
# n = 4 ... 64). Every sweep resumes where it stopped.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export WANDB_MODE="${WANDB_MODE:-offline}"
lemurs=.venv/bin/lemurs
# what the matched head can represent of the swapping experts (their pair terms)
$lemurs bench expert-terms --json docs/results/closed_loop/expert-terms.json
# the interaction ratio, 4 to 128 robots (18 runs of 2-6 min, two at a time)
$lemurs sweep configs/sweeps/closed_loop_cpu.yaml --sweep-dir sweeps/closed_loop_cpu
$lemurs bench closed-loop --sweep sweeps/closed_loop_cpu --json docs/results/closed_loop/closed-loop-cpu.json
$lemurs sweep configs/sweeps/results_comparison.yaml --sweep-dir sweeps/results_comparison
# seeds 0-2 of the five, as in docs/results.md (drop both --only for all of them)
$lemurs sweep configs/sweeps/results_scalability.yaml --sweep-dir sweeps/results_scalability --only '*-s[012]-*'
$lemurs evaluate --scalability sweeps/results_scalability --only '*-s[012]-*' --robots 4 8 16 32 64 --trials 3 --out docs/results/scalability-matched --overwrite
$lemurs bench closed-loop --sweep sweeps/results_scalability --json docs/results/closed_loop/scalability-per-training-size.json
# the committed artefacts: slim copies of the comparison runs, and the figures and tables
.venv/bin/python scripts/slim_runs.py sweeps/results_comparison docs/results/comparison
$lemurs compare docs/results/comparison --out docs/results/comparison
