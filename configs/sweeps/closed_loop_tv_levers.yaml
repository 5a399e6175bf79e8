# Levers on time-varying swapping on top of its recipe (configs/quickstart.yaml with own gains,
# trained at n = 4 alone, 1 000 steps: configs/sweeps/closed_loop_tv_recipe.yaml). Linearised at
# the goals, that recipe's policies settle at a rate of 0.24 /s against the expert's 0.5 /s (their
# total own damping ~0.5 against the expert's 1.0): windows near the goals carry tiny absolute
# errors, so little of the loss sees the damping there. Levers: the goal-relative loss (windows
# near the goals weigh as much as windows in transit), a damping floor of 0.5 under the learned
# own damping, and a finer closed-loop validation (every 100 steps); one seed each:
#
#   lemurs sweep configs/sweeps/closed_loop_tv_levers.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_tv_levers --robots 4 12 64 --trials 10
name: closed_loop_tv_levers
configs: [configs/quickstart.yaml]
runs:
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {model.loss: goal_relative}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {model.damping_floor: 0.5}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {trainer.val_check_interval: 100}}
overrides:
  trainer.enable_progress_bar: false
  trainer.max_steps: 1000
  data.mixed_robots: []
jobs: 1
