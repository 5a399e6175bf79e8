# Fixed swapping, the default recipe (configs/quickstart.yaml: own gains, teams of 8 and 16
# mixed in) with a damping floor of 0.5 and a finer closed-loop validation (every 50 steps,
# 750 steps in all): with the floor, seed 0 of closed_loop_fixed_damping.yaml had its best
# checkpoint at step 250 of 2 000; three seeds:
#
#   lemurs sweep configs/sweeps/closed_loop_fixed_floor.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_fixed_floor --robots 4 12 64 --trials 10
name: closed_loop_fixed_floor
configs: [configs/quickstart.yaml]
grid:
  task: [fixed_swapping]
  backbone: [self_attention]
  seed: [0, 1, 2]
overrides:
  trainer.enable_progress_bar: false
  trainer.max_steps: 750
  trainer.val_check_interval: 50
  model.damping_floor: 0.5
jobs: 1
