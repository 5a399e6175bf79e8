#!/usr/bin/env bash
# The studies behind docs/results.md on one 2-core CPU: the closed-loop levers and the default
# recipe on the three tasks (3 seeds, tested at n = 4, 12, 64 against the targets; the pretrained
# examples come from it), the comparison of the four paper backbones on the three tasks
# (3 seeds) and the scalability study (self-attention trained with n = 4, 8, 16; tested on
# n = 4 ... 64). Every sweep resumes where it stopped.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export WANDB_MODE="${WANDB_MODE:-offline}"
lemurs=.venv/bin/lemurs
$lemurs sweep configs/sweeps/closed_loop_levers.yaml --sweep-dir sweeps/closed_loop_levers
$lemurs bench closed-loop --sweep sweeps/closed_loop_levers --json docs/results/closed_loop/levers.json
$lemurs sweep configs/sweeps/closed_loop_own_gains.yaml --sweep-dir sweeps/closed_loop_own_gains
$lemurs bench closed-loop --sweep sweeps/closed_loop_own_gains --json docs/results/closed_loop/default-recipe.json
$lemurs sweep configs/sweeps/closed_loop_tv_recipe.yaml --sweep-dir sweeps/closed_loop_tv_recipe
$lemurs bench closed-loop --sweep sweeps/closed_loop_tv_recipe --json docs/results/closed_loop/time-varying-n4-only.json
$lemurs sweep configs/sweeps/closed_loop_pairwise.yaml --sweep-dir sweeps/closed_loop_pairwise
$lemurs bench closed-loop --sweep sweeps/closed_loop_pairwise --json docs/results/closed_loop/pairwise-energy.json
# the damping levers, the damping floor validated every 50 steps, and the checkpoint chosen by
# the closed-loop tracking loss (the swapping default), each run beside its untrained policy
for spec in closed_loop_tv_levers closed_loop_tv_damping closed_loop_fixed_damping closed_loop_fixed_floor closed_loop_tv_floor; do
  $lemurs sweep configs/sweeps/$spec.yaml --sweep-dir sweeps/$spec
done
$lemurs sweep configs/sweeps/closed_loop_tracking.yaml --sweep-dir sweeps/closed_loop_tracking
$lemurs bench closed-loop --sweep sweeps/closed_loop_tracking --untrained-too --json docs/results/closed_loop/floor-tracking.json
$lemurs sweep configs/sweeps/closed_loop_flocking_floor.yaml --sweep-dir sweeps/closed_loop_flocking_floor
$lemurs bench closed-loop --sweep sweeps/closed_loop_flocking_floor --untrained-too --json docs/results/closed_loop/flocking-floor-tracking.json
# teams of 32 in training and the choice at n = 64 (fixed swapping; the first is the default)
$lemurs sweep configs/sweeps/closed_loop_large_teams.yaml --sweep-dir sweeps/closed_loop_large_teams
$lemurs bench closed-loop --sweep sweeps/closed_loop_large_teams --json docs/results/closed_loop/large-teams.json
# teams of 64 (the fixed-swapping default) and teams of 32 on time-varying swapping
$lemurs sweep configs/sweeps/closed_loop_larger_teams.yaml --sweep-dir sweeps/closed_loop_larger_teams
$lemurs bench closed-loop --sweep sweeps/closed_loop_larger_teams --json docs/results/closed_loop/larger-teams.json
# what the matched head can represent of the swapping experts, and time-varying swapping on the
# paper expert's demonstrations (its pair term a potential's)
$lemurs bench expert-terms --json docs/results/closed_loop/expert-terms.json
$lemurs sweep configs/sweeps/closed_loop_tv_paper_expert.yaml --sweep-dir sweeps/closed_loop_tv_paper_expert
$lemurs bench closed-loop --sweep sweeps/closed_loop_tv_paper_expert --json docs/results/closed_loop/tv-paper-expert.json
# the examples: time-varying swapping from the tracking study, flocking from its floor study,
# fixed swapping from the default recipe's runs in the larger-team study
.venv/bin/python scripts/export_pretrained.py outputs/pretrained-tracking sweeps/closed_loop_tracking sweeps/closed_loop_flocking_floor
.venv/bin/python scripts/export_pretrained.py --runs '*-mixedrobots8x16x32x64' outputs/pretrained-larger-teams sweeps/closed_loop_larger_teams
cp outputs/pretrained-tracking/*-self_attention.ckpt examples/pretrained/
cp outputs/pretrained-larger-teams/fixed_swapping-self_attention.ckpt examples/pretrained/
# the three fixed-swapping default runs tuned on their own 10 s closed loop (about 30 min each
# on one core); the tuned example is the fixed-swapping example's own tuning (seed 0)
for seed in 0 1 2; do
  run=sweeps/closed_loop_larger_teams/runs/fixed_swapping-self_attention-s$seed-mixedrobots8x16x32x64
  [ -f outputs/finetune/fixed-s$seed.ckpt ] || $lemurs finetune $run/checkpoints/best.ckpt --out outputs/finetune/fixed-s$seed.ckpt --threads 1
done
$lemurs bench closed-loop --checkpoints outputs/finetune/fixed-s0.ckpt outputs/finetune/fixed-s1.ckpt outputs/finetune/fixed-s2.ckpt --label tuned --json docs/results/closed_loop/tuned.json
[ -f outputs/finetune/example.ckpt ] || $lemurs finetune examples/pretrained/fixed_swapping-self_attention.ckpt --out outputs/finetune/example.ckpt --threads 1
.venv/bin/python scripts/export_pretrained.py --tuned outputs/finetune/example.ckpt examples/pretrained
$lemurs sweep configs/sweeps/results_comparison.yaml --sweep-dir sweeps/results_comparison
# seeds 0-2 of the five, as in docs/results.md (drop both --only for all of them)
$lemurs sweep configs/sweeps/results_scalability.yaml --sweep-dir sweeps/results_scalability --only '*-s[012]-*'
$lemurs evaluate --scalability sweeps/results_scalability --only '*-s[012]-*' --robots 4 8 16 32 64 --trials 3 --out docs/results/scalability-matched --overwrite
$lemurs evaluate --scalability sweeps/closed_loop_large_teams --only '*-mixedrobots8x16x32' --robots 4 8 16 32 64 --trials 3 --out docs/results/scalability-default --overwrite
$lemurs bench closed-loop --sweep sweeps/results_scalability --json docs/results/closed_loop/scalability-per-training-size.json
# the committed artefacts: slim copies of the comparison runs, and the figures and tables
.venv/bin/python scripts/slim_runs.py sweeps/results_comparison docs/results/comparison
$lemurs compare docs/results/comparison --out docs/results/comparison
