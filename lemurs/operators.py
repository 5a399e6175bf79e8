"""The pairwise operators that apply R and J without forming them (cost O(edges), method §3).

Both work per (ego, member) token of a :class:`~lemurs.backbones.base.TokenSet` and scatter
into the rows of the robots involved; :func:`dense_operators` applies
them to basis vectors to build the matrices for checks.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from lemurs.backbones.base import TokenSet
from lemurs.neighbourhood import gather_rows
from lemurs.width_groups import GROUPS_KEY


def laplacian_apply(factor: Tensor, tokens: TokenSet, vector: Tensor) -> Tensor:
    """``L g`` for the block graph-Laplacian with edge weights ``Z = B Bᵀ`` (PSD).

    Each (ego e, member m) pair adds ``d = Z_em (g_e − g_m)`` to row e and ``−d`` to row m;
    the self slot adds ``Z_ee g_e``. Where the encoders ran by width groups
    (:mod:`lemurs.width_groups`), each group is applied at its own width.

    Shapes:
        factor: ``[N, S, D, W]`` (``B`` per token); vector: ``[N, D]``; output ``[N, D]``
    """
    groups = tokens._cache.get(GROUPS_KEY, (None, None))[0]
    if groups is None:
        return _laplacian_rows(factor, tokens.mask, tokens.member, vector, None)
    result = vector.new_zeros(vector.shape)
    for width, egos in groups:
        part = _laplacian_rows(factor[egos, :width], tokens.mask[egos, :width], tokens.member[egos, :width], vector, egos)
        result = result + part
    return result


def _laplacian_rows(factor: Tensor, mask: Tensor, member: Tensor, vector: Tensor, egos: Tensor | None) -> Tensor:
    """The terms of :func:`laplacian_apply` from the egos ``egos`` (all where ``None``), ``[N, D]``."""
    dim = vector.shape[-1]
    factor = factor * mask[..., None, None].to(factor.dtype)
    own = vector if egos is None else vector.index_select(0, egos)
    difference = own.unsqueeze(1) - gather_rows(vector, member)
    is_self = torch.arange(member.shape[1], device=vector.device) == 0
    direction = torch.where(is_self[None, :, None], own.unsqueeze(1), difference)
    # Z v = B (Bᵀ v), per token, as broadcast products (tiny matrices: faster than bmm)
    projected = (factor * direction.unsqueeze(-1)).sum(-2)  # Bᵀ v
    z_times = (factor * projected.unsqueeze(-2)).sum(-1)
    rows = z_times.sum(1)
    result = rows if egos is None else vector.new_zeros(vector.shape).index_add(0, egos, rows)
    return result.index_add(0, member[:, 1:].reshape(-1), -z_times[:, 1:].reshape(-1, dim))


def skew_apply(block: Tensor, tokens: TokenSet, vector: Tensor) -> Tensor:
    """``J g`` for ``[J]_ij = Z_ij − Z_jiᵀ`` (skew): each (ego e, member m) pair adds
    ``Z_em g_m`` to row e and ``−Z_emᵀ g_e`` to row m.

    Shapes:
        block: ``[N, S, D, D]``; vector: ``[N, D]``; output ``[N, D]``
    """
    dim = vector.shape[-1]
    block = block * tokens.mask[..., None, None].to(block.dtype)
    forward = (block * gather_rows(vector, tokens.member).unsqueeze(-2)).sum((-1, 1))  # Σ_s Z_es g_m
    backward = (block * vector[:, None, :, None]).sum(-2)  # Z_esᵀ g_e
    return forward.index_add(0, tokens.member.reshape(-1), -backward.reshape(-1, dim))


def dense_operators(policy: Any, state: Tensor, goal: Tensor) -> tuple[Tensor, Tensor]:
    """Full ``J`` and ``R`` of a :class:`~lemurs.head.PortHamiltonianPolicy`, ``[B, 4n, 4n]``
    each, for checks on small teams.

    Built by applying the same pairwise operators as the hot path to the basis vectors, so it
    checks what the policy really uses.
    """
    batch, robots = state.shape[0], state.shape[1]
    width = state.shape[-1]
    with torch.no_grad():
        rj_tokens, _ = policy.tokens(state, goal)
        r_encoding, j_encoding = policy.r_encoder(rj_tokens), policy.j_encoder(rj_tokens)
        size = robots * width
        columns_j, columns_r = [], []
        for k in range(size):
            basis = torch.zeros(batch, size, dtype=state.dtype, device=state.device)
            basis[:, k] = 1.0
            flat = basis.view(-1, width)
            columns_j.append(policy.apply_interconnection(j_encoding, rj_tokens, flat).view(batch, size))
            columns_r.append(policy.apply_dissipation(r_encoding, rj_tokens, flat).view(batch, size))
    return torch.stack(columns_j, dim=-1), torch.stack(columns_r, dim=-1)
