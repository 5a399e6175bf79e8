"""The LEMURS self-attention encoder (paper Eqs. (selfattention)–(selfattention2), spec §3)."""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from . import register_backbone
from .base import Backbone, TokenSet


def token_products(left: Tensor, right: Tensor) -> Tensor:
    """``left @ right`` per ego, ``[N, S, K] × [N, K, T] → [N, S, T]``.

    Under ``torch.compile`` as a broadcast multiply-and-sum, which Inductor fuses with its
    neighbours (the matrices are tiny, ``|S_i|`` ≈ 3); eager keeps ``bmm``, faster there.
    """
    if torch.compiler.is_compiling():
        return (left.unsqueeze(-1) * right.unsqueeze(1)).sum(2)
    return torch.bmm(left, right)


class SelfAttentionLayer(nn.Module):
    r"""One masked self-attention layer over each ego's tokens.

    .. math::
        Q = A_Q X,\; K = A_K X,\; V = A_V X,\quad
        S = \beta(Q)^\top \beta(K) / \sqrt{|S_i|},\quad
        Y = \gamma(\beta(V)\,\mathrm{softmax}(S)^\top),\quad X' = \alpha(A_Z Y)

    with ``β = sigmoid`` and ``γ = α = swish``, no biases. **Decision** (spec §3): the
    attention map is token × token (``|S_i| × |S_i|``), softmax over the keys, masked to the
    ego's real tokens. ``A_Q, A_K, A_V`` are stored as one fused ``[3r, h]`` matrix; the
    parameter count is the paper's ``3 r h + d r``.

    Args:
        in_features: ``h``, features per token in.
        attention_features: ``r``, width of queries, keys and values.
        out_features: ``d``, features per token out.

    Shapes:
        input: features ``[N, S, h]``, mask ``[N, S]``
        output: ``[N, S, d]``
    """

    def __init__(self, in_features: int, attention_features: int, out_features: int) -> None:
        super().__init__()
        self.attention_features = attention_features
        self.query_key_value = nn.Linear(in_features, 3 * attention_features, bias=False)
        self.output = nn.Linear(attention_features, out_features, bias=False)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """PyTorch's default U(±1/sqrt(fan_in)) (spec §3: not the release's N(0, 1))."""
        self.query_key_value.reset_parameters()
        self.output.reset_parameters()

    @staticmethod
    def masking(mask: Tensor, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        """Per-ego score scale ``1/sqrt(|S_i|)`` ``[N, 1, 1]`` and additive key mask ``[N, 1, S]``.

        Computed once per forward and shared by every layer of a stack.
        """
        scale = mask.sum(dim=1).clamp(min=1).to(dtype).rsqrt()[:, None, None]
        bias = torch.zeros(mask.shape, dtype=dtype, device=mask.device).masked_fill(~mask, float("-inf"))
        return scale, bias.unsqueeze(1)

    def attention(self, features: Tensor, mask: Tensor, masking: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor]:
        """The attention map ``softmax(S)`` ``[N, S, S]`` and the squashed values ``β(V)``."""
        scale, bias = masking if masking is not None else self.masking(mask, features.dtype)
        query, key, value = torch.sigmoid(self.query_key_value(features)).chunk(3, dim=-1)
        return torch.softmax(token_products(query * scale, key.transpose(1, 2)) + bias, dim=-1), value

    def forward(self, features: Tensor, mask: Tensor, masking: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """Padding rows are not zeroed here (keys are masked, so they never reach real
        tokens); :class:`SelfAttention` zeroes them once at the end."""
        weights, value = self.attention(features, mask, masking)
        return F.silu(self.output(F.silu(token_products(weights, value))))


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
        masking = SelfAttentionLayer.masking(tokens.mask, features.dtype)
        for layer in self.layers:
            features = layer(features, tokens.mask, masking)
        return features * tokens.mask.unsqueeze(-1).to(features.dtype)

    def attention_maps(self, tokens: TokenSet) -> list[Tensor]:
        """Each layer's attention map ``[N, S, S]`` (for pictures of who attends to whom)."""
        maps, features = [], tokens.features
        masking = SelfAttentionLayer.masking(tokens.mask, features.dtype)
        for layer in self.layers:
            maps.append(layer.attention(features, tokens.mask, masking)[0])
            features = layer(features, tokens.mask, masking)
        return maps


