# Backbone layer: the paper's GNN baseline (backbones/gnn.py), 4448 parameters at n = 4; runs
# only teams of data.robots robots.
#   lemurs fit --config configs/base.yaml --config configs/backbones/gnn.yaml
model:
  backbone: gnn
  backbone_options: {}
