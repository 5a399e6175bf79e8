# The closed-loop study: the default recipe (configs/quickstart.yaml: the matched head with own
# gains, team sizes 4, 8, 16 mixed in training, the best checkpoint chosen by the closed-loop validation, 2 000
# steps) on each task (the measured runs: closed_loop_own_gains.yaml, the same recipe), 3 seeds, then every run tested at n = 4, 12, 64 against the expert and
# the targets of spec §3.1 (10 trials of 10 s each, under what the robots execute):
#
#   lemurs sweep configs/sweeps/closed_loop_cpu.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_cpu --robots 4 12 64 --trials 10
#   lemurs evaluate --scalability sweeps/closed_loop_cpu --robots 4 8 16 32 64 --trials 10
name: closed_loop_cpu
configs: [configs/quickstart.yaml]
grid:
  task: [fixed_swapping, time_varying_swapping, flocking]
  backbone: [self_attention]
  seed: [0, 1, 2]
overrides:
  trainer.enable_progress_bar: false
jobs: 2
