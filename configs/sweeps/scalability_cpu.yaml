# The scalability study's grid (3 tasks x n = 4, 8, 16 x 5 seeds = 45 self-attention runs, as
# scalability.yaml) sized for a 2-core CPU: 1 500 steps instead of 10 000 with the quickstart's
# faster settings (batches of 50 windows redrawn every 10 steps, lr 1e-2; see
# configs/quickstart.yaml), 100 training trajectories per team size instead of 400 (a 16-robot
# trajectory holds 16 robots' windows), 100 validation windows, validated every 250 steps, two
# runs at a time with one thread each. A few hours on two cores; the evaluation afterwards
# (45 runs x 5 team sizes) takes minutes with --trials 5.
#
#   lemurs sweep configs/sweeps/scalability_cpu.yaml
#   lemurs evaluate --scalability sweeps/scalability_cpu --trials 5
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
  tuning.steps: 0            # the paper's studies compare imitation (window losses, training sizes); the fixed-swapping config's tuning stage is left out
  model.compile: false       # short runs: compiling pays after ~1 500-2 500 steps (docs/benchmarks.md)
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
