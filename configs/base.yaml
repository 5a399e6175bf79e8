# The paper's training settings (method §4.2); every other config stacks on this one:
#   lemurs fit --config configs/base.yaml --config configs/experiments/fixed_swapping-self_attention.yaml
seed_everything: 0           # training seed (weights, batch draws); the data seed is data.data_seed
run_root: runs               # run directory: run_root/run_name
run_name: null               # default {task}-{backbone}-s{seed}; -2, -3, ... if it exists
wandb_mode: null             # offline | online | disabled; default: $WANDB_MODE, else offline
wandb_project: lemurs
checkpoint_every: 100        # training steps between saves of checkpoints/last.ckpt
trainer:
  max_steps: 10000           # the paper's 10 000 "epochs" are optimizer steps
  max_epochs: -1
  check_val_every_n_epoch: null
  val_check_interval: 500    # validate every 500 training steps (and at the last one)
  log_every_n_steps: 1       # one metrics.csv row per step
  num_sanity_val_steps: 0    # the untrained validation loss is recorded instead
  inference_mode: false      # the head needs autograd for the gradient of H
  enable_progress_bar: true
  accelerator: auto
  devices: 1
model:
  backbone: self_attention
  backbone_options: null
  j_form: null               # the backbone's default (self_attention: gyrator)
  hops: 1
  dynamics: robots           # integrate p' = v, v' = u (method §3)
  solver: euler
  adjoint: false
  lr: 0.001
data:
  task: fixed_swapping
  robots: 4
  variant: release
  trajectories: 400
  samples: 250
  step: 0.04
  data_seed: 0
  window: 5
  window_stride: null        # non-overlapping windows
  batch_size: 200            # windows per batch ...
  resample_every: 100        # ... redrawn every 100 steps
  eval_windows: 200          # the fixed, seeded validation subset (comparable across runs)
  eval_seed: 1234
  cache_dir: null            # default: $LEMURS_DATA_DIR, else the project's cache
