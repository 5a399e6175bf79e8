"""The right-hand sides written for ``torch.compile`` (traced by :mod:`lemurs.compiled`).

:func:`closed_loop_field` is the head's vector field on given neighbourhoods, ``∇H`` by
:func:`torch.func.grad`; :func:`euler_window` a short Euler rollout of it on a fixed graph.

:func:`grouped_field` is the same field with the encoders run by width groups, for large
time-varying teams without gradients. Those teams (more than 64 robots) hand the compiled
field neighbourhoods built eagerly and padded to the step's largest ``|S_i|`` (1 024 robots on
time-varying swapping: mean ``|S_i|`` 2.4, padded width 4.7), and self-attention costs ``S²``
per ego, padding slots included. As :mod:`lemurs.width_groups` does in eager, the H, R and J
encoders run on groups of egos of similar ``|S_i|``, each padded to its own width only. The
group widths are a fixed ladder of the padded width (:func:`ladder`: 1, 2, 4, …, ``S``), and
``S`` is a power of two (:func:`group_width`), so the graphs are one per power of two; the
group sizes are dynamic (``torch._dynamo.mark_dynamic``), and every group holds
:data:`EXTRA_ENTRIES` more entries than it has egos (copies of ego 0 whose ``H`` counts zero
and whose encodings are dropped), so that no size is ever 0 or 1, which dynamo would
specialise. The values are those of one call on the whole padded set (padding slots change
nothing the head computes), to float round-off. Only for policies whose three encoders encode
each ego from its own tokens (``Backbone.per_ego``; not the GNN baselines).

The padding helpers of the compiled calls live here too (:func:`pad_slots`,
:func:`bucketed_slots`, :func:`slot_width`, :func:`group_width`). This module imports neither
the head nor :mod:`lemurs.compiled` (which imports it).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from lemurs.backbones.base import TokenSet
from lemurs.neighbourhood import gather_rows, live_edge_weights
from lemurs.vector_field import euler_rollout

STATE = 4
VELOCITY = 2
#: Smallest token set (egos, batch × robots) the compiled no-grad field splits into width
#: groups: above the 64-robot teams that build their neighbourhoods inside the compiled call.
MIN_EGOS = 65
#: Entries added to every group (copies of ego 0, counted zero) so no group size is 0 or 1.
EXTRA_ENTRIES = 2


def closed_loop_field(
    policy: Any, dynamics: str, state: Tensor, goal: Tensor, member: Tensor, mask: Tensor, weight: Tensor
) -> Tensor:
    """``dx/dt`` as :meth:`~lemurs.head.PortHamiltonianPolicy.vector_field`, on given neighbourhoods.

    ``∇H = ∇_x Σ_i H^(i)(x)`` by :func:`torch.func.grad` (composes with the outer autograd, so
    parameter gradients flow through it as through ``create_graph=True``), then
    ``(J − R)∇H`` with the R and J encodings of the same tokens.

    Shapes:
        state, goal: ``[B, n, 4]``; member, mask, weight: ``[B·n, S]``; output ``[B, n, 4]``
    """
    batch, robots = state.shape[0], state.shape[1]
    task = policy.task_for(robots)
    live = task.time_varying and policy.hops == 1
    member_goal = goal.reshape(-1, STATE)[member]

    def total_energy(x: Tensor) -> tuple[Tensor, tuple[Tensor, Tensor]]:
        member_state = x.reshape(-1, STATE)[member]
        edge_weight = live_edge_weights(task, member_state, mask, weight) if live else weight
        rj, energy = policy.tokens_of_members(member_state, member_goal, mask, member, edge_weight, batch, robots)
        return policy.hamiltonian(energy).sum(), (rj.features, edge_weight)

    gradient, (features, edge_weight) = torch.func.grad(total_energy, has_aux=True)(state)
    tokens = TokenSet(features, mask, member, edge_weight, batch, robots)
    flat_gradient = gradient.reshape(-1, STATE)
    flow = policy.flow_from_gradient(policy.r_encoder(tokens), policy.j_encoder(tokens), tokens, flat_gradient).view_as(state)
    if dynamics == "desired":
        return flow
    return torch.cat([state[..., VELOCITY:], flow[..., VELOCITY:]], dim=-1)


def euler_window(
    policy: Any, dynamics: str, start: Tensor, goal: Tensor, times: Tensor, member: Tensor, mask: Tensor, weight: Tensor
) -> Tensor:
    """Euler steps ``x_{k+1} = x_k + (t_{k+1} − t_k) f(x_k)`` of :func:`closed_loop_field` on one
    fixed neighbourhood, over the grid ``times`` (as torchdiffeq's ``euler`` on that grid).

    Shapes:
        start, goal: ``[B, n, 4]``; times: ``[K + 1]``; output: ``[K + 1, B, n, 4]``
    """

    def field(time: Tensor, state: Tensor) -> Tensor:
        return closed_loop_field(policy, dynamics, state, goal, member, mask, weight)

    return euler_rollout(field, start, times)


def pad_slots(member: Tensor, mask: Tensor, weight: Tensor, slots: int) -> tuple[Tensor, Tensor, Tensor]:
    """Neighbourhoods padded to ``slots`` slots (mask False, weight 0, member the ego).

    Shapes:
        member, mask, weight: ``[N, S]`` → ``[N, slots]``
    """
    extra = slots - member.shape[1]
    if extra <= 0:
        return member, mask, weight
    return (
        torch.cat([member, member[:, :1].expand(-1, extra)], dim=1),
        torch.cat([mask, mask.new_zeros(mask.shape[0], extra)], dim=1),
        torch.cat([weight, weight.new_zeros(weight.shape[0], extra)], dim=1),
    )


def bucket_width(slots: int) -> int:
    """``2⌈S/2⌉``: the padded width of a time-varying graph's neighbourhoods under compile, so
    that its changing largest neighbourhood maps to half as many compiled shapes. Padding slots
    (mask False, weight 0, member the ego) change nothing the head computes, but cost as much as
    real ones, hence no coarser buckets."""
    return max(2, slots + slots % 2)


def slot_width(needed: int) -> int:
    """The slots of a no-grad call that builds its neighbourhoods inside
    (:func:`lemurs.compiled.slotted_field`): the largest neighbourhood itself, at least 2 (one
    slot measured slower than two). Unlike
    :func:`bucket_width`, odd widths get graphs of their own: no-grad graphs cold-compile in
    about 30 s, and the padding slot they save measured 9 % of a 64-robot step."""
    return max(2, needed)


def bucketed_slots(member: Tensor, mask: Tensor, weight: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Neighbourhoods padded to :func:`bucket_width` slots.

    Shapes:
        member, mask, weight: ``[N, S]`` → ``[N, S']``
    """
    return pad_slots(member, mask, weight, bucket_width(member.shape[1]))


def group_width(slots: int) -> int:
    """The padded width of a grouped call: the power of two ≥ ``slots`` (at least 2)."""
    return max(2, 1 << (slots - 1).bit_length())


def ladder(slots: int) -> tuple[int, ...]:
    """The group widths for padded width ``slots``: the powers of two below it, then ``slots``."""
    widths, width = [], 1
    while width < slots:
        widths.append(width)
        width *= 2
    return (*widths, slots)


def uses_groups(policy: Any, egos: int) -> bool:
    """Whether a no-grad compiled call on ``egos`` neighbourhoods of a time-varying graph runs
    by width groups (:func:`grouped_field`)."""
    encoders = (policy.h_encoder, policy.r_encoder, policy.j_encoder)
    return (
        not torch.is_grad_enabled() and egos >= MIN_EGOS and policy.energy_context != "pairwise"
        and all(getattr(encoder, "per_ego", False) for encoder in encoders)
    )  # fmt: skip


def group_inputs(mask: Tensor) -> tuple[list[Tensor], Tensor, Tensor]:
    """Each ladder width's entries (the egos whose ``|S_i|`` it is the smallest width of, then
    :data:`EXTRA_ENTRIES` copies of ego 0), marked dynamic; the weight of every entry in their
    concatenation (1, or 0 for the copies); and every ego's position in it.

    Shapes:
        mask: ``[N, S]`` → entries ``[N_g + 2]`` each (long), count ``[Σ N_g + 2]``, position ``[N]`` (long)
    """
    nodes, slots = mask.shape
    widths = torch.tensor(ladder(slots), device=mask.device)
    group = torch.searchsorted(widths, mask.sum(dim=1))  # the first width ≥ |S_i|
    order = torch.argsort(group, stable=True)
    sizes = torch.bincount(group, minlength=len(widths)).tolist()
    entries, counts, start = [], [], 0
    extra = order.new_zeros(EXTRA_ENTRIES)
    for size in sizes:
        part = torch.cat([order[start : start + size], extra])
        torch._dynamo.mark_dynamic(part, 0)
        entries.append(part)
        counts.append(torch.cat([mask.new_ones(size), mask.new_zeros(EXTRA_ENTRIES)]))
        start += size
    # the r-th ego in group order sits behind the copies of the groups before its own
    position = torch.empty_like(order)
    position[order] = torch.arange(nodes, device=mask.device) + EXTRA_ENTRIES * group[order]
    count = torch.cat(counts)
    torch._dynamo.mark_dynamic(count, 0)
    return entries, count, position


def grouped_field(
    policy: Any, dynamics: str, state: Tensor, goal: Tensor, member: Tensor, mask: Tensor, weight: Tensor,
    entries: list[Tensor], count: Tensor, position: Tensor,
) -> Tensor:  # fmt: skip
    """``dx/dt`` as :func:`lemurs.compiled.closed_loop_field`, the encoders run by width groups.

    ``H = Σ_i H^(i)`` with each group's ``H^(i)`` from its egos' first ``w`` slots (``H^(i)``
    reads ego ``i``'s tokens only), ``∇H`` by :func:`torch.func.grad`; the R and J encodings of
    each group padded back to ``S`` slots and put in ego order (``position``) before
    ``(J − R)∇H``, which reads the neighbours' rows.

    Shapes:
        state, goal: ``[B, n, 4]``; member, mask, weight: ``[B·n, S]``; entries, count, position:
        as :func:`group_inputs`; output ``[B, n, 4]``
    """
    batch, robots = state.shape[0], state.shape[1]
    task = policy.task_for(robots)
    live = task.time_varying and policy.hops == 1
    slots = member.shape[1]
    widths = ladder(slots)
    everyone = torch.cat(entries)
    member_goal = gather_rows(goal.reshape(-1, STATE), member)

    def parts(tensor: Tensor) -> list[Tensor]:
        grouped = tensor.index_select(0, everyone)
        pieces, start = [], 0
        for width, part in zip(widths, entries):
            pieces.append(grouped[start : start + part.shape[0], :width])
            start = start + part.shape[0]
        return pieces

    def total_energy(x: Tensor) -> tuple[Tensor, tuple[Tensor, Tensor]]:
        member_state = gather_rows(x.reshape(-1, STATE), member)
        edge_weight = live_edge_weights(task, member_state, mask, weight) if live else weight
        rj, _ = policy.tokens_of_members(member_state, member_goal, mask, member, edge_weight, batch, robots, with_energy=False)
        energies = []
        for group in zip(*(parts(t) for t in (member_state, member_goal, mask, member, edge_weight))):
            _, energy = policy.tokens_of_members(*group, batch, robots)
            energies.append(policy.hamiltonian(energy))
        return (torch.cat(energies) * count.to(state.dtype)).sum(), (rj.features, edge_weight)

    gradient, (features, edge_weight) = torch.func.grad(total_energy, has_aux=True)(state)
    tokens = TokenSet(features, mask, member, edge_weight, batch, robots)

    def encode(encoder: nn.Module) -> Tensor:
        encoded = [
            nn.functional.pad(encoder(TokenSet(*group, batch, robots)), (0, 0, 0, slots - group[0].shape[1]))
            for group in zip(*(parts(t) for t in (features, mask, member, edge_weight)))
        ]
        return torch.cat(encoded).index_select(0, position)

    flat_gradient = gradient.reshape(-1, STATE)
    flow = policy.flow_from_gradient(encode(policy.r_encoder), encode(policy.j_encoder), tokens, flat_gradient).view_as(state)
    if dynamics == "desired":
        return flow
    return torch.cat([state[..., VELOCITY:], flow[..., VELOCITY:]], dim=-1)
