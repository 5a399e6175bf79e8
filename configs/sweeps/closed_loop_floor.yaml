# The closed-loop study with a damping floor of 0.5 on every robot's own velocity damping
# (model.damping_floor), otherwise the default recipe (configs/quickstart.yaml: the matched head, team sizes
# 4, 8, 16 mixed in training, the best checkpoint chosen by the closed-loop validation, 2 000
# steps) on each task, 3 seeds, then every run tested at n = 4, 12, 64 against the expert and
# the targets of spec §3.1 (10 trials of 10 s each, under what the robots execute):
#
#   lemurs sweep configs/sweeps/closed_loop_floor.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_floor --robots 4 12 64 --trials 10
#   lemurs evaluate --scalability sweeps/closed_loop_floor --robots 4 8 16 32 64 --trials 10
name: closed_loop_floor
configs: [configs/quickstart.yaml]
grid:
  task: [fixed_swapping, time_varying_swapping, flocking]
  backbone: [self_attention]
  seed: [0, 1, 2]
overrides:
  trainer.enable_progress_bar: false
  model.damping_floor: 0.5
jobs: 2
