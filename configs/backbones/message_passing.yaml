# Backbone layer: mean-aggregating GraphConv layers over each ego's token graph (backbones/message_passing.py), any team size.
#   lemurs fit --config configs/base.yaml --config configs/backbones/message_passing.yaml
model:
  backbone: message_passing
  backbone_options:
    hidden_features: 16
    layers: 2
    pattern: star           # token graph: star | complete
