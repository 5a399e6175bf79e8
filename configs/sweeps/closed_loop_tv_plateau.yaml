# Time-varying swapping with the matched head's pair terms kept at full weight out to 2 m
# (model.cutoff_plateau: 0.83 of the 2.4 m range; the default 0.5 fades them from 1.2 m), where
# the release expert's pair term is on at full strength (it switches off at 2 m). Aimed at the
# test loss per robot at n = 12 and 64 (8.6 and 127 with the default, docs/results.md). Its
# default recipe otherwise (n = 4 alone, 500 steps), three seeds:
#
#   lemurs sweep configs/sweeps/closed_loop_tv_plateau.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_tv_plateau --robots 4 12 64 --trials 10
name: closed_loop_tv_plateau
configs: [configs/quickstart.yaml]
runs:
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {trainer.max_steps: 500, data.mixed_robots: [], model.cutoff_plateau: 0.83}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 1, overrides: {trainer.max_steps: 500, data.mixed_robots: [], model.cutoff_plateau: 0.83}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 2, overrides: {trainer.max_steps: 500, data.mixed_robots: [], model.cutoff_plateau: 0.83}}
overrides:
  trainer.enable_progress_bar: false
jobs: 2
