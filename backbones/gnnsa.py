"""The GNNSA baseline of the paper (Sec. Results, Appendix; method §3 "Baselines")."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from .base import TokenSet
from .layers import GraphShiftLayer, SelfAttentionLayer, softmax_last
from .registry import register_backbone

#: Token features the attention reads: the relative state ``Δx`` (the first 4 features of
#: both the R/J tokens and the H tokens, method §3).
ATTENTION_IN_FEATURES = 4
#: Width of the attention's queries, keys and values (paper Appendix: 8).
ATTENTION_FEATURES = 8


def self_token_attention(layer: SelfAttentionLayer, features: Tensor, mask: Tensor) -> Tensor:
    """The self token's row of ``layer(features, mask)``, without the other rows.

    ``q_0 = β(A_Q x_0)``, ``a = softmax_s(q_0ᵀ β(A_K x_s) / sqrt(|S_i|))`` over the real
    tokens, ``y = α(A_Z γ(Σ_s a_s β(A_V x_s)))`` (paper Eqs. (selfattention), the layer's
    own parameters).

    Shapes:
        features: ``[N, S, h]``; mask: ``[N, S]``; output: ``[N, d]``
    """
    egos, slots, width = features.shape
    # one mm over the flat tokens: a sliced (non-contiguous) input that requires grad would make
    # the linear map a bmm against the weight expanded per ego (4 of them per step, compiled)
    projected = F.linear(features.reshape(egos * slots, width), layer.query_key_value.weight)
    query, key, value = torch.sigmoid(projected).view(egos, slots, -1).chunk(3, dim=-1)
    count = mask.sum(dim=1, keepdim=True).clamp(min=1).to(features.dtype)
    scores = (query[:, :1] * key).sum(-1) / count.sqrt()  # [N, S]
    weights = softmax_last(scores.masked_fill(~mask, float("-inf")))
    mixed = F.silu((weights.unsqueeze(-1) * value).sum(1))
    return F.silu(layer.output(mixed))


@register_backbone("gnnsa")
class GNNSA(GraphShiftLayer):
    r"""The GNN filter with a graph shift weighted by one self-attention layer.

    .. math::
        w_i = \mathrm{SA}(X_i)_{\text{self}} \in \mathbb{R}^{n^2},\qquad
        \tilde S_i = S_i \odot \operatorname{reshape}(w_i, n, n),\qquad
        Y_i = \alpha\big(W \operatorname{vec}(\tilde S_i X_i)\big)

    with ``S_i`` the ego's graph shift (:func:`~lemurs.backbones.layers.relative_graph_shift`)
    and ``SA`` one :class:`~lemurs.backbones.layers.SelfAttentionLayer` over the
    4 state features of the ego's tokens: ``Q, K, V = A_{Q,K,V} Δx`` (three 8 × 4
    matrices), the attention map ``softmax(β(Q)ᵀβ(K)/sqrt(|S_i|))`` masked to the tokens
    of ``S_i``, and the output matrix ``A_Z`` (8 → n², the paper's 8 × 16 at n = 4).

    **Decision** (how V and the 8 × 16 matrix enter): the ego's self token attends to its
    neighbourhood, mixing the squashed values ``β(V)``; ``A_Z`` maps that 8-vector to the
    ``n × n`` weights of the ego's own shift, one per (slot, slot) pair, so the attention
    decides how strongly each edge of ``S_i`` carries its tokens. The weights multiply
    ``S_i`` entrywise, so ``S̃_i`` keeps the graph's sparsity. At n = 4 this is
    ``3·(8·4) + 8·16 = 224`` parameters, giving the paper's 4672 for the policy; like the
    baseline's own layer, ``A_Z`` is sized by the team (n = 8: ``96 + 8·64 = 608``). The
    layer's weights start at PyTorch's default (as the self-attention encoder's), the
    filter ``W`` as the MLP's.

    **Decision** (sharing): the paper counts the 224 attention parameters once, so one
    attention layer weights the shift of all three encoders (R, J and H, which see the
    same ``Δx``). Each instance builds its own layer, so a lone GNNSA works; once the three
    instances of a policy exist, :meth:`tie_roles` makes the R instance the owner of the
    layer (a registered submodule, in its ``state_dict``, trained through all three) and
    gives the J and H instances a plain, unregistered reference to it (not in their
    ``parameters()`` or ``state_dict``, so nothing is counted or saved twice). Ownership
    lives in the modules themselves: no global table, no factory keyed on the policy, and
    ``deepcopy``, ``load_state_dict`` and ``.to(device)`` keep the sharing.

    Args:
        in_features: ``F``, features per token (4 for R and J, 6 for H).
        out_features: ``D``, encodings per token (16 for R and the general J, 25 for H).
        team_size: ``n``, the team size the weights are built for (required).

    Shapes:
        input: :class:`TokenSet` with features ``[N, S, F]`` of whole teams of ``n`` robots
        output: ``[N, S, D]``
    """

    def __init__(self, in_features: int, out_features: int, *, role: str = "R", team_size: int | None = None) -> None:
        if in_features < ATTENTION_IN_FEATURES:
            raise ValueError(
                f"backbone 'gnnsa' attends over the {ATTENTION_IN_FEATURES} relative-state features of each "
                f"token and needs in_features >= {ATTENTION_IN_FEATURES}, got {in_features}"
            )
        super().__init__(in_features, out_features, role=role, team_size=team_size)
        self.attention = SelfAttentionLayer(ATTENTION_IN_FEATURES, ATTENTION_FEATURES, self.team_size**2)

    @classmethod
    def tie_roles(cls, r_encoder: "GNNSA", j_encoder: "GNNSA", h_encoder: "GNNSA") -> None:
        """Make the R instance's attention layer the one all three instances use.

        The J and H instances drop their own layer and keep an unregistered reference to
        the R instance's. Idempotent. The instances must be built for the same team size.
        """
        encoders = (r_encoder, j_encoder, h_encoder)
        for encoder in encoders:
            if not isinstance(encoder, GNNSA):
                raise TypeError(f"tie_roles expects three GNNSA instances, got a {type(encoder).__name__}")
        if len({encoder.team_size for encoder in encoders}) > 1:
            sizes = [encoder.team_size for encoder in encoders]
            raise ValueError(
                f"cannot share one attention layer between GNNSA instances built for teams of "
                f"{sizes[0]}, {sizes[1]} and {sizes[2]} robots"
            )
        for other in (j_encoder, h_encoder):
            if other is r_encoder:
                continue
            if "attention" in other._modules:
                del other._modules["attention"]
            # A plain attribute, not a submodule: the parameters stay the R instance's only.
            other.__dict__["attention"] = r_encoder.attention

    @property
    def owns_attention(self) -> bool:
        """True where the attention layer is this instance's own (registered) submodule."""
        return "attention" in self._modules

    def reset_parameters(self) -> None:
        """Redraw this instance's weights; a borrowed attention layer is left to its owner."""
        super().reset_parameters()
        if "attention" in self._modules:
            self._modules["attention"].reset_parameters()

    def shift(self, tokens: TokenSet) -> Tensor:
        """The attention-weighted graph shift ``S̃_i``, ``[N, n, n]``."""
        robots = self.team_size
        # R and J read the same token set through the same (shared) layer: attend once
        key = ("gnnsa_attention", id(self.attention))
        cached = tokens._cache.get(key)
        if cached is not None and cached[0] is tokens.features:
            weights = cached[1]
        else:
            state = tokens.features[..., :ATTENTION_IN_FEATURES]
            weights = self_token_attention(self.attention, state, tokens.mask)  # [N, n²]
            tokens._cache[key] = (tokens.features, weights)  # holds the features: their id stays theirs
        return super().shift(tokens) * weights.view(-1, robots, robots)

    def extra_repr(self) -> str:
        shared = "" if self.owns_attention else ", attention shared with the R instance"
        return super().extra_repr() + shared
