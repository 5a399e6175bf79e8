# Paper protocol (Sec. Results, spec §4): flocking with the LEMURS: the paper's self-attention encoder (2208 parameters at any n).
#   lemurs fit --config configs/base.yaml --config configs/experiments/flocking-self_attention.yaml --seed_everything 0
# (seeds 0, 1, 2 for the comparison). J form: the backbone's default. The training recipe
# measured in closed loop (docs/results.md): the matched head (without the own gains of the
# swapping configs: here they cost collision margin, min distance 0.06x the expert's at n = 12)
# over a damping floor of 0.5, teams of 8 and 16 robots mixed into every batch, the best
# checkpoint chosen by how closely the executed 10 s closed loop follows the expert at n = 4 and
# 12 (configs/sweeps/closed_loop_flocking_floor.yaml: the closest approach 0.73-0.87x the
# expert's at n = 4 / 12 / 64, against 0.47-0.58x chosen by the final distance without the floor),
# and the pairwise energy context, which keeps H continuous as neighbours enter and leave the disk
# (configs/sweeps/closed_loop_flocking_pairwise.yaml: H non-increasing on 98.6-99.1 % of the
# executed steps against 86-98 %, test loss per robot 1.6-2.6x lower at n = 4 / 12 / 64).
# The fixed-size baselines (mlp, gnn, gnnsa) cannot mix team sizes nor use the pairwise context;
# compare like with like by adding --data.mixed_robots '[]' --model.energy_context neighbourhood.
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
  compile: true             # measured: 1.3x faster per step (0.85 s against 1.11 s), about 1.25x over 10 000 steps cold (docs/benchmarks.md)
  structure: matched
  anchor: deviation
  own_gains: false          # measured: on flocking the own spring costs collision margin
  damping_floor: 0.5        # every robot's damping at least 0.5 (R_vv + 0.5 I, still PSD)
  energy_context: pairwise  # H continuous across edge changes (measured: closed_loop_flocking_pairwise)
  closed_loop_robots: [4, 12]
data:
  task: flocking
  variant: release
  robots: 4
  trajectories: 400         # L = 400 training (and 400 evaluation) trajectories
  samples: 250              # K = 250 samples, T = 0.04 s
  step: 0.04
  window: 5                 # sub-trajectories of 5 samples
  window_stride: null
  batch_size: 200           # a new batch of 200 windows ...
  resample_every: 100       # ... every 100 steps
  mixed_robots: [8, 16]
