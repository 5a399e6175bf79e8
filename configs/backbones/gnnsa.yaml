# Backbone layer: the paper's GNNSA baseline (backbones/gnnsa.py), the GNN with its graph
# shift weighted by one self-attention layer shared by R, J and H: 4672 parameters at n = 4.
#   lemurs fit --config configs/base.yaml --config configs/backbones/gnnsa.yaml
# Fixed team size: the policy runs only teams of data.robots robots. J form: the backbone's
# default (general).
model:
  backbone: gnnsa
  backbone_options: {}
