# Fixed swapping (method §2.1): two columns swap sides over a fixed ring graph.
# Stack on the base: lemurs fit --config configs/base.yaml --config configs/tasks/fixed_swapping.yaml
data:
  task: fixed_swapping
  variant: release          # the expert that generated the paper's data (method §2.6); or: paper
