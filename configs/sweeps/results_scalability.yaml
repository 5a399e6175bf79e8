# The scalability study behind docs/results.md: self-attention trained with n = 4, 8, 16
# robots (3 tasks x 3 team sizes x 5 seeds = 45 runs) on the budget of one 2-core CPU: 300
# steps per run (the paper: 10 000), lr 1e-2, batches of 50 windows redrawn every step, 100
# training trajectories per team size, two runs at a time with one thread each. Then every run
# is tested on n = 4 ... 64:
#
#   lemurs sweep configs/sweeps/results_scalability.yaml
#   lemurs evaluate --scalability sweeps/results_scalability --robots 4 8 16 32 64 --trials 3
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
  tuning.steps: 0            # the paper's studies compare imitation (window losses, training sizes); the fixed-swapping config's tuning stage is left out
  model.compile: false       # short runs: compiling pays after ~1 500-2 500 steps (docs/benchmarks.md)
  data.mixed_robots: []      # one team size per run: the study's axis is the training n
  model.energy_context: neighbourhood  # as measured (docs/results.md); flocking's config has since moved to pairwise
  trainer.max_steps: 300
  trainer.val_check_interval: 100
  trainer.enable_progress_bar: false
  model.lr: 0.01
  data.trajectories: 100
  data.batch_size: 50
  data.resample_every: 1
  data.eval_windows: 100
jobs: 2
