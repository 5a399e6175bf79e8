"""What the tasks share: the communication graph type, double-integrator dynamics and
the :class:`Task` interface (spec §1).

Contents:

* :class:`Graph` — a batch of communication graphs as one PyG-style edge list.
* Robot dynamics and its port-Hamiltonian description (spec §1): :func:`robot_dynamics`,
  :func:`robot_hamiltonian` and the per-robot matrices ``J_s``, ``R_s``, ``F_s``.
* Graph builders: :func:`ring_graph` (cached, state independent) and :func:`disk_graph`
  (brute force for small teams, a vectorised cell list for large ones; plain torch).
* :func:`swapping_layout` — the two-column start / goal slots of the swapping tasks (spec §2.1).
* :class:`Task` — the interface every task implements; :class:`SwappingTask` — what the two
  swapping tasks share (starts, goals and the two expert variants).
* Distances between robots over trajectories and the metrics of demonstrations live in
  :mod:`lemurs.tasks.distances`.

Conventions: a *state* is ``[batch, robots, 4]`` = (position x, y, velocity x, y), float32;
trajectories are time first, ``[samples, batch, robots, 4]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Callable, ClassVar

import torch
from torch import Tensor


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
        edge_weight: ``[E]``, the weighted adjacency ``A_ij`` (spec §2), self loops included
    """

    edge_index: Tensor
    edge_weight: Tensor
    batch_size: int
    num_robots: int

    @property
    def num_nodes(self) -> int:
        return self.batch_size * self.num_robots


# ---------------------------------------------------------------------------------------
# Robot dynamics (spec §1)
# ---------------------------------------------------------------------------------------

STATE_DIM = 4
CONTROL_DIM = 2
#: ε of the σ-norm used by every expert (spec §2.3, §2.4).
SIGMA_NORM_EPSILON = 0.1


def robot_dynamics(state: Tensor, control: Tensor) -> Tensor:
    """Open-loop double integrator of every robot: ṗ = v, v̇ = u (spec §1).

    Shapes:
        state: ``[..., robots, 4]`` (position, velocity); control: ``[..., robots, 2]``
        returns: ``[..., robots, 4]``, d state / dt = ``[v, u]``
    """
    return torch.cat([state[..., 2:4], control], dim=-1)


def robot_hamiltonian(state: Tensor) -> Tensor:
    """Open-loop Hamiltonian H_s = Σ_i ½‖v_i‖² (kinetic energy, unit mass; spec §1).

    Shapes:
        state: ``[batch, robots, 4]`` → ``[batch]``
    """
    velocity = state[..., 2:4]
    return 0.5 * velocity.pow(2).sum(dim=(-1, -2))


def robot_interconnection(dtype: torch.dtype = torch.float32, device: Any = None) -> Tensor:
    """Per-robot J_s = [[0, I], [−I, 0]] (4 × 4, skew-symmetric)."""
    eye = torch.eye(2, dtype=dtype, device=device)
    zero = torch.zeros(2, 2, dtype=dtype, device=device)
    return torch.cat([torch.cat([zero, eye], 1), torch.cat([-eye, zero], 1)], 0)


def robot_dissipation(dtype: torch.dtype = torch.float32, device: Any = None) -> Tensor:
    """Per-robot R_s = 0 (4 × 4): the double integrator has no damping."""
    return torch.zeros(4, 4, dtype=dtype, device=device)


def robot_input_matrix(dtype: torch.dtype = torch.float32, device: Any = None) -> Tensor:
    """Per-robot F_s = [0; I] (4 × 2): the control enters the velocity rows."""
    return torch.cat([torch.zeros(2, 2, dtype=dtype, device=device), torch.eye(2, dtype=dtype, device=device)], 0)


