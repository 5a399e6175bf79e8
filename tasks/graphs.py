"""Communication graphs (method §2): the :class:`Graph` edge list, the ring and disk graphs, and
the padded per-ego neighbourhoods the head reads.

:func:`ring_graph` is cached and state independent; :func:`disk_graph` uses brute force for
small teams and a vectorised cell list for large ones (plain torch); :func:`disk_neighbourhoods`
pads a small team's disk neighbourhoods straight from its pairwise distances.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import torch
from torch import Tensor

__all__ = [
    "CELL_LIST_THRESHOLD", "DENSE_SLOTS_THRESHOLD", "Graph", "disk_graph", "disk_neighbourhoods",
    "disk_neighbourhoods_in_slots", "disk_pairs", "neighbour_edges", "padded_neighbourhoods", "ring_graph",
    "ring_pairs", "squared_norm", "upper_pairs",
]  # fmt: skip


@dataclass(frozen=True)
class Graph:
    """Communication graphs of a batch of teams of equal size, as one edge list.

    Nodes are the flattened robots ``batch * robots``: robot ``i`` of team ``b`` is node
    ``b * robots + i``. Edges follow PyG's ``edge_index`` convention, row 0 the source
    (neighbour ``j``), row 1 the target (ego ``i``); the graph is undirected, so every
    edge appears in both directions. Self loops are always present. Edges are sorted by
    target, then source.

    Shapes:
        edge_index: ``[2, E]`` (long)
        edge_weight: ``[E]``, the weighted adjacency ``A_ij`` (method §2), self loops included
    """

    edge_index: Tensor
    edge_weight: Tensor
    batch_size: int
    num_robots: int

    @property
    def num_nodes(self) -> int:
        return self.batch_size * self.num_robots


# ---------------------------------------------------------------------------------------
# Graphs
# ---------------------------------------------------------------------------------------

#: Teams larger than this use the cell list in :func:`disk_pairs` (``method="auto"``).
CELL_LIST_THRESHOLD = 64
#: The largest team :func:`disk_neighbourhoods_in_slots` builds (dense over the team's pairs):
#: compiled, 0.12 against 0.80 ms for the cell list at 128 robots, 0.30 against 0.75 ms at 256,
#: no faster at 512 (1 thread).
DENSE_SLOTS_THRESHOLD = 256
#: The cell list keeps a table of every cell while there are at most this many cells per robot
#: (else it looks cells up in the sorted keys).
DENSE_CELLS_PER_ROBOT = 16


@lru_cache(maxsize=64)
def _ring_pairs_cached(batch: int, robots: int, device: str) -> tuple[Tensor, Tensor]:
    first = torch.arange(robots if robots > 2 else 1, device=device)  # n = 2: the single pair 0-1
    second = (first + 1) % robots
    low, high = torch.minimum(first, second), torch.maximum(first, second)
    offsets = (torch.arange(batch, device=device) * robots).repeat_interleave(low.numel())
    return low.repeat(batch) + offsets, high.repeat(batch) + offsets


def ring_pairs(batch: int, robots: int, device: torch.device | str | None = None) -> tuple[Tensor, Tensor]:
    """Each undirected ring edge i – (i + 1) mod n once, as (lower, higher) node ids.

    Cached per ``(batch, robots, device)``; do not modify the tensors in place.

    Shapes:
        returns two ``[batch * n]`` tensors (``[batch]`` for n = 2)
    """
    return _ring_pairs_cached(int(batch), int(robots), str(torch.device(device or "cpu")))


@lru_cache(maxsize=64)
def _ring_graph_cached(batch: int, robots: int, device: str) -> Graph:
    low, high = ring_pairs(batch, robots, device)
    nodes = torch.arange(batch * robots, device=device)
    source = torch.cat([low, high, nodes])
    target = torch.cat([high, low, nodes])
    permutation = torch.argsort(target * (batch * robots) + source)
    edge_index = torch.stack([source[permutation], target[permutation]])
    edge_weight = torch.ones(edge_index.shape[1], device=device)
    return Graph(edge_index=edge_index, edge_weight=edge_weight, batch_size=batch, num_robots=robots)


def ring_graph(batch: int, robots: int, device: torch.device | str | None = None) -> Graph:
    """Fixed ring i ↔ (i ± 1) mod n with self loops, weights all 1 (method §2.1).

    Cached per ``(batch, robots, device)``: it does not depend on the state. The cached
    tensors are shared between callers; do not modify them in place. For n = 2 the ring is
    the single pair 0 ↔ 1.

    Shapes:
        edge_index ``[2, batch * 3n]`` (``[2, batch * 4]`` for n = 2), edge_weight ``[E]``
    """
    return _ring_graph_cached(int(batch), int(robots), str(torch.device(device or "cpu")))


def squared_norm(offset_x: Tensor, offset_y: Tensor) -> Tensor:
    """dx² + dy², written once so that both disk-graph methods round identically."""
    return offset_x * offset_x + offset_y * offset_y


@lru_cache(maxsize=32)
def upper_pairs(robots: int, device: str) -> tuple[Tensor, Tensor]:
    """The unordered robot pairs ``i < j`` of a team of ``robots``: ``(low, high)``, ``[P]`` each (cached)."""
    low, high = torch.triu_indices(robots, robots, 1, device=device)
    return low, high


def _disk_pairs_bruteforce(positions: Tensor, radius: float) -> tuple[Tensor, Tensor, Tensor]:
    """Unordered pairs closer than ``radius`` (strict), by testing all n(n − 1)/2 pairs.

    Returns ``(low, high, distance)``: node ids ``low < high`` of each pair once, sorted by
    (low, high).
    """
    batch, robots, _ = positions.shape
    low, high = upper_pairs(robots, str(positions.device))
    x, y = positions[..., 0].contiguous(), positions[..., 1].contiguous()
    offset_x = x.index_select(1, high) - x.index_select(1, low)  # [B, P]
    offset_y = y.index_select(1, high) - y.index_select(1, low)
    squared = squared_norm(offset_x, offset_y)
    linear = (squared < radius * radius).view(-1).nonzero().squeeze(1)  # sorted (team, pair)
    pairs = low.numel()
    team_offset = (linear // pairs) * robots
    pair = linear % pairs
    return team_offset + low[pair], team_offset + high[pair], torch.sqrt(squared.view(-1)[linear])


#: Half of the 3 × 3 stencil as two runs of consecutive cells (dx from, dx to, dy): the own cell
#: (pairs with neighbour > ego) and the next one in its row, and the three cells of the next row.
#: Consecutive cells have consecutive keys, so each run is one range of the sorted robots.
_HALF_STENCIL_RUNS = ((0, 1, 0), (-1, 1, 1))


def _disk_pairs_cells(positions: Tensor, radius: float) -> tuple[Tensor, Tensor, Tensor]:
    """The pairs of :func:`_disk_pairs_bruteforce` with a vectorised cell list.

    Robots are hashed into square cells slightly larger than ``radius`` (so that any pair
    closer than ``radius`` lies in the same or an adjacent cell despite rounding); cells
    are keyed by (team, cell y, cell x) into one int64 and the robots sorted by key. Every
    robot looks up its own cell and four forward neighbours (half of the 3 × 3 stencil, so
    each pair of cells is visited once), as two runs of consecutive keys, with ``searchsorted``
    (or a table of every cell where the grid is compact); the candidates are expanded
    with ``repeat_interleave`` and filtered by distance. No Python loop over robots: the
    cost grows with the robots per neighbourhood, not with n². Robots with non-finite
    positions get no neighbours (as in the brute force, where NaN distances fail the test).

    Returns ``(low, high, distance)`` with ``low < high``, unsorted.
    """
    batch, robots, _ = positions.shape
    device = positions.device
    nodes = batch * robots
    flat = positions.reshape(nodes, 2)
    finite = torch.isfinite(flat).all(-1)
    all_finite = bool(finite.all())
    cell_size = radius * (1.0 + 1e-5)
    cell = torch.floor((flat if all_finite else torch.where(finite[:, None], flat, 0.0)) / cell_size)
    node_ids = torch.arange(nodes, device=device)
    egos = node_ids if all_finite else node_ids[finite]
    if egos.numel() == 0:
        empty = positions.new_empty(0, dtype=torch.long)
        return empty, empty, positions.new_empty(0)
    finite_cells = cell if all_finite else cell[finite]
    low_cell = finite_cells.amin(0)
    width_x, width_y = (finite_cells.amax(0) - low_cell + 3).tolist()
    if batch * width_x * width_y >= 2**62:  # absurdly spread out (diverged) states
        return _disk_pairs_bruteforce(positions, radius)
    width_x, width_y = int(width_x), int(width_y)
    cell = (cell - low_cell + 1).long()  # a margin of one empty cell on every side
    key = ((node_ids // robots) * width_y + cell[:, 1]) * width_x + cell[:, 0]
    if not all_finite:
        key = torch.where(finite, key, torch.full_like(key, -1))  # never matched by a query (≥ 0)
    sorted_key, order = torch.sort(key, stable=True)
    first_cell = torch.tensor([dy * width_x + low for low, _, dy in _HALF_STENCIL_RUNS], device=device)
    last_cell = torch.tensor([dy * width_x + high for _, high, dy in _HALF_STENCIL_RUNS], device=device)
    stencil = len(_HALF_STENCIL_RUNS)
    # the egos in key order, so that the lookups walk the sorted keys in order (cache-friendly)
    listed = sorted_key >= 0
    egos, own = (order, sorted_key[:, None]) if all_finite else (order[listed], sorted_key[listed][:, None])
    low_query, high_query = (own + first_cell).reshape(-1), (own + last_cell).reshape(-1)
    cells = batch * width_x * width_y
    if cells <= DENSE_CELLS_PER_ROBOT * nodes:  # a table of every cell: two gathers
        cell_count = torch.bincount(key[key >= 0], minlength=cells)
        cell_start = torch.cumsum(cell_count, 0) - cell_count + int((key < 0).sum())
        start = cell_start[low_query]
        count = cell_start[high_query] + cell_count[high_query] - start
    else:  # widely spread robots: look the runs up in the sorted keys
        start = torch.searchsorted(sorted_key, low_query, side="left")
        count = torch.searchsorted(sorted_key, high_query, side="right") - start
    total = int(count.sum())
    ego = egos.repeat_interleave(count.view(-1, stencil).sum(1), output_size=total)
    first = torch.cumsum(count, 0) - count
    within = torch.arange(total, device=device) - first.repeat_interleave(count, output_size=total)
    neighbour = order[start.repeat_interleave(count, output_size=total) + within]
    offset = flat.index_select(0, neighbour) - flat.index_select(0, ego)
    squared = squared_norm(offset[:, 0], offset[:, 1])
    same_cell = key.index_select(0, neighbour) == key.index_select(0, ego)
    keep = (squared < radius * radius) & (~same_cell | (neighbour > ego))
    ego, neighbour = ego[keep], neighbour[keep]
    return torch.minimum(ego, neighbour), torch.maximum(ego, neighbour), torch.sqrt(squared[keep])


def disk_pairs(
    positions: Tensor,
    radius: float,
    method: str = "auto",
    *,
    both_directions: bool = True,
    self_loops: bool = True,
    sort: bool = True,
) -> tuple[Tensor, Tensor, Tensor]:
    """Pairs of robots of the same team closer than ``radius`` (strict inequality).

    Args:
        positions: ``[batch, robots, 2]``.
        radius: the communication range.
        method: ``"brute"`` (all n(n − 1)/2 pairs, best for small teams), ``"cells"`` (cell
            list, cost ∝ edges) or ``"auto"`` (cells when robots > :data:`CELL_LIST_THRESHOLD`).
            Both give identical edges and distances.
        both_directions: every pair as j → i and i → j (a graph's edge list); ``False`` gives
            each unordered pair once as ``(lower id, higher id)`` (the experts evaluate each
            pair once and scatter it to both ends).
        self_loops: append every node's self loop (distance 0; needs ``both_directions``).
        sort: sort by target, then source (the :class:`Graph` order); by (lower, higher)
            for ``both_directions=False``.

    Returns:
        ``(source, target, distance)``, each ``[E]``, over flattened node ids
        ``b * robots + i``.
    """
    if positions.dim() != 3 or positions.shape[-1] != 2:
        raise ValueError(f"positions must be [batch, robots, 2], got {list(positions.shape)}")
    if method == "auto":
        method = "cells" if positions.shape[1] > CELL_LIST_THRESHOLD else "brute"
    if method == "brute":
        low, high, distance = _disk_pairs_bruteforce(positions, radius)
        presorted = True
    elif method == "cells":
        low, high, distance = _disk_pairs_cells(positions, radius)
        presorted = False
    else:
        raise ValueError(f"unknown disk-graph method {method!r}; valid methods: auto, brute, cells")
    nodes = positions.shape[0] * positions.shape[1]
    if not both_directions:
        if self_loops:
            raise ValueError("self_loops=True needs both_directions=True")
        if sort and not presorted:
            permutation = torch.argsort(low * nodes + high)
            low, high, distance = low[permutation], high[permutation], distance[permutation]
        return low, high, distance
    source, target, parts = [high, low], [low, high], [distance, distance]
    if self_loops:
        node_ids = torch.arange(nodes, device=positions.device)
        source.append(node_ids)
        target.append(node_ids)
        parts.append(distance.new_zeros(nodes))
    source_t, target_t, distance_t = torch.cat(source), torch.cat(target), torch.cat(parts)
    if sort:
        permutation = torch.argsort(target_t * nodes + source_t)
        source_t, target_t, distance_t = source_t[permutation], target_t[permutation], distance_t[permutation]
    return source_t, target_t, distance_t


def disk_graph(
    positions: Tensor,
    radius: float,
    weight: Callable[[Tensor], Tensor],
    method: str = "auto",
) -> Graph:
    """Disk graph ``N_i = {j : ‖p_i − p_j‖ < radius}`` with self loops, as a :class:`Graph`.

    ``weight`` maps edge distances ``[E]`` to the weighted adjacency ``A_ij``; the self-loop
    weight is ``weight(0)``. See :func:`disk_pairs` for ``method``.

    Shapes:
        positions: ``[batch, robots, 2]`` → edge_index ``[2, E]``, edge_weight ``[E]``
    """
    source, target, distance = disk_pairs(positions, radius, method)
    return Graph(
        edge_index=torch.stack([source, target]),
        edge_weight=weight(distance),
        batch_size=positions.shape[0],
        num_robots=positions.shape[1],
    )


def neighbour_edges(graph: Graph) -> tuple[Tensor, Tensor]:
    """The (source j, target i) node ids of the graph's non-self edges, ``[E']`` each."""
    source, target = graph.edge_index
    keep = source != target
    return source[keep], target[keep]


def padded_neighbourhoods(graph: Graph) -> tuple[Tensor, Tensor, Tensor]:
    """One-hop neighbourhoods ``S_i = {i} ∪ N_i`` as padded slots, self first.

    Cost is O(E): one sort of the edge list and a scatter; nothing is dense over the team.

    Shapes:
        output: member ``[N, S]`` (long), mask ``[N, S]`` (bool), weight ``[N, S]``
        with ``N = batch * robots`` and ``S`` the largest ``|S_i|`` in the batch.
    """
    source, target = graph.edge_index
    nodes = graph.num_nodes
    device = source.device
    # Self loop first within each ego, then the neighbours in increasing index.
    key = target * (nodes + 1) + torch.where(source == target, 0, source + 1)
    order = torch.argsort(key)
    source, target, weight = source[order], target[order], graph.edge_weight[order]
    degree = torch.bincount(target, minlength=nodes)
    slots = int(degree.max()) if nodes else 1
    start = torch.cumsum(degree, 0) - degree
    slot = torch.arange(source.numel(), device=device) - start[target]
    member = torch.arange(nodes, device=device).unsqueeze(1).repeat(1, slots)
    member[target, slot] = source
    mask = torch.zeros(nodes, slots, dtype=torch.bool, device=device)
    mask[target, slot] = True
    padded_weight = torch.zeros(nodes, slots, dtype=graph.edge_weight.dtype, device=device)
    padded_weight[target, slot] = weight
    if nodes and not bool((member[:, 0] == torch.arange(nodes, device=device)).all() and mask[:, 0].all()):
        raise ValueError("the task's graph must contain a self loop for every robot (method §1)")
    return member, mask, padded_weight


def disk_neighbourhoods(
    positions: Tensor, radius: float, weight: Callable[[Tensor], Tensor]
) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`padded_neighbourhoods` of :func:`disk_graph`, ``S_i = {j : ‖p_i − p_j‖ < radius}``
    (self first, then the neighbours in increasing index), the same tensors bit for bit.

    Teams of up to :data:`CELL_LIST_THRESHOLD` robots (where :func:`disk_pairs` tests every pair
    anyway) are padded straight from the ``[B, n, n]`` distances with one partial sort (top-k)
    per ego, without the edge list's sorts and scatters (half the time a step at 64 robots);
    larger teams go through the edge list (cost ∝ edges).

    Shapes:
        positions: ``[B, n, 2]`` → member ``[B·n, S]`` (long), mask ``[B·n, S]`` (bool), weight ``[B·n, S]``
    """
    batch, robots, _ = positions.shape
    if robots > CELL_LIST_THRESHOLD:
        return padded_neighbourhoods(disk_graph(positions, radius, weight))
    squared, key = _disk_keys(positions, radius)
    slots = int((key < robots).sum(-1).max()) if batch * robots else 1
    return _slots_from_keys(squared, key, slots, weight)


