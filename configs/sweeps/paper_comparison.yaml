# The paper's comparison (Sec. Results, Fig. 3 left; spec §4): LEMURS' self-attention encoder
# against the MLP, GNN and GNNSA baselines on the three tasks, three seeds each — 36 runs with
# the paper protocol of configs/experiments/*.yaml: 10 000 optimizer steps, Adam lr 1e-3,
# windows of 5 samples, 200 windows redrawn every 100 steps, n = 4, k = 1 hop.
#
#   lemurs sweep configs/sweeps/paper_comparison.yaml --dry-run     # the 36 runs and commands
#   lemurs sweep configs/sweeps/paper_comparison.yaml --jobs 4      # or --launcher ray --ray-address HOST:PORT
#   lemurs compare sweeps/paper_comparison                          # curves.png, comparison.md, *.csv
#
# On a 2-core CPU use paper_comparison_cpu.yaml instead.
name: paper_comparison
configs: [configs/base.yaml]
run_config: configs/experiments/{task}-{backbone}.yaml
grid:
  task: [fixed_swapping, time_varying_swapping, flocking]
  backbone: [self_attention, mlp, gnn, gnnsa]
  seed: [0, 1, 2]
overrides:
  tuning.steps: 0            # the paper's studies compare imitation (window losses, training sizes); the fixed-swapping config's tuning stage is left out
  trainer.max_steps: 10000          # the paper's 10 000 "epochs" are optimizer steps
  trainer.enable_progress_bar: false  # each run's log stays readable; the sweep shows progress
