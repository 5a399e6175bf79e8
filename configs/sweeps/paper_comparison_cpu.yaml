# The paper comparison's grid (3 tasks x 4 backbones x 3 seeds = 36 runs, as
# paper_comparison.yaml) sized for a 2-core CPU: 2 000 steps instead of 10 000, batches of 100
# windows (the released code's size) instead of 200, 100 validation windows instead of 200,
# validated every 100 steps so the curves have 20 points, and two runs at a time with one
# thread each (OMP_NUM_THREADS = cores // jobs). About an hour on two cores, estimated from
# the spec's 45-70 ms per training step at batch 100 (not a measured full run).
#
#   lemurs sweep configs/sweeps/paper_comparison_cpu.yaml           # jobs: 2 below; --jobs overrides
#   lemurs compare sweeps/paper_comparison_cpu
name: paper_comparison_cpu
configs: [configs/base.yaml]
run_config: configs/experiments/{task}-{backbone}.yaml
grid:
  task: [fixed_swapping, time_varying_swapping, flocking]
  backbone: [self_attention, mlp, gnn, gnnsa]
  seed: [0, 1, 2]
overrides:
  tuning.steps: 0            # the paper's studies compare imitation (window losses, training sizes); the fixed-swapping config's tuning stage is left out
  model.compile: false       # short runs: compiling pays after ~1 500-2 500 steps (docs/benchmarks.md)
  trainer.max_steps: 2000
  trainer.val_check_interval: 100
  trainer.enable_progress_bar: false
  data.batch_size: 100
  data.eval_windows: 100
jobs: 2
