# Time-varying swapping with a damping floor of 0.5 (closed_loop_tv_damping.yaml: best of the
# levers there) and a finer closed-loop validation: every run of the damping sweeps had its best
# checkpoint at step 250, the first validation, so this one validates every 50 steps and stops
# at 500; three seeds:
#
#   lemurs sweep configs/sweeps/closed_loop_tv_floor.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_tv_floor --robots 4 12 64 --trials 10
name: closed_loop_tv_floor
configs: [configs/quickstart.yaml]
grid:
  task: [time_varying_swapping]
  backbone: [self_attention]
  seed: [0, 1, 2]
overrides:
  trainer.enable_progress_bar: false
  trainer.max_steps: 500
  trainer.val_check_interval: 50
  data.mixed_robots: []
  model.damping_floor: 0.5
jobs: 1
