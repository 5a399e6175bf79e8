"""The GNN baseline of the paper (Sec. Results, Appendix; method §3 "Baselines")."""

from __future__ import annotations

from .layers import GraphShiftLayer
from .registry import register_backbone


@register_backbone("gnn")
class GNN(GraphShiftLayer):
    r"""One bias-free graph filter: the MLP layer applied to the graph-shifted slot matrix.

    .. math::
        Y_i = \alpha\big(W \operatorname{vec}(S_i X_i)\big)

    with ``X_i`` the ego's ``[n, F]`` relative slot matrix (see :class:`~lemurs.backbones.mlp.MLP`)
    and ``S_i`` its graph shift operator (:func:`~lemurs.backbones.layers.relative_graph_shift`, the weighted
    adjacency). Same sizes as the MLP: R and J ``(4n) × (16n)``, H ``(6n) × (25n)``, 4448
    parameters for the policy at n = 4 (paper Appendix). Sized by ``n``: refuses other
    team sizes.

    Args:
        in_features: ``F``, features per token (4 for R and J, 6 for H).
        out_features: ``D``, encodings per token (16 for R and the general J, 25 for H).
        team_size: ``n``, the team size the weights are built for (required).

    Shapes:
        input: :class:`TokenSet` with features ``[N, S, F]`` of whole teams of ``n`` robots
        output: ``[N, S, D]``
    """
