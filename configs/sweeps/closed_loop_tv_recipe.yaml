# Time-varying swapping trained at n = 4 only: the default recipe (configs/quickstart.yaml: the
# matched head with own gains, best checkpoint by the closed-loop validation at n = 4 and 12)
# without the mixed team sizes, 1 000 steps. In the per-training-size study (results_scalability,
# seed 0) the run trained at n = 4 alone ended 2.2-2.3x the expert's distance at n = 4, 12, 64,
# against 5.2-5.7x for the mixed recipe (docs/results.md); this measures it on 3 seeds:
#
#   lemurs sweep configs/sweeps/closed_loop_tv_recipe.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_tv_recipe --robots 4 12 64 --trials 10
name: closed_loop_tv_recipe
configs: [configs/quickstart.yaml]
grid:
  task: [time_varying_swapping]
  backbone: [self_attention]
  seed: [0, 1, 2]
overrides:
  trainer.enable_progress_bar: false
  trainer.max_steps: 1000
  data.mixed_robots: []
jobs: 2
