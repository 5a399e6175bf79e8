# Paper protocol (Sec. Results, spec §4): fixed_swapping with the paper baseline GNN (4448 parameters at n = 4, fixed team size).
#   lemurs fit --config configs/base.yaml --config configs/experiments/fixed_swapping-gnn.yaml --seed_everything 0
# (seeds 0, 1, 2 for the comparison). J form: the backbone's default.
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
  compile: true             # measured: 1.9x faster over 10 000 steps, cold compile included (docs/benchmarks.md)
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
