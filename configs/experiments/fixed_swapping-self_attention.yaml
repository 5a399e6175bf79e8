# Paper protocol (Sec. Results, spec §4): fixed_swapping with the LEMURS: the paper's self-attention encoder (2208 parameters at any n).
#   lemurs fit --config configs/base.yaml --config configs/experiments/fixed_swapping-self_attention.yaml --seed_everything 0
# (seeds 0, 1, 2 for the comparison). J form: the backbone's default. The training recipe
# measured in closed loop (docs/results.md): the matched head with every robot's own learned
# spring to its goal and damping (model.own_gains) over a damping floor of 0.5, teams of 8, 16,
# 32 and 64 robots mixed into every batch (configs/sweeps/closed_loop_large_teams.yaml,
# closed_loop_larger_teams.yaml), the best
# checkpoint chosen by how closely the executed 10 s closed loop follows the expert at n = 4 and
# 12 (configs/sweeps/closed_loop_tracking.yaml). Then the closed-loop tuning stage (tuning:
# 120 steps of lemurs finetune's objective at n = 4, 12 and 64, compiled: ~11 min on one core)
# writes checkpoints/tuned.ckpt: measured on the CPU recipe's imitation policies, 3 seeds, it
# ends 0.017 / 0.021 / 0.043 m from the goals at n = 4 / 12 / 64 against 0.027 / 0.077 / 0.37 m
# before it (expert 0.046 / 0.085 / 0.33; the authors' release 0.069 / 0.037 / 0.045;
# configs/sweeps/closed_loop_tuned.yaml, docs/results.md). The paper's studies
# (configs/sweeps/paper_comparison*.yaml, scalability*.yaml) set tuning.steps: 0.
# The fixed-size baselines (mlp, gnn, gnnsa) cannot mix team sizes; compare like with like by
# adding --data.mixed_robots '[]'.
best_by: closed_loop_tracking  # best.ckpt: how closely the 10 s closed loop follows the expert
trainer:
  max_steps: 10000          # the paper's 10 000 epochs are optimizer steps
  val_check_interval: 500
model:
  backbone: self_attention
  backbone_options: null
  j_form: null
  hops: 1
  solver: euler
  lr: 0.001
  compile: true             # measured: 2.2x faster over 10 000 steps, cold compile included (docs/benchmarks.md)
  structure: matched
  anchor: deviation
  own_gains: true           # every robot's own learned spring to its goal and damping
  damping_floor: 0.5        # every robot's damping at least 0.5 (R_vv + 0.5 I, still PSD)
  closed_loop_robots: [4, 12]
data:
  task: fixed_swapping
  variant: release
  robots: 4
  trajectories: 400         # L = 400 training (and 400 evaluation) trajectories
  samples: 250              # K = 250 samples, T = 0.04 s
  step: 0.04
  window: 5                 # sub-trajectories of 5 samples
  window_stride: null
  batch_size: 200           # a new batch of 200 windows ...
  resample_every: 100       # ... every 100 steps
  mixed_robots: [8, 16, 32, 64]  # measured: configs/sweeps/closed_loop_larger_teams.yaml
tuning:
  steps: 120                # lemurs finetune's defaults: teams of 4, 12 and 64, 8 starts each, lr 0.002