def sigma_norm(vector: Tensor, epsilon: float = SIGMA_NORM_EPSILON) -> Tensor:
    """σ-norm ‖z‖_σ = (sqrt(1 + ε‖z‖²) − 1)/ε over the last axis (spec §2.3).

    **Decision**: computed in the algebraically equal, cancellation-free form
    ‖z‖² / (sqrt(1 + ε‖z‖²) + 1), so float32 stays accurate for nearby robots.

    Shapes:
        vector: ``[..., 2]`` → ``[...]``
    """
    squared = vector.pow(2).sum(-1)
    return squared / (torch.sqrt(1.0 + epsilon * squared) + 1.0)


def sigma_norm_of_distance(distance: float, epsilon: float = SIGMA_NORM_EPSILON) -> float:
    """σ-norm of a scalar distance (for constants such as d_σ and r_σ)."""
    return (math.sqrt(1.0 + epsilon * distance**2) - 1.0) / epsilon


# ---------------------------------------------------------------------------------------
# Graphs
# ---------------------------------------------------------------------------------------

#: Teams larger than this use the cell list in :func:`disk_pairs` (``method="auto"``).
CELL_LIST_THRESHOLD = 64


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
    """Fixed ring i ↔ (i ± 1) mod n with self loops, weights all 1 (spec §2.1).

    Cached per ``(batch, robots, device)``: it does not depend on the state. The cached
    tensors are shared between callers; do not modify them in place. For n = 2 the ring is
    the single pair 0 ↔ 1.

    Shapes:
        edge_index ``[2, batch * 3n]`` (``[2, batch * 4]`` for n = 2), edge_weight ``[E]``
    """
    return _ring_graph_cached(int(batch), int(robots), str(torch.device(device or "cpu")))


def _squared_norm(offset_x: Tensor, offset_y: Tensor) -> Tensor:
    """dx² + dy², written once so that both disk-graph methods round identically."""
    return offset_x * offset_x + offset_y * offset_y


@lru_cache(maxsize=32)
def _upper_pairs(robots: int, device: str) -> tuple[Tensor, Tensor]:
    low, high = torch.triu_indices(robots, robots, 1, device=device)
    return low, high


