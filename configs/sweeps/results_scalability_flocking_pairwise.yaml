# The flocking rows of the scalability study (results_scalability.yaml) with flocking's default
# energy context, pairwise (configs/experiments/flocking-self_attention.yaml): self-attention
# trained with n = 4, 8, 16 robots, one team size per run, 5 seeds, on the study's budget (300
# steps, lr 1e-2, batches of 50 windows redrawn every step, 100 training trajectories per team
# size), then tested on n = 4 ... 64:
#
#   lemurs sweep configs/sweeps/results_scalability_flocking_pairwise.yaml
#   lemurs evaluate --scalability sweeps/results_scalability_flocking_pairwise --robots 4 8 16 32 64 --trials 3
#   lemurs bench closed-loop --sweep sweeps/results_scalability_flocking_pairwise --robots 4 12 64 --trials 10
name: results_scalability_flocking_pairwise
configs: [configs/base.yaml]
run_config: configs/experiments/{task}-{backbone}.yaml
grid:
  task: [flocking]
  backbone: [self_attention]
  seed: [0, 1, 2, 3, 4]
  overrides:
    data.robots: [4, 8, 16]
overrides:
  tuning.steps: 0            # the paper's studies compare imitation (window losses, training sizes); the fixed-swapping config's tuning stage is left out
  data.mixed_robots: []      # one team size per run: the study's axis is the training n
  model.energy_context: pairwise
  trainer.max_steps: 300
  trainer.val_check_interval: 100
  trainer.enable_progress_bar: false
  model.lr: 0.01
  data.trajectories: 100
  data.batch_size: 50
  data.resample_every: 1
  data.eval_windows: 100
jobs: 2
