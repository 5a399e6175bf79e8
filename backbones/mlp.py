"""The MLP baseline of the paper (Sec. Results, Appendix; method §3 "Baselines")."""

from __future__ import annotations

from .layers import TeamSlotLayer
from .registry import register_backbone


@register_backbone("mlp")
class MLP(TeamSlotLayer):
    r"""One bias-free dense layer over the whole team, as seen from each ego.

    For ego ``i`` the tokens of all ``n`` robots are placed in ``n`` slots by robot index
    relative to the ego (slot ``k`` = robot ``(i + k) mod n``); robots outside ``S_i`` are
    zero tokens. The ``[n, F]`` slot matrix ``X_i`` is flattened slot-major and

    .. math::
        Y_i = \alpha\big(W \operatorname{vec}(X_i)\big),\qquad
        W \in \mathbb{R}^{(D n) \times (F n)}

    reshaped to ``n`` slot encodings of ``D`` features; each token of ``S_i`` takes its
    slot's encoding. R and J: ``(4n) × (16n)``, H: ``(6n) × (25n)`` (paper Appendix), so a
    policy at n = 4 has ``1024 + 1024 + 2400 = 4448`` parameters.

    **Decision**: ``α = swish`` after the layer and weights drawn from ``N(0, 0.01²)``, both
    as in the authors' MLP and GNN. The layer is unbounded, so the untrained flow grows
    like ``|Δx|⁵`` (``Z = B Bᵀ`` quadratic, ``∇H`` cubic in the encodings). With PyTorch's
    default ``U(±1/sqrt(F n))`` the untrained closed loop of fixed swapping (n = 4) has
    flows of 10³–10⁵ m/s² at the start and Euler (T = 0.04 s) diverges within 3 steps
    (within 3–30 steps on the other two tasks); at 0.01 the flows start below 4 m/s².
    Slots are relative to the ego so that every robot applies the same weights to its own
    neighbourhood (the policy stays distributed); the weights are still sized by ``n``, so
    the backbone refuses other team sizes.

    Args:
        in_features: ``F``, features per token (4 for R and J, 6 for H).
        out_features: ``D``, encodings per token (16 for R and the general J, 25 for H).
        team_size: ``n``, the team size the weights are built for (required).

    Shapes:
        input: :class:`TokenSet` with features ``[N, S, F]`` of teams of ``n`` robots
        output: ``[N, S, D]`` (padding rows arbitrary; the head ignores them)
    """
