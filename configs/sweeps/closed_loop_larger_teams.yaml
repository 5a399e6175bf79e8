# Larger teams mixed into training, aimed at the test loss per robot at n = 64 (target: within
# 10x of n = 4; the defaults reach 12.5-17x on fixed swapping and 88-265x on time-varying
# swapping, docs/results.md):
#   time-varying swapping: its default recipe (floor, tracking choice, 500 steps, n = 4 alone)
#     with teams of 8, 16 and 32 mixed in, as fixed swapping has by default;
#   fixed swapping: its default recipe with teams of 64 mixed in too.
# Three seeds each:
#
#   lemurs sweep configs/sweeps/closed_loop_larger_teams.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_larger_teams --robots 4 12 64 --trials 10
name: closed_loop_larger_teams
configs: [configs/quickstart.yaml]
runs:
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {trainer.max_steps: 500, data.mixed_robots: [8, 16, 32]}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 1, overrides: {trainer.max_steps: 500, data.mixed_robots: [8, 16, 32]}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 2, overrides: {trainer.max_steps: 500, data.mixed_robots: [8, 16, 32]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {data.mixed_robots: [8, 16, 32, 64]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 1, overrides: {data.mixed_robots: [8, 16, 32, 64]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 2, overrides: {data.mixed_robots: [8, 16, 32, 64]}}
overrides:
  trainer.enable_progress_bar: false
jobs: 2
