# Backbone layer: the paper's MLP baseline (backbones/mlp.py), one bias-free layer sized by
# the team, (4n) x (16n) for R and J and (6n) x (25n) for H: 4448 parameters at n = 4.
#   lemurs fit --config configs/base.yaml --config configs/backbones/mlp.yaml
# Fixed team size: the policy runs only teams of data.robots robots. J form: the backbone's
# default (general, 16 encodings per token).
model:
  backbone: mlp
  backbone_options: {}
