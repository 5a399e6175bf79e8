# Levers on time-varying swapping on top of the default recipe (configs/quickstart.yaml with
# own gains): the goal-relative loss (early, crowded windows far from the goals weigh less) and a
# damping floor of 0.5 under the learned own damping, and training at n = 4 only (no mixed
# sizes: the crowded 16-robot windows dominate the loss); one seed each, 1 000 steps (the closed-loop
# validation picked step 250 of 2 000 in all three seeds of the default recipe):
#
#   lemurs sweep configs/sweeps/closed_loop_tv_levers.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_tv_levers --robots 4 12 64 --trials 10
name: closed_loop_tv_levers
configs: [configs/quickstart.yaml]
runs:
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {model.loss: goal_relative}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {model.damping_floor: 0.5}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {data.mixed_robots: []}}
overrides:
  trainer.enable_progress_bar: false
  trainer.max_steps: 1000
jobs: 1
