# Time-varying swapping with teams of 8, 16, 32 and 64 mixed into training (as fixed swapping
# has by default), aimed at the test loss per robot at n = 64 (target: within 10x of n = 4;
# 265x with n = 4 alone, 77x with teams up to 32; docs/results.md). Its recipe otherwise
# (500 steps), three seeds:
#
#   lemurs sweep configs/sweeps/closed_loop_tv_teams_of_64.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_tv_teams_of_64 --robots 4 12 64 --trials 10
name: closed_loop_tv_teams_of_64
configs: [configs/quickstart.yaml]
runs:
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {trainer.max_steps: 500, data.mixed_robots: [8, 16, 32, 64]}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 1, overrides: {trainer.max_steps: 500, data.mixed_robots: [8, 16, 32, 64]}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 2, overrides: {trainer.max_steps: 500, data.mixed_robots: [8, 16, 32, 64]}}
overrides:
  trainer.enable_progress_bar: false
jobs: 1
