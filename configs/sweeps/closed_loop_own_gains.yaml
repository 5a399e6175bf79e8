# The closed-loop study with every robot's own learned spring to its goal and damping
# (model.own_gains: two scalars shared by all robots, the form of the experts' own terms),
# otherwise the default recipe (configs/quickstart.yaml: the matched head, team sizes 4, 8, 16
# mixed in training, the best checkpoint chosen by the closed-loop validation, 2 000 steps) on
# each task, 3 seeds, then every run tested at n = 4, 12, 64 against the expert and the targets
# of spec §3.1 (10 trials of 10 s each, under what the robots execute):
#
#   lemurs sweep configs/sweeps/closed_loop_own_gains.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_own_gains --robots 4 12 64 --trials 10
name: closed_loop_own_gains
configs: [configs/quickstart.yaml]
grid:
  task: [time_varying_swapping, fixed_swapping, flocking]
  backbone: [self_attention]
  seed: [0, 1, 2]
overrides:
  trainer.enable_progress_bar: false
  model.own_gains: true
jobs: 2
