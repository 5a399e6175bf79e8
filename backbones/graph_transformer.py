"""A scalable graph-transformer encoder on PyG's ``TransformerConv`` (method §3, backbones)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .base import Backbone, TokenSet
from .layers import check_graph_options, reset_output_layer, token_nodes
from .registry import register_backbone

@register_backbone("graph_transformer", aliases=("transformer_conv",))
class GraphTransformer(Backbone):
    r"""Graph-transformer layers over each ego's token graph, with relative-state edges.

    Every ego's tokens form their own small graph (:meth:`TokenSet.token_edge_index`,
    ``"complete"`` by default; tokens of different egos are never connected, so the
    encodings of ego ``i`` depend on ``S_i`` only and the policy keeps the 3k-hop locality
    of method §3). Each layer is PyG's :class:`~torch_geometric.nn.conv.TransformerConv`
    (Shi et al. 2021) with edge features, followed by ``tanh``:

    .. math::
        x_k' = \tanh\Big(W_s x_k + \sum_{l} \mathrm{softmax}_l
        \big(\tfrac{(W_q x_k)^\top (W_k x_l + W_e e_{lk})}{\sqrt{c}}\big)(W_v x_l + W_e e_{lk})\Big),
        \qquad e_{lk} = t_l - t_k

    where ``t`` are the input token features, so ``e_{lk}`` is the relative state between
    two members of ``S_i`` (``x_k − x_l`` for two neighbour tokens). Nodes start as the
    token features plus a self-token flag (:func:`token_nodes`). A final per-token linear
    map gives ``out_features`` (initialised small, :func:`reset_output_layer`).
    **Decision**: ``tanh`` between layers keeps the hidden features, and so the encodings,
    bounded for any input scale (as the self-attention encoder's sigmoids do): for any
    weights the energy then grows at most quadratically with the state, also on large
    teams whose goal offsets reach tens of metres. Softmax aggregation makes the encodings
    independent of the order of the neighbours (permutation equivariance) and of the team
    size. The defaults give 2106 parameters for a policy (gyrator J).

    Args:
        in_features: features per token (4 for R and J, 6 for H).
        out_features: encodings per token (16 for R, 1 for the gyrator J, 25 for H).
        hidden_features: channels per attention head.
        heads: attention heads per layer (concatenated).
        layers: number of ``TransformerConv`` layers.
        pattern: token graph, ``"complete"`` or ``"star"``.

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
        hidden_features: int = 8,
        heads: int = 1,
        layers: int = 2,
        pattern: str = "complete",
    ) -> None:
        check_graph_options("graph_transformer", pattern, hidden_features=hidden_features, heads=heads, layers=layers)
        super().__init__(in_features, out_features, role=role, team_size=team_size)
        # Imported here so that ``import lemurs`` does not pay for torch_geometric (seconds).
        from torch_geometric.nn import TransformerConv

        self.pattern = pattern
        width = hidden_features * heads
        self.convs = nn.ModuleList(
            TransformerConv(in_features + 1 if layer == 0 else width, hidden_features, heads=heads, edge_dim=in_features)
            for layer in range(layers)
        )
        self.output = nn.Linear(width, out_features)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for conv in self.convs:
            conv.reset_parameters()
        reset_output_layer(self.output)

    def forward(self, tokens: TokenSet) -> Tensor:
        egos, slots, width = tokens.features.shape
        edge_index = tokens.token_edge_index(self.pattern)
        flat = tokens.features.reshape(egos * slots, width)
        edge_attr = flat[edge_index[0]] - flat[edge_index[1]]
        x = token_nodes(tokens)
        for conv in self.convs:
            x = torch.tanh(conv(x, edge_index, edge_attr))
        encoded = self.output(x).view(egos, slots, self.out_features)
        return encoded * tokens.mask.unsqueeze(-1).to(encoded.dtype)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, pattern={self.pattern!r}"
