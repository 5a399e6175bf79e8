# Backbone layer: the paper's MLP baseline (backbones/mlp.py), 4448 parameters at n = 4; runs
# only teams of data.robots robots.
#   lemurs fit --config configs/base.yaml --config configs/backbones/mlp.yaml
model:
  backbone: mlp
  backbone_options: {}
