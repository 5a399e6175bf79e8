# Paper protocol (Sec. Results, spec §4): time_varying_swapping with the LEMURS: the paper's self-attention encoder (2208 parameters at any n).
#   lemurs fit --config configs/base.yaml --config configs/experiments/time_varying_swapping-self_attention.yaml --seed_everything 0
# (seeds 0, 1, 2 for the comparison). J form: the backbone's default. The training recipe
# measured in closed loop (docs/results.md): the matched head with every robot's own learned
# spring to its goal and damping (model.own_gains) over a damping floor of 0.5, trained at n = 4
# alone, the best checkpoint chosen by how closely the executed 10 s closed loop follows the
# expert at n = 4 and 12. Unlike the other two tasks, mixing teams of 8 and 16 into every batch
# does not help here (configs/sweeps/closed_loop_tv_recipe.yaml, closed_loop_own_gains.yaml).
# With the floor and that choice the policies end 0.060 / 0.109 / 0.66 m from the goals at
# n = 4 / 12 / 64 (expert 0.046 / 0.085 / 0.36; 3 seeds, configs/sweeps/closed_loop_tracking.yaml),
# against 0.15 / 0.26 / 1.35 m without the floor, chosen by the final distance.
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
  compile: true             # measured: 2.6x faster over 10 000 steps, cold compile included (docs/benchmarks.md)
  structure: matched
  anchor: deviation
  own_gains: true           # every robot's own learned spring to its goal and damping
  damping_floor: 0.5        # every robot's damping at least 0.5 (R_vv + 0.5 I, still PSD)
  closed_loop_robots: [4, 12]
data:
  task: time_varying_swapping
  variant: release
  robots: 4
  trajectories: 400         # L = 400 training (and 400 evaluation) trajectories
  samples: 250              # K = 250 samples, T = 0.04 s
  step: 0.04
  window: 5                 # sub-trajectories of 5 samples
  window_stride: null
  batch_size: 200           # a new batch of 200 windows ...
  resample_every: 100       # ... every 100 steps
  mixed_robots: []           # measured: trained at n = 4 alone ends closer at n = 4, 12, 64 here
