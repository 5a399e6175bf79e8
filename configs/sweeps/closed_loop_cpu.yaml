# The interaction-ratio study of docs/results.md: the quickstart recipe on the three tasks, 3 seeds, with and
# without the pair port, and fixed swapping trained on 4 robots alone; then the policies against the targets.
#   lemurs sweep configs/sweeps/closed_loop_cpu.yaml && lemurs bench closed-loop --sweep sweeps/closed_loop_cpu
name: closed_loop_cpu
configs: [configs/quickstart.yaml]
grid:
  task: [fixed_swapping, time_varying_swapping]
  backbone: [self_attention]
  seed: [0, 1, 2]
  overrides:
    model.pair_force: [2.0, null]
runs:
  - {task: fixed_swapping, backbone: self_attention, seed: 0, overrides: {data.mixed_robots: []}}
  - {task: fixed_swapping, backbone: self_attention, seed: 1, overrides: {data.mixed_robots: []}}
  - {task: fixed_swapping, backbone: self_attention, seed: 2, overrides: {data.mixed_robots: []}}
  - {task: flocking, backbone: self_attention, seed: 0, overrides: &flocking {model.own_gains: false, model.energy_context: pairwise, model.pair_force: null}}
  - {task: flocking, backbone: self_attention, seed: 1, overrides: *flocking}
  - {task: flocking, backbone: self_attention, seed: 2, overrides: *flocking}
overrides:
  trainer.enable_progress_bar: false
jobs: 2
