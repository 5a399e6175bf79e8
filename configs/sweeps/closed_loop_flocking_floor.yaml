# Flocking with the swapping default's levers: a damping floor of 0.5 (own gains stay off, as in
# the flocking config: the own spring to the shared origin costs collision margin) and the best
# checkpoint chosen every 50 steps by the closed-loop tracking loss; the quickstart protocol
# otherwise (teams of 8 and 16 mixed in), 750 steps, three seeds:
#
#   lemurs sweep configs/sweeps/closed_loop_flocking_floor.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_flocking_floor --robots 4 12 64 --trials 10 --untrained-too
name: closed_loop_flocking_floor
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
  best_by: closed_loop_tracking
  data.mixed_robots: [8, 16]  # flocking's recipe (configs/experiments/flocking-self_attention.yaml)
jobs: 2
