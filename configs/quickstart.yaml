# Quickstart: LEMURS (self-attention) on fixed swapping with n = 4, sized for a 2-core CPU.
#   lemurs fit --config configs/quickstart.yaml
# Smaller batches (50 windows), a new batch every step and a 10x larger learning rate than the
# paper protocol (configs/experiments/fixed_swapping-self_attention.yaml) bring the validation
# loss more than an order of magnitude below the untrained policy's in 2 000 steps, a few
# minutes on a 2-core CPU (summary.json: untrained_val_loss, best_val_loss, wall_time_s).
seed_everything: 0
run_root: runs
run_name: null               # default fixed_swapping-self_attention-s0 (-2, -3, ... if taken)
wandb_mode: null             # offline unless WANDB_MODE or --wandb_mode say otherwise
wandb_project: lemurs
checkpoint_every: 100
trainer:
  max_steps: 2000
  max_epochs: -1
  check_val_every_n_epoch: null
  val_check_interval: 250
  log_every_n_steps: 1
  num_sanity_val_steps: 0
  inference_mode: false
  enable_progress_bar: true
  accelerator: cpu
  devices: 1
model:
  backbone: self_attention
  backbone_options: null
  j_form: null
  hops: 1
  dynamics: robots
  solver: euler
  adjoint: false
  lr: 0.01
data:
  task: fixed_swapping
  robots: 4
  variant: release
  trajectories: 400
  samples: 250
  step: 0.04
  data_seed: 0
  window: 5
  window_stride: null
  batch_size: 50
  resample_every: 1          # a new random batch of windows every step
  eval_windows: 200
  eval_seed: 1234
  cache_dir: null
