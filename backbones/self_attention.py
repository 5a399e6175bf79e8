"""The LEMURS self-attention encoder (paper Eqs. (selfattention)–(selfattention2), method §3)."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

from .base import Backbone, TokenSet
from .layers import SelfAttentionLayer, ego_last_active
from .registry import register_backbone


@register_backbone("self_attention", aliases=("lemurs",))
class SelfAttention(Backbone):
    """A stack of :class:`SelfAttentionLayer` — the paper's interaction encoder.

    Widths follow the paper's appendix: ``h_1 = in_features``, ``h_{w+1} = d_w``,
    ``d = (*hidden_features, out_features)``, ``r = attention_features``. Defaults give
    R: 736, J: 616 and H: 856 parameters (2208 in all). Works for any team size and any
    neighbourhood size, since its weights act per token.

    Args:
        in_features: features per token in (4 for R and J, 6 for H).
        out_features: encodings per token (16 for R, 1 for the gyrator J, 25 for H).
        hidden_features: ``d_1 … d_{W-1}``; its length + 1 is the depth ``W`` (paper: 3).
        attention_features: ``r_w``, one per layer or one for all (paper: 8).

    Shapes:
        input: :class:`TokenSet` with features ``[N, S, in_features]``
        output: ``[N, S, out_features]``
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        *,
        role: str = "R",
        team_size: int | None = None,
        hidden_features: Sequence[int] = (8, 8),
        attention_features: int | Sequence[int] = 8,
    ) -> None:
        super().__init__(in_features, out_features, role=role, team_size=team_size)
        widths = [in_features, *hidden_features, out_features]
        depth = len(widths) - 1
        if isinstance(attention_features, int):
            attention_features = [attention_features] * depth
        if len(attention_features) != depth:
            raise ValueError(
                f"attention_features has {len(attention_features)} entries but the stack has {depth} layers "
                f"(len(hidden_features) + 1)"
            )
        self.layers = nn.ModuleList(
            SelfAttentionLayer(widths[w], attention_features[w], widths[w + 1]) for w in range(depth)
        )

    def reset_parameters(self) -> None:
        for layer in self.layers:
            layer.reset_parameters()

    def forward(self, tokens: TokenSet) -> Tensor:
        features = tokens.features
        if ego_last_active(features.shape[1]):
            return self.forward_ego_last(tokens)
        masking = SelfAttentionLayer.masking(tokens.mask, features.dtype)
        for layer in self.layers:
            features = layer(features, tokens.mask, masking)
        return features * tokens.mask.unsqueeze(-1).to(features.dtype)

    def forward_ego_last(self, tokens: TokenSet) -> Tensor:
        """:meth:`forward` computed ego-last (``[F, S, N]``, see
        :func:`~lemurs.backbones.layers.ego_last_layout`); the same encodings to float round-off."""
        mask = tokens.mask.t()  # [S, N]
        weight = mask.to(tokens.features.dtype)
        scale = weight.sum(0).clamp(min=1).rsqrt()
        bias = torch.zeros_like(weight).masked_fill(~mask, float("-inf"))
        features = tokens.features.permute(2, 1, 0).contiguous()
        for layer in self.layers:
            features = layer.forward_ego_last(features, scale, bias)
        return (features * weight).permute(2, 1, 0)

    def attention_maps(self, tokens: TokenSet) -> list[Tensor]:
        """Each layer's attention map ``[N, S, S]`` (for pictures of who attends to whom)."""
        maps, features = [], tokens.features
        masking = SelfAttentionLayer.masking(tokens.mask, features.dtype)
        for layer in self.layers:
            maps.append(layer.attention(features, tokens.mask, masking)[0])
            features = layer(features, tokens.mask, masking)
        return maps


