"""The GNN baseline of the paper (Sec. Results, Appendix; spec §3 "Baselines")."""

from __future__ import annotations

import torch
from torch import Tensor

from . import register_backbone
from .base import TokenSet
from .mlp import MLP, team_slots
from .self_attention import token_products

#: Key of the ego-relative graph shift in a :class:`TokenSet`'s cache (shared by R, J and H).
_SHIFT_KEY = "relative_graph_shift"


def relative_graph_shift(tokens: TokenSet) -> Tensor:
    r"""Each ego's graph shift operator over its ``n`` relative team slots.

    The team's weighted adjacency ``A`` (spec §2: ``A_ij`` of the task's graph, self loops
    included) is rebuilt from every ego's row (``TokenSet.weight`` at ``TokenSet.member``)
    and arranged like the slots of :func:`~lemurs.backbones.mlp.team_slots`:

    .. math::
        [S_i]_{kl} = A_{(i+k) \bmod n,\,(i+l) \bmod n}\;[\,i+k \in S_i\,]\,[\,i+l \in S_i\,]

    **Decision**: restricted to the subgraph induced by the ego's neighbourhood ``S_i``, so
    ``S_i X_i`` mixes the tokens of ``S_i`` along the graph's edges between them and the
    encodings depend on nothing outside ``S_i`` (the head's 3k-hop locality, spec §3).
    This needs the rows of the neighbours, so the token set must hold whole teams (it does
    in the head; a robot-by-robot token set, as in ``lemurs.deploy``, is refused).
    Cached on the token set.

    Shapes:
        output: ``[N, n, n]`` with ``N = batch * n``
    """
    if _SHIFT_KEY in tokens._cache:
        return tokens._cache[_SHIFT_KEY]
    robots, egos = tokens.num_robots, tokens.num_egos
    if egos != tokens.batch_size * robots:
        raise ValueError(
            f"the graph shift needs the token sets of whole teams ({tokens.batch_size} x {robots} egos), "
            f"got {egos}: every ego's row of the adjacency is needed to weight its neighbours' edges"
        )
    ego = tokens.ego
    # The team adjacency, flat: A[b*n + i, m] = weight of ego (b, i) towards robot m.
    adjacency = tokens.weight.new_zeros(egos * robots)
    row = ego.unsqueeze(1).expand_as(tokens.member)
    # padding slots (member: the ego) add zero, so no data-dependent masking (torch.compile)
    entry = (row * robots + tokens.member_robot).reshape(-1)
    adjacency = adjacency.index_add(0, entry, (tokens.weight * tokens.mask.to(tokens.weight.dtype)).reshape(-1))
    adjacency = adjacency.view(egos, robots)
    # Robot of each relative slot: (i + k) mod n, as a flat ego index of the same team.
    offsets = torch.arange(robots, device=ego.device)
    team_start = ego - ego % robots
    slot_robot = (ego % robots).unsqueeze(1) + offsets  # [N, n]
    slot_robot = slot_robot % robots
    shift = adjacency[(team_start.unsqueeze(1) + slot_robot).unsqueeze(2), slot_robot.unsqueeze(1)]  # [N, n, n]
    inside = torch.zeros(egos, robots + 1, dtype=shift.dtype, device=shift.device)
    inside = inside.scatter(1, team_slots(tokens), 1.0)[:, :robots]
    shift = shift * inside.unsqueeze(2) * inside.unsqueeze(1)
    tokens._cache[_SHIFT_KEY] = shift
    return shift


@register_backbone("gnn")
class GNN(MLP):
    r"""One bias-free graph filter: the MLP layer applied to the graph-shifted slot matrix.

    .. math::
        Y_i = \alpha\big(W \operatorname{vec}(S_i X_i)\big)

    with ``X_i`` the ego's ``[n, F]`` relative slot matrix (see :class:`~lemurs.backbones.mlp.MLP`)
    and ``S_i`` its graph shift operator (:func:`relative_graph_shift`, the weighted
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

    def shift(self, tokens: TokenSet) -> Tensor:
        """The graph shift each ego's slot matrix is multiplied by, ``[N, n, n]``."""
        return relative_graph_shift(tokens)

    def mix(self, tokens: TokenSet, placed: Tensor) -> Tensor:
        return token_products(self.shift(tokens), placed)  # S_i X_i, fused under torch.compile
