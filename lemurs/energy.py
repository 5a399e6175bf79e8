"""What the learned energy ``H = Σ_e H^(e)`` is computed from, per ego (method §3, §3.1).

The paper's head reads the printed H tokens; the matched head reads position-only tokens,
anchors its quadratic terms at the goal layout and adds the robots' kinetic energy. Both
hand :class:`EnergyTokens` to :meth:`lemurs.head.PortHamiltonianPolicy.hamiltonian`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from lemurs.backbones.base import TokenSet
from lemurs.neighbourhood import CUTOFF_PLATEAU, energy_tokens, positions_only, range_cutoff, relative_from_members

STATE = 4
VELOCITY = 2
#: How the matched head anchors its potential (method §3.1); ``"self"``: the goal-offset (self)
#: tokens only, for tasks without a goal layout (flocking).
ANCHORS = ("deviation", "goal_offset", "none", "self")


@dataclass
class EnergyTokens:
    """What ``H = Σ_e H^(e)`` is computed from, per ego.

    ``H^(e) = Σ_s w_s [Σ_f M_{e,s,f} q_{s,f}² + potential_s Σ_k P_{e,s,k}] + kinetic_e``
    with ``M = h_1..6²``, ``P = h_7..25²`` the squared encodings of the H backbone run on
    ``tokens`` and ``w`` the slot weights (the mask; matched on a distance-based graph: the
    neighbour slots faded out towards the range, :func:`~lemurs.neighbourhood.range_cutoff`).

    Shapes:
        tokens: the H backbone's input, features ``[N, S, 6]``
        quadratic: ``[N, S, 6]`` the features ``q`` of the quadratic form (the tokens
            themselves, or their deviation from the goal layout when anchored)
        potential: ``[N, S]`` bool, slots whose 19 potential encodings count
        kinetic: ``[N]``, ``½‖v_e‖²`` (matched) or zero (paper)
        weight: ``[N, S]`` the slot weights ``w`` (zero on padding)
        own_offset: ``[N, 2]`` the ego's own goal offset ``p_e − p̄_e`` (matched; the
            ``own_gains`` spring), ``None`` for the paper's head
    """

    tokens: TokenSet
    quadratic: Tensor
    potential: Tensor
    kinetic: Tensor
    weight: Tensor
    own_offset: Tensor | None = None



def paper_energy_tokens(tokens: TokenSet, norm_offset: float) -> EnergyTokens:
    """The paper's H tokens ``[Δx_ii, 0, 0]``, ``[Δx_ij, ‖Δx_ij‖^(1/4), ‖Δx_ij‖]``, unanchored, no kinetic term.

    Shapes:
        tokens.features: ``[N, S, 4]`` (the R/J tokens)
    """
    features = energy_tokens(tokens.features, tokens.mask, norm_offset)
    zero = features.new_zeros(features.shape[0])
    return EnergyTokens(tokens.with_features(features), features, tokens.mask, zero, tokens.mask.to(features.dtype))


def matched_energy_tokens(
    tokens: TokenSet,
    member_state: Tensor,
    member_goal: Tensor,
    anchor: str,
    communication_range: float | None,
    norm_offset: float,
    cutoff_plateau: float = CUTOFF_PLATEAU,
) -> EnergyTokens:
    """The matched head's energy terms (method §3.1): ``H^(e) = ½‖v_e‖² + U^(e)(p)``.

    The H backbone reads position-only tokens ``[Δp, 0, 0, smoothed norms of Δp]``. ``anchor``:

    - ``"deviation"``: every quadratic term uses its token's deviation from its value with
      every member on its goal (the same members), so ``U = 0`` and ``∇U = 0`` at the goal layout;
    - ``"goal_offset"``: the tokens carry each member's own goal offset ``p_m − p̄_m`` (plus the
      pair norms for the backbone), and the quadratic terms read the offsets only;
    - ``"self"``: only the self token (``p_e − p̄_e``) is anchored; the pair terms read the
      printed tokens and the 19 potential encodings (a task without a goal layout);
    - ``"none"``: nothing is anchored (the printed tokens and potentials).

    On a distance-based graph (``communication_range``) the pair terms are faded out before
    the range (:func:`~lemurs.neighbourhood.range_cutoff`, full weight below ``cutoff_plateau``
    times the range), so H stays continuous as edges change.

    Shapes:
        tokens.features: ``[N, S, 4]``; member_state, member_goal: ``[N, S, 4]``
    """
    if anchor not in ANCHORS:
        raise ValueError(f"unknown anchor {anchor!r}; valid choices: {', '.join(ANCHORS)}")
    relative, mask = tokens.features, tokens.mask
    is_self = torch.zeros_like(mask)
    is_self[:, 0] = True
    anchored = {"deviation": mask, "goal_offset": mask, "self": is_self, "none": torch.zeros_like(mask)}[anchor]
    pair = energy_tokens(positions_only(relative), mask, norm_offset)
    features, quadratic = pair, pair
    if anchor == "goal_offset":
        offset = positions_only(member_state - member_goal) * mask.unsqueeze(-1).to(relative.dtype)
        features = torch.where(anchored[..., None], torch.cat([offset, pair[..., STATE:]], dim=-1), pair)
        quadratic = torch.where(anchored[..., None], torch.cat([offset, torch.zeros_like(pair[..., STATE:])], -1), pair)
    elif anchor == "deviation":
        at_goal = energy_tokens(positions_only(relative_from_members(member_goal, member_goal, mask)), mask, norm_offset)
        quadratic = torch.where(anchored[..., None], pair - at_goal, pair)
    kinetic = 0.5 * member_state[:, 0, VELOCITY:].pow(2).sum(-1)
    slot_weight = mask.to(pair.dtype)
    if communication_range is not None:
        distance = (relative[..., :VELOCITY].pow(2).sum(-1) + norm_offset).sqrt()
        slot_weight = torch.where(is_self, slot_weight, slot_weight * range_cutoff(distance, communication_range, cutoff_plateau))
    own_offset = member_state[:, 0, :VELOCITY] - member_goal[:, 0, :VELOCITY]
    return EnergyTokens(tokens.with_features(features), quadratic, mask & ~anchored, kinetic, slot_weight, own_offset)


def pairwise_encoding(encoder: torch.nn.Module, tokens: TokenSet) -> Tensor:
    """H encodings with ``energy_context="pairwise"``: slot 0 from the self token alone, slot
    ``s`` from the set (self, member ``s``), so a member entering or leaving changes no other
    slot's encoding. Shapes: ``[N, S, F]`` tokens → ``[N, S, out]``."""
    egos, slots, _ = tokens.features.shape
    alone = TokenSet(
        tokens.features[:, :1], tokens.mask[:, :1], tokens.member[:, :1], tokens.weight[:, :1],
        tokens.batch_size, tokens.num_robots,
    )
    own = encoder(alone)
    if slots == 1:
        return own

    def pair(values: Tensor) -> Tensor:  # [N, S, ...] -> [N·(S−1), 2, ...]: (self, member s)
        first = values[:, :1].expand(egos, slots - 1, *values.shape[2:])
        return torch.stack([first, values[:, 1:]], dim=2).flatten(0, 1)

    pairs = TokenSet(
        pair(tokens.features), pair(tokens.mask), pair(tokens.member), pair(tokens.weight),
        tokens.batch_size, tokens.num_robots,
    )
    neighbours = encoder(pairs)[:, 1].view(egos, slots - 1, -1)
    return torch.cat([own, neighbours], dim=1)
