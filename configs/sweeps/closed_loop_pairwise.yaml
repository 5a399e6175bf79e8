# The default recipe (configs/quickstart.yaml) with the pairwise energy context on the
# time-varying tasks: the H backbone sees the self token alone and (self, member) pairs, so H
# stays continuous as the disk graph's edges change (docs/results.md, closed loop).
#
#   lemurs sweep configs/sweeps/closed_loop_pairwise.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_pairwise --robots 4 12 64 --trials 10
name: closed_loop_pairwise
configs: [configs/quickstart.yaml]
grid:
  task: [time_varying_swapping]
  backbone: [self_attention]
  seed: [0, 1, 2]
runs:
  - {task: flocking, backbone: self_attention, seed: 0}
overrides:
  model.energy_context: pairwise
  trainer.enable_progress_bar: false
jobs: 2
