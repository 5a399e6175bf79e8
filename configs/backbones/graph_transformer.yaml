# Backbone layer: TransformerConv layers over each ego's token graph (backbones/graph_transformer.py), any team size.
#   lemurs fit --config configs/base.yaml --config configs/backbones/graph_transformer.yaml
model:
  backbone: graph_transformer
  backbone_options:
    hidden_features: 8      # channels per attention head
    heads: 1
    layers: 2
    pattern: complete       # token graph: complete | star
