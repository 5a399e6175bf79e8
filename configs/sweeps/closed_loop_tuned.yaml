# configs/quickstart.yaml with the full closed-loop tuning stage (120 steps, method §4.5), fixed swapping, 3 seeds.
#   lemurs sweep configs/sweeps/closed_loop_tuned.yaml && lemurs bench closed-loop --sweep sweeps/closed_loop_tuned --imitation-too
name: closed_loop_tuned
configs: [configs/quickstart.yaml]
grid:
  task: [fixed_swapping]
  backbone: [self_attention]
  seed: [0, 1, 2]
overrides:
  trainer.enable_progress_bar: false
  tuning.steps: 120
jobs: 2
