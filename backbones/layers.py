"""Layers and helpers that several backbones share (so that backbones never import each other).

* the baselines' relative team slots (:func:`team_slots`, :func:`place_in_team_slots`,
  :func:`gather_from_team_slots`) and their dense layer, :class:`TeamSlotLayer` (paper
  Appendix), with the graph shift :func:`relative_graph_shift` and :class:`GraphShiftLayer`;
* the masked self-attention layer of the LEMURS encoder, :class:`SelfAttentionLayer`
  (paper Eqs. (selfattention)–(selfattention2));
* what the PyG backbones share: :func:`check_graph_options`, :func:`reset_output_layer`,
  :func:`token_nodes`;
* the per-ego matrix product of the GNN filter and the attention, :func:`token_products`;
* the ego-last layout of large token sets (:func:`ego_last_layout`), which the width groups of
  large teams switch on for the self-attention encoder.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from typing import Iterator

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .base import Backbone, TokenSet

__all__ = [
    "INITIAL_WEIGHT_STD",
    "OUTPUT_GAIN",
    "TOKEN_GRAPH_PATTERNS",
    "GraphShiftLayer",
    "SelfAttentionLayer",
    "TeamSlotLayer",
    "check_graph_options",
    "check_team_size_argument",
    "ego_last_active",
    "ego_last_layout",
    "gather_from_team_slots",
    "place_in_team_slots",
    "relative_graph_shift",
    "reset_output_layer",
    "softmax_last",
    "team_slots",
    "token_nodes",
    "token_products",
]


def softmax_last(scores: Tensor) -> Tensor:
    """``softmax(scores, dim=-1)`` as ``exp(s − max) / Σ exp(s − max)``, keys masked by ``−inf``.

    Over the tiny key axis of the attention (``|S_i|`` ≈ 3) this is 3–4× faster than
    ``torch.softmax`` forward and about 2× with its backward, at 400 and 10 000 egos (one
    thread). The maximum is detached: softmax does not depend on the shift. Every row needs
    one finite score (the ego's own key always is). Under ``torch.compile``, ``torch.softmax``
    (Inductor fuses it and its backward whole).
    """
    if torch.compiler.is_compiling():
        return torch.softmax(scores, dim=-1)
    exponential = (scores - scores.detach().amax(dim=-1, keepdim=True)).exp()
    return exponential / exponential.sum(dim=-1, keepdim=True)


def token_products(left: Tensor, right: Tensor) -> Tensor:
    """``left @ right`` per ego, ``[N, S, K] × [N, K, T] → [N, S, T]``.

    Under ``torch.compile`` as a broadcast multiply-and-sum, which Inductor fuses with its
    neighbours (the matrices are tiny, ``|S_i|`` ≈ 3); eager keeps ``bmm``, faster there.
    """
    if torch.compiler.is_compiling():
        return (left.unsqueeze(-1) * right.unsqueeze(1)).sum(2)
    return torch.bmm(left, right)


#: Largest padded width encoded ego-last (measured, 1 thread: 1.5–2.1× at 2–4 slots, 1.2–1.5× at
#: 8, none or slower at 16, where the ``S × S × r`` products outgrow the ego axis).
EGO_LAST_MAX_SLOTS = 8
_ego_last = {"requested": False, "allowed": True}


@contextmanager
def ego_last_layout(requested: bool = True, *, allowed: bool | None = None) -> Iterator[None]:
    """Inside the block, the self-attention encoder runs token sets of 1 to
    :data:`EGO_LAST_MAX_SLOTS` slots with the ego axis last, ``[F, S, N]``.

    ``[N, S, F]`` with ``S`` and ``F`` of 2–24 makes every elementwise operation and every tiny
    ``bmm`` iterate over short inner rows; ego-last, each is a long contiguous run over the
    egos, and the per-ego ``S × S`` products become sums of broadcasts. Same values to float
    round-off (not bitwise). :mod:`lemurs.width_groups` requests it for the groups of large
    teams (not in training, whose token sets are smaller); ``allowed=False`` (benchmarks) keeps
    the ``[N, S, F]`` layout even where requested.
    """
    previous = dict(_ego_last)
    _ego_last["requested"] = requested
    if allowed is not None:
        _ego_last["allowed"] = allowed
    try:
        yield
    finally:
        _ego_last.update(previous)


def ego_last_active(slots: int) -> bool:
    """Whether a token set of ``slots`` slots is encoded ego-last here and now."""
    return (
        _ego_last["requested"] and _ego_last["allowed"] and 1 <= slots <= EGO_LAST_MAX_SLOTS
        and not torch.compiler.is_compiling()
    )  # fmt: skip


# ---------------------------------------------------------------------------------------
# The baselines' team slots and layer (MLP, GNN, GNNSA)
# ---------------------------------------------------------------------------------------

#: Standard deviation of the initial weights of the baselines' layer (the authors' 0.01).
INITIAL_WEIGHT_STD = 0.01
#: Key of the relative team slots in a :class:`TokenSet`'s cache (shared by R, J and H).
_SLOTS_KEY = "team_slots"


def team_slots(tokens: TokenSet) -> Tensor:
    """Relative team slot of every token: ``k = (member − ego) mod n``.

    Slot ``k`` of ego ``i`` holds robot ``(i + k) mod n``; padding tokens get the extra slot
    ``n``, which :func:`place_in_team_slots` discards. Cached on the token set, so the R, J
    and H encoders of one evaluation compute it once.

    Shapes:
        output: ``[N, S]`` (long, values ``0..n``)
    """
    if _SLOTS_KEY not in tokens._cache:
        robots = tokens.num_robots
        member = tokens.member_robot
        slots = (member - member[:, :1]) % robots
        tokens._cache[_SLOTS_KEY] = torch.where(tokens.mask, slots, robots)
    return tokens._cache[_SLOTS_KEY]


def place_in_team_slots(features: Tensor, slots: Tensor, robots: int) -> Tensor:
    """Scatter each ego's tokens into its ``n`` relative team slots.

    Robots outside the ego's neighbourhood ``S_i`` (and padding) stay zero tokens.

    Shapes:
        features: ``[N, S, F]``; slots: ``[N, S]`` from :func:`team_slots`
        output: ``[N, n, F]``
    """
    egos, _, width = features.shape
    placed = features.new_zeros(egos, robots + 1, width)
    placed = placed.scatter(1, slots.unsqueeze(-1).expand(-1, -1, width), features)
    return placed[:, :robots]


def gather_from_team_slots(encoded: Tensor, slots: Tensor) -> Tensor:
    """The inverse of :func:`place_in_team_slots`: each token takes its slot's encoding.

    Padding tokens (slot ``n``) take the encoding of slot ``n − 1``: the head ignores
    padding encodings.

    Shapes:
        encoded: ``[N, n, D]``; slots: ``[N, S]`` from :func:`team_slots`
        output: ``[N, S, D]``
    """
    index = slots.clamp(max=encoded.shape[1] - 1).unsqueeze(-1).expand(-1, -1, encoded.shape[-1])
    return encoded.gather(1, index)


def check_team_size_argument(name: str, team_size: int | None) -> int:
    """Fixed-size baselines need ``team_size``; a clear error when it is missing or invalid."""
    if team_size is None:
        raise ValueError(
            f"backbone {name!r} is sized by the team (paper Appendix): pass team_size, the number of robots "
            f"it is built for (lemurs.create_policy passes the task's team size)"
        )
    if isinstance(team_size, bool) or not isinstance(team_size, int) or team_size < 1:
        raise ValueError(f"backbone {name!r}: team_size must be a positive integer, got {team_size!r}")
    return team_size


class TeamSlotLayer(Backbone):
    r"""One bias-free dense layer over each ego's relative team slots (the baselines' layer).

    .. math::
        Y_i = \alpha\big(W \operatorname{vec}(\mathrm{mix}(X_i))\big),\qquad
        W \in \mathbb{R}^{(D n) \times (F n)}

    ``X_i`` is the ego's ``[n, F]`` slot matrix (:func:`team_slots`), ``mix`` the identity
    (:class:`~lemurs.backbones.mlp.MLP`) or a graph shift (:class:`GraphShiftLayer`). The
    registered baselines subclass it; see :class:`~lemurs.backbones.mlp.MLP` for the decisions.
    """


    any_team_size = False
    default_j_form = "general"

    def __init__(self, in_features: int, out_features: int, *, role: str = "R", team_size: int | None = None) -> None:
        team_size = check_team_size_argument(getattr(type(self), "registry_name", type(self).__name__), team_size)
        super().__init__(in_features, out_features, role=role, team_size=team_size)
        self.layer = nn.Linear(in_features * team_size, out_features * team_size, bias=False)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.normal_(self.layer.weight, mean=0.0, std=INITIAL_WEIGHT_STD)

    def mix(self, tokens: TokenSet, placed: Tensor) -> Tensor:
        """What the layer sees: the slot matrix itself (the GNN pre-multiplies it by a shift).

        Shapes:
            placed: ``[N, n, F]``; output: ``[N, n, F]``
        """
        return placed

    def forward(self, tokens: TokenSet) -> Tensor:
        self.check_team_size(tokens)
        robots = self.team_size
        slots = team_slots(tokens)
        placed = place_in_team_slots(tokens.features, slots, robots)
        mixed = self.mix(tokens, placed)
        encoded = F.silu(self.layer(mixed.flatten(1))).view(-1, robots, self.out_features)
        return gather_from_team_slots(encoded, slots)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, team_size={self.team_size}"


#: Key of the ego-relative graph shift in a :class:`TokenSet`'s cache (shared by R, J and H).
_SHIFT_KEY = "relative_graph_shift"


def relative_graph_shift(tokens: TokenSet) -> Tensor:
    r"""Each ego's graph shift operator over its ``n`` relative team slots.

    The team's weighted adjacency ``A`` (method §2: ``A_ij`` of the task's graph, self loops
    included) is rebuilt from every ego's row (``TokenSet.weight`` at ``TokenSet.member``)
    and arranged like the slots of :func:`team_slots`:

    .. math::
        [S_i]_{kl} = A_{(i+k) \bmod n,\,(i+l) \bmod n}\;[\,i+k \in S_i\,]\,[\,i+l \in S_i\,]

    **Decision**: restricted to the subgraph induced by the ego's neighbourhood ``S_i``, so
    ``S_i X_i`` mixes the tokens of ``S_i`` along the graph's edges between them and the
    encodings depend on nothing outside ``S_i`` (the head's 3k-hop locality, method §3).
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


class GraphShiftLayer(TeamSlotLayer):
    r"""The team-slot layer applied to the graph-shifted slot matrix, ``mix(X_i) = S_i X_i``.

    ``S_i`` is :func:`relative_graph_shift` (a subclass may weight it, as the GNNSA does),
    which needs whole teams: not ``per_ego``.
    """

    per_ego = False


    def shift(self, tokens: TokenSet) -> Tensor:
        """The graph shift each ego's slot matrix is multiplied by, ``[N, n, n]``."""
        return relative_graph_shift(tokens)

    def mix(self, tokens: TokenSet, placed: Tensor) -> Tensor:
        return token_products(self.shift(tokens), placed)  # S_i X_i, fused under torch.compile


# ---------------------------------------------------------------------------------------
# Self-attention (LEMURS, GNNSA)
# ---------------------------------------------------------------------------------------


class SelfAttentionLayer(nn.Module):
    r"""One masked self-attention layer over each ego's tokens.

    .. math::
        Q = A_Q X,\; K = A_K X,\; V = A_V X,\quad
        S = \beta(Q)^\top \beta(K) / \sqrt{|S_i|},\quad
        Y = \gamma(\beta(V)\,\mathrm{softmax}(S)^\top),\quad X' = \alpha(A_Z Y)

    with ``β = sigmoid`` and ``γ = α = swish``, no biases. **Decision** (method §3): the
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
        """PyTorch's default U(±1/sqrt(fan_in)) (method §3: not the release's N(0, 1))."""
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
        return softmax_last(token_products(query * scale, key.transpose(1, 2)) + bias), value

    def forward(self, features: Tensor, mask: Tensor, masking: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """Padding rows are not zeroed here (keys are masked, so they never reach real
        tokens); :class:`SelfAttention` zeroes them once at the end.

        A set of lone egos (one slot, ``|S_i| = 1``) takes the same values without the map:
        the softmax over one key is 1, so ``Y = γ(β(V))`` (most robots of a large sparse team
        are alone, and :mod:`lemurs.width_groups` encodes them as such a set)."""
        if features.shape[1] == 1:
            value = F.linear(features, self.query_key_value.weight[2 * self.attention_features :])
            return F.silu(self.output(F.silu(torch.sigmoid(value))))
        weights, value = self.attention(features, mask, masking)
        return F.silu(self.output(F.silu(token_products(weights, value))))

    def forward_ego_last(self, features: Tensor, scale: Tensor, bias: Tensor) -> Tensor:
        """:meth:`forward` with the ego axis last (see :func:`ego_last_layout`).

        Shapes:
            features: ``[h, S, N]``; scale: ``[N]`` (``1/sqrt(|S_i|)``); bias: ``[S, N]``
            (0 or ``−inf`` per key); output: ``[d, S, N]``
        """
        width, slots, egos = features.shape
        r = self.attention_features
        if slots == 1:  # lone egos: the softmax over one key is 1 (as in :meth:`forward`)
            value = torch.sigmoid(torch.mm(self.query_key_value.weight[2 * r :], features.reshape(width, egos)))
            return F.silu(torch.mm(self.output.weight, F.silu(value))).view(-1, 1, egos)
        projected = torch.mm(self.query_key_value.weight, features.reshape(width, slots * egos))
        query, key, value = torch.sigmoid(projected).view(3, r, slots, egos).unbind(0)
        scores = (query.unsqueeze(2) * key.unsqueeze(1)).sum(0) * scale + bias  # [S query, S key, N]
        exponential = (scores - scores.detach().amax(dim=1, keepdim=True)).exp()
        weights = exponential / exponential.sum(dim=1, keepdim=True)
        mixed = F.silu((weights.unsqueeze(0) * value.unsqueeze(1)).sum(2))  # [r, S, N]
        return F.silu(torch.mm(self.output.weight, mixed.reshape(r, slots * egos))).view(-1, slots, egos)


# ---------------------------------------------------------------------------------------
# The PyG backbones (graph transformer, message passing)
# ---------------------------------------------------------------------------------------

TOKEN_GRAPH_PATTERNS = ("complete", "star")
#: Scale of the output map's initial weights relative to PyTorch's default U(±1/sqrt(fan_in)).
OUTPUT_GAIN = 0.25


def check_graph_options(name: str, pattern: str, **sizes: int) -> None:
    """Clear errors for the options the PyG backbones share."""
    if pattern not in TOKEN_GRAPH_PATTERNS:
        raise ValueError(
            f"backbone {name!r}: unknown token-graph pattern {pattern!r}; valid patterns: {', '.join(TOKEN_GRAPH_PATTERNS)}"
        )
    for option, value in sizes.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"backbone {name!r}: {option} must be a positive integer, got {value!r}")


def reset_output_layer(layer: nn.Linear, gain: float = OUTPUT_GAIN) -> None:
    """Initialise the final per-token map at ``gain`` times PyTorch's default scale, bias zero.

    **Decision**: the head squares and multiplies the encodings (``Z = B Bᵀ``, the quadratic
    ``H``), so the untrained flow grows fast with their scale. At the default scale the
    untrained policies have flows of 2–1000 m/s² at the task starts (n = 4 and 16), and the
    graph transformer's Euler rollouts (T = 0.04 s) of fixed swapping diverge within 20–105
    steps; at a quarter of it the flows are of the self-attention encoder's order (below
    5 m/s²) and every untrained 250-step rollout stays finite, for n = 4 and 16 on all
    three tasks.
    """
    bound = gain / math.sqrt(layer.in_features)
    nn.init.uniform_(layer.weight, -bound, bound)
    if layer.bias is not None:
        nn.init.zeros_(layer.bias)


def token_nodes(tokens: TokenSet) -> Tensor:
    """Node features of the flattened token graph: the token features and a self-token flag.

    The flag (1 for the ego's own token ``Δx_ii``, 0 for the neighbour tokens ``Δx_ij``)
    tells the layers, which treat all nodes alike, which token carries the goal offset.

    Shapes:
        output: ``[N * S, F + 1]`` (padding rows zero)
    """
    egos, slots, _ = tokens.features.shape
    is_self = torch.zeros(egos, slots, 1, dtype=tokens.features.dtype, device=tokens.features.device)
    is_self[:, 0] = 1.0
    return torch.cat([tokens.features, is_self], dim=-1).flatten(0, 1)
