# The scalability grid of scalability.yaml sized for a 2-core CPU (1 500 steps, lr 1e-2, 50 windows every 10 steps).
#   lemurs sweep configs/sweeps/scalability_cpu.yaml && lemurs evaluate --scalability sweeps/scalability_cpu --trials 5
name: scalability_cpu
configs: [configs/base.yaml]
run_config: configs/experiments/{task}-{backbone}.yaml
grid:
  task: [fixed_swapping, time_varying_swapping, flocking]
  backbone: [self_attention]
  seed: [0, 1, 2, 3, 4]
  overrides:
    data.robots: [4, 8, 16]
overrides:
  tuning.steps: 0            # the studies compare imitation: no tuning stage
  model.compile: false       # short runs train eager (docs/benchmarks.md)
  data.mixed_robots: []      # one team size per run: the study's axis is the training n
  trainer.max_steps: 1500
  trainer.val_check_interval: 250
  trainer.enable_progress_bar: false
  model.lr: 0.01
  data.trajectories: 100
  data.batch_size: 50
  data.resample_every: 10
  data.eval_windows: 100
jobs: 2
