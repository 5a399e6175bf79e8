# The pairwise energy context (the flocking default) on the two swapping tasks, each with its
# default recipe: fixed swapping as configs/quickstart.yaml (teams of 8, 16 and 32 mixed in, 750
# steps), time-varying swapping as its closed-loop recipe (n = 4 alone, 500 steps;
# configs/sweeps/closed_loop_tracking.yaml). The H backbone sees the self token alone for the
# self slot and the (self, member) pair for each neighbour slot, so every energy term reads one
# pair, whatever the team size; measured against closed_loop_large_teams and closed_loop_tracking:
#
#   lemurs sweep configs/sweeps/closed_loop_swapping_pairwise.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_swapping_pairwise --robots 4 12 64 --trials 10
name: closed_loop_swapping_pairwise
configs: [configs/quickstart.yaml]
runs:
  - {task: fixed_swapping, backbone: self_attention, seed: 0}
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {data.mixed_robots: [], trainer.max_steps: 500}}
  - {task: fixed_swapping, backbone: self_attention, seed: 1}
  - {task: time_varying_swapping, backbone: self_attention, seed: 1, overrides: {data.mixed_robots: [], trainer.max_steps: 500}}
  - {task: fixed_swapping, backbone: self_attention, seed: 2}
  - {task: time_varying_swapping, backbone: self_attention, seed: 2, overrides: {data.mixed_robots: [], trainer.max_steps: 500}}
overrides:
  trainer.enable_progress_bar: false
  trainer.max_steps: 750
  model.energy_context: pairwise
jobs: 2
