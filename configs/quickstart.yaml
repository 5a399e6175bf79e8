# Quickstart: LEMURS (self-attention) on fixed swapping with n = 4, sized for a 2-core CPU.
#   lemurs fit --config configs/quickstart.yaml
# Smaller batches (50 windows), a new batch every step and a 10x larger learning rate than the
# paper protocol (configs/experiments/fixed_swapping-self_attention.yaml), 750 steps and a
# 20-step tuning stage: about 7 min on one core (scripts/main.sh). The recipe is the best combination measured in closed loop
# (configs/sweeps/closed_loop_levers.yaml, closed_loop_own_gains.yaml, closed_loop_tracking.yaml;
# docs/results.md): the matched head with its potential anchored at the goals, every robot's own
# learned spring to its goal and damping on top of a damping floor of 0.5, batches that mix teams
# of 8, 16, 32 and 64 robots into the n = 4 windows (closed_loop_large_teams.yaml,
# closed_loop_larger_teams.yaml: each larger team brings the robots nearer the goals at n = 12 and
# 64 and the test loss per robot at 64 nearer that at 4: 57x, 17x, 5.4x), and the best
# checkpoint chosen every 50 steps by how closely the executed 10 s closed loop follows the
# expert at n = 4 and 12 (val_tracking_loss), not by the 5-sample window loss, nor by the final
# distance alone (the untrained own spring and damping alone end nearer the goals than the expert
# does; that choice keeps the least-trained checkpoint). Then a short closed-loop tuning stage
# (tuning: 20 eager steps of lemurs finetune's objective at n = 4 and 12, about 2.5 min on one
# core) writes checkpoints/tuned.ckpt, which `lemurs evaluate RUN_DIR` reads: measured over 3
# seeds it ends 0.028 / 0.035 / 0.25 m from the goals at n = 4 / 12 / 64 against 0.027 / 0.077 /
# 0.37 m for best.ckpt alone (configs/sweeps/closed_loop_tuned.yaml's runs; docs/results.md). The
# full stage (tuning.steps: 120 at n = 4, 12 and 64, ~11 min compiled) is the fixed-swapping
# experiment config's.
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
  j_form: null
  hops: 1
  dynamics: robots
  solver: euler
  adjoint: false
  lr: 0.01
  compile: false             # measured: 2.2x faster once Inductor's cache is warm, 2.8x slower on a cold one (docs/benchmarks.md)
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
  mixed_robots: [8, 16, 32, 64]  # teams of 8, 16, 32 and 64 robots in every training batch
  cache_dir: null
tuning:
  steps: 20                  # 0: imitation only
  robots: [4, 12]
  compile: false             # a fresh machine's cold compile (~3 min) would not pay over 20 steps
