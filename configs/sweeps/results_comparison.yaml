# The comparison grid of paper_comparison.yaml sized for a 2-core CPU (1 000 steps, lr 1e-2, 50 windows redrawn every step).
#   lemurs sweep configs/sweeps/results_comparison.yaml && lemurs compare sweeps/results_comparison
name: results_comparison
configs: [configs/base.yaml]
run_config: configs/experiments/{task}-{backbone}.yaml
grid:
  task: [fixed_swapping, time_varying_swapping, flocking]
  backbone: [self_attention, mlp, gnn, gnnsa]
  seed: [0, 1, 2]
overrides:
  tuning.steps: 0            # the studies compare imitation: no tuning stage
  model.compile: false       # short runs train eager (docs/benchmarks.md)
  trainer.max_steps: 1000
  trainer.val_check_interval: 100
  trainer.enable_progress_bar: false
  model.lr: 0.01
  data.batch_size: 50
  data.resample_every: 1
  data.eval_windows: 100
jobs: 2