def _disk_pairs_bruteforce(positions: Tensor, radius: float) -> tuple[Tensor, Tensor, Tensor]:
    """Unordered pairs closer than ``radius`` (strict), by testing all n(n − 1)/2 pairs.

    Returns ``(low, high, distance)``: node ids ``low < high`` of each pair once, sorted by
    (low, high).
    """
    batch, robots, _ = positions.shape
    low, high = _upper_pairs(robots, str(positions.device))
    x, y = positions[..., 0].contiguous(), positions[..., 1].contiguous()
    offset_x = x.index_select(1, high) - x.index_select(1, low)  # [B, P]
    offset_y = y.index_select(1, high) - y.index_select(1, low)
    squared = _squared_norm(offset_x, offset_y)
    linear = (squared < radius * radius).view(-1).nonzero().squeeze(1)  # sorted (team, pair)
    pairs = low.numel()
    team_offset = (linear // pairs) * robots
    pair = linear % pairs
    return team_offset + low[pair], team_offset + high[pair], torch.sqrt(squared.view(-1)[linear])


#: Half of the 3 × 3 stencil: the own cell (pairs with neighbour > ego) and four forward cells.
_HALF_STENCIL = ((0, 0), (1, 0), (-1, 1), (0, 1), (1, 1))


def _disk_pairs_cells(positions: Tensor, radius: float) -> tuple[Tensor, Tensor, Tensor]:
    """The pairs of :func:`_disk_pairs_bruteforce` with a vectorised cell list.

    Robots are hashed into square cells slightly larger than ``radius`` (so that any pair
    closer than ``radius`` lies in the same or an adjacent cell despite rounding); cells
    are keyed by (team, cell y, cell x) into one int64 and the robots sorted by key. Every
    robot looks up its own cell and four forward neighbours (half of the 3 × 3 stencil, so
    each pair of cells is visited once) with ``searchsorted``; the candidates are expanded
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
    delta = torch.tensor([dy * width_x + dx for dx, dy in _HALF_STENCIL], device=device)
    stencil = len(_HALF_STENCIL)
    query = (key[egos][:, None] + delta[None, :]).reshape(-1)
    start = torch.searchsorted(sorted_key, query, side="left")
    count = torch.searchsorted(sorted_key, query, side="right") - start
    total = int(count.sum())
    ego = egos.repeat_interleave(count.view(-1, stencil).sum(1), output_size=total)
    first = torch.cumsum(count, 0) - count
    within = torch.arange(total, device=device) - first.repeat_interleave(count, output_size=total)
    neighbour = order[start.repeat_interleave(count, output_size=total) + within]
    offset = flat.index_select(0, neighbour) - flat.index_select(0, ego)
    squared = _squared_norm(offset[:, 0], offset[:, 1])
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


# ---------------------------------------------------------------------------------------
# Start / goal layout of the swapping tasks (spec §2.1)
# ---------------------------------------------------------------------------------------

#: Column half-width and spacing of the swapping layout, in metres.
SWAPPING_COLUMN_X = 3.0
SWAPPING_SPACING = 3.0


def swapping_layout(robots: int) -> tuple[Tensor, Tensor]:
    """Noise-free start and goal slots of the swapping tasks (spec §2.1).

    Two columns at x = +3 and x = −3, n/2 robots each, 3 m apart in y and centred on 0.
    Robots 0 … n/2 − 1 fill the right column from bottom to top, robots n/2 … n − 1 the left
    column from top to bottom, so the ring i ↔ i ± 1 runs around the two columns. Each
    robot's goal is the diagonally opposite slot: (±3, y) → (∓3, −y), which is the start
    slot of robot (i + n/2) mod n.

    **Decision**: exact 3 m spacing for every even n (the release's y-range
    ±(3(⌊n/4⌋ − 1) + 1.5) equals it only when 4 divides n).

    Shapes:
        returns ``(start, goal)``, each ``[robots, 2]`` (x, y)
    """
    half = robots // 2
    height = SWAPPING_SPACING * (torch.arange(half, dtype=torch.float32) - (half - 1) / 2.0)
    right = torch.stack([torch.full((half,), SWAPPING_COLUMN_X), height], -1)  # bottom → top
    left = torch.stack([torch.full((half,), -SWAPPING_COLUMN_X), height.flip(0)], -1)  # top → bottom
    start = torch.cat([right, left], 0)
    goal = torch.stack([-start[:, 0], -start[:, 1]], -1)
    return start, goal


# ---------------------------------------------------------------------------------------
# The Task interface
# ---------------------------------------------------------------------------------------


def check_positive_int(value: Any, what: str) -> int:
    """``value`` if it is a positive integer (not a bool), else a ValueError naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{what} must be a positive integer, got {value!r}")
    if value <= 0:
        raise ValueError(f"{what} must be a positive integer, got {value}")
    return value


class Task:
    """A multi-robot task: robots, starts, goals, communication graph and expert (spec §2).

    Concrete tasks subclass this and implement :meth:`sample_initial`, :meth:`graph` and
    :meth:`expert_control` (and :meth:`sample_evaluation_initial` when evaluation starts
    differ). Plain Python: nothing here knows about learning.

    Args:
        robots: team size n (≥ 2; swapping tasks need it even).
        variant: which expert, one of :attr:`variants` (``"release"`` by default).
        step: Euler step T of the expert closed loop, seconds (> 0).
        samples: samples K per demonstration (> 0).

    **Decision**: a trajectory of K samples holds the start and K − 1 Euler steps, i.e. it
    spans (K − 1)·T; ``[samples, ...]`` tensors therefore come from
    ``simulate_expert(..., steps=samples - 1)``.

    Attributes:
        name: registry name; num_robots, step, samples, variant: the options;
        time_varying: whether the graph depends on the state; state_dim = 4; control_dim = 2.
        goal_layout: whether the goals form a layout the team rests in (every robot on its own
            goal, zero velocity: swapping). Flocking's goal is the origin for everyone, its
            spacing comes from the pair potential, so it has none. The matched head anchors
            its potential at the goal layout where there is one (spec §3.1).
        communication_range: the disk graph's range, ``None`` for a fixed graph (the matched
            head fades its pair terms out before it, so H stays continuous when edges change).
    """

    name: ClassVar[str] = "task"
    variants: ClassVar[tuple[str, ...]] = ("release", "paper")
    time_varying: ClassVar[bool] = False
    goal_layout: ClassVar[bool] = True
    #: Range of a distance-based communication graph (metres); ``None`` for a fixed graph.
    communication_range: ClassVar[float | None] = None
    state_dim: ClassVar[int] = STATE_DIM
    control_dim: ClassVar[int] = CONTROL_DIM

    def __init__(self, robots: int = 4, variant: str = "release", step: float = 0.04, samples: int = 250) -> None:
        if isinstance(robots, bool) or not isinstance(robots, int):
            raise ValueError(f"{self.name}: robots must be an integer ≥ 2, got {robots!r}")
        if robots < 2:
            raise ValueError(f"{self.name}: robots must be at least 2 (a team), got {robots}")
        if isinstance(step, bool) or not isinstance(step, (int, float)) or not math.isfinite(step) or step <= 0:
            raise ValueError(f"{self.name}: step must be a positive number of seconds, got {step!r}")
        check_positive_int(samples, f"{self.name}: samples")
        if not isinstance(variant, str) or variant.strip().lower() not in self.variants:
            raise ValueError(
                f"{self.name}: unknown variant {variant!r}; valid variants: {', '.join(self.variants)}"
            )
        self.num_robots = robots
        self.variant = variant.strip().lower()
        self.step = float(step)
        self.samples = samples

    # -- options ----------------------------------------------------------------------
    @property
    def config(self) -> dict[str, Any]:
        """The options, such that ``create_task(**task.config)`` rebuilds this task."""
        return {
            "name": self.name,
            "robots": self.num_robots,
            "variant": self.variant,
            "step": self.step,
            "samples": self.samples,
        }

    def with_robots(self, robots: int) -> "Task":
        """The same task (same options) for another team size."""
        options = {key: value for key, value in self.config.items() if key != "name"}
        options["robots"] = robots
        return type(self)(**options)

    def __repr__(self) -> str:
        options = ", ".join(f"{key}={value!r}" for key, value in self.config.items() if key != "name")
        return f"{type(self).__name__}({options})"

    # -- robot model (spec §1) -----------------------------------------------------------
    @property
    def J_s(self) -> Tensor:
        """Per-robot interconnection [[0, I], [−I, 0]], ``[4, 4]``."""
        return robot_interconnection()

    @property
    def R_s(self) -> Tensor:
        """Per-robot dissipation (zeros), ``[4, 4]``."""
        return robot_dissipation()

    @property
    def F_s(self) -> Tensor:
        """Per-robot input matrix [0; I], ``[4, 2]``."""
        return robot_input_matrix()

    def H_s(self, state: Tensor) -> Tensor:
        """Open-loop Hamiltonian Σ_i ½‖v_i‖², ``[B, n, 4] → [B]``."""
        return robot_hamiltonian(state)

    def robot_dynamics(self, state: Tensor, control: Tensor) -> Tensor:
        """ṗ = v, v̇ = u; ``[B, n, 4], [B, n, 2] → [B, n, 4]``."""
        return robot_dynamics(state, control)

    # -- starts, graph, expert (implemented by the tasks) ---------------------------------
    def sample_initial(self, batch: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Training starts and goals.

        Shapes:
            returns ``(state, goal)``, each ``[batch, robots, 4]`` float32; goal = [p̄, 0, 0]
        """
        raise NotImplementedError

    def sample_evaluation_initial(
        self, batch: int, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor]:
        """Evaluation starts and goals (the training distribution unless a task says otherwise)."""
        return self.sample_initial(batch, generator)

    def graph(self, state: Tensor) -> Graph:
        """Communication graph of every team in ``state`` ``[B, n, 4]`` (see :class:`Graph`)."""
        raise NotImplementedError

    def edge_weight(self, distance: Tensor) -> Tensor:
        """The weighted adjacency ``A_ij`` of an edge of length ``distance`` (``[E] → [E]``).

        Fixed graphs weigh every edge 1; distance-based graphs override this with the weight
        their :meth:`graph` uses, so that learned energies see ``A_ij`` as the function of the
        positions it is (the head differentiates through it).
        """
        return torch.ones_like(distance)

    def expert_control(self, state: Tensor, goal: Tensor) -> Tensor:
        """The expert's control. Shapes: ``[B, n, 4], [B, n, 4] → [B, n, 2]``."""
        raise NotImplementedError

    def _check_state(self, state: Tensor, what: str = "state") -> None:
        if state.dim() != 3 or state.shape[-1] != STATE_DIM:
            raise ValueError(f"{self.name}: {what} must be [batch, robots, 4], got {list(state.shape)}")

    def simulate_expert(
        self, state: Tensor, goal: Tensor, steps: int, progress: bool | str = False
    ) -> Tensor:
        """Euler integration of the expert closed loop with the task's step T.

        x_{k+1} = x_k + T · [v_k, u(x_k)], the graph recomputed from x_k at every step
        (time-varying tasks; the ring is cached). Vectorised over teams and robots.

        Args:
            state: start ``[B, n, 4]``; goal: ``[B, n, 4]``; steps: number of Euler steps.
            progress: show a tqdm bar (a string is used as its description).

        Shapes:
            returns ``[steps + 1, B, n, 4]`` (the start first)
        """
        self._check_state(state)
        self._check_state(goal, "goal")
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ValueError(f"{self.name}: steps must be a non-negative integer, got {steps!r}")
        trajectory = state.new_empty((steps + 1, *state.shape))
        trajectory[0] = state
        current = state
        iterator: Any = range(steps)
        if progress:
            from tqdm.auto import tqdm

            iterator = tqdm(iterator, desc=progress if isinstance(progress, str) else self.name, delay=0.5, leave=False)
        for index in iterator:
            control = self.expert_control(current, goal)
            current = current + self.step * robot_dynamics(current, control)
            trajectory[index + 1] = current
        return trajectory


class SwappingTask(Task):
    """What the two swapping tasks share: starts, goals and the two experts (spec §2.1, §2.4).

    Starts and goals: :func:`swapping_layout` plus independent U[0, 1) noise on every start
    and goal coordinate; velocities start at 0. Goal state x̄_i = [p̄_i, 0, 0].

    Experts (c1 = 0.8, c2 = 1.0, ε = σ = 0.1, z = p_j − p_i, sum over the graph's non-self
    edges, unweighted):

    * ``release`` (default; the expert that generated the paper's data, spec §2.4)::

          u_i = −c1 (p_i − p̄_i) − c2 v_i + Σ_j w_ij,
          w_ij,k = (z_k / ‖z‖_σ) · (z_k / sqrt(1 + ε‖z‖²))   if ‖z‖ < 2 m, else 0

      an elementwise product, so every component of w_ij is ≥ 0. It reaches the goals (no
      pair is within 2 m at the goal layout). Two coincident robots give 0/0 = NaN; such
      trajectories are redrawn by the dataset generator.

    * ``paper`` (the printed equation, kept exactly as printed)::

          u_i = −c1 (p_i − p̄_i) − c2 v_i − Σ_j (p_i − p_j) / sqrt(1 + σ‖p_i − p_j‖²)

      **Decision**: the paper writes −c1 p_i with the goal at the origin; with per-robot
      goals the position term is the offset to the goal. As printed the sum *attracts*
      neighbours: robots end on average about 2.3 m short of their goals and come within
      millimetres of each other. Evaluate learned policies against this expert's own
      metrics, not against "reaches the goal".
    """

    variants: ClassVar[tuple[str, ...]] = ("release", "paper")
    position_gain: ClassVar[float] = 0.8  # c1
    velocity_gain: ClassVar[float] = 1.0  # c2
    epsilon: ClassVar[float] = SIGMA_NORM_EPSILON  # ε (release) = σ (paper)
    repulsion_range: ClassVar[float] = 2.0  # release: interaction only for ‖z‖ < 2 m

    def __init__(self, robots: int = 4, variant: str = "release", step: float = 0.04, samples: int = 250) -> None:
        if not isinstance(robots, bool) and isinstance(robots, int) and robots >= 2 and robots % 2:
            raise ValueError(
                f"{self.name}: robots must be even (two columns of n/2 robots), got {robots}"
            )
        super().__init__(robots=robots, variant=variant, step=step, samples=samples)
        start, goal = swapping_layout(robots)
        self._start_slots = start
        self._goal_slots = goal

    def sample_initial(self, batch: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Starts and goals of spec §2.1: the layout slots + U[0, 1) noise per coordinate.

        Shapes:
            returns ``(state, goal)``, each ``[batch, robots, 4]``; velocities 0
        """
        check_positive_int(batch, f"{self.name}: batch")
        n = self.num_robots
        start_noise = torch.rand(batch, n, 2, generator=generator)
        goal_noise = torch.rand(batch, n, 2, generator=generator)
        state = torch.zeros(batch, n, 4)
        goal = torch.zeros(batch, n, 4)
        state[..., :2] = self._start_slots + start_noise
        goal[..., :2] = self._goal_slots + goal_noise
        return state, goal

    def _neighbour_pairs(self, state: Tensor) -> tuple[Tensor, Tensor]:
        """Each undirected non-self edge of the graph once, as (lower, higher) node ids."""
        source, target = neighbour_edges(self.graph(state))
        keep = source < target
        return source[keep], target[keep]

    def expert_control(self, state: Tensor, goal: Tensor) -> Tensor:
        """The ``release`` or ``paper`` swapping expert (equations in the class docstring).

        Vectorised over an edge list: each undirected non-self edge (a, b) is evaluated once
        with z = p_b − p_a and scattered with ``index_add_`` to both ends — the release term
        is symmetric in z (w_ab = w_ba), the paper term antisymmetric.

        Shapes:
            state, goal: ``[B, n, 4]`` → ``[B, n, 2]``
        """
        self._check_state(state)
        self._check_state(goal, "goal")
        batch, robots, _ = state.shape
        position = state[..., :2]
        velocity = state[..., 2:]
        control = -self.position_gain * (position - goal[..., :2]) - self.velocity_gain * velocity
        first, second = self._neighbour_pairs(state)
        flat_position = position.reshape(-1, 2)
        offset = flat_position.index_select(0, second) - flat_position.index_select(0, first)  # z, [E, 2]
        squared = offset.pow(2).sum(-1, keepdim=True)
        root = torch.sqrt(1.0 + self.epsilon * squared)
        interaction = torch.zeros(batch * robots, 2, dtype=state.dtype, device=state.device)
        if self.variant == "release":
            norm_sigma = squared / (root + 1.0)  # ‖z‖_σ, cancellation-free
            term = (offset / norm_sigma) * (offset / root)
            term = torch.where(squared < self.repulsion_range**2, term, torch.zeros_like(term))
            interaction.index_add_(0, first, term)
            interaction.index_add_(0, second, term)
        else:  # paper: -(p_i - p_j)/sqrt(1 + σ‖p_i - p_j‖²) = z_ij / sqrt(1 + σ‖z‖²), z_ij = p_j - p_i
            term = offset / root
            interaction.index_add_(0, first, term)
            interaction.index_add_(0, second, -term)
        return control + interaction.reshape(batch, robots, 2)