def disk_neighbourhoods_in_slots(
    positions: Tensor, radius: float, weight: Callable[[Tensor], Tensor], slots: int
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`disk_neighbourhoods` of a team of up to :data:`DENSE_SLOTS_THRESHOLD` robots in
    exactly ``slots`` slots, and the slots they need (the largest ``|S_i|``).

    Where ``slots`` is at least that, the first ``|S_i|`` slots of every ego are those of
    :func:`disk_neighbourhoods` (members and mask bit for bit; weights to one rounding, as
    ``weight`` runs vectorised over another width) and the rest padding (mask False, weight 0,
    member the ego); where it is less, the neighbours of highest index are cut off, and
    ``needed`` says so. Every shape is fixed by ``slots``, so ``torch.compile`` traces it into
    one graph.

    Shapes:
        positions: ``[B, n, 2]`` → member, mask, weight ``[B·n, slots]``; needed ``[]`` (long)
    """
    batch, robots, _ = positions.shape
    if robots > DENSE_SLOTS_THRESHOLD:
        raise ValueError(
            f"disk_neighbourhoods_in_slots is dense over the team: at most {DENSE_SLOTS_THRESHOLD} robots, not {robots}"
        )
    squared, key = _disk_keys(positions, radius)
    needed = (key < robots).sum(-1).amax() if batch * robots else torch.ones((), dtype=torch.long)
    if slots > robots:  # more slots than robots: padding keys beyond the team
        key = torch.nn.functional.pad(key, (0, slots - robots), value=robots)
    return (*_slots_from_keys(squared, key, slots, weight), needed)


def _disk_keys(positions: Tensor, radius: float) -> tuple[Tensor, Tensor]:
    """Squared distances ``[B, i, j]`` and each pair's sort key: ``-1`` for the ego itself,
    ``j`` for a neighbour, ``n`` (padding) for a robot out of range."""
    robots = positions.shape[1]
    x, y = positions[..., 0], positions[..., 1]
    # p_j − p_i has the sign of p_high − p_low flipped for j < i: the squares are the same floats
    squared = squared_norm(x.unsqueeze(1) - x.unsqueeze(2), y.unsqueeze(1) - y.unsqueeze(2))  # [B, i, j]
    local = torch.arange(robots, device=positions.device)
    itself = local == local.view(1, robots, 1)
    # every robot is its own first member, even one whose position is NaN (as in the edge list)
    return squared, torch.where(itself, -1, torch.where(squared < radius * radius, local, robots))


def _slots_from_keys(
    squared: Tensor, key: Tensor, slots: int, weight: Callable[[Tensor], Tensor]
) -> tuple[Tensor, Tensor, Tensor]:
    """The first ``slots`` keys of every ego in order: self (-1), the neighbours, then padding."""
    batch, robots = squared.shape[0], squared.shape[1]
    ego = torch.arange(robots, device=squared.device).view(1, robots, 1)
    # the `slots` smallest keys in increasing order (topk: 4x faster than a full sort at 64)
    key = key.topk(slots, dim=-1, largest=False).values
    mask = key < robots
    neighbour = torch.where(mask & (key >= 0), key, ego)
    zero = torch.zeros((), dtype=squared.dtype, device=squared.device)
    distance = torch.where(key < 0, zero, torch.sqrt(squared.gather(-1, neighbour)))  # self: 0
    padded_weight = torch.where(mask, weight(distance), zero)
    member = neighbour + (torch.arange(batch, device=squared.device) * robots).view(batch, 1, 1)
    return member.reshape(-1, slots), mask.reshape(-1, slots), padded_weight.reshape(-1, slots)
