# Training levers for the closed loop (issue: policies that reach their goals), measured on
# fixed swapping with the quickstart protocol (configs/quickstart.yaml: 2 000 steps, batches of
# 50 windows, lr 1e-2), one seed, best checkpoint chosen by the closed-loop validation:
#   paper head | matched head with each anchor | + mixed team sizes | + expert relabelling |
#   both | a window-length curriculum | the goal-relative loss, alone and with mixed sizes |
#   squashed backbone inputs (model.token_scale), alone and with mixed sizes.
# The damping floor is measured on all three tasks: configs/sweeps/closed_loop_floor.yaml.
#
#   lemurs sweep configs/sweeps/closed_loop_levers.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_levers --robots 4 12 64 --trials 10
name: closed_loop_levers
configs: [configs/quickstart.yaml]
runs:
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {model.structure: paper}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {model.anchor: deviation}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {model.anchor: goal_offset}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {model.anchor: none}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {data.mixed_robots: [8, 16]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {model.relabel_every: 100}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {data.mixed_robots: [8, 16], model.relabel_every: 100, model.relabel_robots: [4, 8, 16]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {data.window: 25, model.window_curriculum: [5, 10, 25]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {model.loss: goal_relative}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {model.loss: goal_relative, data.mixed_robots: [8, 16]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {model.token_scale: 4.0, data.mixed_robots: [8, 16]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {model.token_scale: 4.0}}
overrides:
  model.closed_loop_robots: [4, 12]
  trainer.enable_progress_bar: false
jobs: 2
