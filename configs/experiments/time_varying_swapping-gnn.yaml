# The paper's training settings for the GNN baseline on time-varying swapping, with the matched head (method §4.2).
#   lemurs fit --config configs/base.yaml --config configs/experiments/time_varying_swapping-gnn.yaml --seed_everything 0
trainer:
  max_steps: 10000          # the paper's 10 000 epochs are optimizer steps
  val_check_interval: 500
model:
  backbone: gnn
  backbone_options: null
  j_form: null
  hops: 1
  solver: euler
  lr: 0.001
  compile: true             # compiled rollouts (method §5; timings: docs/benchmarks.md)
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
