"""A scalable message-passing encoder on PyG's ``GraphConv`` (method §3, backbones)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .base import Backbone, TokenSet
from .layers import check_graph_options, reset_output_layer, token_nodes
from .registry import register_backbone


@register_backbone("message_passing", aliases=("graph_conv",))
class MessagePassingEncoder(Backbone):
    r"""Mean-aggregating message passing over each ego's token graph.

    Every ego's tokens form their own small graph (:meth:`TokenSet.token_edge_index`,
    ``"star"`` by default: the ego's self token linked with each neighbour token, plus self
    loops; tokens of different egos are never connected, so the policy keeps the 3k-hop
    locality of method §3). Each layer is PyG's :class:`~torch_geometric.nn.conv.GraphConv`
    (Morris et al. 2019) with mean aggregation, followed by ``tanh`` (bounded encodings,
    as in :class:`~lemurs.backbones.graph_transformer.GraphTransformer`):

    .. math::
        x_k' = \tanh\Big(W_1 x_k + W_2 \frac{1}{|\mathcal N(k)|}\sum_{l \in \mathcal N(k)} x_l + b\Big)

    (``N(k)`` includes ``k``: the token graphs carry self loops). On the star, the first
    layer gathers the neighbourhood into the self token and the second carries it back to
    every neighbour token. Nodes start as the token features plus a self-token flag
    (:func:`~lemurs.backbones.layers.token_nodes`); a final per-token linear map
    gives ``out_features`` (initialised small,
    :func:`~lemurs.backbones.layers.reset_output_layer`). **Decision**: mean
    rather than sum, so the scale of the encodings does not grow with the neighbourhood
    size when a policy trained on a small team runs on a large or dense one. The defaults
    give 2890 parameters for a policy (gyrator J).

    Args:
        in_features: features per token (4 for R and J, 6 for H).
        out_features: encodings per token (16 for R, 1 for the gyrator J, 25 for H).
        hidden_features: channels of the hidden layers.
        layers: number of ``GraphConv`` layers.
        pattern: token graph, ``"star"`` or ``"complete"``.

    Shapes:
        input: :class:`TokenSet` with features ``[N, S, in_features]``
        output: ``[N, S, out_features]`` (padding rows zero)
    """

    any_team_size = True
    default_j_form = "gyrator"

    def __init__(
        self,
        in_features: int,
        out_features: int,
        *,
        role: str = "R",
        team_size: int | None = None,
        hidden_features: int = 16,
        layers: int = 2,
        pattern: str = "star",
    ) -> None:
        check_graph_options("message_passing", pattern, hidden_features=hidden_features, layers=layers)
        super().__init__(in_features, out_features, role=role, team_size=team_size)
        # Imported here so that ``import lemurs`` does not pay for torch_geometric (seconds).
        from torch_geometric.nn import GraphConv

        self.pattern = pattern
        self.convs = nn.ModuleList(
            GraphConv(in_features + 1 if layer == 0 else hidden_features, hidden_features, aggr="mean")
            for layer in range(layers)
        )
        self.output = nn.Linear(hidden_features, out_features)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for conv in self.convs:
            conv.reset_parameters()
        reset_output_layer(self.output)

    def forward(self, tokens: TokenSet) -> Tensor:
        egos, slots, _ = tokens.features.shape
        edge_index = tokens.token_edge_index(self.pattern)
        x = token_nodes(tokens)
        for conv in self.convs:
            x = torch.tanh(conv(x, edge_index))
        encoded = self.output(x).view(egos, slots, self.out_features)
        return encoded * tokens.mask.unsqueeze(-1).to(encoded.dtype)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, pattern={self.pattern!r}"
