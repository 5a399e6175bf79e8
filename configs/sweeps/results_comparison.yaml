# The comparison behind docs/results.md: the paper's grid (3 tasks x 4 paper backbones x 3 seeds
# = 36 runs) on the budget of one 2-core CPU: 1 000 steps per run (the paper: 10 000) with the
# quickstart's optimiser settings (lr 1e-2, batches of 50 windows redrawn every step), 100
# validation windows every 100 steps, two runs at a time with one thread each.
#
#   lemurs sweep configs/sweeps/results_comparison.yaml && lemurs compare sweeps/results_comparison
name: results_comparison
configs: [configs/base.yaml]
run_config: configs/experiments/{task}-{backbone}.yaml
grid:
  task: [fixed_swapping, time_varying_swapping, flocking]
  backbone: [self_attention, mlp, gnn, gnnsa]
  seed: [0, 1, 2]
overrides:
  tuning.steps: 0            # the paper's studies compare imitation (window losses, training sizes); the fixed-swapping config's tuning stage is left out
  model.compile: false       # short runs: compiling pays after ~1 500-2 500 steps (docs/benchmarks.md)
  trainer.max_steps: 1000
  trainer.val_check_interval: 100
  trainer.enable_progress_bar: false
  model.lr: 0.01
  data.batch_size: 50
  data.resample_every: 1
  data.eval_windows: 100
jobs: 2
