# Backbone layer: the paper's GNNSA baseline (backbones/gnnsa.py), 4672 parameters at n = 4; runs
# only teams of data.robots robots.
#   lemurs fit --config configs/base.yaml --config configs/backbones/gnnsa.yaml
model:
  backbone: gnnsa
  backbone_options: {}
