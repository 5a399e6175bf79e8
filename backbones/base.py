"""The backbone contract: per-ego neighbourhood tokens in, per-token encodings out.

The port-Hamiltonian head (``lemurs.head``) builds three backbones, one each for R, J and H
(method §3), and calls them on a :class:`TokenSet`. A backbone is a plain
``torch.nn.Module``; it knows nothing of J, R, H, tasks or training.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor, nn


@dataclass
class TokenSet:
    """The token sets of ``N = batch * robots`` egos, padded to ``S`` slots.

    Ego ``e`` (flat robot index ``b * robots + i``) owns the tokens of
    ``S_e = {e} ∪ N_e^k``: slot 0 is always its self token, slots ``1..|S_e|-1`` its
    neighbours, the rest padding (``mask`` False, features zero). Nothing here is dense
    over the team: memory grows with the number of (ego, member) pairs.

    Shapes:
        features: ``[N, S, F]`` token features (method §3: 4 for R and J, 6 for H)
        mask: ``[N, S]`` bool, True for real tokens
        member: ``[N, S]`` long, flat robot index of each slot's robot (padding: the ego)
        weight: ``[N, S]`` weighted adjacency ``A_{e, member}`` of the task's graph
            (the graph shift operator; self slot ``A_ee``; padding 0)
    """

    features: Tensor
    mask: Tensor
    member: Tensor
    weight: Tensor
    batch_size: int
    num_robots: int
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def num_egos(self) -> int:
        return self.features.shape[0]

    @property
    def num_slots(self) -> int:
        return self.features.shape[1]

    @property
    def counts(self) -> Tensor:
        """``[N]`` number of real tokens per ego, ``|S_e|``."""
        return self.mask.sum(dim=1)

    @property
    def ego(self) -> Tensor:
        """``[N]`` flat robot index of each ego."""
        return self.member[:, 0]

    @property
    def member_robot(self) -> Tensor:
        """``[N, S]`` index of each slot's robot within its team (``0..robots-1``)."""
        return self.member % self.num_robots

    def with_features(self, features: Tensor) -> "TokenSet":
        """The same neighbourhoods with other token features (shares the cache)."""
        return TokenSet(features, self.mask, self.member, self.weight, self.batch_size, self.num_robots, self._cache)

    def token_edge_index(self, pattern: str = "complete") -> Tensor:
        """Edges between the tokens of each ego, over the ``N * S`` flattened token nodes.

        ``pattern="complete"``: every real token of an ego to every other real token of the
        same ego (and itself); ``"star"``: every real token to the ego's self token and back,
        plus self loops. Tokens of different egos are never connected, so a PyG layer run on
        this graph sees one ego's neighbourhood only (the head's locality, method §3).
        Source row first, target row second (PyG convention). Cached per pattern.

        Shapes:
            output: ``[2, E_tokens]`` (long)
        """
        key = ("token_edge_index", pattern)
        if key in self._cache:
            return self._cache[key]
        if torch.compiler.is_compiling():
            self._cache[key] = fixed_size_token_edge_index(self.mask, pattern)
            return self._cache[key]
        egos, slots = self.mask.shape
        node = torch.arange(egos * slots, device=self.mask.device).view(egos, slots)
        if pattern == "complete":
            pair_mask = self.mask[:, :, None] & self.mask[:, None, :]  # [N, S(source), S(target)]
            source = node[:, :, None].expand(egos, slots, slots)[pair_mask]
            target = node[:, None, :].expand(egos, slots, slots)[pair_mask]
        elif pattern == "star":
            real = self.mask.clone()
            centre = node[:, :1].expand(egos, slots)
            leaves = real.clone()
            leaves[:, 0] = False
            source = torch.cat([node[real], node[leaves], centre[leaves]])
            target = torch.cat([node[real], centre[leaves], node[leaves]])
        else:
            raise ValueError(f"unknown token-graph pattern {pattern!r}; valid patterns: complete, star")
        edge_index = torch.stack([source, target])
        self._cache[key] = edge_index
        return edge_index


