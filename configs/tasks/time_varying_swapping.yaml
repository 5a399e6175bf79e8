# Time-varying swapping (method §2.2): the swap over a disk graph (range 2.4 m) recomputed from the positions.
# Stack on the base: lemurs fit --config configs/base.yaml --config configs/tasks/time_varying_swapping.yaml
data:
  task: time_varying_swapping
  variant: release          # the expert that generated the paper's data (method §2.6); or: paper
