# Fixed swapping, the default recipe (configs/quickstart.yaml: own gains, teams of 8 and 16
# mixed in, 2 000 steps), with the damping levers measured on time-varying swapping
# (closed_loop_tv_levers.yaml): linearised at the goals the recipe's seed-0 policy settles at
# 0.36 /s against the expert's 0.5 /s. A damping floor of 0.5 under the learned own damping,
# alone and with the goal-relative loss:
#
#   lemurs sweep configs/sweeps/closed_loop_fixed_damping.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_fixed_damping --robots 4 12 64 --trials 10
name: closed_loop_fixed_damping
configs: [configs/quickstart.yaml]
runs:
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {model.damping_floor: 0.5}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {model.damping_floor: 0.5, model.loss: goal_relative}}
overrides:
  trainer.enable_progress_bar: false
jobs: 1
