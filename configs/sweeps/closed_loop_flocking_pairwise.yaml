# Flocking with its default recipe (configs/sweeps/closed_loop_flocking_floor.yaml: damping floor
# 0.5, own gains off, the checkpoint chosen every 50 steps by the closed-loop tracking loss) and
# the pairwise energy context, which with the range fade-out keeps H continuous as neighbours
# enter and leave the disk (with the default context H jumps there: it rose on 2-14 % of the
# executed steps of the trained flocks). 750 steps, three seeds:
#
#   lemurs sweep configs/sweeps/closed_loop_flocking_pairwise.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_flocking_pairwise --robots 4 12 64 --trials 10 --untrained-too
name: closed_loop_flocking_pairwise
configs: [configs/quickstart.yaml]
grid:
  task: [flocking]
  backbone: [self_attention]
  seed: [0, 1, 2]
overrides:
  trainer.enable_progress_bar: false
  trainer.max_steps: 750
  trainer.val_check_interval: 50
  model.own_gains: false
  model.damping_floor: 0.5
  model.energy_context: pairwise
  best_by: closed_loop_tracking
  data.mixed_robots: [8, 16]  # flocking's recipe (configs/experiments/flocking-self_attention.yaml)
jobs: 2
