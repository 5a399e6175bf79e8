# The paper's scalability study (Fig. 3 right): self-attention trained with n = 4, 8, 16 on the 3 tasks, 5 seeds, 10 000 steps.
#   lemurs sweep configs/sweeps/scalability.yaml --jobs 4 && lemurs evaluate --scalability sweeps/scalability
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
  tuning.steps: 0            # the studies compare imitation: no tuning stage
  data.mixed_robots: []      # one team size per run: the study's axis is the training n
  trainer.max_steps: 10000            # the paper's 10 000 "epochs" are optimizer steps
  trainer.enable_progress_bar: false  # each run's log stays readable; the sweep shows progress
