# Backbone layer: the paper's GNN baseline (backbones/gnn.py), the MLP layer applied to the
# graph-shifted tokens (the weighted adjacency of each neighbourhood): 4448 parameters at n = 4.
#   lemurs fit --config configs/base.yaml --config configs/backbones/gnn.yaml
# Fixed team size: the policy runs only teams of data.robots robots. J form: the backbone's
# default (general).
model:
  backbone: gnn
  backbone_options: {}
