# The paper's comparison (Fig. 3 left): 3 tasks x the 4 paper backbones x 3 seeds over the experiment configs, 10 000 steps.
#   lemurs sweep configs/sweeps/paper_comparison.yaml --dry-run && lemurs sweep configs/sweeps/paper_comparison.yaml --jobs 4
#   lemurs compare sweeps/paper_comparison
name: paper_comparison
configs: [configs/base.yaml]
run_config: configs/experiments/{task}-{backbone}.yaml
grid:
  task: [fixed_swapping, time_varying_swapping, flocking]
  backbone: [self_attention, mlp, gnn, gnnsa]
  seed: [0, 1, 2]
overrides:
  tuning.steps: 0            # the studies compare imitation: no tuning stage
  trainer.max_steps: 10000          # the paper's 10 000 "epochs" are optimizer steps
  trainer.enable_progress_bar: false  # each run's log stays readable; the sweep shows progress
