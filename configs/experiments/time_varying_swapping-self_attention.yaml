# The time-varying-swapping recipe: the paper's training settings with the matched head's options (method §4.2).
#   lemurs fit --config configs/base.yaml --config configs/experiments/time_varying_swapping-self_attention.yaml --seed_everything 0
best_by: closed_loop_tracking  # best.ckpt: how closely the executed 10 s loop follows the expert (method §4.3)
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
  compile: true             # compiled rollouts (method §5; timings: docs/benchmarks.md)
  structure: matched
  anchor: deviation
  own_gains: true           # every robot's own learned spring to its goal and damping
  damping_floor: 0.5        # every robot's damping at least 0.5 (R_vv + 0.5 I, still PSD)
  pair_force: 2.0            # learned neighbour forces no potential makes, each component ≤ 2 m/s² (method §3.1)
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
  mixed_robots: [8, 16]      # teams of these sizes in every batch; other backbones: --data.mixed_robots '[]'
