# The scalability grid of scalability.yaml sized for a 2-core CPU (300 steps, lr 1e-2, 100 trajectories per team size).
#   lemurs sweep configs/sweeps/results_scalability.yaml && lemurs evaluate --scalability sweeps/results_scalability --robots 4 8 16 32 64 --trials 3
name: results_scalability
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
  model.energy_context: neighbourhood  # every task; flocking with its recipe's pairwise context: results_scalability_flocking_pairwise
  trainer.max_steps: 300
  trainer.val_check_interval: 100
  trainer.enable_progress_bar: false
  model.lr: 0.01
  data.trajectories: 100
  data.batch_size: 50
  data.resample_every: 1
  data.eval_windows: 100
jobs: 2
