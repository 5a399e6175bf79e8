"""Encoders run on groups of egos of similar neighbourhood size (large teams, method §3).

A :class:`~lemurs.backbones.base.TokenSet` pads every ego to the largest ``|S_e|`` of the
batch, and a backbone costs as much per padding slot as per real one (self-attention:
``S²`` per ego). On a time-varying disk graph of thousands of robots most robots have no
neighbour while a few crowd together: at 10 000 robots on time-varying swapping the mean
``|S_e|`` is 1.1 while the largest is 3 to 13 along a rollout. :func:`encode` sorts the egos
into groups by ``|S_e|`` rounded up to a power of two, runs the backbone on each group
padded to its own width, and puts the encodings back in the ego order and the batch's
padded width — the same values as one call on the whole set (to float round-off in the
ego-last layout below), at a cost that follows the real tokens. :func:`grouped_energies`
does the same for the whole of ``H`` (energy tokens, encodings and ``H^(i)``, and so ``∇H``),
the larger part of an evaluation of the head.
Inside the groups the self-attention encoder runs with the ego axis last
(:func:`~lemurs.backbones.layers.ego_last_layout`), faster on these long, narrow sets.

Only for backbones that encode each ego from its own tokens alone (``Backbone.per_ego``;
the GNN baselines' graph shift reads their neighbours' rows and are not), for token sets of
at least :data:`MIN_EGOS` egos (below that a step costs its number of operations, and groups
add operations), and never under ``torch.compile`` (group sizes depend on the data; the
compiled no-grad field takes its groups as inputs of dynamic size instead,
:func:`lemurs.compiled_fields.grouped_field`).
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Any, Iterator

import torch
from torch import Tensor, nn

from lemurs.backbones.base import TokenSet
from lemurs.backbones.layers import ego_last_layout

#: Smallest token set (egos) that is split into width groups.
MIN_EGOS = 2048
#: Groups are used only where they cut the padded token count by at least this factor.
MIN_SAVING = 1.5
#: Key of the groups (and their order) in a token set's cache, once an encoder has used them.
GROUPS_KEY = "width_groups"
_PERMUTED_KEY = "width_groups_permuted"
_enabled = True


@contextmanager
def disabled() -> Iterator[None]:
    """Encode every token set in one call inside the block (benchmarks compare both)."""
    global _enabled
    previous, _enabled = _enabled, False
    try:
        yield
    finally:
        _enabled = previous


def width_groups(mask: Tensor) -> list[tuple[int, Tensor]] | None:
    """``(width, egos)`` for every group of egos whose ``|S_e|`` rounds up to ``width`` (a
    power of two, at most the padded width), or ``None`` where one call is cheaper.

    Shapes:
        mask: ``[N, S]``; each ``egos``: ``[N_g]`` (long)
    """
    egos, slots = mask.shape
    if not _enabled or egos < MIN_EGOS or slots < 2 or torch.compiler.is_compiling():
        return None
    counts = mask.sum(dim=1)
    width = torch.minimum(2 ** torch.ceil(torch.log2(counts.clamp(min=1).double())).long(), torch.tensor(slots))
    present = torch.bincount(width, minlength=slots + 1)
    if egos * slots < MIN_SAVING * int((present * torch.arange(slots + 1, device=present.device)).sum()):
        return None
    return [(int(w), (width == w).nonzero().squeeze(1)) for w in present.nonzero().squeeze(1).tolist()]


def _layout(groups: list[tuple[int, Tensor]]) -> tuple[Tensor, list[tuple[int, int, int]], Tensor]:
    """The egos of all groups concatenated (``permutation``), each group's ``(width, start,
    stop)`` in that order, and the permutation back to ego order."""
    permutation = torch.cat([egos for _, egos in groups])
    bounds, start = [], 0
    for width, egos in groups:
        bounds.append((width, start, start + int(egos.numel())))
        start += int(egos.numel())
    return permutation, bounds, torch.argsort(permutation)


def _permuted(tokens: TokenSet) -> tuple[list[tuple[int, int, int]], Tensor, TokenSet] | None:
    """The token set's groups, its egos put in group order (one gather per tensor, shared by
    the encoders of one evaluation), and the order back; ``None`` without groups."""
    if GROUPS_KEY not in tokens._cache:
        groups = width_groups(tokens.mask)
        tokens._cache[GROUPS_KEY] = (groups, None if groups is None else _layout(groups))
    groups, layout = tokens._cache[GROUPS_KEY]
    if groups is None:
        return None
    permutation, bounds, order = layout
    if _PERMUTED_KEY not in tokens._cache:
        tokens._cache[_PERMUTED_KEY] = TokenSet(
            tokens.features.index_select(0, permutation), tokens.mask.index_select(0, permutation),
            tokens.member.index_select(0, permutation), tokens.weight.index_select(0, permutation),
            tokens.batch_size, tokens.num_robots,
        )  # fmt: skip
    return bounds, order, tokens._cache[_PERMUTED_KEY]


def grouped_energies(
    policy: Any, member_state: Tensor, member_goal: Tensor, mask: Tensor, member: Tensor, weight: Tensor,
    batch: int, robots: int,
) -> tuple[TokenSet, Tensor] | None:  # fmt: skip
    """The R/J tokens of every ego and its ``H^(i)`` ``[N]``, with each group's energy tokens
    and ``H^(i)`` built from that group alone (``H^(i)`` reads ego ``i``'s tokens only), or
    ``None`` where there are no groups worth it (then the head builds ``H`` in one piece).

    ``policy`` is a :class:`~lemurs.head.PortHamiltonianPolicy`; the arguments are those of
    its ``tokens_of_members``. The R and J encoders reuse the groups (cached on the tokens).

    Shapes:
        member_state, member_goal: ``[N, S, 4]``; mask, member, weight: ``[N, S]``
    """
    if not getattr(policy.h_encoder, "per_ego", False):
        return None
    groups = width_groups(mask)
    if groups is None:
        return None
    rj, _ = policy.tokens_of_members(member_state, member_goal, mask, member, weight, batch, robots, with_energy=False)
    layout = _layout(groups)
    rj._cache[GROUPS_KEY] = (groups, layout)
    permutation, bounds, order = layout
    members = [tensor.index_select(0, permutation) for tensor in (member_state, member_goal, mask, member, weight)]
    energies = []
    with ego_last_layout():
        for width, start, stop in bounds:
            part = [tensor[start:stop, :width] for tensor in members]
            _, energy = policy.tokens_of_members(*part, batch, robots)
            energies.append(policy.hamiltonian(energy))
    return rj, torch.cat(energies).index_select(0, order)


def encode(encoder: nn.Module, tokens: TokenSet) -> Tensor:
    """``encoder(tokens)``, by width groups where that is cheaper (see the module).

    Shapes:
        tokens: features ``[N, S, F]``; output: ``[N, S, D]`` (padding encodings, which the head
        ignores, may differ from one call's)
    """
    if not getattr(encoder, "per_ego", False):
        return encoder(tokens)
    permuted = _permuted(tokens)
    if permuted is None:
        return encoder(tokens)
    bounds, order, grouped = permuted
    slots = tokens.num_slots
    encoded = []
    with ego_last_layout():
        for width, start, stop in bounds:
            part = TokenSet(
                grouped.features[start:stop, :width], grouped.mask[start:stop, :width], grouped.member[start:stop, :width],
                grouped.weight[start:stop, :width], tokens.batch_size, tokens.num_robots,
            )  # fmt: skip
            encoded.append(nn.functional.pad(encoder(part), (0, 0, 0, slots - width)))
    return torch.cat(encoded).index_select(0, order)
