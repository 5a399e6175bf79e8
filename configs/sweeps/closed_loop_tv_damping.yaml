# Time-varying swapping, its recipe (configs/sweeps/closed_loop_tv_recipe.yaml: own gains,
# n = 4 alone, 1 000 steps) with the two levers that, on seed 0 of closed_loop_tv_levers.yaml,
# brought the final distance at n = 4 / 12 from 0.15 / 0.22 m to 0.06 / 0.10-0.11 m (expert
# 0.046 / 0.085): a damping floor of 0.5 under the learned own damping, the goal-relative loss,
# and both; three seeds each (seed 0 of the single levers is closed_loop_tv_levers):
#
#   lemurs sweep configs/sweeps/closed_loop_tv_damping.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_tv_damping --robots 4 12 64 --trials 10
name: closed_loop_tv_damping
configs: [configs/quickstart.yaml]
runs:
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {model.damping_floor: 0.5, model.loss: goal_relative}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 1, overrides: {model.damping_floor: 0.5}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 1, overrides: {model.loss: goal_relative}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 1, overrides: {model.damping_floor: 0.5, model.loss: goal_relative}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 2, overrides: {model.damping_floor: 0.5}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 2, overrides: {model.loss: goal_relative}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 2, overrides: {model.damping_floor: 0.5, model.loss: goal_relative}}
overrides:
  trainer.enable_progress_bar: false
  trainer.max_steps: 1000
  data.mixed_robots: []
jobs: 1
