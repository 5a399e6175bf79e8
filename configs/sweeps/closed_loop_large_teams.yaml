# Fixed swapping: levers for the large teams, against the recipe they were measured on
# (configs/sweeps/closed_loop_tracking.yaml, fixed-swapping runs: teams of 8 and 16 mixed into
# the n = 4 batches, the checkpoint chosen by the tracking loss at n = 4 and 12). There the test
# loss per robot at n = 64 is 57x that at n = 4 (target 10x).
#   mixed 8, 16, 32: teams of 32 robots also in every training batch (the default since);
#   choice at 4, 12, 64: teams of 8 and 16 as before, the checkpoint chosen by the tracking loss
#   at n = 4, 12 and 64.
# 750 steps, three seeds each:
#
#   lemurs sweep configs/sweeps/closed_loop_large_teams.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_large_teams --robots 4 12 64 --trials 10
name: closed_loop_large_teams
configs: [configs/quickstart.yaml]
runs:
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {data.mixed_robots: [8, 16, 32]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 1, overrides: {data.mixed_robots: [8, 16, 32]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 2, overrides: {data.mixed_robots: [8, 16, 32]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {data.mixed_robots: [8, 16], model.closed_loop_robots: [4, 12, 64]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 1, overrides: {data.mixed_robots: [8, 16], model.closed_loop_robots: [4, 12, 64]}}
  - {task: fixed_swapping, backbone: self_attention, seed: 2, overrides: {data.mixed_robots: [8, 16], model.closed_loop_robots: [4, 12, 64]}}
overrides:
  trainer.enable_progress_bar: false
  trainer.max_steps: 750
jobs: 2
