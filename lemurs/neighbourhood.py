"""Padded per-ego neighbourhoods (from :meth:`lemurs.tasks.Task.neighbourhoods`) to k hops
and token features (method §3, "Inputs for R and J" and "Inputs for H")."""

from __future__ import annotations

import torch
from torch import Tensor

from lemurs.backbones.base import TokenSet


def gather_rows(source: Tensor, index: Tensor) -> Tensor:
    """``source[index]`` for a long ``index`` of any shape, by ``index_select`` (2–3× faster than
    advanced indexing on the CPU, and its backward is an ``index_add_``).

    Shapes:
        source: ``[M, *F]``; index: ``[*I]`` → ``[*I, *F]``
    """
    return source.index_select(0, index.reshape(-1)).view(*index.shape, *source.shape[1:])


def expand_hops(member: Tensor, mask: Tensor, weight: Tensor, hops: int) -> tuple[Tensor, Tensor, Tensor]:
    """k-hop neighbourhoods ``N_i^k`` from one-hop ones, by repeated composition.

    Members of members are gathered (``[N, S, S]``), de-duplicated per ego with one sort,
    and compacted, self first. ``weight`` stays the one-hop adjacency: zero for members
    that are not direct neighbours.

    Shapes:
        input/output: ``[N, S]`` each (``S`` grows with ``hops``)
    """
    if hops < 1:
        raise ValueError(f"hops must be >= 1, got {hops}")
    one_hop_member, one_hop_weight = member, weight
    nodes = member.shape[0]
    ego = torch.arange(nodes, device=member.device)
    for _ in range(hops - 1):
        candidate = member[member].flatten(1)  # [N, S*S]
        valid = (mask.unsqueeze(2) & mask[member]).flatten(1)
        sentinel = nodes + 1
        key = torch.where(valid, torch.where(candidate == ego[:, None], -1, candidate), sentinel)
        key, _ = key.sort(dim=1)
        keep = key != sentinel
        keep[:, 1:] &= key[:, 1:] != key[:, :-1]
        order = (~keep).to(torch.int8).argsort(dim=1, stable=True)
        key, keep = key.gather(1, order), keep.gather(1, order)
        slots = int(keep.sum(1).max())
        key, mask = key[:, :slots], keep[:, :slots]
        member = torch.where(mask & (key >= 0), key, ego[:, None])
    if hops > 1:
        # adjacency weight A_{i, member} looked up among the one-hop members
        match = member.unsqueeze(2) == one_hop_member[ego].unsqueeze(1)  # [N, S_k, S_1]
        weight = (match.to(one_hop_weight.dtype) * one_hop_weight.unsqueeze(1)).sum(2) * mask
    return member, mask, weight


def relative_states(state: Tensor, goal: Tensor, member: Tensor, mask: Tensor) -> Tensor:
    """R and J tokens: ``Δx_ii = x_i − x̄_i`` in slot 0, ``Δx_ij = x_i − x_j`` in the others.

    Shapes:
        state, goal: ``[B, n, 4]``; member, mask: ``[N, S]``
        output: ``[N, S, 4]`` (padding zero)
    """
    flat = state.reshape(-1, state.shape[-1])
    return relative_from_members(gather_rows(flat, member), goal.reshape(-1, goal.shape[-1])[:, None], mask)


def relative_from_members(member_state: Tensor, member_goal: Tensor, mask: Tensor) -> Tensor:
    """:func:`relative_states` from the members' own states: ``x_e − x̄_e`` in slot 0 and
    ``x_e − x_m`` in slot ``m`` (slot 0 of ``member_state`` is the ego).

    This is what one robot computes from its neighbours' messages (``lemurs.deploy``).

    Shapes:
        member_state: ``[N, S, 4]``; member_goal: ``[N, S, 4]`` or ``[N, 1, 4]`` (only slot 0
        is read); mask: ``[N, S]``; output: ``[N, S, 4]`` (padding zero)
    """
    ego = member_state[:, :1]
    offset = ego - member_state
    is_self = torch.arange(member_state.shape[1], device=member_state.device) == 0
    tokens = torch.where(is_self[None, :, None], ego - member_goal[:, :1], offset)
    return tokens * mask.unsqueeze(-1).to(tokens.dtype)


def positions_only(relative: Tensor) -> Tensor:
    """Token features with the velocity coordinates zeroed (the matched head's potential
    depends on positions only, method §3.1). Shapes: ``[..., 4]`` → ``[..., 4]``."""
    return torch.cat([relative[..., :2], torch.zeros_like(relative[..., 2:])], dim=-1)


def energy_tokens(relative: Tensor, mask: Tensor, offset: float = 1e-3) -> Tensor:
    """H tokens: ``[Δx_ii, 0, 0]`` and ``[Δx_ij, ‖Δx_ij‖^(1/4), ‖Δx_ij‖]``.

    **Decision** (method §3): both norms are smoothed, ``(‖Δx‖² + δ)^(1/8)`` and
    ``(‖Δx‖² + δ)^(1/2)`` with ``δ = offset``, so ∇H and its derivatives stay finite when
    two robots meet.

    Shapes:
        relative: ``[N, S, 4]``; output: ``[N, S, 6]``
    """
    squared = relative.pow(2).sum(-1, keepdim=True) + offset
    norms = torch.cat([squared.pow(0.125), squared.sqrt()], dim=-1)
    neighbour = mask.clone()
    neighbour[:, 0] = False
    norms = norms * neighbour.unsqueeze(-1).to(norms.dtype)
    return torch.cat([relative, norms], dim=-1)


#: Fraction of the range over which :func:`range_cutoff` is 1 before it fades out.
CUTOFF_PLATEAU = 0.5


def range_cutoff(distance: Tensor, radius: float, plateau: float = CUTOFF_PLATEAU) -> Tensor:
    """A C¹ weight that is 1 below ``plateau · radius`` and fades to 0 (with zero slope) at ``radius``.

    ``c(s) = 1`` for ``s < h``, ``½(1 + cos(π (s − h)/(1 − h)))`` for ``h ≤ s ≤ 1``, 0 beyond, with
    ``s = distance / radius``, ``h = plateau`` (the bump of method §2.3). The matched head weighs its
    pair terms with it on a distance-based graph, so a neighbour that enters or leaves the
    range adds or removes nothing discontinuously from H (method §3.1).

    Shapes:
        distance: any; output: the same
    """
    scaled = distance / radius
    fade = 0.5 * (1.0 + torch.cos(torch.pi * (scaled - plateau) / (1.0 - plateau)))
    return torch.where(scaled < plateau, torch.ones_like(scaled), torch.where(scaled < 1.0, fade, torch.zeros_like(scaled)))


def live_edge_weights(task, member_state: Tensor, mask: Tensor, weight: Tensor) -> Tensor:
    """The adjacency weights of the neighbour slots recomputed from the members' positions
    (``task.edge_weight`` of their distances), so autograd sees them as the functions of the
    positions they are; the self slot keeps its weight. Coincident robots keep a zero slope.

    Shapes:
        member_state: ``[N, S, 4]``; mask, weight: ``[N, S]``; output ``[N, S]``
    """
    offset = member_state[:, :1, :2] - member_state[..., :2]
    neighbour = mask.clone()
    neighbour[:, 0] = False
    squared = offset.pow(2).sum(-1)
    apart = neighbour & (squared > 0)
    distance = torch.where(apart, squared, torch.ones_like(squared)).sqrt() * apart.to(squared.dtype)
    return torch.where(neighbour, task.edge_weight(distance).to(weight.dtype), weight)
