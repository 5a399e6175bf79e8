# Flocking (method §2.3, Olfati-Saber): flock at the origin over a disk graph (range 1.2 m).
# Stack on the base: lemurs fit --config configs/base.yaml --config configs/tasks/flocking.yaml
data:
  task: flocking
  variant: release          # the expert that generated the paper's data (method §2.6); or: paper
