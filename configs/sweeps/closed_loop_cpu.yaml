# configs/quickstart.yaml on each of the three tasks, 3 seeds; then the policies against the targets (method §4.4).
#   lemurs sweep configs/sweeps/closed_loop_cpu.yaml && lemurs bench closed-loop --sweep sweeps/closed_loop_cpu --robots 4 12 64
name: closed_loop_cpu
configs: [configs/quickstart.yaml]
grid:
  task: [fixed_swapping, time_varying_swapping, flocking]
  backbone: [self_attention]
  seed: [0, 1, 2]
overrides:
  trainer.enable_progress_bar: false
jobs: 2
