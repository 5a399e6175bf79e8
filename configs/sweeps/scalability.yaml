# The scalability study (paper Sec. Results, Fig. 3 right; spec §4): LEMURS' self-attention
# policy trained with n = 4, 8 and 16 robots on the three tasks, five seeds each — 45 runs
# with the paper protocol of configs/experiments/*.yaml (10 000 optimizer steps, Adam lr 1e-3,
# windows of 5 samples, 200 windows redrawn every 100 steps, k = 1 hop). Every run is then
# evaluated on n = 4, 8, 16, 32 and 64 (10 trials of K·T = 10 s each) and the test loss / n is
# plotted as mean ± std over the seeds, one panel per task and one line per training n.
# Run names end in -robots4, -robots8, -robots16.
#
#   lemurs sweep configs/sweeps/scalability.yaml --dry-run      # the 45 runs and their commands
#   lemurs sweep configs/sweeps/scalability.yaml --jobs 4
#   lemurs evaluate --scalability sweeps/scalability            # sweeps/scalability/scalability/{png,md,csv,json}
#
# On a 2-core CPU use scalability_cpu.yaml instead.
name: scalability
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
  data.mixed_robots: []      # one team size per run: the study's axis is the training n
  trainer.max_steps: 10000            # the paper's 10 000 "epochs" are optimizer steps
  trainer.enable_progress_bar: false  # each run's log stays readable; the sweep shows progress
