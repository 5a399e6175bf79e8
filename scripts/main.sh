#!/usr/bin/env bash
# The main job: install, train the self-attention policy on fixed swapping (n = 4) with a
# CPU-sized config, evaluate it against the expert and the no-interaction reference on
# 4, 12, 32, 64 and 128 robots and draw the trajectories.
# Outputs: runs/quickstart/ (checkpoints, metrics.csv, wandb/, summary.json) and
#          runs/quickstart/evaluation/ (evaluation.md, evaluation.json, PNG pictures, GIF).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export WANDB_MODE="${WANDB_MODE:-offline}"
# one thread: the hot path is many tiny operations, which a second thread only slows down
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
run_root=runs
run_name=quickstart
if [ -d "$run_root/$run_name" ]; then
  # never overwrite an earlier run: number the new one
  k=2; while [ -d "$run_root/$run_name-$k" ]; do k=$((k + 1)); done; run_name="$run_name-$k"
fi
.venv/bin/lemurs fit --config configs/quickstart.yaml --run_root "$run_root" --run_name "$run_name"
# the run directory: its best checkpoint (checkpoints/best.ckpt)
.venv/bin/lemurs evaluate "$run_root/$run_name" --robots 4 12 32 64 128 --trials 10 --plots --gif --plot-robots 4 12 \
  --out "$run_root/$run_name/evaluation"
echo
echo "Done. Training run: $run_root/$run_name   Evaluation: $run_root/$run_name/evaluation/"
