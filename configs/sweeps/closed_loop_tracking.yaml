# Both swapping tasks with a damping floor of 0.5 and the best checkpoint chosen by how closely
# the closed loop follows the expert (--best_by closed_loop_tracking: the test loss per robot
# against the expert from the same starts over 10 s, at n = 4 and 12, every 50 steps) instead of
# by the final distance alone. With the floor, the final-distance choice picked step 50 of 500-750
# on both tasks (closed_loop_fixed_floor.yaml, closed_loop_tv_floor.yaml): the policy closest to
# its untrained own spring and damping, which alone end nearer the goals than the expert does.
# Fixed swapping: the default recipe of then (teams of 8 and 16 mixed in, pinned here), 750 steps; time-varying
# swapping: its n = 4 recipe, 500 steps; three seeds each:
#
#   lemurs sweep configs/sweeps/closed_loop_tracking.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_tracking --robots 4 12 64 --trials 10 --untrained-too
name: closed_loop_tracking
configs: [configs/quickstart.yaml]
runs:
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {trainer.max_steps: 750}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {trainer.max_steps: 500, data.mixed_robots: []}}
  - {task: fixed_swapping, backbone: self_attention, seed: 1, overrides: {trainer.max_steps: 750}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 1, overrides: {trainer.max_steps: 500, data.mixed_robots: []}}
  - {task: fixed_swapping, backbone: self_attention, seed: 2, overrides: {trainer.max_steps: 750}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 2, overrides: {trainer.max_steps: 500, data.mixed_robots: []}}
overrides:
  trainer.enable_progress_bar: false
  trainer.val_check_interval: 50
  model.damping_floor: 0.5
  best_by: closed_loop_tracking
  data.mixed_robots: [8, 16]  # the time-varying runs override it with []
jobs: 2
