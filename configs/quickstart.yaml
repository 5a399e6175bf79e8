# Quickstart, the main job's recipe: self-attention on fixed swapping, n = 4, sized for a 2-core CPU.
#   lemurs fit --config configs/quickstart.yaml     (results: docs/results.md)
seed_everything: 0
run_root: runs
run_name: null               # default fixed_swapping-self_attention-s0 (-2, -3, ... if taken)
wandb_mode: null             # offline unless WANDB_MODE or --wandb_mode say otherwise
wandb_project: lemurs
checkpoint_every: 100
best_by: closed_loop_tracking  # best.ckpt: the lowest val_tracking_loss
trainer:
  max_steps: 750
  max_epochs: -1
  check_val_every_n_epoch: null
  val_check_interval: 50
  log_every_n_steps: 1
  num_sanity_val_steps: 0
  inference_mode: false
  enable_progress_bar: true
  accelerator: cpu
  devices: 1
model:
  backbone: self_attention
  backbone_options: null
  structure: matched         # the executed closed loop is port-Hamiltonian (spec §3.1)
  anchor: deviation          # U = 0 and u = 0 with every robot on its goal
  own_gains: true            # every robot's own learned spring to its goal and damping
  damping_floor: 0.5         # every robot's damping at least 0.5 (R_vv + 0.5 I, still PSD)
  pair_force: 2.0            # learned neighbour forces no potential makes, each component ≤ 2 m/s² (method §3.1)
  j_form: null
  hops: 1
  dynamics: robots
  solver: euler
  adjoint: false
  lr: 0.01
  compile: false             # a cold compile does not pay over 750 steps
  loss: window
  closed_loop_robots: [4, 12]  # the closed-loop validation: 10 trials of 10 s per size
  closed_loop_trials: 10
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
  mixed_robots: [8, 16]      # teams of 8 and 16 robots in every training batch
  cache_dir: null
tuning:
  steps: 0                   # off: the closed-loop tuning stage leaves the expert's paths (docs/results.md)
  robots: [4, 12]
  compile: false