def fixed_size_token_edge_index(mask: Tensor, pattern: str) -> Tensor:
    """:meth:`TokenSet.token_edge_index` with a number of edges set by the shapes alone, for
    ``torch.compile`` (no data-dependent sizes).

    Every candidate edge of the pattern is kept; one that touches a padding token ``p`` is
    turned into the self loop ``(p, p)``. Padding tokens never send to real ones, so every real
    token aggregates exactly what it does over :meth:`TokenSet.token_edge_index`.

    Shapes:
        mask: ``[N, S]``; output: ``[2, N·S²]`` (complete) or ``[2, N·(2S − 1)]`` (star)
    """
    egos, slots = mask.shape
    node = torch.arange(egos * slots, device=mask.device).view(egos, slots)
    if pattern == "complete":
        source = node[:, :, None].expand(egos, slots, slots)
        target = node[:, None, :].expand(egos, slots, slots)
        source_real = mask[:, :, None].expand(egos, slots, slots)
        padding = torch.where(source_real, target, source)  # the padding end of an invalid pair
        valid = source_real & mask[:, None, :]
    elif pattern == "star":
        centre = node[:, :1].expand(egos, slots - 1)
        leaves, leaf_real = node[:, 1:], mask[:, 1:]
        source = torch.cat([node, leaves, centre], dim=1)
        target = torch.cat([node, centre, leaves], dim=1)
        valid = torch.cat([torch.ones_like(mask), leaf_real, leaf_real], dim=1)
        padding = torch.cat([node, leaves, leaves], dim=1)
    else:
        raise ValueError(f"unknown token-graph pattern {pattern!r}; valid patterns: complete, star")
    source, target = torch.where(valid, source, padding), torch.where(valid, target, padding)
    return torch.stack([source.reshape(-1), target.reshape(-1)])


class Backbone(nn.Module):
    """Base class of interaction encoders.

    Subclasses implement :meth:`forward` (``TokenSet -> [N, S, out_features]``) and
    :meth:`reset_parameters`. Encodings of padding slots are ignored by the head.

    Class attributes:
        any_team_size: False for encoders whose weights are sized by the team (the paper's
            MLP, GNN, GNNSA); those are built with ``team_size`` and must refuse another.
        default_j_form: the J parametrisation the head uses with this backbone unless told
            otherwise: ``"gyrator"`` (``[J]_ii = z_i [[0, I], [-I, 0]]``, 1 encoding per token)
            or ``"general"`` (``[J]_ij = Z_ij - Z_ji^T``, 16 per token).
        per_ego: True for encoders whose encodings of an ego depend on that ego's own tokens
            alone, so any subset of egos can be encoded on its own (``lemurs.width_groups``
            encodes large teams in groups of similar ``|S_e|``); False for the GNN baselines,
            whose graph shift reads the neighbours' rows of the adjacency.

    Args:
        in_features: token features (4 for R and J, 6 for H).
        out_features: encodings per token (R: 16, J: 1 or 16, H: 25).
        role: ``"R"``, ``"J"`` or ``"H"``, which head term the instance serves.
        team_size: the team size n, required by fixed-size backbones, ignored otherwise.
    """

    any_team_size: bool = True
    default_j_form: str = "gyrator"
    per_ego: bool = True

    def __init__(self, in_features: int, out_features: int, *, role: str = "R", team_size: int | None = None) -> None:
        super().__init__()
        self.in_features = in_features
        self.out_features = out_features
        self.role = role
        self.team_size = team_size

    def check_team_size(self, tokens: TokenSet) -> None:
        """Fixed-size backbones: raise a clear error for a team of another size."""
        if not self.any_team_size and tokens.num_robots != self.team_size:
            name = getattr(type(self), "registry_name", type(self).__name__)
            raise ValueError(
                f"backbone {name!r} was built for teams of {self.team_size} robots and cannot run a team "
                f"of {tokens.num_robots}: its weights are sized by the team size (paper Sec. Results). "
                f"Train one for {tokens.num_robots} robots, or use a backbone that works for any team size."
            )

    @classmethod
    def tie_roles(cls, r_encoder: "Backbone", j_encoder: "Backbone", h_encoder: "Backbone") -> None:
        """Share weights between the R, J and H instances of one policy (default: none).

        Called by the head once the three instances exist (GNNSA shares one attention layer).
        """

    def reset_parameters(self) -> None:  # pragma: no cover - every subclass overrides
        raise NotImplementedError

    def forward(self, tokens: TokenSet) -> Tensor:  # pragma: no cover - every subclass overrides
        raise NotImplementedError

    def extra_repr(self) -> str:
        return f"{self.in_features}, {self.out_features}, role={self.role!r}"
